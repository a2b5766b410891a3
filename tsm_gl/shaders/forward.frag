#version 410
// forward.frag: local response per fragment plus the global response (interpolated from the
// vertices with GLOBAL_PER_VERTEX, else evaluated here per fragment).
#include "response.glsl"
#include "compose.glsl"
in vec3 v_pos;
in vec3 v_normal;
in vec3 v_global;
uniform int u_terms;
out vec4 out_color;
void main() {
    vec3 lo = to_light(v_pos);
    vec3 B = vec3(0.0);
    if ((u_terms & TERM_LOCAL) != 0) B += local_response(lo);
#ifdef GLOBAL_PER_VERTEX
    if ((u_terms & TERM_GLOBAL) != 0) B += v_global;
#else
    if ((u_terms & TERM_GLOBAL) != 0) B += global_response(lo);
#endif
    bool lit = directly_lit(lo);
    out_color = vec4(compose(B, v_pos, normalize(v_normal), lit), 1.0);
}
