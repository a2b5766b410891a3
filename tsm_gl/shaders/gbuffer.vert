#version 410
// gbuffer.vert: camera pass geometry (deferred shading): world position and normal.
in vec3 in_position;
in vec3 in_normal;
uniform mat4 u_mvp;
out vec3 v_pos;
out vec3 v_normal;
void main() {
    gl_Position = u_mvp * vec4(in_position, 1.0);
    v_pos = in_position;
    v_normal = in_normal;
}
