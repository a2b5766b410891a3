#version 410
// shade.frag: deferred camera pass. Per pixel: local + global response (or the exhaustive
// filter) at the G-buffer's world position, then Equation 3 (and, with SINGLE_SCATTERING,
// single scattering along the refracted view ray: single.glsl). Background pixels are 0.
#include "response.glsl"
#include "compose.glsl"
#include "single.glsl"
uniform sampler2D u_gpos;
uniform sampler2D u_gnormal;
uniform int u_terms;           // bit 0: local, bit 1: global (a pass runs only if its term matters)
#ifdef GLOBAL_SCALE
uniform sampler2D u_global_lr; // rgb: global B at 1/GLOBAL_SCALE resolution, a: camera distance (-1: none)

// Joint-bilateral upsampling of the low-resolution global response: the 2 x 2 low-res samples
// around this pixel, weighted bilinearly and by the similarity of their camera distance (within a
// few percent) and of their surface normal to this pixel's; background samples get weight 0.
// Falls back to the nearest object sample when no neighbour is similar (silhouettes).
vec3 upsampled_global(ivec2 px, vec3 n, float dist) {
    vec2 f = (vec2(px) + 0.5) / float(GLOBAL_SCALE) - 0.5;
    ivec2 b = ivec2(floor(f));
    vec2 t = f - vec2(b);
    ivec2 lr = textureSize(u_global_lr, 0);
    vec3 acc = vec3(0.0);
    float wsum = 0.0;
    vec3 nearest = vec3(0.0);
    float best = 1e30;
    for (int j = 0; j < 2; ++j) {
        for (int i = 0; i < 2; ++i) {
            ivec2 q = clamp(b + ivec2(i, j), ivec2(0), lr - 1);
            vec4 g = texelFetch(u_global_lr, q, 0);
            if (g.a < 0.0) continue;
            ivec2 src = q * GLOBAL_SCALE + GLOBAL_SCALE / 2;
            vec3 nq = normalize(texelFetch(u_gnormal, src, 0).xyz);
            float wb = (i == 0 ? 1.0 - t.x : t.x) * (j == 0 ? 1.0 - t.y : t.y);
            float dd = (g.a - dist) / max(0.02 * dist, 1e-6);
            float wn = pow(max(dot(n, nq), 0.0), 8.0);
            float w = wb * exp(-dd * dd) * wn;
            acc += w * g.rgb;
            wsum += w;
            float dq = abs(g.a - dist);
            if (dq < best) { best = dq; nearest = g.rgb; }
        }
    }
    return wsum > 1e-6 ? acc / wsum : nearest;
}
#endif
in vec2 v_uv;
out vec4 out_color;
void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 gp = texelFetch(u_gpos, px, 0);
    if (gp.w < 0.5) { out_color = vec4(0.0); return; }
    vec3 n = normalize(texelFetch(u_gnormal, px, 0).xyz);
    vec3 lo = to_light(gp.xyz);
#ifdef FILTER_EXHAUSTIVE
    vec3 B = exhaustive_response(lo);
#else
    vec3 B = vec3(0.0);
    if ((u_terms & TERM_LOCAL) != 0) B += local_response(lo);
#ifdef GLOBAL_SCALE
    if ((u_terms & TERM_GLOBAL) != 0) B += upsampled_global(px, n, length(gp.xyz - u_cam_pos));
#else
    if ((u_terms & TERM_GLOBAL) != 0) B += global_response(lo);
#endif
#endif
    bool lit = directly_lit(lo);
    vec3 L = compose(B, gp.xyz, n, lit);
#ifdef SINGLE_SCATTERING
    L += single_scattering(gp.xyz, n);
#endif
    out_color = vec4(L, 1.0);
}
