"""Refracted next-event estimation: the exact reference for a smooth dielectric boundary.

A parallel light, a pinhole camera and a smooth (delta) interface leave some path classes with no
edge between two non-specular vertices, so Mitsuba's stock integrators render such an object
black (DESIGN.md). This estimator covers every path from the light to the camera with at least
one medium scattering by three strategies that partition the paths (nothing counted twice):

1. **Camera walk + tabled beams.** Camera paths are traced as usual (the smooth dielectric
   reflects or refracts, Fresnel and total internal reflection included; radiance x eta^2 on
   crossing; free flights and isotropic scattering). At each medium vertex x it adds
       throughput x phase (1/4 pi) x E_c x exp(-sigma_t inside length)
   for every tabled *chain* c whose beam reaches x (`beams.py`, `chains.py`): the direct beam of
   every lit face, and on every mesh the chains of reflections and refractions (up to 4 events on
   planar objects, 2 on tessellated meshes) that carry enough of the first-collision source.
   All paths whose light ends in a tabled chain. Where every beam term of x's grid cell is faint
   (its bound below NEE_TAU x the brightest entry's irradiance, deep inside), the lookup is made
   with probability B / tau and weighted by its inverse: exact in expectation, and the long walks
   of a high-albedo medium skip most of their lookups. On a non-convex object every term also
   needs ray casts (its visibility, its legs, its shadow ray); a term of value c below tau has
   them made with probability c / tau and is weighted by its inverse (exact in expectation).
2. **Light walk, straight links.** One light subpath per camera sample follows the uncollided
   light through the boundary (Fresnel-sampled) and keeps one segment of a chain the tables do
   not hold (or one after a specular link since its last collision); every camera vertex
   connects to a point of it (equiangular sampling, a shadow ray inside the medium). All paths
   with an untabled chain and at least one straight medium link. That connection grows as 1 / h
   near the segment (the point-to-line singularity of photon beams), so the walk also goes on
   to its next straight collision z (its *closing vertex*), a second strategy for the same
   paths: z connects to the camera's earlier medium vertex x where the camera reached its
   vertex straight from x, and z is light-traced to the pinhole (strategy 3's tracer) where it is
   the camera's first vertex behind the entry refraction. Each pair is weighted by the balance
   heuristic over the two densities (with the pass's light paths per camera sample for the
   second), so the weights sum to 1 on every path (`walk_mis`, `light_mis` in the config).
3. **Light tracing.** Separate light paths (r per camera sample, r chosen by the reference's
   job from its pilot passes: `light_fraction_from`; any r > 0 is unbiased) whose vertices the camera
   cannot reach (an untabled chain, then specular links only) are splatted to the pinhole
   through one refraction (Snell's law solved on every plane, or on every candidate face of a
   conservative camera grid; the refracted pencil's exact Jacobian). All remaining paths whose
   camera side is a single refraction.

Left out: paths with an untabled chain, no straight medium link and a camera side that
reflects inside before its first scattering (`beams.summary()["omitted"]` bounds the untabled
source), and beam terms below PRUNE x the incident irradiance (beams.PRUNE).

What it models: one closed flat-faced mesh (face normals), one homogeneous medium with the reduced
isotropic coefficients, one parallel light, a pinhole camera with a box pixel filter, nothing
else. Chromatic media: the free-flight channel is chosen once per path, with probabilities q, and
the path is weighted by the balance heuristic over the three channels (one-sample spectral MIS;
uniform q is volpathmis'). A reference's job chooses q from its pilot passes (`channel_pdf_from`:
Ketchup's red carries nearly all the variance and is drawn 80% of the time, 2.6-5.6x faster to
equal noise); every q with all q_c > 0 has the same expectation, so q is not in the cache key.
Russian roulette from `rr_depth` on (the harness' per-scene rule); the light subpaths' roulette
is on their flux (exact in expectation).
"""
from __future__ import annotations

import json

import numpy as np

