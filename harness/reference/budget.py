"""A reference's budget (when to stop: samples, seconds or a target noise) and the refusal of
a request no machine here would finish before any work starts."""
from __future__ import annotations

from dataclasses import dataclass

from harness.core import settings
from harness.core.errors import HarnessError


MIN_PASSES = 8   # a budget's passes at least, where its pass size is chosen by the image's size


@dataclass(frozen=True)
class Budget:
    """When to stop: whichever of spp, seconds or target relative noise comes first."""

    spp: int = settings.REFERENCE_SPP
    seconds: float | None = None
    target_noise: float | None = None
    spp_per_pass: int | None = None     # None: by the image's size (settings.spp_per_pass_for)
    seed: int = 0                       # a replica's seed: other than 0, independent passes under its own key
    force: bool = False                 # render even what check_request estimates beyond a day here

    def pass_spp(self, pixels: int) -> int:
        """Samples per pixel of a pass: spp_per_pass, or by the image's size with at least
        MIN_PASSES passes in the spp budget (the per-pixel variance needs passes)."""
        if self.spp_per_pass:
            return int(self.spp_per_pass)
        return max(1, min(settings.spp_per_pass_for(pixels), self.spp // MIN_PASSES))


# Requests no machine here finishes are refused before any work (`check_request`; --force runs
# them). The rate is the committed references' on 2 cores (8e4-1.3e5 samples per second for the
# smooth-dielectric integrator, the bunny's and the Marble sphere's sidecars); a GPU is faster,
# which is what --force is for.
SAMPLES_PER_SECOND_GUESS = 1e5
MAX_GUESSED_SECONDS = 24 * 3600.0
MIN_TARGET_NOISE = 2e-3     # 1e-3 needs 400x a 2% reference's samples: hours to days already


def check_request(scene, budget: Budget, force: bool = False) -> None:
    """Refuse (HarnessError, exit 2) a budget that would run for days with nothing to stop it: no
    seconds budget and either more samples than MAX_GUESSED_SECONDS at SAMPLES_PER_SECOND_GUESS,
    or a target noise below MIN_TARGET_NOISE. The message gives the estimate and the fix."""
    if force or budget.seconds is not None:
        return
    w, h = scene.camera.resolution
    if budget.target_noise is not None and budget.target_noise < MIN_TARGET_NOISE:
        factor = (0.02 / budget.target_noise) ** 2
        raise HarnessError(f"--target-noise {budget.target_noise:g}: noise falls as 1/sqrt(samples), so this needs "
                           f"about {factor:,.0f}x the samples of a 2% reference (which take minutes to an hour on 2 "
                           f"cores): give --time-budget SECONDS to stop it, a target >= {MIN_TARGET_NOISE:g}, or "
                           "--force to run it anyway")
    if budget.target_noise is None:
        samples = float(budget.spp) * w * h
        secs = samples / SAMPLES_PER_SECOND_GUESS
        if secs > MAX_GUESSED_SECONDS:
            raise HarnessError(f"{scene.source_file}: a reference of {budget.spp:,} spp at {w} x {h} (camera.resolution): "
                               f"{samples:.3g} samples, about {secs / 86400:.1f} days at {SAMPLES_PER_SECOND_GUESS:.0e} "
                               "samples per second (the committed references' rate on 2 cores): lower --spp or the "
                               "resolution, give a seconds budget (render --time-budget, a suite's reference_seconds) "
                               "to stop it, or --force to run it anyway (e.g. on a GPU)")


def estimate_seconds(rate: dict, budget: Budget, have_spp: int = 0) -> float:
    """Seconds to take a reference from `have_spp` to the budget's spp (capped by its seconds),
    from a probe's rates."""
    need = max(budget.spp - have_spp, 0)
    w, h = rate.get("resolution", (64, 64))
    passes = -(-need // max(budget.pass_spp(int(w) * int(h)), 1))
    t = passes * rate["pass_s"] + need * rate["spp_s"]
    return min(t, budget.seconds) if budget.seconds else t
