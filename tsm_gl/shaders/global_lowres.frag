#version 410
// global_lowres.frag: the global response at 1/GLOBAL_SCALE of the camera resolution (variants
// global_half, global_quarter). Each low-resolution pixel evaluates global_response at the
// G-buffer point at the centre of its block; rgb = B_global, a = the point's distance to the
// camera (mm; -1 where the block's centre sees no object), for the joint-bilateral upsampling in
// shade.frag. Models what response.glsl's global response models; valid where B_global is smooth
// over a block (it is smooth by construction: its samples read coarse mip levels).
#include "response.glsl"
uniform sampler2D u_gpos;
uniform vec3 u_cam_pos_lr;
out vec4 out_color;
void main() {
    ivec2 src = ivec2(gl_FragCoord.xy) * GLOBAL_SCALE + GLOBAL_SCALE / 2;
    vec4 gp = texelFetch(u_gpos, src, 0);
    if (gp.w < 0.5) { out_color = vec4(0.0, 0.0, 0.0, -1.0); return; }
    out_color = vec4(global_response(to_light(gp.xyz)), length(gp.xyz - u_cam_pos_lr));
}
