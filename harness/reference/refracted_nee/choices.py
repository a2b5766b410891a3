"""What a reference's job chooses for the refracted-NEE integrator after its pilot passes: the
free-flight channel probabilities and the light paths per camera sample. Every choice with all
q_c > 0 and r > 0 has the same expectation, so neither is in a reference's cache key.
"""
from __future__ import annotations

import numpy as np

from harness.reference.refracted_nee import work
from harness.reference.refracted_nee.config import UNIFORM_CHANNELS

CHANNEL_PDF_FLOOR = 0.1   # no channel drawn less often than this (its own free flights keep its variance bounded)


def channel_pdf_from(channel_variance) -> tuple:
    """The free-flight channel probabilities for a medium whose image has per-channel variance
    `channel_variance` (mean over object pixels, from pilot passes at uniform q): q_c proportional
    to the channel's standard deviation (the allocation that minimises sum_c v_c / q_c, the RMS
    noise over channels when each channel's variance falls as 1/q_c), floored at CHANNEL_PDF_FLOOR.
    Ketchup's red carries nearly all the variance and is drawn 80% of the time (2.6-5.6x faster
    to equal noise than uniform q)."""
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
# time, so a reference chooses r after its pilot passes, from their variances and counted work.
LIGHT_FRACTIONS = tuple(2.0 ** -k for k in range(9))   # 1, 1/2, ..., 1/256


def light_fraction_from(var_camera: float, var_light: float, cost_camera: float, cost_light: float) -> float:
    """Light paths per camera sample, r, for an image whose camera and light-traced parts have
    variances var_camera and var_light and cost cost_camera and cost_light at r = 1 (the pilot
    passes; any unit, the same for both): the r that minimises (V_c + V_l / r) (c_c + r c_l),
    r* = sqrt(V_l c_c / (V_c c_l)), rounded to the nearest power of two in LIGHT_FRACTIONS. 1
    where either part cannot be measured."""
    vc, vl, tc, tl = (float(x) for x in (var_camera, var_light, cost_camera, cost_light))
    if not all(np.isfinite([vc, vl, tc, tl])) or vc <= 0 or tc <= 0 or tl <= 0:
        return 1.0
    r = np.sqrt(max(vl, 0.0) * tc / (vc * tl))
    if r <= 0:
        return LIGHT_FRACTIONS[-1]
    k = int(np.clip(np.round(-np.log2(r)), 0, len(LIGHT_FRACTIONS) - 1))
    return LIGHT_FRACTIONS[k]


def light_fraction_of(camera, light, work_per_pass) -> tuple[float, dict]:
    """light_fraction_from for pilot passes at r = 1: camera and light are stacks (passes, H, W, 3)
    of the two parts, work_per_pass each pass's counted work (`work.WORK_COUNTERS` with
    camera_samples and light_paths), weighed by the cost model (`work.camera_cost`,
    `work.light_cost`): never a clock, so the same passes choose the same r on any machine.
    Variances over the object's pixels, the costs' medians. Returns (r, what it was computed from,
    for the sidecar). r = 1 with fewer than two passes or no object pixel."""
    cam, lig = np.asarray(camera, np.float64), np.asarray(light, np.float64)
    mask = (cam + lig).mean(0).max(-1) > 0
    if len(cam) < 2 or not mask.any():
        return 1.0, {"rule": "1: fewer than two pilot passes or no object pixel"}
    inputs = {"var_camera": float(cam.var(0, ddof=1)[mask].mean()), "var_light": float(lig.var(0, ddof=1)[mask].mean()),
              "cost_camera_s": float(np.median([work.camera_cost(w) for w in work_per_pass])),
              "cost_light_s": float(np.median([work.light_cost(w) for w in work_per_pass])),
              "cost_model": work.COST_MODEL, "pilot_passes": int(len(cam))}
    r = light_fraction_from(inputs["var_camera"], inputs["var_light"], inputs["cost_camera_s"], inputs["cost_light_s"])
    return r, dict(inputs, rule="sqrt(var_light cost_camera / (var_camera cost_light)), nearest power of two")


def light_paths_for(spp: int, pixels: int, light_fraction: float) -> int:
    """The light paths of a pass: r x the camera samples, at least one."""
    return max(1, int(round(int(spp) * int(pixels) * float(light_fraction))))
