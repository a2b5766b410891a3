// response.glsl: the local and global responses of the TSM filter (Equation 2 as a filter over
// the light-space map). Included by shade.frag and forward.vert/forward.frag.
//
// What it models: B(x_out) = sum over TSM samples of (Ft I) * Rd(x_in, x_out) * A_perp, where
// A_perp is the area the sample covers perpendicular to the light (so the |N.w_in| of E and the
// 1/|N.w_in| of the surface area cancel). Mip-mapped depth and normal are renormalised by 1/alpha
// (average over object texels only, as the paper says); the entering power is weighted by the
// coverage alpha instead (so background never adds energy and partly covered cells add only
// what they cover).
// Where it stops being valid: the first lit surface only (concave and hollow shapes break the
// straight-path assumption between x_in and x_out); parallel light; flat-surface dipole.
//
// Defines: RD_LUT (filter weights from the 3D texture) or analytic Rd; FILTER_EXHAUSTIVE
// (every texel of level EXHAUSTIVE_LOD, no local/global split); N_SAMPLES; LOCAL_HALF;
// DEPTH_PEEL (K light-space depth layers: global contributions whose straight path from x_in to
// x_out runs through air are attenuated, see path_inside_fraction).

#include "common.glsl"

uniform sampler2D u_tsm_irr;   // rgb: E, a: alpha (mip-mapped)
uniform sampler2D u_tsm_geo;   // x: depth mm, yz: normal xy (light space), w: Ft (mip-mapped)
uniform vec3 u_irradiance;     // I, RGB
uniform float u_tsm_size;      // N texels at level 0
uniform float u_texel_mm;      // texel edge at level 0, mm
uniform vec3 u_lx;
uniform vec3 u_ly;
uniform vec3 u_lz;
uniform vec2 u_lorigin_mm;     // light-space (x, y) of the map's corner
uniform float u_zmax;
uniform float u_proximity_mm;  // depth tolerance of the lit and depth-peel tests (mean mfp, >= 2 texels)
uniform vec3 u_proximity_rgb_mm;  // depth window of the local response, per channel
uniform vec4 u_pattern[N_SAMPLES];          // offset (texels, level 0), lod, cell area (texels^2)
uniform vec3 u_local_w[(2 * LOCAL_HALF + 1) * (2 * LOCAL_HALF + 1)];  // Rd * area, 1 (dimensionless)
#ifndef RD_LUT
uniform vec3 u_point_norm[N_SAMPLES];       // flat-surface cell mean of Rd / Rd at the sample (lut.point_normalisation)
#endif
uniform sampler3D u_lut;       // log Rd; S: quantised normal, T: depth difference, R: sample index
uniform float u_lut_dz_mm;     // T covers depth differences in [-u_lut_dz_mm, +u_lut_dz_mm]
uniform float u_lut_dz_scale_mm;  // fine spacing scale of the T axis near dz = 0 (lut.dz_nodes)
uniform int u_lut_T;           // depth nodes (T); node T/2 is dz = 0
uniform int u_lut_nbins;       // normal bins per axis (S = ix * nbins + iy; odd: a bin on the axis)

// Continuous T coordinate of a depth difference: the inverse of lut.dz_nodes (sinh-spaced nodes,
// node T/2 at 0), clamped to the table.
float lut_t(float dz_mm) {
    int c = u_lut_T / 2;
    float span = dz_mm >= 0.0 ? float(max(u_lut_T - 1 - c, 1)) : float(max(c, 1));
    float u = asinh(dz_mm / u_lut_dz_scale_mm) / asinh(u_lut_dz_mm / u_lut_dz_scale_mm);
    return clamp(float(c) + u * span, 0.0, float(u_lut_T - 1));
}

// Light-space texel coordinate (level 0, continuous) and depth of a world point.
vec3 to_light(vec3 p) {
    vec2 xy = vec2(dot(p, u_lx), dot(p, u_ly)) - u_lorigin_mm;
    return vec3(xy / u_texel_mm, u_zmax - dot(p, u_lz));
}

