"""Precomputed filter data: the hierarchical sample pattern, the local response's constant
weights and the Rd lookup texture (paper section 4), all built per material and TSM texel size.

The paper's Figure 4 shows a 21-sample pattern whose density falls off with distance, its outer
samples read from coarser mip levels; the text gives no coordinates. Ours: the centre cell is the
local-response window; around it rings of 4, 8, 8 samples (more rings of 8 for larger counts) with
geometric ring radii out to the distance where Rd is negligible (or the map's edge); each sample
stands for its ring sector and reads the mip level whose texel matches that sector's size.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from harness.physics import optics, profiles


def ring_counts(samples: int) -> list[int]:
    """Samples per ring: a first ring of 4, then rings of 8, and a last ring of 4 when the count
    asks for it: 5, 9, 13, 17, 21 (the paper's), 25, ..."""
    if samples < 5 or (samples - 1) % 4 != 0:
        raise ValueError(f"samples must be 1 + 4k with k >= 1 (5, 9, 13, ..., 21 is the paper's), got {samples}")
    rest = samples - 5
    return [4] + [8] * (rest // 8) + ([4] if rest % 8 else [])


def cells(samples: int, local_size: int, tsm_size: int, reach_texels: float) -> list:
    """The region each pattern sample stands for (texels, radians): ("square", half) for the
    centre window, ("sector", r0, r1, angle0, angle1, exclude_half) for ring samples. The first
    ring starts at the window's inscribed circle and its sectors exclude the window itself, so the
    cells tile the plane with no overlap and no gap (an equal-area circle in place of the square
    double-counted the window's corners and missed the mid-edges: -0.8% of Rd_total for Ketchup's
    blue, measured). Ring radii are geometric out to the reach (or the map's edge). This is the one
    place the ring geometry is computed; `pattern` derives the samples from it."""
    rings = ring_counts(samples)
    half = local_size / 2.0
    a0 = local_size / math.sqrt(math.pi)
    rmax = max(min(reach_texels, tsm_size * math.sqrt(2.0)), 2.0 * a0)
    bounds = [a0 * (rmax / a0) ** (j / len(rings)) for j in range(len(rings) + 1)]
    bounds[0] = half
    out = [("square", half)]
    for j, n in enumerate(rings):
        phase = (math.pi / n) * (j % 2)
        for i in range(n):
            a = phase + 2.0 * math.pi * i / n
            out.append(("sector", bounds[j], bounds[j + 1], a - math.pi / n, a + math.pi / n, half))
    return out


# Gauss-Legendre orders of a cell's quadrature (radial x angular; square cells n x n). Rd falls
# steeply across the inner ring, which 8 x 8 equal-area points under-integrated by 2-7% of Rd_total
# (measured); GL of these orders reproduces Rd_total to < 0.2% for every Jensen material
# (tests/methods/test_lut.py).
QUAD_RADIAL = 16
QUAD_ANGULAR = 6


def _sector_rule(r0, r1, a0, a1, n_r, n_a):
    x, wx = np.polynomial.legendre.leggauss(n_r)
    r = 0.5 * (r1 + r0) + 0.5 * (r1 - r0) * x
    wr = 0.5 * (r1 - r0) * wx * r                     # integral of f r dr
    y, wy = np.polynomial.legendre.leggauss(n_a)
    a = 0.5 * (a1 + a0) + 0.5 * (a1 - a0) * y
    wa = 0.5 * (a1 - a0) * wy
    R, A = np.meshgrid(r, a, indexing="ij")
    return np.stack([(R * np.cos(A)).ravel(), (R * np.sin(A)).ravel()], -1), np.outer(wr, wa).ravel()


def cell_quadrature(cell, n_r: int = QUAD_RADIAL, n_a: int = QUAD_ANGULAR) -> tuple[np.ndarray, np.ndarray, float]:
    """Points (k, 2) (texels, relative to x_out), weights (k,) summing to 1 (the average of a
    function over the cell is sum(w f(p))) and the cell's area (texels^2). Gauss-Legendre in r
    (weight r dr) and angle for a ring sector, in x and y for a square. A sector's part inside
    the centre window is excluded; where the window's edge crosses the sector (radii from the
    window's inscribed to its circumscribed circle) a finer rule resolves the edge."""
    if cell[0] == "square":
        h = cell[1]
        x, wx = np.polynomial.legendre.leggauss(n_r)
        X, Y = np.meshgrid(x * h, x * h)
        W = np.outer(wx, wx) / 4.0
        return np.stack([X.ravel(), Y.ravel()], -1), W.ravel(), (2.0 * h) ** 2
    _, r0, r1, a0, a1, ex = cell
    rc = min(max(ex * math.sqrt(2.0), r0), r1) if ex > 0 else r0
    parts = []
    if rc > r0:
        parts.append(_sector_rule(r0, rc, a0, a1, 2 * n_r, 2 * n_a))
    if r1 > rc:
        parts.append(_sector_rule(rc, r1, a0, a1, n_r, n_a))
    pts = np.concatenate([p for p, _ in parts])
    w = np.concatenate([w for _, w in parts])
    if ex > 0:
        w = np.where(np.abs(pts).max(axis=1) <= ex, 0.0, w)
    area = float(w.sum())
    return pts, w / area, area


def dz_nodes(T: int, dz_range_mm: float, scale_mm: float) -> np.ndarray:
    """The LUT's depth-difference nodes (T,), mm: node T // 2 is exactly 0, spacing grows as
    sinh away from it, `scale_mm` (about the smallest source depth z_r) setting the fine spacing
    near 0 where Rd is sharply convex in dz, out to +-dz_range_mm. The shader inverts this with
    `lut_t(dz)` in response.glsl (same formula)."""
    c = T // 2
    k = np.arange(T, dtype=float)
    span = np.where(k >= c, max(T - 1 - c, 1), max(c, 1))
    u = (k - c) / span
    return scale_mm * np.sinh(u * math.asinh(dz_range_mm / scale_mm))


def t_of_dz(dz_mm, T: int, dz_range_mm: float, scale_mm: float):
    """Continuous T coordinate of a depth difference: the inverse of `dz_nodes`, clamped (the
    numpy twin of `lut_t` in response.glsl)."""
    dz = np.asarray(dz_mm, float)
    c = T // 2
    span = np.where(dz >= 0, max(T - 1 - c, 1), max(c, 1))
    u = np.arcsinh(dz / scale_mm) / math.asinh(dz_range_mm / scale_mm)
    return np.clip(c + u * span, 0.0, T - 1.0)


def dz_scale_mm(medium) -> float:
    """Fine spacing scale of the T axis: half the smallest source depth z_r over the channels."""
    ss, sa = np.asarray(medium.sigma_s_prime_per_mm), np.asarray(medium.sigma_a_per_mm)
    return 0.5 * float(np.min(optics.z_r_mm(ss, sa)))


def pattern(samples: int, local_size: int, tsm_size: int, reach_texels: float) -> np.ndarray:
    """(samples, 4) float32: offset x, y (level-0 texels), mip lod, cell area (texels^2), one
    row per cell of `cells` (same arguments): the sample sits at the sector's geometric-mean
    radius r and mid-angle and reads the mip level nearest the cell's size, an integer so that a
    lookup is one bilinear tap per level (LINEAR_MIPMAP_NEAREST), not a trilinear blend, but
    never one whose block (2^lod texels) is wider than r: a wider block reaches back over x_out
    and the cells nearer to it, whose light they already count (the first ring, at 8.9 texels,
    read 16-texel blocks; the outer ring read the 1 x 1 level, the whole map's mean). Capping it
    at floor(log2 r) halved the paper variant's error against its own exhaustive integral on the
    default scenes (BENCHMARKS.md, "TSM implementation error")."""
    max_lod = math.log2(tsm_size)
    out = [(0.0, 0.0, float(min(round(math.log2(local_size)), max_lod)), float(local_size * local_size))]
    for cell in cells(samples, local_size, tsm_size, reach_texels)[1:]:
        _, r0, r1, a0, a1, _ = cell
        area = cell_quadrature(cell)[2]
        r, a = math.sqrt(r0 * r1), 0.5 * (a0 + a1)
        lod = float(min(max(round(math.log2(math.sqrt(area))), 0), max_lod, max(math.floor(math.log2(max(r, 1.0))), 0)))
        out.append((r * math.cos(a), r * math.sin(a), lod, area))
    return np.asarray(out, np.float32)


def reach_mm(medium) -> float:
    """Distance beyond which Rd is negligible: 8 diffusion lengths of the most translucent
    channel, at least 20 mean free paths (infinite when sigma_a = 0 in some channel)."""
    ss, sa = np.asarray(medium.sigma_s_prime_per_mm), np.asarray(medium.sigma_a_per_mm)
    s_tr = float(np.min(optics.sigma_tr(ss, sa)))
    mfp = float(np.max(optics.mean_free_path_mm(ss, sa)))
    return math.inf if s_tr == 0.0 else max(8.0 / s_tr, 20.0 * mfp)


def coefficients(medium, eta: float) -> dict:
    ss, sa = np.asarray(medium.sigma_s_prime_per_mm, float), np.asarray(medium.sigma_a_per_mm, float)
    return {"zr": optics.z_r_mm(ss, sa), "zv": optics.z_v_mm(ss, sa, eta),
            "sigma_tr": optics.sigma_tr(ss, sa), "albedo": optics.albedo_prime(ss, sa)}


def radial(medium, eta: float, profile: str = "dipole"):
    """R(r) of `profile` for this medium: r (mm, any shape) -> (r's shape, 3)."""
    if profile == "dipole":
        return lambda r: optics.rd_radial(np.asarray(r, float)[..., None], medium.sigma_s_prime_per_mm,
                                          medium.sigma_a_per_mm, eta)
    return _radial_cached(profile, tuple(map(float, medium.sigma_s_prime_per_mm)),
                          tuple(map(float, medium.sigma_a_per_mm)), float(eta))


@functools.lru_cache(maxsize=16)
def _radial_cached(profile, ss, sa, eta):
    return profiles.radial_function(profile, profiles.Medium(np.array(ss), np.array(sa), eta))


def local_weights(medium, eta: float, local_size: int, texel_mm: float, sub: int = 16,
                  profile: str = "dipole") -> np.ndarray:
    """(local_size^2, 3): Rd integrated over each texel of the window (flat surface, depth
    ignored, x_out at its texel's centre), row-major from (-h, -h), plus the profile's local part
    at the centre. Dimensionless."""
    h = local_size // 2
    u = (np.arange(sub) + 0.5) / sub - 0.5
    su, sv = np.meshgrid(u, u)
    w = np.zeros((local_size, local_size, 3))
    for j in range(-h, h + 1):
        for i in range(-h, h + 1):
            r = np.hypot(i + su, j + sv).ravel() * texel_mm
            rd = radial(medium, eta, profile)(r)
            w[j + h, i + h] = rd.mean(axis=0) * texel_mm**2
    if profile != "dipole":
        # a profile's delta at r = 0 (the exact profile's on-axis single scattering) belongs to
        # x_out's own texel

        m = profiles.Medium(np.asarray(medium.sigma_s_prime_per_mm, float), np.asarray(medium.sigma_a_per_mm, float),
                            float(eta))
        w[h, h] += profiles.get(profile).local(m)
    return w.reshape(-1, 3).astype(np.float32)


def point_normalisation(medium, eta: float, cell_list: list, pat: np.ndarray, texel_mm: float,
                        profile: str = "dipole") -> np.ndarray:
    """(samples, 3) float32: per ring sample, Rd averaged over its cell on a flat surface lit
    along its normal, divided by Rd at the sample point (1 for the centre window, which the
    local response's integrated weights cover, and where Rd underflows).

    Rd at a single point stands for its cell only if Rd is nearly linear across it, which the
    steep dipole is not: point values alone put the slab's energy at 1.37x its closed form for
    the 21-sample pattern and at 12.8x for 5 samples (Skin1, measured), so a finer or coarser
    pattern changed the answer. With this factor the point rule is exact on the flat surface at
    every sample count, window and TSM size; what it still measures is how Rd varies with depth
    and normal across a cell, which the LUT's cell integral resolves and a point value does not."""
    R = radial(medium, eta, profile)
    out = np.ones((len(pat), 3))
    for k, cell in enumerate(cell_list):
        if cell[0] == "square":
            continue
        pts, wts, _ = cell_quadrature(cell)
        r = np.linalg.norm(pts, axis=1)[:, None] * texel_mm
        mean = (wts[:, None] * R(r[:, 0])).sum(0)
        at = R(np.array([float(np.hypot(*pat[k, :2])) * texel_mm]))[0]
        ok = (at > 1e-300) & np.isfinite(mean)
        out[k] = np.where(ok, mean / np.where(ok, at, 1.0), 1.0)
    return out.astype(np.float32)


@dataclass(frozen=True)
class LutLayout:
    """The table's axes: its (S, T, R) shape and the depth-difference range its T nodes span
    (dz_scale: their sinh spacing's scale, None: `dz_scale_mm` of the medium)."""

    dz_range_mm: float
    shape: tuple = (81, 64, 32)
    dz_scale: float | None = None


@dataclass(frozen=True)
class LutCells:
    """The cells the pattern's samples stand for (`cells`), whether each entry is Rd averaged
    over its cell (`integrate`) or taken at the sample, and the depth differences of the centre
    cell below `exclude_near_mm` left to the local response."""

    cell_list: list
    exclude_near_mm: float | None = None
    integrate: bool = True


def build_lut(medium, eta: float, pat: np.ndarray, texel_mm: float, layout: LutLayout, cells: LutCells | None = None,
              profile: str = "dipole") -> np.ndarray:
    """(R, T, S, 3) float32 Rd values, 1/mm^2 (layout for a GL 3D texture of size S x T x R).

    S: the normal at x_in quantised into nbins x nbins bins of (n_x, n_y) (S = ix * nbins + iy);
       an odd nbins puts a bin centre on the light axis, n = (0, 0, 1) (the paper's 64 = 8 x 8
       cannot: a normal facing the light read as tilted by 10 degrees; the default is 9 x 9);
    T: depth difference d_in - d_out at the nodes `dz_nodes(T, dz_range_mm, dz_scale)` (a node at
       0, sinh-spaced; the shader interpolates linearly between nodes);
    R: sample index of the pattern (its lateral offset is constant for a parallel light).
    With `cell_list` (from `cells`) and `integrate`, each entry is Rd averaged over the sample's
    cell (a flat surface at that depth difference and normal; Gauss-Legendre, `cell_quadrature`)
    rather than Rd at the sample point: the filter weight of the region the sample stands for.
    Otherwise Rd at the sample point, scaled by the cell's `point_normalisation` (the analytic
    variant's quadrature; variant `lut_point` isolates the LUT's quantisation from that choice).
    """
    shape, dz_range_mm, dz_scale = layout.shape, layout.dz_range_mm, layout.dz_scale
    cell_list, exclude_near_mm, integrate = (cells.cell_list, cells.exclude_near_mm, cells.integrate) if cells else (None, None, True)
    S, T, R = shape
    nb = int(math.isqrt(S))
    if nb * nb != S or R < len(pat):
        raise ValueError(f"LUT shape {shape}: S must be a square number, R >= {len(pat)} samples")
    c = (np.arange(nb) + 0.5) / nb * 2.0 - 1.0
    nx, ny = np.meshgrid(c, c, indexing="ij")          # S = ix * nb + iy
    nxy = np.stack([nx.ravel(), ny.ravel()], -1)
    l = np.linalg.norm(nxy, axis=-1, keepdims=True)
    nxy = np.where(l > 1.0, nxy / np.maximum(l, 1.0), nxy)
    nz = np.sqrt(np.maximum(0.0, 1.0 - (nxy**2).sum(-1)))
    normals = np.concatenate([nxy, nz[:, None]], -1)    # (S, 3)
    dz = dz_nodes(T, dz_range_mm, dz_scale if dz_scale is not None else dz_scale_mm(medium))
    lut = np.zeros((R, T, S, 3), np.float32)
    norm = point_normalisation(medium, eta, cell_list, pat, texel_mm, profile) if cell_list is not None else None
    for k, p in enumerate(pat):
        if cell_list is not None and integrate:
            pts, wts, _ = cell_quadrature(cell_list[k])
        else:
            pts, wts = p[None, :2], np.ones(1)
        lut[k] = _cell_average(medium, eta, normals, dz, pts * texel_mm, wts, p[:2] * texel_mm, profile)
        if norm is not None and not integrate:
            lut[k] *= norm[k]
        if exclude_near_mm is not None and cell_list is not None and cell_list[k][0] == "square":
            # the paper's "adapting the lookup texture": small depth differences of the centre
            # cell belong to the local response
            lut[k, np.abs(dz) < exclude_near_mm] = 0.0
    return lut


# The tangent plane of a cell is tilted at most this far from the light axis. Exact for a flat
# surface up to it (the slab at 0-60 degrees); near a light-space silhouette a coarse mip cell's
# averaged normal is grazing and its tangent plane, extended over the whole cell, reached
# through a curved object to exit points on its far side (sphere, measured: TSM/dipole 1.05 ->
# FLIP 0.216 uncapped, 0.189 capped at 60 degrees, 0.187 with no slope at all; BENCHMARKS.md).
MAX_PLANE_TILT_DEG = 60.0


def _cell_average(medium, eta, normals, dz, pts_mm, wts, centre_mm, profile: str = "dipole"):
    """(T, S, 3): sum_i w_i Rd(v_i) over the cell's quadrature points q_i, for every normal and
    depth node: the lit surface is the plane through the sample point (lateral offset
    `centre_mm`, depth difference dz) with the bin's normal n, so that x_in(q) lies at depth
    dz + n_xy.(q - centre) / n_z and v = x_out - x_in = (-q, dz + n_xy.(q - centre) / n_z).
    (A plane perpendicular to the light at every normal, as before, misread oblique light.)
    The tilt is capped at MAX_PLANE_TILT_DEG.
    Then v.n = dz n_z - n_xy.centre is constant over the cell. Vectorised over the Rd formula
    directly (d_r, d_v from |v|^2 + 2 z v.n + z^2). Any other profile is radial: R(|v|)."""
    ss, sa = np.asarray(medium.sigma_s_prime_per_mm, float), np.asarray(medium.sigma_a_per_mm, float)
    zr, zv = optics.z_r_mm(ss, sa), optics.z_v_mm(ss, sa, eta)
    st, alb = optics.sigma_tr(ss, sa), optics.albedo_prime(ss, sa)
    nz = np.maximum(normals[:, 2], math.cos(math.radians(MAX_PLANE_TILT_DEG)))
    rel = pts_mm - np.asarray(centre_mm, float)[None, :]            # (k, 2)
    slope = (rel[:, 0:1] * normals[None, :, 0] + rel[:, 1:2] * normals[None, :, 1]) / nz[None, :]  # (k, S)
    lat2 = (pts_mm ** 2).sum(axis=1)[:, None]                       # (k, 1)
    cdot = normals[:, 0] * centre_mm[0] + normals[:, 1] * centre_mm[1]                        # (S,)
    out = np.zeros((len(dz), normals.shape[0], 3))
    w32 = wts.astype(np.float32)
    for t0 in range(0, len(dz), 16):                              # 16 depth nodes at a time
        d = dz[t0:t0 + 16, None, None].astype(np.float32)          # (t, 1, 1)
        vn = (d * normals[None, None, :, 2] - cdot[None, None, :]).astype(np.float32)   # (t, 1, S)
        v2 = (lat2[None] + (d + slope[None]) ** 2).astype(np.float32)                  # (t, k, S)
        if profile != "dipole":
            val = radial(medium, eta, profile)(np.sqrt(v2.astype(np.float64)))      # (t, k, S, 3)
            out[t0:t0 + 16] = np.einsum("k,tksc->tsc", wts, val)
            continue
        for c in range(3):
            dr = np.sqrt(np.maximum(v2 + np.float32(2.0 * zr[c]) * vn + np.float32(zr[c] ** 2), np.float32(zr[c] ** 2)))
            dv = np.sqrt(np.maximum(v2 - np.float32(2.0 * zv[c]) * vn + np.float32(zv[c] ** 2), np.float32(zv[c] ** 2)))
            s_ = np.float32(st[c])
            val = (np.float32(zr[c]) * (s_ * dr + 1) * np.exp(-s_ * dr) / (dr * dr * dr) +
                   np.float32(zv[c]) * (s_ * dv + 1) * np.exp(-s_ * dv) / (dv * dv * dv))
            out[t0:t0 + 16, :, c] = alb[c] / (4.0 * math.pi) * np.einsum("k,tks->ts", w32, val)
    return out
