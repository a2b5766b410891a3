"""Monte Carlo accumulation in independent passes: mean, per-pixel variance of the mean, and two
independent halves (for the metrics' noise floor). Passes merge exactly (sample-weighted)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harness.reference.sidecar import checked


@dataclass
class Accumulator:
    """Sums over passes. Each pass is the mean of `n` samples per pixel, an (H, W, 3) array.

    Passes alternate between half 0 and half 1, so each half is an independent estimate.
    """

    shape: tuple
    n: np.ndarray = field(default_factory=lambda: np.zeros(2))          # samples per half
    s1: np.ndarray = None                                                # (2, H, W, 3) sum n*x
    s2: np.ndarray = None                                                # (H, W, 3) sum n*x^2
    passes: int = 0
    seeds: list = field(default_factory=list)

    def __post_init__(self):
        if self.s1 is None:
            self.s1 = np.zeros((2, *self.shape), np.float64)
        if self.s2 is None:
            self.s2 = np.zeros(self.shape, np.float64)

    def add(self, img: np.ndarray, n: int, seed: int) -> None:
        h = self.passes % 2
        x = np.asarray(img, np.float64)
        self.n[h] += n
        self.s1[h] += n * x
        self.s2 += n * x * x
        self.passes += 1
        self.seeds.append(int(seed))

    @property
    def spp(self) -> int:
        return int(self.n.sum())

    def mean(self) -> np.ndarray:
        return (self.s1.sum(0) / max(self.spp, 1)).astype(np.float32)

    def half(self, h: int) -> np.ndarray:
        return (self.s1[h] / max(self.n[h], 1)).astype(np.float32)

    def variance_of_mean(self) -> np.ndarray:
        """Per-pixel variance of the mean: sum_i n_i (x_i - mu)^2 / (k - 1) / N (k passes)."""
        if self.passes < 2:
            return np.full(self.shape, np.inf, np.float32)
        N = self.spp
        mu = self.s1.sum(0) / N
        ss = np.maximum(self.s2 - N * mu * mu, 0.0)
        return (ss / (self.passes - 1) / N).astype(np.float32)

    def relative_noise(self, mask: np.ndarray) -> float:
        """RMS standard deviation of the mean over object pixels / mean radiance there."""
        if self.passes < 2 or not mask.any():
            return float("inf")
        var = self.variance_of_mean()[mask]
        mu = self.mean()[mask]
        m = float(mu.mean())
        return float(np.sqrt(var.mean()) / m) if m > 0 else float("inf")

    def to_arrays(self) -> dict:
        return {"n": self.n, "s1": self.s1, "s2": self.s2, "passes": np.array(self.passes),
                "seeds": np.array(self.seeds, np.int64)}

    @classmethod
    def from_arrays(cls, d) -> "Accumulator":
        s1 = np.asarray(d["s1"])
        return cls(tuple(s1.shape[1:]), np.asarray(d["n"], float), s1, np.asarray(d["s2"]),
                   int(d["passes"]), [int(s) for s in np.asarray(d["seeds"])])


@dataclass
class Reference:
    """A reference image: mean, per-pixel variance of the mean, two independent halves, sidecar.

    `mean` and the halves are the passes' estimates projected onto radiance's range, max(x, 0):
    the smooth-dielectric estimator's control variates keep every pixel's expectation but let a
    pixel whose mean lies within its noise of 0 read below it at low sample counts. The projection
    never moves an estimate away from a true value >= 0; the variance and the accumulators (what a
    refinement extends) are the passes' own."""

    mean: np.ndarray          # (H, W, 3) float32 linear radiance
    variance: np.ndarray      # (H, W, 3) variance of the mean
    halves: tuple             # two independent (H, W, 3) estimates
    sidecar: dict
    # with light-path classes: {"names": the classes, "mean": (4, H, W, 3), "variance": (4, H, W, 3)
    # of the mean}; the classes add up to `mean` (to float rounding)
    paths: dict | None = None

    def __post_init__(self):
        self.sidecar = checked(self.sidecar)
        self.mean = np.maximum(self.mean, 0.0)
        self.halves = tuple(np.maximum(h, 0.0) for h in self.halves)
