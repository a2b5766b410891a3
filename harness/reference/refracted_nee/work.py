"""Counted work: what a pass's kernels did, counted by the kernels themselves (a mixin of the
integrator), and the cost model that turns the counts into the cost a reference's job weighs.

A choice that changes an image (the light paths per camera sample) must not read a clock: two
machines, or one machine under two loads, would choose differently from the same passes. The
kernels count their work instead (integers, so the sums do not depend on the order the lanes
add them in), and `cost_of` weighs the counts with fixed coefficients: the same seeds give the
same counts, hence the same costs and the same choices, on any machine and any executor.

Counters (per pass, each an exact 64-bit integer sum over the lanes):

| counter | counted where | what one unit is |
|---|---|---|
| camera_vertices | camera walk (Mitsuba's loop or regeneration) | one vertex of a camera path: a ray cast, a free flight and, inside, the beams and the walk's terms |
| beam_candidates | the tabled beams' lookups at camera vertices | one candidate entry of a beam-grid cell tested (its prism, and its chain's ray casts where the object is not convex) |
| camera_walk_steps | the light walk of the camera part (one per camera sample) | one event of a light subpath (a ray cast, a flight or a surface event) |
| light_walk_steps | the light walk of the light-traced part | the same, for the light tracer's own paths |
| camera_tests | the light tracer's connections to the pinhole | one candidate plane or face tested (a Snell bisection, a camera ray, a shadow ray) |
| camera_casts_skipped | camera walk | one camera vertex whose flight needed no ray cast (shorter than its clearance); not weighed by the cost model: a skipped cast is part of the vertex's cost, which is fitted as it stands |

The coefficients (COST_PER_UNIT_S) are seconds per unit on the machine that calibrated them
(`tsmh bench --measure cost-model` refits them and prints the fit's residuals); they only need to
rank the two parts' costs to within a factor of about 1.4, since the choice they feed is rounded
to a power of two.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

COST_MODEL = "counted-work-1"   # names the coefficients below; recorded beside every choice they feed
WORK_COUNTERS = ("camera_vertices", "beam_candidates", "camera_walk_steps", "light_walk_steps", "camera_tests",
                 "camera_casts_skipped")

# seconds per unit: fitted on a 2-core x86-64 machine (llvm_ad_rgb, Mitsuba 3.9.1) over the
# sphere, torus, u_block and a tessellated mesh in Skin1, Marble and Ketchup (see BENCHMARKS.md,
# "The cost model"). Also per camera sample and per light path (the lanes' fixed cost).
COST_PER_UNIT_S = {
    "camera_samples": 9.0e-8,
    "camera_vertices": 2.4e-7,
    "beam_candidates": 9.0e-8,
    "camera_walk_steps": 0.0,
    "light_paths": 3.2e-7,
    "light_walk_steps": 0.0,
    "camera_tests": 6.5e-7,
}
CAMERA_UNITS = ("camera_samples", "camera_vertices", "beam_candidates", "camera_walk_steps")
LIGHT_UNITS = ("light_paths", "light_walk_steps", "camera_tests")


def cost_of(counts: dict, units=None) -> float:
    """The modelled cost (seconds on the calibration machine) of the counted work `counts` (a
    dict of WORK_COUNTERS plus camera_samples and light_paths), over `units` (all when None)."""
    names = tuple(COST_PER_UNIT_S) if units is None else tuple(units)
    return float(sum(COST_PER_UNIT_S[k] * float(counts.get(k, 0)) for k in names))


def camera_cost(counts: dict) -> float:
    return cost_of(counts, CAMERA_UNITS)


def light_cost(counts: dict) -> float:
    return cost_of(counts, LIGHT_UNITS)


class WorkCounter:
    """The integrator's counters: reset before a pass, read after it (`work_counts`). One array
    per counter, each evaluated when reset: a symbolic loop may scatter into an array only if
    nothing earlier in the same kernel left it dirty."""

    def reset_work(self) -> None:
        self._work = {k: dr.zeros(mi.UInt64, 1) for k in WORK_COUNTERS}
        dr.eval(*self._work.values())

    def _count(self, name: str, per_lane, active) -> None:
        """Add each active lane's `per_lane` units to counter `name` (an integer sum: the total is
        the same whatever order the lanes are added in)."""
        if getattr(self, "_work", None) is None:
            self.reset_work()
        dr.scatter_reduce(dr.ReduceOp.Add, self._work[name], mi.UInt64(per_lane), 0, mi.Bool(active))

    def work_counts(self) -> dict:
        """The counters since the last reset_work, as Python ints."""
        if getattr(self, "_work", None) is None:
            return {k: 0 for k in WORK_COUNTERS}
        dr.eval(*self._work.values())
        return {k: int(np.asarray(v)[0]) for k, v in self._work.items()}
