"""Concave-object artifact flags: where the TSM's straight-path assumption fails.

The TSM integrates light entering anywhere on the first lit surface as if it travelled in a
straight line through material to the shaded point. Per camera pixel (object pixels):
(a) `segment`: entry points on the first lit surface around the pixel's light-space position
    (a disc of `reach` diffusion lengths) are joined to x_out; the Rd-weighted fraction of
    segments that leave the object (cross the surface between the endpoints) is the score;
(b) `crossings`: the light-space ray through x_out crosses the surface twice or more before
    reaching it (it leaves the object and re-enters: a hollow or concave part in between).
A pixel is flagged when (a) exceeds `segment_threshold` or (b) holds. A convex object flags
nothing (both tests are exactly zero there up to ray epsilon).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.physics import optics
from harness.scene.camera import camera_hits, light_basis
from harness.scene.meshes import Geometry


@dataclass
class Flags:
    flag: np.ndarray           # (H, W) bool
    segment_score: np.ndarray  # (H, W) float in [0, 1]
    crossings: np.ndarray      # (H, W) int, surface crossings before x_out along the light ray
    params: dict

    @property
    def flagged_fraction(self) -> float:
        obj = self.params["object_pixels"]
        return float(self.flag.sum() / obj) if obj else 0.0


def _count_hits_before(mesh, origins, dirs, max_t):
    """Number of surface hits on each ray at distance < max_t."""
    loc, ridx, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=True)
    if len(ridx) == 0:
        return np.zeros(len(origins), int)
    t = np.einsum("ij,ij->i", loc - origins[ridx], dirs[ridx])
    ok = (t > 0) & (t < max_t[ridx])
    return np.bincount(ridx[ok], minlength=len(origins))


def compute(scene, geom: Geometry, n_entry: int = 24, reach_diffusion_lengths: float = 2.0,
            segment_threshold: float = 0.1, seed: int = 0) -> Flags:
    mesh = geom.mesh
    mask, x_out, _, _ = camera_hits(scene, geom)
    H, W = mask.shape
    wl = -np.asarray(scene.light.direction, float)
    scale = float(mesh.scale)
    eps = 1e-4 * scale
    big = 4.0 * scale
    # (b) crossings along the light ray before x_out
    o = x_out + wl * big
    d = np.broadcast_to(-wl, o.shape).copy()
    cross = _count_hits_before(mesh, o, d, np.full(len(o), big - eps))
    # (a) segments from entry points near x_out (light space) to x_out
    m = scene.medium
    s_tr = optics.sigma_tr(m.sigma_s_prime_per_mm, m.sigma_a_per_mm)
    s_eff = float(np.mean(s_tr)) if np.mean(s_tr) > 0 else 1.0 / scale
    radius = min(reach_diffusion_lengths / s_eff, scale)

    lx, ly, _ = light_basis(scene.light.direction)
    rng = np.random.default_rng(seed)
    u = rng.random((n_entry, 2))
    r = radius * np.sqrt(u[:, 0])
    a = 2 * np.pi * u[:, 1]
    offs = (r * np.cos(a))[:, None] * lx + (r * np.sin(a))[:, None] * ly     # (K, 3)
    starts = (x_out[:, None, :] + offs[None]).reshape(-1, 3) + wl * big
    hit, ridx, _ = mesh.ray.intersects_location(starts, np.broadcast_to(-wl, starts.shape).copy(),
                                                multiple_hits=False)
    x_in = np.full(starts.shape, np.nan)
    x_in[ridx] = hit
    valid = np.isfinite(x_in[:, 0])
    xo = np.repeat(x_out, n_entry, axis=0)
    seg = xo - x_in
    length = np.linalg.norm(seg, axis=1)
    valid &= length > 4 * eps
    blocked = np.zeros(len(xo), bool)
    idx = np.flatnonzero(valid)
    if len(idx):
        dirs = seg[idx] / length[idx, None]
        org = x_in[idx] + dirs * 2 * eps
        hits = _count_hits_before(mesh, org, dirs, length[idx] - 4 * eps)
        blocked[idx] = hits > 0
    w = np.where(valid, optics.rd_radial(np.nan_to_num(length), float(np.mean(m.sigma_s_prime_per_mm)),
                                         float(np.mean(m.sigma_a_per_mm)), scene.eta_effective), 0.0)
    w = w.reshape(-1, n_entry)
    score = np.where(w.sum(1) > 0, (w * blocked.reshape(-1, n_entry)).sum(1) / np.maximum(w.sum(1), 1e-300), 0.0)
    seg_img = np.zeros(H * W)
    cr_img = np.zeros(H * W, int)
    flat = np.flatnonzero(mask.ravel())
    seg_img[flat] = score
    cr_img[flat] = cross
    seg_img, cr_img = seg_img.reshape(H, W), cr_img.reshape(H, W)
    flag = mask & ((seg_img > segment_threshold) | (cr_img >= 2))
    return Flags(flag, seg_img, cr_img, {"n_entry": n_entry, "radius_mm": radius,
                                         "segment_threshold": segment_threshold,
                                         "crossings_rule": ">= 2 crossings before x_out",
                                         "object_pixels": int(mask.sum()), "seed": seed})


def predictive_power(flags: np.ndarray, error_map: np.ndarray, mask: np.ndarray, threshold: float) -> dict:
    """Precision and recall of the flags against pixels whose error exceeds `threshold`."""
    high = (error_map > threshold) & mask
    f = flags & mask
    tp = int((f & high).sum())
    return {"threshold": threshold, "precision": tp / f.sum() if f.sum() else float("nan"),
            "recall": tp / high.sum() if high.sum() else float("nan"), "high_error_pixels": int(high.sum())}
