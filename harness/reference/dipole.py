"""Exact dipole reference: Equation 2 of the TSM paper integrated by Monte Carlo over the lit
surface, with the TSM's own model (normal-oriented Rd, Schlick Fresnel, eta_effective).

x_in: area-uniform samples on the mesh, kept where the parallel light reaches them (shadow rays
with embree); E = Ft(eta, w_in) |N.w_in| I; B(x_out) = sum E Rd(x_in, x_out) A / n for every
camera pixel centre on the object (primary rays); L = Ft(eta, w_out) B / pi. Two independent
sample sets give two halves, so its own noise is estimated like the path tracer's.
"""
from __future__ import annotations

import platform
import time

import drjit as dr
import numpy as np
import trimesh
from drjit.llvm import Array3f, Bool, Float, UInt32

from harness.camera import camera_hits, interp_normals as _interp_normals  # noqa: F401  (re-exported)
from harness import settings
from harness import optics
from harness import spec as spec_mod
from harness.meshes import Geometry, scene_geometry
from harness.reference.mitsuba import Reference

RENDERER_VERSION = "dipole-ref-2"  # 2: the rough boundary's surface lobe, as the TSM


def lit_samples(scene, geom: Geometry, n: int, rng):
    """Area-uniform surface samples reached by the light: (points, normals, E (k, 3), area each)."""
    pts, tri = trimesh.sample.sample_surface(geom.shading_mesh, n, seed=int(rng.integers(2**31)))
    nrm = _interp_normals(geom, pts, tri)
    wl = -np.asarray(scene.light.direction, float)
    cos = nrm @ wl
    front = cos > 0
    eps = 1e-4 * float(geom.mesh.scale)
    origins = pts[front] + wl * eps + nrm[front] * eps
    blocked = geom.mesh.ray.intersects_any(origins, np.broadcast_to(wl, origins.shape))
    keep = np.flatnonzero(front)[~blocked]
    c = cos[keep]
    eta = scene.eta_effective
    E = (optics.schlick_transmittance(eta, c) * c)[:, None] * np.asarray(scene.light.irradiance)[None]
    return pts[keep], nrm[keep], E, float(geom.mesh.area) / n


@dr.syntax
def _rd_sum(xo, px, py, pz, nx, ny, nz, er, eg, eb, k, m, visible, zr, zv, st, alb):
    """Dr.Jit kernel: per exit point (a lane), the sum over entry samples of E * Rd."""
    B = Array3f(0.0)
    lane = dr.arange(UInt32, dr.width(xo))
    i = UInt32(0)
    while i < k:
        x = Array3f(dr.gather(Float, px, i), dr.gather(Float, py, i), dr.gather(Float, pz, i))
        n = Array3f(dr.gather(Float, nx, i), dr.gather(Float, ny, i), dr.gather(Float, nz, i))
        e = Array3f(dr.gather(Float, er, i), dr.gather(Float, eg, i), dr.gather(Float, eb, i))
        ok = dr.gather(Bool, visible, i * m + lane)
        v = xo - x
        for c in range(3):
            # same clamp as harness.optics.rd_oriented: d_r >= z_r, d_v >= z_v
            d_r = dr.maximum(dr.norm(v + zr[c] * n), zr[c])
            d_v = dr.maximum(dr.norm(v - zv[c] * n), zv[c])
            rd = alb[c] / (4.0 * dr.pi) * (zr[c] * (st[c] * d_r + 1.0) * dr.exp(-st[c] * d_r) / (d_r * d_r * d_r)
                                           + zv[c] * (st[c] * d_v + 1.0) * dr.exp(-st[c] * d_v) / (d_v * d_v * d_v))
            B[c] += dr.select(ok, rd * e[c], 0.0)
        i += 1
    return B


def gather(x_out, samples, medium, eta, visible=None) -> np.ndarray:
    """B(x_out) = sum_i E_i Rd(x_in_i, x_out) A_i over the lit samples, (M, 3) float64.

    Dr.Jit LLVM kernel, vectorised over exit points with a loop over entry samples (measured
    ~2.5e8 sample pairs per second on 2 cores). `visible`, (K, M) bool, drops pairs whose straight
    path leaves the object (the straight_path="inside_only" model); None keeps every pair."""
    pts, nrm, E, area = samples
    m, k = len(x_out), len(pts)
    if m == 0 or k == 0:
        return np.zeros((m, 3))
    c = lambda a: Float(np.ascontiguousarray(a, np.float32))  # noqa: E731
    vis = np.ones(k * m, bool) if visible is None else np.ascontiguousarray(visible, bool).ravel()
    ss, sa = np.asarray(medium.sigma_s_prime_per_mm, float), np.asarray(medium.sigma_a_per_mm, float)
    coef = [list(map(float, optics.z_r_mm(ss, sa))), list(map(float, optics.z_v_mm(ss, sa, eta))),
            list(map(float, optics.sigma_tr(ss, sa))), list(map(float, optics.albedo_prime(ss, sa)))]
    B = _rd_sum(Array3f(c(x_out[:, 0]), c(x_out[:, 1]), c(x_out[:, 2])),
               c(pts[:, 0]), c(pts[:, 1]), c(pts[:, 2]), c(nrm[:, 0]), c(nrm[:, 1]), c(nrm[:, 2]),
               c(E[:, 0]), c(E[:, 1]), c(E[:, 2]), UInt32(k), UInt32(m), Bool(vis), *coef)
    return np.stack([np.asarray(B[i], np.float64) for i in range(3)], -1) * area


