#version 410
// peel_pack.frag: packs up to four peeled depth layers into one RGBA texture (0 = no surface).
uniform sampler2D u_layer0;
uniform sampler2D u_layer1;
uniform sampler2D u_layer2;
uniform sampler2D u_layer3;
uniform int u_layers;
out vec4 out_layers;
void main() {
    ivec2 t = ivec2(gl_FragCoord.xy);
    vec4 d = vec4(texelFetch(u_layer0, t, 0).x, 0.0, 0.0, 0.0);
    if (u_layers > 1) d.y = texelFetch(u_layer1, t, 0).x;
    if (u_layers > 2) d.z = texelFetch(u_layer2, t, 0).x;
    if (u_layers > 3) d.w = texelFetch(u_layer3, t, 0).x;
    out_layers = d;
}
