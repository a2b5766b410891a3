// common.glsl: the optics shared by every TSM pass (included, not compiled alone).
// Models: Jensen's dipole diffuse reflectance Rd in the TSM paper's normal-oriented form
// (real source at x_in - z_r N, virtual source at x_in + z_v N), Schlick Fresnel.
// Valid: multiple scattering only (no single scattering), homogeneous medium, RGB.
// All lengths in mm, coefficients in 1/mm. Uniform values come from harness.optics so that
// eta = 1 gives A = 1 and Ft = 1 exactly.

uniform vec3 u_zr;        // real source depth per channel, mm
uniform vec3 u_zv;        // virtual source height per channel, mm
uniform vec3 u_sigma_tr;  // effective transport coefficient, 1/mm
uniform vec3 u_albedo;    // reduced albedo
uniform float u_eta;      // relative index used for Fresnel (1 for an index-matched boundary)

const float PI = 3.14159265358979;

// Schlick transmittance Ft = 1 - F0 - (1 - F0)(1 - cos)^5; exactly 1 when eta == 1.
float schlick_ft(float eta, float cos_theta) {
    if (eta == 1.0) return 1.0;
    float f0 = (eta - 1.0) / (eta + 1.0);
    f0 *= f0;
    float c = clamp(abs(cos_theta), 0.0, 1.0);
    float m = 1.0 - c;
    float m2 = m * m;
    return 1.0 - (f0 + (1.0 - f0) * m2 * m2 * m);
}

// Rd(x_in, x_out), 1/mm^2. v = x_out - x_in (mm), n = unit outward normal at x_in.
// Finite for every input: distances are clamped to d_r >= z_r > 0, d_v >= z_v > 0.
vec3 rd_oriented(vec3 v, vec3 n) {
    vec3 res;
    for (int c = 0; c < 3; ++c) {
        float dr = length(v + u_zr[c] * n);
        float dv = length(v - u_zv[c] * n);
        // clamp to the r = 0 distances (x_out below x_in's tangent plane); harness.optics does the same
        dr = max(dr, u_zr[c]);
        dv = max(dv, u_zv[c]);
        float s = u_sigma_tr[c];
        float real_src = u_zr[c] * (s * dr + 1.0) * exp(-s * dr) / (dr * dr * dr);
        float virt_src = u_zv[c] * (s * dv + 1.0) * exp(-s * dv) / (dv * dv * dv);
        res[c] = u_albedo[c] / (4.0 * PI) * (real_src + virt_src);
    }
    return res;
}