def straight_path_visible(geom: Geometry, pts, nrm, x_out, n_out, chunk: int = 1 << 20) -> np.ndarray:
    """(K, M) bool: does the segment from entry sample k to exit point m stay inside the mesh?
    A segment that crosses the surface between its endpoints (after a small inward offset of
    both) leaves the object: the pair is dropped by the "inside_only" dipole."""
    mesh = geom.shading_mesh
    eps = 1e-4 * float(geom.mesh.scale)
    a = pts - nrm * eps          # just inside at x_in
    b = x_out - n_out * eps      # just inside at x_out
    K, M = len(a), len(b)
    out = np.ones((K, M), bool)
    rows = max(1, chunk // max(M, 1))
    for i in range(0, K, rows):
        o = np.repeat(a[i:i + rows], M, axis=0)
        seg = np.tile(b, (len(a[i:i + rows]), 1)) - o
        length = np.linalg.norm(seg, axis=1)
        d = seg / np.maximum(length, 1e-12)[:, None]
        loc, ridx, _ = mesh.ray.intersects_location(o, d, multiple_hits=False)
        if len(ridx):
            t = np.einsum("ij,ij->i", loc - o[ridx], d[ridx])
            blocked = np.zeros(len(o), bool)
            blocked[ridx[t < length[ridx] - eps]] = True
            out[i:i + rows] = ~blocked.reshape(-1, M)
    return out


def surface_term(scene, geom: Geometry, x_out, n_out, dirs):
    """(M, 3) surface reflection of a rough dielectric at the exit points (None for other
    boundaries: a smooth interface reflects the parallel light only into its mirror direction,
    and index matching has none). The same lobe as the TSM's compose.glsl, so that the
    approximation split compares like with like; shadowed points (a ray towards the light meets
    the mesh) get none, as the TSM's depth test gives none."""
    if scene.boundary.kind != "rough_dielectric" or len(x_out) == 0:
        return None
    wl = -np.asarray(scene.light.direction, float)
    eps = 1e-4 * float(geom.mesh.scale)
    lit = ~geom.mesh.ray.intersects_any(x_out + n_out * eps + wl * eps, np.broadcast_to(wl, x_out.shape))
    f = optics.ggx_reflection(n_out, np.broadcast_to(wl, n_out.shape), -dirs, scene.boundary.roughness,
                              scene.eta_effective)
    return (f * lit)[:, None] * np.asarray(scene.light.irradiance, float)[None, :]


STRAIGHT_PATHS = ("through_anything", "inside_only")


def render(scene, samples: int = settings.DIPOLE_SAMPLES, seed: int = 0, progress: bool = True,
           straight_path: str = "through_anything") -> Reference:
    """Dipole reference with `samples` surface samples in each of two independent halves.

    straight_path: "through_anything" is Equation 2 as the paper states it (every lit x_in
    reaches every x_out, the assumption the TSM makes); "inside_only" drops pairs whose straight
    segment leaves the object (what a depth-peeled TSM tries to approximate). Recorded in the
    sidecar."""
    if straight_path not in STRAIGHT_PATHS:
        raise ValueError(f"straight_path must be one of {STRAIGHT_PATHS}")
    t0 = time.perf_counter()
    geom = scene_geometry(scene)
    mask, x_out, n_out, dirs = camera_hits(scene, geom)
    rng = np.random.default_rng(seed)
    eta = scene.eta_effective
    ft_out = optics.schlick_transmittance(eta, np.abs(np.einsum("ij,ij->i", n_out, dirs)))
    halves = []
    import sys

    from rich.progress import track

    # a bar where someone watches one; where output is a log (make, CI) a transient bar left a
    # blank line per reference
    for h in track(range(2), description=f"dipole {scene.name}/{scene.medium.name}",
                   disable=not (progress and sys.stderr.isatty()), transient=True):
        smp = lit_samples(scene, geom, samples, rng)
        vis = (straight_path_visible(geom, smp[0], smp[1], x_out, n_out)
               if straight_path == "inside_only" else None)
        B = gather(x_out, smp, scene.medium, eta, vis)
        img = np.zeros((*mask.shape, 3), np.float32)
        img[mask] = (ft_out[:, None] * B / np.pi).astype(np.float32)
        halves.append(img)
    surface = surface_term(scene, geom, x_out, n_out, dirs)
    if surface is not None:
        for img in halves:
            img[mask] += surface.astype(np.float32)
    mean = 0.5 * (halves[0] + halves[1])
    var = (0.25 * (halves[0] - halves[1]) ** 2).astype(np.float32)   # variance of the 2-sample mean
    m = mean[mask]
    noise = float(np.sqrt(var[mask].mean()) / m.mean()) if mask.any() and m.mean() > 0 else float("inf")
    meta = {"renderer": "dipole", "scene": scene.name, "scene_hash": spec_mod.content_hash(scene),
            "material": scene.medium.name, "samples_per_half": samples, "spp": 2 * samples,
            "straight_path": straight_path,
            "surface": ("GGX reflection lobe of the rough boundary (optics.ggx_reflection), where the light "
                        "reaches x_out: the TSM's own surface term" if surface is not None else "none"),
            "seed": seed, "seconds": time.perf_counter() - t0, "relative_noise": noise,
            "eta_effective": eta, "machine": platform.node(),
            "silhouette": "pixel centres only (no antialiasing), like the rasteriser",
            "versions": {"harness": RENDERER_VERSION}}
    return Reference(mean, var, tuple(halves), meta)
