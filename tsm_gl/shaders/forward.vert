#version 410
// forward.vert: camera pass with the global response per vertex (the paper's and Lensch et
// al.'s option; interpolated across triangles). Valid where the global response is smooth over
// a triangle; coarse meshes blur it.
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
    v_global = global_response(to_light(in_position));
}