vec3 normal_from_xy(vec2 nxy) {
    float l2 = dot(nxy, nxy);
    if (l2 > 1.0) return vec3(nxy * inversesqrt(l2), 0.0);
    return vec3(nxy, sqrt(1.0 - l2));
}

vec3 rd_lookup(int k, vec3 n, float dz_mm) {
    int nb = u_lut_nbins;
    int ix = clamp(int(floor((n.x * 0.5 + 0.5) * float(nb))), 0, nb - 1);
    int iy = clamp(int(floor((n.y * 0.5 + 0.5) * float(nb))), 0, nb - 1);
    int s = ix * nb + iy;
    float t = lut_t(dz_mm);
    int t0 = int(floor(t));
    int t1 = min(t0 + 1, u_lut_T - 1);
    float f = t - float(t0);
    // the table holds log(Rd): interpolating the logarithm is exact for Rd's exponential fall-off
    // with depth (linear interpolation of Rd itself overshot by up to 10x across a coarse interval
    // far from dz = 0, measured on the sphere's unlit side)
    vec3 a = texelFetch(u_lut, ivec3(s, t0, k), 0).rgb;
    vec3 b = texelFetch(u_lut, ivec3(s, t1, k), 0).rgb;
    return exp(mix(a, b, f));
}

#ifdef DEPTH_PEEL
uniform sampler2D u_peel;      // up to 4 depth layers (mm, 0 = none) at level 0
uniform int u_peel_layers;

// Is light-space point q (texels, depth mm) inside the object? Along the light ray through q.xy
// the layers alternate entry (0, 2) and exit (1, 3). Air is reported only where the layers prove
// it: in front of the first surface, in a gap between a captured exit and the next captured
// entry, or behind the last exit when fewer than K surfaces exist on that ray (all captured).
// With K layers all used, what lies behind the last one is unknown and counts as inside (so K = 2
// can only see air in front of the first surface; K >= 3 sees gaps). A ray with no surface at all
// cannot decide and counts as inside. Depths within u_proximity_mm of
// a surface count as inside, so that segments along a flat face, and air gaps thinner than the
// local response's window, are not rejected.
bool inside_object(vec3 q) {
    int N = int(u_tsm_size);
    ivec2 t = ivec2(floor(q.xy));
    if (t.x < 0 || t.y < 0 || t.x >= N || t.y >= N) return true;
    vec4 d = texelFetch(u_peel, t, 0);
    float tol = u_proximity_mm;
    // no surface on this light ray: the point lies beside the object's light-space footprint,
    // which happens to coarse mip samples near a silhouette (their centre is outside while the
    // texels they average are inside); undecidable from the layers, so not rejected
    if (d.x <= 0.0) return true;
    if (q.z < d.x - tol) return false;                  // in front of the first lit surface
    int n = 0;
    for (int k = 0; k < 4; ++k)
        if (k < u_peel_layers && d[k] > 0.0) n = k + 1;
    for (int k = 0; k + 1 < 4; k += 2) {
        if (k + 1 >= n) return true;                    // exit not captured: inside beyond the entry
        if (q.z <= d[k + 1] + tol) return true;         // between entry k and exit k+1
        if (k + 2 >= n)                                 // after the last captured exit:
            return n == u_peel_layers;                  //  air if every surface was captured, else unknown
        if (q.z < d[k + 2] - tol) return false;         // in the gap before the next entry: air
    }
    return true;
}

// The straight-path rule: the fraction of 3 points (t = 1/4, 1/2, 3/4) on the segment from x_in
// to x_out that lie inside the object. 1 on convex objects (up to the tolerance above); less
// where the segment crosses air, which is exactly what the concavity flags test.
// Limits: 3 point samples miss gaps narrower than a quarter of the segment; deeper concavities
// than K layers capture are counted as material; the local response is not tested.
float path_inside_fraction(vec3 x_in_l, vec3 x_out_l) {
    // the segment starts on the first lit surface at the sample's lateral position (level 0),
    // not at the mip-averaged depth, which near a silhouette lies off the surface
    int N = int(u_tsm_size);
    ivec2 t0 = ivec2(floor(x_in_l.xy));
    if (t0.x < 0 || t0.y < 0 || t0.x >= N || t0.y >= N) return 1.0;
    float d0 = texelFetch(u_peel, t0, 0).x;
    if (d0 <= 0.0) return 1.0;
    x_in_l.z = d0;
    float n_in = 0.0;
    for (int i = 1; i <= 3; ++i) {
        vec3 q = mix(x_in_l, x_out_l, 0.25 * float(i));
        n_in += inside_object(q) ? 1.0 : 0.0;
    }
    return n_in / 3.0;
}
#endif

