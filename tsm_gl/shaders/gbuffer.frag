#version 410
// gbuffer.frag: stores world position (w = 1 marks object pixels) and the shading normal.
in vec3 v_pos;
in vec3 v_normal;
layout(location = 0) out vec4 out_pos;
layout(location = 1) out vec4 out_normal;
void main() {
    out_pos = vec4(v_pos, 1.0);
    out_normal = vec4(normalize(v_normal), 1.0);
}
