// single.glsl: single scattering, beyond the paper (which keeps multiple scattering only, arguing
// it is small for high-albedo media; the harness measures where it is not). Included by shade.frag
// after response.glsl and compose.glsl; used where SINGLE_SCATTERING is defined.
// Models: Jensen et al. 2001's single-scattering term L1 along the refracted view ray, isotropic
// phase function, with the light's path inside read from the TSM: at a point q on the ray the map
// gives (bilinearly) the depth of the first lit surface above q (along the light) and its normal, and the
// light's refracted path from there is s' = s cos_i / cos_t (s the straight distance along the
// light; exact for a flat surface). Each channel is integrated by an exponential midpoint rule of
// SINGLE_NODES nodes in its own optical depth along the view ray.
// Where it stops being valid: the first lit surface only (light reaching q through air and a
// second surface is not there), refraction at x_out with the interpolated normal, Schlick Fresnel
// as the rest of the TSM.
#ifdef SINGLE_SCATTERING
uniform vec3 u_sigma_s;   // reduced scattering coefficient per channel, 1/mm
uniform vec3 u_sigma_t;   // reduced extinction coefficient per channel, 1/mm

vec3 single_scattering(vec3 p, vec3 n) {
    vec3 wo = normalize(u_cam_pos - p);
    float cos_o = dot(n, wo);
    if (cos_o <= 0.0) return vec3(0.0);
    vec3 wt = refract(-wo, n, 1.0 / u_eta);          // the view ray inside
    if (dot(wt, wt) == 0.0) return vec3(0.0);
    ivec2 size = textureSize(u_tsm_geo, 0);
    vec3 acc = vec3(0.0);
    for (int c = 0; c < 3; ++c) {
        float st = u_sigma_t[c];
        if (st <= 0.0) continue;
        float sum = 0.0;
        for (int k = 0; k < SINGLE_NODES; ++k) {
            float t = -log(1.0 - (float(k) + 0.5) / float(SINGLE_NODES)) / st;
            vec3 lq = to_light(p + t * wt);
            ivec2 tx = ivec2(floor(lq.xy));
            if (any(lessThan(tx, ivec2(0))) || any(greaterThanEqual(tx, size))) continue;
            // bilinear at level 0 (exact for a planar lit surface: a texel's depth varies across it by
            // its slope, which nearest lookups alias), the texel itself next to a silhouette
            vec4 irr = textureLod(u_tsm_irr, lq.xy / vec2(size), 0.0);
            vec4 geo = textureLod(u_tsm_geo, lq.xy / vec2(size), 0.0);
            if (irr.a < 0.999) {
                irr = texelFetch(u_tsm_irr, tx, 0);
                geo = texelFetch(u_tsm_geo, tx, 0);
            }
            float s = lq.z - geo.x;                       // along the light, from the lit surface to q
            float cos_i = sqrt(max(1.0 - dot(geo.yz, geo.yz), 0.0));
            if (irr.a < 0.5 || s < 0.0 || cos_i <= 0.0) continue;
            float cos_t = sqrt(max(1.0 - (1.0 - cos_i * cos_i) / (u_eta * u_eta), 1e-12));
            // the refracted beam's irradiance normal to itself: E (= Ft cos_i I) / cos_t
            sum += irr[c] / cos_t * exp(-st * s * cos_i / cos_t);
        }
        // integral of sigma_s / (4 pi) E_in(t) exp(-sigma_t (s' + t)) dt, t by the midpoint rule in exp(-sigma_t t)
        acc[c] = u_sigma_s[c] / (4.0 * PI) * sum / (st * float(SINGLE_NODES));
    }
    return schlick_ft(u_eta, cos_o) / (u_eta * u_eta) * acc;
}
#endif