// Global response: the hierarchical 21-sample pattern over the mip-mapped TSM. Sample 0 (the
// centre cell, which is exactly the local window) is not read here: the local response takes
// every texel of the window, those outside the depth proximity with their own depth (see
// local_response), so that no texel is lost between the two or counted twice.
// Is x_out (light space) the surface the light reaches first? Its depth is within the proximity
// window of the TSM's first surface at its texel (shade.frag and forward.frag alike).
bool directly_lit(vec3 lo) {
    float d_first = texelFetch(u_tsm_geo, clamp(ivec2(floor(lo.xy)), ivec2(0), ivec2(int(u_tsm_size) - 1)), 0).x;
    return abs(d_first - lo.z) < u_proximity_mm;
}

vec3 global_response(vec3 lo) {
    vec3 B = vec3(0.0);
    for (int k = 1; k < N_SAMPLES; ++k) {
        vec4 p = u_pattern[k];
        vec2 uv = (lo.xy + p.xy) / u_tsm_size;
        // no bounds test: the sampler's zero border fades a sample out as it leaves the map
        vec4 irr = textureLod(u_tsm_irr, uv, p.z);
        vec4 geo = textureLod(u_tsm_geo, uv, p.z);
        float alpha = irr.a;
        if (alpha < 1e-4) continue;   // all background at this level: nothing enters
        float d_in = geo.x / alpha;
        vec3 n = normal_from_xy(geo.yz / alpha);
        float dz = d_in - lo.z;       // (x_out - x_in) along the light's z axis, mm
#ifdef RD_LUT
        vec3 rd = rd_lookup(k, n, dz);
#else
        vec3 rd = rd_oriented(vec3(-p.xy * u_texel_mm, dz), n) * u_point_norm[k];
#endif
        float w = geo.w * (p.w * u_texel_mm * u_texel_mm);
#ifdef DEPTH_PEEL
        w *= path_inside_fraction(vec3(lo.xy + p.xy, d_in), lo);
#endif
        B += u_irradiance * rd * w;
    }
    return B;
}

// Local response: the (2h+1)^2 neighbourhood at level 0. Texels within the depth proximity of
// x_out get the paper's constant weights (depth ignored); the window's other texels belong to the
// global response ("samples outside this depth proximity are handled by the global response") and
// are evaluated here, one by one at level 0 with their own depth and normal (analytic Rd at the
// texel centre), which is the global response's centre cell without the mip average that used to
// hide them (22-26% of B lost at 75 degrees for Marble, measured).
// The proximity window is per channel: proximity_mfp of that channel's mean free path (renderer.py).
vec3 local_response(vec3 lo) {
    vec3 B = vec3(0.0);
    ivec2 c = ivec2(floor(lo.xy));
    int N = int(u_tsm_size);
    int w = 2 * LOCAL_HALF + 1;
    for (int j = -LOCAL_HALF; j <= LOCAL_HALF; ++j) {
        for (int i = -LOCAL_HALF; i <= LOCAL_HALF; ++i) {
            ivec2 t = c + ivec2(i, j);
            if (t.x < 0 || t.y < 0 || t.x >= N || t.y >= N) continue;
            // one fetch per texel: background texels hold Ft = 0 (cleared), so they add nothing
            // and need no alpha test
            vec4 geo = texelFetch(u_tsm_geo, t, 0);
            if (geo.w <= 0.0) continue;
            float dz = geo.x - lo.z;
            bvec3 near = lessThan(vec3(abs(dz)), u_proximity_rgb_mm);
            vec3 wt = u_local_w[(j + LOCAL_HALF) * w + (i + LOCAL_HALF)];
            if (!all(near)) {
                vec2 lat = (lo.xy - (vec2(t) + 0.5)) * u_texel_mm;
                vec3 rd = rd_oriented(vec3(lat, dz), normal_from_xy(geo.yz)) * (u_texel_mm * u_texel_mm);
                wt = mix(rd, wt, vec3(near));
            }
            B += geo.w * u_irradiance * wt;
        }
    }
    return B;
}

