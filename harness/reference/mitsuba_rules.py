"""The per-scene rules of the path-traced reference: which Mitsuba variant, integrator, boundary
and Russian-roulette depth a scene needs (model only what the scene requires). The
choice and its reason (`why`) go into every sidecar."""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from harness.core import settings
from harness.reference import refracted_nee


@dataclass(frozen=True)
class MitsubaSettings:
    variant: str
    integrator: str
    max_depth: int
    rr_depth: int
    sample_emitters: bool
    boundary: str
    rfilter: str = "box"
    why: str = ""
    # refracted NEE on a chromatic medium: the free-flight channel probabilities, "auto" (chosen
    # from the first PILOT_PASSES passes, refracted_nee.channel_pdf_from) or "uniform". Either is
    # unbiased, so it is not part of the cache key.
    channel_pdf: str = "auto"
    # refracted NEE: also tally the image by light-path class (refracted_nee.PATH_CLASSES). The
    # same paths and random numbers, so it is not part of the cache key either.
    path_classes: bool = False


def with_path_classes(scene, settings: MitsubaSettings) -> MitsubaSettings:
    """The settings of a reference that also tallies its light-path classes: the refracted-NEE
    integrator, which tallies them, wherever the boundary lets it render the scene (a smooth
    dielectric, and the index-matched boundary at eta = 1, where it equals stock Mitsuba; that
    reference has a key of its own). A rough dielectric has no such reference: HarnessError."""
    from dataclasses import replace

    from harness.core.errors import HarnessError

    if scene.boundary.kind == "rough_dielectric":
        raise HarnessError(f"{scene.name}: light-path classes need a smooth dielectric or an index-matched boundary "
                           "(the rough dielectric is rendered by stock Mitsuba, which does not tally them)")
    if settings.integrator == refracted_nee.NAME:
        return replace(settings, path_classes=True)
    why = (settings.why + "; light-path classes asked for -> refracted next-event estimation at eta = 1 "
           f"({refracted_nee.NAME}, which tallies them; a reference of its own)")
    return replace(settings, variant=choose_mitsuba_variant(needs_jit=True), integrator=refracted_nee.NAME,
                   sample_emitters=False, why=why, path_classes=True)


def gpu_present() -> bool:
    return os.path.exists("/dev/nvidia0") or settings.force_cuda()


def choose_mitsuba_variant(needs_jit: bool = False) -> str:
    """cuda_ad_rgb on a GPU; otherwise scalar_rgb (llvm_ad_rgb measured no faster on 2 cores
    and needs LLVM 19), or llvm_ad_rgb when the integrator is a Python one (refracted NEE needs
    a JIT variant). Override with TSMH_MITSUBA_VARIANT."""
    env = settings.mitsuba_variant_override()
    if env and not (needs_jit and env.startswith("scalar")):
        return env
    if gpu_present():
        return "cuda_ad_rgb"
    return "llvm_ad_rgb" if needs_jit else "scalar_rgb"


def is_grey(m) -> bool:
    """One medium for all three channels (no spectral MIS, no channel probabilities to choose)."""
    return len(set(m.sigma_s_prime_per_mm)) == 1 and len(set(m.sigma_a_per_mm)) == 1


def rr_depth(scene) -> int:
    """Depth at which Russian roulette starts: 10 x the typical number of scattering events of a
    path, the smaller of those before escape ((sigma_t' L)^2 for an object of size L) and before
    absorption (1 / (1 - albedo')), clamped to [256, 10^6]. Roulette earlier than that makes the
    weights of high-albedo media heavy-tailed, so finite sample counts read low."""
    m = scene.medium
    st = float(np.max(np.add(m.sigma_s_prime_per_mm, m.sigma_a_per_mm)))
    size = scene.object.size_mm
    L = float(max(size) if isinstance(size, tuple) else size)
    alb = float(np.max(np.asarray(m.sigma_s_prime_per_mm) / np.add(m.sigma_s_prime_per_mm, m.sigma_a_per_mm)))
    escape = (st * L) ** 2
    absorb = 1.0 / (1.0 - alb) if alb < 1.0 else float("inf")
    return int(min(max(10.0 * min(escape, absorb), 256.0), 1e6))


def choose_settings(scene) -> MitsubaSettings:
    """Rules (the measurements behind them are in BENCHMARKS.md):
    - chromatic medium -> volpathmis (spectral MIS; plain volpath did not converge on Ketchup's red
      channel); grey medium -> volpath (no spectral MIS needed);
    - index_matched -> `null` boundary with the medium's emitter sampling on (NEE through a null
      interface succeeds); rough_dielectric -> `roughdielectric`, emitter sampling off (a delta
      light cannot be reached through the interface by NEE inside the medium; Mitsuba's docs advise
      it off for dielectric-bounded media, measured about twice as fast);
    - unbounded depth; Russian roulette only from `rr_depth(scene)` on, well past the path lengths
      the medium makes typical (measured: with roulette from depth 256 an albedo-0.999 half-space
      rendered 2.7% dark at 4k spp, heavy-tailed weights; without it, +0.4% within noise).
    """
    m = scene.medium
    grey = is_grey(m)
    rr = rr_depth(scene)
    if scene.boundary.kind == "smooth_dielectric":
        why = (f"smooth dielectric (eta {scene.eta_effective:g}) under a parallel light -> refracted "
               f"next-event estimation ({refracted_nee.NAME}, a Python integrator on a JIT variant: no "
               "stock integrator reaches the paths through a delta light and a delta interface); "
               f"{'grey medium, one channel' if grey else 'chromatic medium -> spectral MIS over channels'}; "
               f"no emitter sampling of the medium (it cannot succeed through the interface); "
               f"Russian roulette from depth {rr}")
        return MitsubaSettings(choose_mitsuba_variant(needs_jit=True), refracted_nee.NAME, -1, rr, False,
                               f"dielectric(eta={scene.eta_effective:g})", "box", why)
    integrator = "volpath" if grey else "volpathmis"
    matched = scene.boundary.kind == "index_matched"
    why = (f"{'grey' if grey else 'chromatic'} medium -> {integrator}; "
           f"{'index-matched -> null boundary, emitter sampling on' if matched else 'rough dielectric boundary -> emitter sampling off'}")
    why += f"; Russian roulette from depth {rr}"
    return MitsubaSettings(choose_mitsuba_variant(), integrator, -1, rr, matched,
                           "null" if matched else f"roughdielectric(alpha={scene.boundary.roughness})",
                           "box", why)