# the mesh structures it needs, built once per mesh (kept here under their old names for callers)
from harness.reference.beam_cache import _CAMERA_GRIDS, _TABLES, camera_grid_for, tables_for  # noqa: F401

NAME = "refracted_nee"
VERSION = 2  # bump when the estimator changes for every scene: part of the cache key
# 2: tabled chains, light walk and light tracing (every path; version 1 left out light reflected
#    off the outside, higher internal reflections and re-entries: the u_block's slot floor 15% dark)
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


def register(variant: str) -> None:
    """Register the integrator plugin for the current Mitsuba variant (once per variant)."""
    if variant in _REGISTERED:
        return
    if not variant.startswith(("llvm", "cuda")):
        raise ValueError(f"{NAME} needs a JIT variant (llvm_ad_rgb or cuda_ad_rgb), not {variant}")
    import mitsuba as mi

    from harness.reference import refracted_nee_kernel

    cls = refracted_nee_kernel.make_class(NAME)
    mi.register_integrator(NAME, lambda props: cls(props))
    _REGISTERED[variant] = cls


UNIFORM_CHANNELS = (1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0)
CHANNEL_PDF_FLOOR = 0.1   # no channel drawn less often than this (its own free flights keep its variance bounded)


def channel_pdf_from(channel_variance) -> tuple:
    """The free-flight channel probabilities for a medium whose image has per-channel variance
    `channel_variance` (mean over object pixels, from pilot passes at uniform q): q_c proportional
    to the channel's standard deviation (the allocation that minimises sum_c v_c / q_c, the RMS
    noise over channels when each channel's variance falls as 1/q_c), floored at CHANNEL_PDF_FLOOR."""
    v = np.maximum(np.nan_to_num(np.asarray(channel_variance, float), nan=0.0, posinf=0.0), 0.0)
    if not np.isfinite(v).all() or v.sum() <= 0:
        return UNIFORM_CHANNELS
    q = np.sqrt(v) / np.sqrt(v).sum()
    for _ in range(3):   # floor, then renormalise the others (the floored ones stay at the floor)
        low = q < CHANNEL_PDF_FLOOR
        if not low.any():
            break
        free = 1.0 - CHANNEL_PDF_FLOOR * low.sum()
        q = np.where(low, CHANNEL_PDF_FLOOR, q / q[~low].sum() * free)
    q = np.round(q / q.sum(), 4)
    return (float(q[0]), float(q[1]), float(round(1.0 - q[0] - q[1], 4)))


# The light-traced part (strategy 3) is a separate estimator of its own paths, so any number of
# light paths per camera sample r > 0 leaves the image's expectation alone. Its paths carry a small
# share of most images (1e-5 of the sphere's Skin1, 0.4% of its Ketchup) and 4-23% of a pass's
# time (BENCHMARKS.md, #28), so a reference chooses r after its pilot passes.
LIGHT_FRACTIONS = tuple(2.0 ** -k for k in range(9))   # 1, 1/2, ..., 1/256


def light_fraction_from(var_camera: float, var_light: float, seconds_camera: float, seconds_light: float) -> float:
    """Light paths per camera sample, r, for an image whose camera and light-traced parts have
    variances var_camera and var_light and cost seconds_camera and seconds_light at r = 1 (the
    pilot passes): the r that minimises (V_c + V_l / r) (c_c + r c_l), r* = sqrt(V_l c_c / (V_c
    c_l)), rounded to the nearest power of two in LIGHT_FRACTIONS (so that timing noise rarely
    moves it). 1 where either part cannot be measured."""
    vc, vl, tc, tl = (float(x) for x in (var_camera, var_light, seconds_camera, seconds_light))
    if not all(np.isfinite([vc, vl, tc, tl])) or vc <= 0 or tc <= 0 or tl <= 0:
        return 1.0
    r = np.sqrt(max(vl, 0.0) * tc / (vc * tl))
    if r <= 0:
        return LIGHT_FRACTIONS[-1]
    k = int(np.clip(np.round(-np.log2(r)), 0, len(LIGHT_FRACTIONS) - 1))
    return LIGHT_FRACTIONS[k]


