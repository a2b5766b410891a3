#version 410
// tsm.frag: writes the TSM texel of the first surface seen by the light (Equation 1).
// target 0: irradiance E = Ft(eta, w_in) |N.w_in| I (RGB) and alpha = 1 on the object;
// target 1: light-space depth (mm), the normal projected onto the plane orthogonal to the light
// (n_x, n_y), and Ft(eta, w_in): the power entering per unit area perpendicular to the light is
// Ft * I, which is what a light-space filter must integrate (E / |N.w_in| over surface area
// A_perp / |N.w_in| gives the same, but that division cannot survive mip-mapping).
// Background texels stay 0 (cleared). Parallel light only; first lit surface only.
#include "common.glsl"
in vec3 v_normal_l;
in float v_depth_mm;
uniform vec3 u_irradiance;
layout(location = 0) out vec4 out_irradiance;
layout(location = 1) out vec4 out_geometry;
layout(location = 2) out vec4 out_depth32;   // depth-peeled variants: layer 0 in float32
void main() {
    vec3 n = normalize(v_normal_l);
    float cos_in = max(n.z, 0.0);            // grazing or back-facing -> no light enters
    float ft = cos_in > 0.0 ? schlick_ft(u_eta, cos_in) : 0.0;
    out_irradiance = vec4(ft * cos_in * u_irradiance, 1.0);
    out_geometry = vec4(v_depth_mm, n.x, n.y, ft);
    out_depth32 = vec4(v_depth_mm, 0.0, 0.0, 1.0);
}
