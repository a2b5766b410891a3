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

import numpy as np
import trimesh

from harness import camera as cammod
from harness import optics
from harness import spec as spec_mod
from harness.meshes import Geometry, scene_geometry
from harness.reference.mitsuba import Reference

RENDERER_VERSION = "dipole-ref-1"


def _interp_normals(geom: Geometry, points, tri):
    tris = geom.vertices_mm[geom.faces[tri]]
    bary = trimesh.triangles.points_to_barycentric(tris, points)
    n = np.einsum("ij,ijk->ik", bary, geom.normals[geom.faces[tri]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def camera_hits(scene, geom: Geometry):
    """Per pixel centre: mask (H, W) and, for object pixels, positions and normals (M, 3)."""
    o, d = cammod.primary_rays(scene.camera)
    H, W = d.shape[:2]
    loc, ray_idx, tri = geom.shading_mesh.ray.intersects_location(o.reshape(-1, 3), d.reshape(-1, 3),
                                                          multiple_hits=False)
    mask = np.zeros(H * W, bool)
    mask[ray_idx] = True
    order = np.argsort(ray_idx)
    pos, tri = loc[order], tri[order]
    return mask.reshape(H, W), pos, _interp_normals(geom, pos, tri), d.reshape(-1, 3)[np.sort(ray_idx)]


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


def _gather(x_out, samples, medium, eta, chunk=256):
    pts, nrm, E, area = samples
    ss, sa = medium.sigma_s_prime_per_mm, medium.sigma_a_per_mm
    B = np.zeros((len(x_out), 3))
    for i in range(0, len(x_out), chunk):
        xo = x_out[i:i + chunk]
        rd = optics.rd_oriented(pts[None], nrm[None], xo[:, None], ss, sa, eta)  # (c, k, 3)
        B[i:i + chunk] = np.einsum("cks,ks->cs", rd, E) * area
    return B


def render(scene, samples: int = 40000, seed: int = 0, progress: bool = True) -> Reference:
    """Dipole reference with `samples` surface samples in each of two independent halves."""
    t0 = time.perf_counter()
    geom = scene_geometry(scene, require_closed=False)
    mask, x_out, n_out, dirs = camera_hits(scene, geom)
    rng = np.random.default_rng(seed)
    eta = scene.eta_effective
    ft_out = optics.schlick_transmittance(eta, np.abs(np.einsum("ij,ij->i", n_out, dirs)))
    halves = []
    from rich.progress import track

    for h in track(range(2), description=f"dipole {scene.name}/{scene.medium.name}", disable=not progress,
                   transient=True):
        smp = lit_samples(scene, geom, samples, rng)
        B = _gather(x_out, smp, scene.medium, eta)
        img = np.zeros((*mask.shape, 3), np.float32)
        img[mask] = (ft_out[:, None] * B / np.pi).astype(np.float32)
        halves.append(img)
    mean = 0.5 * (halves[0] + halves[1])
    var = (0.25 * (halves[0] - halves[1]) ** 2).astype(np.float32)   # variance of the 2-sample mean
    m = mean[mask]
    noise = float(np.sqrt(var[mask].mean()) / m.mean()) if mask.any() and m.mean() > 0 else float("inf")
    meta = {"renderer": "dipole", "scene": scene.name, "scene_hash": spec_mod.content_hash(scene),
            "material": scene.medium.name, "samples_per_half": samples, "spp": 2 * samples,
            "seed": seed, "seconds": time.perf_counter() - t0, "relative_noise": noise,
            "eta_effective": eta, "machine": platform.node(),
            "silhouette": "pixel centres only (no antialiasing), like the rasteriser",
            "versions": {"harness": RENDERER_VERSION}}
    return Reference(mean, var, tuple(halves), meta)
