"""Refracted next-event estimation: the exact reference for a smooth dielectric boundary.

A parallel light, a pinhole camera and a smooth (delta) interface leave some path classes with no
edge between two non-specular vertices, so Mitsuba's stock integrators render such an object
black (DESIGN.md). This integrator connects every medium vertex to the *refracted* light instead:
inside the object, the uncollided light of each lit face P is itself a parallel beam (direction
w_P, irradiance E_P; `beams.py`), so at a medium vertex x it adds

    throughput x phase (1/4 pi) x E_P x exp(-sigma_t s_P(x))

for every beam whose prism contains x (s_P: distance from P to x along the beam). Camera paths are
traced as usual: the smooth dielectric reflects or refracts (Fresnel, total internal reflection
included; radiance scaled by eta^2 on crossing), free flights and isotropic scattering in the
medium. Nothing connects through a specular vertex, so every path class is reached.

What it models: one closed flat-faced mesh (face normals), one homogeneous medium with the reduced
isotropic coefficients, one parallel light, nothing else in the scene. Exact (unbiased) for the
direct beams and, on objects of few planes, for the beams after one internal reflection and for
the direct beams that leave through one face and re-enter through another (concave objects);
what is left out (higher internal reflections and re-entries, and on tessellated meshes the first
internal reflection and re-entry) is estimated per scene by `beams.omitted_light` and written
into the sidecar. Beam terms below PRUNE x the incident irradiance are skipped before
their visibility rays are traced (beams.PRUNE; the source so dropped is at most that fraction).

Chromatic media: the free-flight channel is chosen once per path and the path is weighted by the
balance heuristic over the three channels' path densities (one-sample spectral MIS, as Mitsuba's
volpathmis). Russian roulette from `rr_depth` on (the harness' per-scene rule).
"""
from __future__ import annotations

import json

import numpy as np

NAME = "refracted_nee"
VERSION = 2  # bump when the estimator changes for every scene: part of the cache key
_REGISTERED: dict = {}


def config(scene, rr_depth: int, max_depth: int = -1, camera: dict | None = None) -> str:
    """The integrator's parameters as a JSON string (Mitsuba plugin properties are scalars).
    camera: origin, target, up (in the Mitsuba scene's re-centred mm), fov_deg (vertical),
    resolution, for the light-traced part."""
    m = scene.medium
    return json.dumps({"camera": camera,"sigma_s": list(m.sigma_s_prime_per_mm), "sigma_a": list(m.sigma_a_per_mm),
                       "eta": float(scene.eta_effective), "light_dir": list(scene.light.direction),
                       "irradiance": list(scene.light.irradiance), "rr_depth": int(rr_depth),
                       "max_depth": int(max_depth)})


def estimator_tag(vertices, faces) -> dict:
    """Cache-key parts for what the estimator includes on this mesh beyond VERSION 1: re-entry
    beams exist for concave planar objects only (added later; convex and tessellated objects'
    references are unchanged by them, so their keys are too)."""
    from harness.reference import beams

    v, f = np.asarray(vertices, float), np.asarray(faces)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    _, planes = beams.plane_ids(n, np.einsum("ij,ij->i", n, tri[:, 0]), float(np.ptp(v, axis=0).max()))
    if planes <= beams.PLANAR_MAX_PLANES and not beams.is_convex(v, f):
        return {"refracted_nee_reentry": 1}
    return {}


def register(variant: str) -> None:
    """Register the integrator plugin for the current Mitsuba variant (once per variant)."""
    if variant in _REGISTERED:
        return
    if not variant.startswith(("llvm", "cuda")):
        raise ValueError(f"{NAME} needs a JIT variant (llvm_ad_rgb or cuda_ad_rgb), not {variant}")
    import mitsuba as mi

    from harness.reference import refracted_nee_kernel

    cls = refracted_nee_kernel.make_class()
    mi.register_integrator(NAME, lambda props: cls(props))
    _REGISTERED[variant] = cls


_TABLES: dict = {}


def tables_for(vertices, faces, cfg: dict, grid_dims=None):
    """Beam tables for a mesh and an integrator config (the last few kept per process: the
    coordinator's sidecar summary and an in-process render share one build)."""
    import hashlib

    from harness.reference import beams

    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    what = {k: cfg[k] for k in ("sigma_s", "sigma_a", "eta", "light_dir", "irradiance")}
    key = hashlib.sha256(v.tobytes() + f.tobytes() + json.dumps([what, grid_dims], sort_keys=True,
                                                                  default=list).encode()).hexdigest()
    if key not in _TABLES:
        st = np.add(cfg["sigma_s"], cfg["sigma_a"])
        if len(_TABLES) >= 4:
            _TABLES.pop(next(iter(_TABLES)))
        _TABLES[key] = beams.build(v, f, cfg["light_dir"], cfg["irradiance"], cfg["eta"], st, grid_dims=grid_dims)
    return _TABLES[key]




def render_image(scene_obj, spp: int, seed: int) -> np.ndarray:
    """One pass of the estimator: the camera walk (Mitsuba's render loop over this integrator)
    plus the light-traced part (one light path per camera sample). (H, W, 3) float32."""
    import mitsuba as mi

    img = np.asarray(mi.render(scene_obj, spp=int(spp), seed=int(seed)), np.float64)[..., :3]
    integ = scene_obj.integrator()
    if getattr(integ, "cam", None) is not None and integ.cfg.get("light_trace", True):
        h, w = img.shape[:2]
        img = img + integ.light_trace(scene_obj, int(spp) * w * h, int(seed))
    return img.astype(np.float32)


_CAMERA_GRIDS: dict = {}


def camera_grid_for(vertices, faces, cam_origin, eta):
    """The camera grid for a mesh, pinhole and eta (the last few kept per process)."""
    import hashlib

    from harness.reference import beams

    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    key = hashlib.sha256(v.tobytes() + f.tobytes() + json.dumps([list(map(float, cam_origin)), float(eta)]).encode()
                         ).hexdigest()
    if key not in _CAMERA_GRIDS:
        if len(_CAMERA_GRIDS) >= 4:
            _CAMERA_GRIDS.pop(next(iter(_CAMERA_GRIDS)))
        _CAMERA_GRIDS[key] = beams.camera_grid(v, f, cam_origin, eta)
    return _CAMERA_GRIDS[key]
