"""Whether a Mitsuba sampler's draws stay independent across the iterations of a Dr.Jit symbolic
loop (the integrator's loops draw the same dimensions in every iteration). Needs the variant set.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


def loop_draw_correlation(sampler: str, spp: int = 16, lanes: int = 16_000) -> dict:
    """The correlation of one lane's next_1d() draws in consecutive iterations of a Python
    symbolic loop (the kernel's loops draw the same dimensions in every iteration), with its
    standard error 1 / sqrt(lanes): a sampler whose draws correlate across iterations breaks the
    estimator's assumption that a path's random numbers are independent."""
    @dr.syntax
    def draws(s):
        i = mi.UInt32(0)
        a, b = mi.Float(0.0), mi.Float(0.0)
        active = mi.Bool(True)
        while active:
            u = s.next_1d(active)
            a = dr.select(i == 0, u, a)
            b = dr.select(i == 1, u, b)
            i += 1
            active &= i < 2
        return a, b

    smp = mi.load_dict({"type": sampler, "sample_count": spp})
    smp.seed(1, spp * (lanes // spp))
    a, b = (np.asarray(x, np.float64) for x in draws(smp))
    return {"corr": float(np.corrcoef(a, b)[0, 1]), "stderr": float(1.0 / np.sqrt(len(a)))}