def light_fraction_of(camera, light, seconds_camera, seconds_light) -> float:
    """light_fraction_from for pilot passes at r = 1: camera and light are stacks (passes, H, W, 3)
    of the two parts, seconds_* their per-pass seconds; variances over the object's pixels, the
    median seconds. 1 with fewer than two passes or no object pixel."""
    cam, lig = np.asarray(camera, np.float64), np.asarray(light, np.float64)
    mask = (cam + lig).mean(0).max(-1) > 0
    if len(cam) < 2 or not mask.any():
        return 1.0
    return light_fraction_from(cam.var(0, ddof=1)[mask].mean(), lig.var(0, ddof=1)[mask].mean(),
                               np.median(seconds_camera), np.median(seconds_light))


def light_paths_for(spp: int, pixels: int, light_fraction: float) -> int:
    """The light paths of a pass: r x the camera samples, at least one."""
    return max(1, int(round(int(spp) * int(pixels) * float(light_fraction))))


def render_parts(scene_obj, spp: int, seed: int, channel_pdf=UNIFORM_CHANNELS, light_fraction: float = 1.0,
                 nee_tau: float | None = None) -> dict:
    """One pass of the estimator, its two parts apart: the camera walk (Mitsuba's render loop over
    this integrator) and the light-traced part (light_paths_for(spp, pixels, light_fraction)
    light paths, their mean), each (H, W, 3) float64 with its seconds. Their sum is the pass.
    channel_pdf: the free-flight channel probabilities (any with every q_c > 0 is unbiased).
    nee_tau: the beam roulette's threshold relative to the brightest entry (None: the config's;
    any value > 0 is unbiased)."""
    import time

    import mitsuba as mi

    q = tuple(float(c) for c in channel_pdf)
    if len(q) != 3 or min(q) <= 0 or abs(sum(q) - 1.0) > 1e-6:
        raise ValueError(f"channel_pdf must be three positive probabilities summing to 1, got {channel_pdf}")
    if not (0.0 < float(light_fraction) <= 1.0):
        raise ValueError(f"light_fraction must be in (0, 1], got {light_fraction}")
    integ = scene_obj.integrator()
    integ.channel_pdf = q
    integ.prepare(scene_obj)
    if nee_tau is not None:
        if not float(nee_tau) > 0:
            raise ValueError(f"nee_tau must be > 0, got {nee_tau}")
        integ.set_nee_tau(float(nee_tau))
    traced = getattr(integ, "cam", None) is not None and integ.cfg.get("light_trace", True)
    n_light = 0
    if traced:
        w, h = integ.cam["res"]
        n_light = light_paths_for(spp, w * h, light_fraction)
    integ.set_light_ratio(n_light, int(spp))   # both halves of the pass weigh their shared paths alike
    try:
        t0 = time.perf_counter()
        cam = np.asarray(mi.render(scene_obj, spp=int(spp), seed=int(seed)), np.float64)[..., :3]
        t1 = time.perf_counter()
        light = np.zeros_like(cam)
        if traced:
            light = integ.light_trace(scene_obj, n_light, int(seed))
    finally:
        integ.set_light_ratio(0, 1)   # a camera pass rendered alone keeps those paths whole
    return {"camera": cam, "light": light, "seconds_camera": t1 - t0, "seconds_light": time.perf_counter() - t1}


def render_image(scene_obj, spp: int, seed: int, channel_pdf=UNIFORM_CHANNELS, light_fraction: float = 1.0,
                 nee_tau: float | None = None) -> np.ndarray:
    """One pass of the estimator (render_parts, summed): (H, W, 3) float32."""
    p = render_parts(scene_obj, spp, seed, channel_pdf, light_fraction, nee_tau)
    return (p["camera"] + p["light"]).astype(np.float32)
