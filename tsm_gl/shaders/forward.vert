#version 410
// forward.vert: forward camera pass. With GLOBAL_PER_VERTEX the global response is evaluated
// per vertex (the paper's and Lensch et al.'s option) and interpolated across triangles: valid
// where it is smooth over a triangle; coarse meshes blur it. Otherwise forward.frag does it.
#include "response.glsl"
in vec3 in_position;
in vec3 in_normal;
uniform mat4 u_mvp;
out vec3 v_pos;
out vec3 v_normal;
out vec3 v_global;
void main() {
    gl_Position = u_mvp * vec4(in_position, 1.0);
    v_pos = in_position;
    v_normal = in_normal;
#ifdef GLOBAL_PER_VERTEX
    v_global = global_response(to_light(in_position));
#else
    v_global = vec3(0.0);
#endif
}
