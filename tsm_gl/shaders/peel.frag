#version 410
// peel.frag: one depth-peeling layer of the TSM (the paper's future work, section 6): keeps the
// nearest surface strictly behind the previous layer, front- and back-facing alike, so that the
// layers alternate entry and exit points of the light ray through a closed mesh.
// Stores light-space depth only (0 = no surface): the straight-path rule needs nothing else.
in vec3 v_normal_l;
in float v_depth_mm;
uniform sampler2D u_prev_depth;   // previous layer (R channel, mm; 0 = none)
uniform float u_peel_eps_mm;
layout(location = 0) out vec4 out_depth;
void main() {
    float prev = texelFetch(u_prev_depth, ivec2(gl_FragCoord.xy), 0).x;
    if (prev <= 0.0 || v_depth_mm <= prev + u_peel_eps_mm) discard;
    out_depth = vec4(v_depth_mm, 0.0, 0.0, 1.0);
}
