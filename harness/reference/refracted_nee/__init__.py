"""Refracted next-event estimation: the exact reference for a smooth dielectric boundary.

A parallel light, a pinhole camera and a smooth (delta) interface leave some path classes with no
edge between two non-specular vertices, so Mitsuba's stock integrators render such an object
black (no path can connect a delta light through a delta interface). This estimator covers every
path from the light to the camera with at least one medium scattering by three strategies that
partition the paths (nothing counted twice):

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
   second), so the weights sum to 1 on every path (`mis.py`; the diagnostics' `walk_mis` and
   `light_mis` turn them off).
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
uniform q is volpathmis'). A reference's job chooses q from its pilot passes (`channel_pdf_from`);
every q with all q_c > 0 has the same expectation, so q is not in the cache key.
Russian roulette from `rr_depth` on (the harness' per-scene rule); the light subpaths' roulette
is on their flux (exact in expectation).

The package, one module per concern (`integrator.py` has the table of the strategies' mixins):
`config.py` the typed parameters (production config, diagnostics, per-pass settings), `choices.py`
the pilot passes' choices, `passes.py` one pass, `scene_data.py` the kernel inputs of a scene,
`primitives.py` shared Dr.Jit building blocks, `mis.py` the MIS weights, `sampler_check.py` a
sampler's draw correlation across loop iterations. This module imports no Mitsuba: the kernel
modules are imported by `register`, after the variant is set.
"""
from __future__ import annotations

import json

from harness.reference.refracted_nee.choices import (CHANNEL_PDF_FLOOR, LIGHT_FRACTIONS,  # noqa: F401
                                                     channel_pdf_from, light_fraction_from, light_fraction_of,
                                                     light_paths_for)
from harness.reference.refracted_nee.config import (PATH_CLASSES, TALLIES, UNIFORM_CHANNELS, Diagnostics,  # noqa: F401
                                                    IntegratorConfig, PassSettings, config_with)
from harness.reference.refracted_nee.passes import render_image, render_parts  # noqa: F401

NAME = "refracted_nee"
VERSION = 3  # bump when the estimator changes for every scene: part of the cache key
# 3: flights measured from the surface point a spawned ray left (its origin lies (1 + |p|) x
#    RayEpsilon inside: the layer between was skipped, -sigma_t x that per crossing, 0.1-0.5% on
#    the closed-form slabs), and direct beams kept within the ray offset of their face (a masked
#    visibility test read as a hit: a dead layer 1e-5 x the object's size thick under lit faces)
# 2: tabled chains, light walk and light tracing (every path; version 1 left out light reflected
#    off the outside, higher internal reflections and re-entries: the u_block's slot floor 15% dark)
_REGISTERED: dict = {}
__all__ = ["CHANNEL_PDF_FLOOR", "LIGHT_FRACTIONS", "NAME", "PATH_CLASSES", "TALLIES", "UNIFORM_CHANNELS", "VERSION",
           "Diagnostics", "IntegratorConfig", "PassSettings", "channel_pdf_from", "config", "config_with", "light_fraction_from",
           "light_fraction_of", "light_paths_for", "register", "render_image", "render_parts"]


def config(scene, rr_depth: int, max_depth: int = -1, camera: dict | None = None, path_classes: bool = False) -> str:
    """The integrator's parameters as a JSON string (Mitsuba plugin properties are scalars; parsed
    by config.IntegratorConfig.from_json). camera: origin, target, up (in the Mitsuba scene's
    re-centred mm), fov_deg (vertical), resolution, for the light-traced part. path_classes: also
    tally the image by light-path class (PATH_CLASSES)."""
    m = scene.medium
    d = {"camera": camera, "sigma_s": list(m.sigma_s_prime_per_mm), "sigma_a": list(m.sigma_a_per_mm),
         "eta": float(scene.eta_effective), "light_dir": list(scene.light.direction),
         "irradiance": list(scene.light.irradiance), "rr_depth": int(rr_depth), "max_depth": int(max_depth)}
    if path_classes:
        d["path_classes"] = True
    return json.dumps(d)


def register(variant: str) -> None:
    """Register the integrator plugin for the current Mitsuba variant (once per variant)."""
    if variant in _REGISTERED:
        return
    if not variant.startswith(("llvm", "cuda")):
        raise ValueError(f"{NAME} needs a JIT variant (llvm_ad_rgb or cuda_ad_rgb), not {variant}")
    import mitsuba as mi

    from harness.reference.refracted_nee.integrator import make_class

    cls = make_class()
    mi.register_integrator(NAME, lambda props: cls(props))
    _REGISTERED[variant] = cls
