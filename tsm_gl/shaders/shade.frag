#version 410
// shade.frag: deferred camera pass. Per pixel: local + global response (or the exhaustive
// filter) at the G-buffer's world position, then Equation 3. Background pixels are 0.
#include "response.glsl"
#include "compose.glsl"
uniform sampler2D u_gpos;
uniform sampler2D u_gnormal;
uniform int u_terms;           // bit 0: local, bit 1: global (a pass runs only if its term matters)
in vec2 v_uv;
out vec4 out_color;
void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 gp = texelFetch(u_gpos, px, 0);
    if (gp.w < 0.5) { out_color = vec4(0.0); return; }
    vec3 n = normalize(texelFetch(u_gnormal, px, 0).xyz);
    vec3 lo = to_light(gp.xyz);
#ifdef FILTER_EXHAUSTIVE
    vec3 B = exhaustive_response(lo);
#else
    vec3 B = vec3(0.0);
    if ((u_terms & 1) != 0) B += local_response(lo);
    if ((u_terms & 2) != 0) B += global_response(lo);
#endif
    float d_first = texelFetch(u_tsm_geo, clamp(ivec2(floor(lo.xy)), ivec2(0), ivec2(int(u_tsm_size) - 1)), 0).x;
    bool lit = abs(d_first - lo.z) < u_proximity_mm;
    out_color = vec4(compose(B, gp.xyz, n, lit), 1.0);
}
