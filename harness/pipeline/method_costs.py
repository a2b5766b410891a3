"""The methods' side of a plan: what a comparison costs besides its reference, measured by real
runs on this machine and used by dry runs.

A comparison of one scene x material spends its time in two places: the case's straight-path
integrals (the dipole reference and the profile ladder; cached after their first build, so a
rebuilt case is cheap) and, per method, its render plus the metrics and artefacts. Real runs
record both as seconds per pixel of the image, and each run's planned and actual wall time, in
`method_costs.json` beside the reference cache (one file per machine name). A dry run takes the
median rate of the same method (else every method), of the case step in the same state (integrals
built or cached), scaled by the image's pixels; with no run recorded yet it falls back to
PRIOR_*, measured on a 2-core CPU machine with llvmpipe (128 x 128 default scenes: 20-40 s per
case's integrals, 1-4 s per TSM method with its metrics, 1-10 s per external renderer).

The same file holds past plans against their outcomes, so a plan says how well estimates held
(`held`: the median of actual / planned over the last runs)."""
from __future__ import annotations

import json
import platform
import statistics
import time
from pathlib import Path

from harness.core import images, settings

PRIOR_CASE_S_PER_PIXEL = {"built": 30.0 / 128 ** 2, "cached": 2.0 / 128 ** 2}
PRIOR_METHOD_S_PER_PIXEL = {"tsm": 3.0 / 128 ** 2, "external": 6.0 / 128 ** 2}
KEEP = 200          # rates kept per key (the newest)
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
        images.write_atomic(p, json.dumps(d, indent=1))
    except OSError:
        pass           # a read-only cache loses the record, never the run


class Recorder:
    """Collects one run's measured rates; `save` merges them into the file."""

    def __init__(self, planned_s: float | None = None):
        self.t0 = time.perf_counter()
        self.planned_s = planned_s
        self.rates: dict[str, list[float]] = {}

    def case(self, pixels: int, seconds: float, built: bool) -> None:
        self.rates.setdefault(f"case:{'built' if built else 'cached'}", []).append(seconds / max(pixels, 1))

    def method(self, name: str, kind: str, pixels: int, seconds: float) -> None:
        r = seconds / max(pixels, 1)
        self.rates.setdefault(f"method:{name}", []).append(r)
        self.rates.setdefault(f"kind:{_kind(kind)}", []).append(r)

    def save(self, path: Path | None = None) -> None:
        d = _load(path)
        rates = d.setdefault("rates", {})
        for k, v in self.rates.items():
            rates[k] = (rates.get(k, []) + v)[-KEEP:]
        if self.planned_s:
            d["runs"] = (d.get("runs", []) + [{"planned_s": self.planned_s, "actual_s": time.perf_counter() - self.t0,
                                               "date": time.strftime("%Y-%m-%dT%H:%M:%S")}])[-KEEP_RUNS:]
        _save(d, path)


def _kind(kind: str) -> str:
    return "tsm" if str(kind).startswith("tsm") else "external"


def _rate(d: dict, keys: list[str], prior: float) -> tuple[float, str]:
    for k in keys:
        v = (d.get("rates") or {}).get(k)
        if v:
            return statistics.median(v), f"{len(v)} measured"
    return prior, "prior"


def estimate(cases, meths, integrals_cached, path: Path | None = None) -> dict:
    """Seconds the methods' side of a run would take: {"seconds", "cases", "methods", "how"}.
    `integrals_cached(scene) -> bool` says whether a case's integrals are in the cache."""
    d = _load(path)
    case_s = meth_s = 0.0
    how, priors = set(), set()
    for c in cases:
        W, H = c.scene.camera.resolution
        px = W * H
        state = "cached" if integrals_cached(c.scene) else "built"
        r, h = _rate(d, [f"case:{state}"], PRIOR_CASE_S_PER_PIXEL[state])
        case_s += r * px
        how.add(f"case step ({state}): {h}")
        for m in meths:
            r, h = _rate(d, [f"method:{m.name}", f"kind:{_kind(m.kind)}"], PRIOR_METHOD_S_PER_PIXEL[_kind(m.kind)])
            meth_s += r * px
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