#ifdef FILTER_EXHAUSTIVE
// The TSM's own integral, without the pattern, the LUT or the local/global split: every texel of
// level EXHAUSTIVE_LOD with analytic Rd, except near x_out (the coarse cells within 2 of its own),
// where every level-0 texel is taken and Rd is averaged over 4 x 4 sub-texel positions: the
// dipole's peak is narrower than a texel at oblique light, and a lattice sum there read +8% at 75
// degrees (measured). What remains is the TSM's discretisation itself (texel depth and normal
// constant over a texel, coarse far field).
// Rd summed over 4 sub-texel positions of one row (y offset sy within the texel).
vec3 rd_row4(vec2 base, float sy, float dz, vec3 n) {
    return rd_oriented(vec3((base - vec2(0.125, sy)) * u_texel_mm, dz), n)
         + rd_oriented(vec3((base - vec2(0.375, sy)) * u_texel_mm, dz), n)
         + rd_oriented(vec3((base - vec2(0.625, sy)) * u_texel_mm, dz), n)
         + rd_oriented(vec3((base - vec2(0.875, sy)) * u_texel_mm, dz), n);
}

vec3 exhaustive_response(vec3 lo) {
    vec3 B = vec3(0.0);
    int M = int(u_tsm_size) >> EXHAUSTIVE_LOD;
    int scale = 1 << EXHAUSTIVE_LOD;
    float cell = u_texel_mm * float(scale);
    ivec2 c0 = ivec2(floor(lo.xy)) / scale;
    for (int y = 0; y < M; ++y) {
        for (int x = 0; x < M; ++x) {
            if (abs(x - c0.x) <= 2 && abs(y - c0.y) <= 2) continue;
            vec4 irr = texelFetch(u_tsm_irr, ivec2(x, y), EXHAUSTIVE_LOD);
            if (irr.a < 1e-4) continue;
            vec4 geo = texelFetch(u_tsm_geo, ivec2(x, y), EXHAUSTIVE_LOD);
            float alpha = irr.a;
            vec3 n = normal_from_xy(geo.yz / alpha);
            vec2 lat = (lo.xy - (vec2(x, y) + 0.5) * float(scale)) * u_texel_mm;
            vec3 rd = rd_oriented(vec3(lat, geo.x / alpha - lo.z), n);
            B += geo.w * u_irradiance * rd * (cell * cell);
        }
    }
    int N = int(u_tsm_size);
    for (int y = (c0.y - 2) * scale; y < (c0.y + 3) * scale; ++y) {
        for (int x = (c0.x - 2) * scale; x < (c0.x + 3) * scale; ++x) {
            if (x < 0 || y < 0 || x >= N || y >= N) continue;
            vec4 geo = texelFetch(u_tsm_geo, ivec2(x, y), 0);
            if (geo.w <= 0.0) continue;
            vec3 n = normal_from_xy(geo.yz);
            // the 4 x 4 sub-texel positions written out, not looped: Mesa llvmpipe stops every
            // loop after 65,535 iterations per invocation, summed over all its entries (measured:
            // a looped 4 x 4 here read the slab at 0.35 of its closed form at lod 5), so the
            // loops left are the two over cells, whose counts Variant bounds
            vec3 acc = vec3(0.0);
            vec2 base = lo.xy - vec2(x, y);
            float dzt = geo.x - lo.z;
            acc += rd_row4(base, 0.125, dzt, n);
            acc += rd_row4(base, 0.375, dzt, n);
            acc += rd_row4(base, 0.625, dzt, n);
            acc += rd_row4(base, 0.875, dzt, n);
            B += geo.w * u_irradiance * acc * (u_texel_mm * u_texel_mm / 16.0);
        }
    }
    return B;
}
#endif
