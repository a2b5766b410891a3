#version 410
// tsm.vert: the Translucent Shadow Map pass from a parallel light (orthographic projection
// fitted to the object's bounds). Passes the light-space position and normal on.
in vec3 in_position;   // world, mm
in vec3 in_normal;     // world, unit
uniform mat4 u_light_mvp;
uniform vec3 u_lx;     // light-space basis (world): x, y lateral; z towards the light
uniform vec3 u_ly;
uniform vec3 u_lz;
uniform float u_zmax;  // light-space z of the near plane, mm
out vec3 v_normal_l;
out float v_depth_mm;
void main() {
    gl_Position = u_light_mvp * vec4(in_position, 1.0);
    v_normal_l = vec3(dot(in_normal, u_lx), dot(in_normal, u_ly), dot(in_normal, u_lz));
    v_depth_mm = u_zmax - dot(in_position, u_lz);
}
