"""Precomputed filter data: the hierarchical sample pattern, the local response's constant
weights and the Rd lookup texture (paper section 4), all built per material and TSM texel size.

The paper's Figure 4 shows a 21-sample pattern whose density falls off with distance, its outer
samples read from coarser mip levels; the text gives no coordinates. Ours: the centre cell is the
local-response window; around it rings of 4, 8, 8 samples (more rings of 8 for larger counts) with
geometric ring radii out to the distance where Rd is negligible (or the map's edge); each sample
stands for its ring sector and reads the mip level whose texel matches that sector's size.
"""
from __future__ import annotations

import math

import numpy as np

from harness import optics


def ring_counts(samples: int) -> list[int]:
    if samples < 5 or (samples - 5) % 8 != 0:
        raise ValueError("samples must be 1 + 4 + 8m (21 is the paper's)")
    return [4] + [8] * ((samples - 5) // 8)


def cells(samples: int, local_size: int, tsm_size: int, reach_texels: float) -> list:
    """The region each pattern sample stands for: ("square", half) for the centre window,
    ("sector", r0, r1, angle0, angle1) for ring samples (texels, radians)."""
    rings = ring_counts(samples)
    a0 = local_size / math.sqrt(math.pi)
    rmax = max(min(reach_texels, tsm_size * math.sqrt(2.0)), 2.0 * a0)
    bounds = [a0 * (rmax / a0) ** (j / len(rings)) for j in range(len(rings) + 1)]
    out = [("square", local_size / 2.0)]
    for j, n in enumerate(rings):
        phase = (math.pi / n) * (j % 2)
        for i in range(n):
            a = phase + 2.0 * math.pi * i / n
            out.append(("sector", bounds[j], bounds[j + 1], a - math.pi / n, a + math.pi / n))
    return out


def cell_points(cell, sub: int = 8) -> np.ndarray:
    """(sub*sub, 2) equal-area points covering a cell (texels, relative to x_out)."""
    u = (np.arange(sub) + 0.5) / sub
    if cell[0] == "square":
        h = cell[1]
        x, y = np.meshgrid((u - 0.5) * 2 * h, (u - 0.5) * 2 * h)
        return np.stack([x.ravel(), y.ravel()], -1)
    _, r0, r1, a0, a1 = cell
    r = np.sqrt(r0 * r0 + u * (r1 * r1 - r0 * r0))   # equal-area radii
    a = a0 + u * (a1 - a0)
    R, A = np.meshgrid(r, a)
    return np.stack([(R * np.cos(A)).ravel(), (R * np.sin(A)).ravel()], -1)


def pattern(samples: int, local_size: int, tsm_size: int, reach_texels: float) -> np.ndarray:
    """(samples, 4) float32: offset x, y (level-0 texels), mip lod, cell area (texels^2)."""
    rings = ring_counts(samples)
    a0 = local_size / math.sqrt(math.pi)  # equal-area radius of the centre window
    rmax = max(min(reach_texels, tsm_size * math.sqrt(2.0)), 2.0 * a0)
    max_lod = math.log2(tsm_size)
    out = [(0.0, 0.0, float(min(round(math.log2(local_size)), max_lod)), float(local_size * local_size))]
    bounds = [a0 * (rmax / a0) ** (j / len(rings)) for j in range(len(rings) + 1)]
    for j, n in enumerate(rings):
        r0, r1 = bounds[j], bounds[j + 1]
        r = math.sqrt(r0 * r1)
        area = math.pi * (r1 * r1 - r0 * r0) / n
        # the mip level nearest the sector's size, an integer so that a lookup is one bilinear
        # tap per level (LINEAR_MIPMAP_NEAREST) rather than a trilinear blend of two levels
        lod = float(min(max(round(math.log2(math.sqrt(area))), 0), max_lod))
        phase = (math.pi / n) * (j % 2)
        for i in range(n):
            a = phase + 2.0 * math.pi * i / n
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


def local_weights(medium, eta: float, local_size: int, texel_mm: float, sub: int = 8) -> np.ndarray:
    """(local_size^2, 3): Rd integrated over each texel of the window (flat surface, depth
    ignored, x_out at its texel's centre), row-major from (-h, -h). Dimensionless."""
    h = local_size // 2
    u = (np.arange(sub) + 0.5) / sub - 0.5
    su, sv = np.meshgrid(u, u)
    w = np.zeros((local_size, local_size, 3))
    for j in range(-h, h + 1):
        for i in range(-h, h + 1):
            r = np.hypot(i + su, j + sv).ravel() * texel_mm
            rd = optics.rd_radial(r[:, None], medium.sigma_s_prime_per_mm, medium.sigma_a_per_mm, eta)
            w[j + h, i + h] = rd.mean(axis=0) * texel_mm**2
    return w.reshape(-1, 3).astype(np.float32)


def build_lut(medium, eta: float, pat: np.ndarray, texel_mm: float, dz_range_mm: float,
              shape=(64, 64, 32), cell_list: list | None = None,
              exclude_near_mm: float | None = None, integrate: bool = True) -> np.ndarray:
    """(R, T, S, 3) float32 Rd values, 1/mm^2 (layout for a GL 3D texture of size S x T x R).

    S: the normal at x_in quantised into nbins x nbins bins of (n_x, n_y) (S = ix * nbins + iy);
    T: depth difference d_in - d_out over [-dz_range_mm, +dz_range_mm] in shape[1] steps;
    R: sample index of the pattern (its lateral offset is constant for a parallel light).
    With `cell_list` (from `cells`) and `integrate`, each entry is Rd averaged over the sample's
    cell (a flat surface at that depth difference and normal) rather than Rd at the sample point:
    the filter weight of the region the sample stands for, exact for a flat lit surface. Otherwise
    Rd at the sample point (the analytic variant's quadrature; variant `lut_point` isolates the
    LUT's quantisation from that choice).
    """
    S, T, R = shape
    nb = int(math.isqrt(S))
    if nb * nb != S or R < len(pat):
        raise ValueError(f"LUT shape {shape}: S must be a square number, R >= {len(pat)} samples")
    c = (np.arange(nb) + 0.5) / nb * 2.0 - 1.0
    nx, ny = np.meshgrid(c, c, indexing="ij")          # S = ix * nb + iy
    nxy = np.stack([nx.ravel(), ny.ravel()], -1)
    l = np.linalg.norm(nxy, axis=-1, keepdims=True)
    nxy = np.where(l > 1.0, nxy / l, nxy)
    nz = np.sqrt(np.maximum(0.0, 1.0 - (nxy**2).sum(-1)))
    normals = np.concatenate([nxy, nz[:, None]], -1)    # (S, 3)
    dz = np.linspace(-dz_range_mm, dz_range_mm, T)
    lut = np.zeros((R, T, S, 3), np.float32)
    n = np.broadcast_to(normals[None], (T, S, 3))
    for k, p in enumerate(pat):
        pts = cell_points(cell_list[k]) if (cell_list is not None and integrate) else p[None, :2]
        acc = np.zeros((T, S, 3))
        for q in pts:
            v = np.zeros((T, S, 3))
            v[..., 0] = -q[0] * texel_mm
            v[..., 1] = -q[1] * texel_mm
            v[..., 2] = dz[:, None]
            acc += optics.rd_oriented(np.zeros(3), n, v, medium.sigma_s_prime_per_mm,
                                      medium.sigma_a_per_mm, eta)
        lut[k] = acc / len(pts)
        if exclude_near_mm is not None and cell_list is not None and cell_list[k][0] == "square":
            # the paper's "adapting the lookup texture": small depth differences of the centre
            # cell belong to the local response
            lut[k, np.abs(dz) < exclude_near_mm] = 0.0
    return lut
