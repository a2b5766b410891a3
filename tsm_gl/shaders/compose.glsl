// compose.glsl: Equation 3 plus the boundary's own surface reflection.
// L = Ft(eta, w_out) B / pi; for a rough dielectric also a Fresnel-weighted GGX lobe of the
// same roughness for the directly lit part (shadowed by the TSM depth). Index matched: no lobe.
uniform vec3 u_cam_pos;
uniform float u_roughness;     // GGX alpha; 0 = no surface lobe
uniform vec3 u_light_dir;      // direction the light travels (world)

vec3 compose(vec3 B, vec3 p, vec3 n, bool lit) {
    vec3 wo = normalize(u_cam_pos - p);
    float cos_o = abs(dot(n, wo));   // |n.w_out|, as the dipole reference (interpolated normals at the silhouette)
    vec3 L = schlick_ft(u_eta, cos_o) * B / PI;
    if (u_roughness > 0.0 && lit) {
        vec3 wi = -u_light_dir;
        float cos_i = dot(n, wi);
        if (cos_i > 0.0 && cos_o > 0.0) {
            vec3 h = normalize(wi + wo);
            float a2 = u_roughness * u_roughness;
            float nh = max(dot(n, h), 0.0);
            float dd = nh * nh * (a2 - 1.0) + 1.0;
            float D = a2 / (PI * dd * dd);
            float gi = 2.0 * cos_i / (cos_i + sqrt(a2 + (1.0 - a2) * cos_i * cos_i));
            float go = 2.0 * cos_o / (cos_o + sqrt(a2 + (1.0 - a2) * cos_o * cos_o));
            float F = 1.0 - schlick_ft(u_eta, max(dot(wi, h), 0.0));
            L += F * D * gi * go / (4.0 * cos_o) * u_irradiance;
        }
    }
    return L;
}
