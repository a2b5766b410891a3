"""The one list of image metrics the harness reports: everything above metrics.py (records,
history, the regression gate, CLI choices, table titles) reads it from here. Adding a metric is
one entry here (and its function in harness.evaluate.metrics, its value in Comparison.summary()).

higher_is_worse: the direction the gate uses. tracked: appended to the history database and
gated. digits: how tables print it."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Metric:
    name: str
    title: str
    higher_is_worse: bool
    tracked: bool
    digits: int
    description: str


METRICS: dict[str, Metric] = {m.name: m for m in [
    Metric("flip", "FLIP", True, True, 4, "NVIDIA FLIP, HDR mode on linear radiance, mean over object pixels"),
    Metric("ssim", "SSIM", False, True, 4, "structural similarity (scikit-image), images divided by the "
                                          "reference's 99th percentile, mean over object pixels"),
    Metric("rmse", "RMSE", True, True, 5, "root mean square error of linear radiance, object pixels"),
    Metric("rel_rmse", "rel. RMSE", True, True, 4, "RMSE / mean reference radiance, object pixels"),
    Metric("signed", "|signed|", True, True, 4, "the largest absolute signed relative error over R, G, B: "
                                               "(sum test - sum ref) / sum ref, object pixels; brightness "
                                               "cannot game it (FLIP rewarded a +55% method)"),
]}


# The parts of the error split (harness/pipeline/compare.py, split_fields), gateable like the
# image metrics: a nightly can gate the part an implementer controls (the approximation: the method
# against the exact integral of its own profile) apart from the model's parts. Each record holds
# the value under the metric's name and its floor under noise_floor_<name>: for approx_* the same
# metric between the halves of that integral; for profile_signed and geometry_signed two standard
# errors of the part (the largest over R, G, B). Not image metrics: compare's tables and ranks
# read METRICS only.
PART_METRICS: dict[str, Metric] = {m.name: m for m in [
    Metric("approx_flip", "approx FLIP", True, True, 4, "FLIP of the method against the exact integral of its own "
                                                        "profile (the dipole for TSM variants without a profile "
                                                        "switch): what its implementation, not its model, gets wrong"),
    Metric("approx_signed", "approx |signed|", True, True, 4, "the largest absolute signed relative error over R, G, "
                                                              "B of the method against the exact integral of its own "
                                                              "profile"),
    Metric("profile_signed", "profile |signed|", True, True, 4, "the largest absolute profile part of the signed split "
                                                                "(the integral with the method's profile against the "
                                                                "integral with `exact`), over R, G, B"),
    Metric("geometry_signed", "geometry |signed|", True, True, 4, "the largest absolute geometry part of the signed "
                                                                  "split (the integral with `exact` against the path "
                                                                  "tracer), over R, G, B"),
]}
GATEABLE: dict[str, Metric] = {**METRICS, **PART_METRICS}


def tracked() -> tuple[str, ...]:
    """Names of the metrics stored in the history and gated (image metrics, then the split's
    parts), in registry order."""
    return tuple(m.name for m in GATEABLE.values() if m.tracked)


def higher_is_worse(name: str) -> bool:
    return GATEABLE[name].higher_is_worse


def noise_margin(name: str, floor) -> float:
    """How far the reference's own noise moves metric `name`: its floor (the metric between the
    reference's two halves) where higher is worse, 1 - floor for SSIM; 0 without a floor. The one
    rule for ties (best table, ranks), regressions and undecided verdicts."""
    if not isinstance(floor, (int, float)) or isinstance(floor, bool) or floor != floor:
        return 0.0
    return max(float(floor) if higher_is_worse(name) else 1.0 - float(floor), 0.0)


def titles() -> dict[str, str]:
    return {m.name: m.title for m in GATEABLE.values()}
