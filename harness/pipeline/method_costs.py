"""The methods' side of a plan: what a comparison costs besides its reference, measured by real
runs on this machine and used by dry runs.

A comparison of one scene x material spends its time in two places: the case's straight-path
integrals (the dipole reference and, against the path tracer, the profile ladder; cached after
their first build) and, per method, its render plus the metrics and artefacts. Real runs record
each step's (pixels, seconds) in `method_costs.<machine>.json` beside the reference cache. A dry
run models a step's cost as a + b x pixels (a: the per-frame and per-case overheads, which do not
shrink with the image; b: what grows with it), fitted to the step's own samples (the same method,
else every method of its kind; the case step in the same state and against the same reference)
where they span two image sizes or more, and as the samples' median scaled by the square root of
the pixel ratio where they have one size only (between a fixed cost and one that grows with the
image). With no sample it falls back to PRIOR_* (fixed seconds and seconds per pixel), fitted on
a 2-core CPU machine with llvmpipe (2026-12-21): a case's integrals (the five-profile ladder)
14 s at 48 x 48 and about 93 s at 128 x 128 when built, 3.2 s at 128 x 128 when cached; a TSM
method with its metrics 1.7 s at 48 x 48 and 4.2 s at 128 x 128; an external renderer 4.5 s.

The same file holds past plans against their outcomes, so a plan says how well estimates held
(`held`: the median of actual / planned over the last runs)."""
from __future__ import annotations

import json
import math
import platform
import statistics
import time
from pathlib import Path

from harness.core import settings
from harness.core import fileio

# priors as (fixed seconds, seconds per pixel): a step that has never run on this machine
PRIOR_CASE_S = {"built": (1.0, 92.0 / 128 ** 2), "cached": (1.5, 1.75 / 128 ** 2)}
PRIOR_METHOD_S = {"tsm": (1.35, 2.85 / 128 ** 2), "external": (2.0, 2.5 / 128 ** 2)}
KEEP = 200          # samples kept per key (the newest)
KEEP_RUNS = 20


def costs_path() -> Path:
    return settings.cache_root() / f"method_costs.{platform.node() or 'machine'}.json"


def _load(path: Path | None = None) -> dict:
    p = path or costs_path()
    try:
        d = json.loads(p.read_text())
        return d if isinstance(d, dict) else {}
    except (OSError, ValueError):
        return {}      # none yet, or unreadable: the priors stand in (a plan is an estimate)


def _save(d: dict, path: Path | None = None) -> None:
    p = path or costs_path()
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fileio.write_atomic(p, json.dumps(d, indent=1))
    except OSError:
        pass           # a read-only cache loses the record, never the run


class Recorder:
    """Collects one run's measured steps; `save` merges them into the file."""

    def __init__(self, planned_s: float | None = None):
        self.t0 = time.perf_counter()
        self.planned_s = planned_s
        self.samples: dict[str, list[list[float]]] = {}

    def case(self, pixels: int, seconds: float, built: bool, reference: str = "mitsuba") -> None:
        """A case's step before its methods: against the path tracer it integrates the whole
        profile ladder, against the dipole only the dipole (so the two are kept apart)."""
        self.samples.setdefault(_case_key("built" if built else "cached", reference), []).append([pixels, seconds])

    def method(self, name: str, kind: str, pixels: int, seconds: float) -> None:
        for key in (f"method:{name}", f"kind:{_kind(kind)}"):
            self.samples.setdefault(key, []).append([pixels, seconds])

    def save(self, path: Path | None = None) -> None:
        d = _load(path)
        have = d.setdefault("samples", {})
        for k, v in self.samples.items():
            have[k] = (have.get(k, []) + v)[-KEEP:]
        if self.planned_s:
            d["runs"] = (d.get("runs", []) + [{"planned_s": self.planned_s, "actual_s": time.perf_counter() - self.t0,
                                               "date": time.strftime("%Y-%m-%dT%H:%M:%S")}])[-KEEP_RUNS:]
        _save(d, path)


def _case_key(state: str, reference: str) -> str:
    return f"case:{state}" + ("" if reference == "mitsuba" else f":{reference}")


def _kind(kind: str) -> str:
    return "tsm" if str(kind).startswith("tsm") else "external"


def seconds_at(samples: list, pixels: int) -> float:
    """A step's seconds at `pixels` from its (pixels, seconds) samples (see the module docstring)."""
    groups: dict = {}
    for px, sec in samples:
        groups.setdefault(int(px), []).append(float(sec))
    pts = sorted((px, statistics.median(v)) for px, v in groups.items())
    if len(pts) == 1:
        px0, s0 = pts[0]
        return s0 * math.sqrt(pixels / max(px0, 1))
    import numpy as np
    from scipy.optimize import nnls

    A = np.array([[1.0, px] for px, _ in pts])
    (a, b), _ = nnls(A, np.array([sec for _, sec in pts]))
    return float(a + b * pixels)


def _step(d: dict, keys: list[str], pixels: int, prior: tuple[float, float]) -> tuple[float, str]:
    for k in keys:
        v = (d.get("samples") or {}).get(k)
        if v:
            return seconds_at(v, pixels), f"{len(v)} measured"
    return prior[0] + prior[1] * pixels, "prior"


def estimate(cases, meths, integrals_cached, path: Path | None = None, reference: str = "mitsuba") -> dict:
    """Seconds the methods' side of a run would take: {"seconds", "cases", "methods", "how"}.
    `integrals_cached(scene) -> bool` says whether a case's integrals are in the cache."""
    d = _load(path)
    case_s = meth_s = 0.0
    how, priors = set(), set()
    for c in cases:
        W, H = c.scene.camera.resolution
        px = W * H
        state = "cached" if integrals_cached(c.scene) else "built"
        sec, h = _step(d, [_case_key(state, reference)], px, PRIOR_CASE_S[state])
        case_s += sec
        how.add(f"case step ({state}): {h}")
        for m in meths:
            sec, h = _step(d, [f"method:{m.name}", f"kind:{_kind(m.kind)}"], px, PRIOR_METHOD_S[_kind(m.kind)])
            meth_s += sec
            if h == "prior":
                priors.add(m.name)
    how.add("methods: " + ("measured" if not priors else "prior" if len(priors) == len(meths) else
                           f"measured but {', '.join(sorted(priors))} (prior)"))
    return {"seconds": case_s + meth_s, "cases": case_s, "methods": meth_s, "how": sorted(how)}


def held(path: Path | None = None) -> dict | None:
    """How past plans held: the median of actual / planned wall time over the recorded runs."""
    runs = [r for r in _load(path).get("runs", []) if r.get("planned_s") and r.get("actual_s")]
    if not runs:
        return None
    ratios = [r["actual_s"] / r["planned_s"] for r in runs]
    return {"runs": len(runs), "median_ratio": statistics.median(ratios), "min": min(ratios), "max": max(ratios)}
