"""Getting references for a scene: from the cache (user cache, then committed), else rendered.

Both references are cached by a hash of what determines them; the dipole's two halves are its
accumulator passes, so it is stored like the path tracer's.
"""
from __future__ import annotations

import numpy as np

from harness import cache
from harness import spec as spec_mod
from harness.reference import dipole, mitsuba
from harness.reference.accumulate import Accumulator
from harness.reference.mitsuba import Budget, Reference


def get_mitsuba(scene, budget: Budget | None = None, render_missing: bool = True, progress: bool = True):
    """The cached Mitsuba reference if any, refined to `budget` if given; None if absent and
    render_missing is False."""
    settings = mitsuba.choose_settings(scene)
    key = mitsuba.cache_key(scene, settings)
    hit = cache.load(key)
    if hit is not None and budget is None:
        acc = Accumulator.from_arrays(hit[0])
        return Reference(acc.mean(), acc.variance_of_mean(), (acc.half(0), acc.half(1)), hit[1])
    if not render_missing:
        return None
    if hit is not None and budget is not None and Accumulator.from_arrays(hit[0]).spp >= budget.spp:
        acc = Accumulator.from_arrays(hit[0])
        return Reference(acc.mean(), acc.variance_of_mean(), (acc.half(0), acc.half(1)), hit[1])
    if hit is not None:
        # a committed entry is refined into the user cache
        cache.store(key, hit[0], hit[1])
    return mitsuba.render(scene, budget or Budget(spp=512), progress=progress)


def get_dipole(scene, samples: int = 20000, seed: int = 0, progress: bool = True) -> Reference:
    key = cache.key_for({"renderer": "dipole", "version": dipole.RENDERER_VERSION,
                         "scene": spec_mod.content_hash(scene), "samples": samples, "seed": seed})
    hit = cache.load(key)
    if hit is not None:
        a = hit[0]
        return Reference(a["mean"], a["var"], (a["h0"], a["h1"]), hit[1])
    r = dipole.render(scene, samples, seed, progress=progress)
    cache.store(key, {"mean": r.mean, "var": r.variance, "h0": r.halves[0], "h1": r.halves[1]}, r.sidecar)
    return r


def seconds_to_noise(ref: Reference, target: float) -> float:
    """Path-tracer seconds to reach relative noise `target`, from noise ~ 1/sqrt(time)."""
    n, t = ref.sidecar.get("relative_noise", np.inf), ref.sidecar.get("seconds", np.nan)
    return float(t * (n / target) ** 2) if np.isfinite(n) and target > 0 else float("nan")
