"""Pass / warn / fail / undecided verdicts over comparison records (`tsmh compare --fail
flip=0.3,signed=0.25 --warn ...`), and a JUnit XML view of them for CI systems.

A gate is a set of thresholds, one per metric (harness.evaluate.metric_registry; `signed` is the largest
absolute signed relative error over the channels, the one metric brightness cannot game: FLIP
scored a +55% method PASS and `paper` at -33% WARN). A record fails when any gated metric is
worse than its `fail` threshold, warns when worse than `warn`, and passes otherwise, except:

- UNDECIDED when the reference cannot decide: the metric's noise floor (the same metric between
  the reference's two independent halves) is at least the threshold, or the value lies within
  the floor of the threshold. A noisy reference never lets a record pass (against a 17% bunny
  reference the FLIP floor was 0.12 and a halved radiance "passed").
- a metric that could not be computed is not a pass (FAIL).

A bare number (`--fail 0.3`) gates `--metric` at that number and `signed` at DEFAULT_SIGNED, so
the default gate always includes the signed error; write `signed=off` to leave it out.

The parts of the error split gate like any metric (metric_registry.PART_METRICS: approx_flip,
approx_signed, profile_signed, geometry_signed), each against its own floor: `--fail
approx_signed=0.1,signed=off` fails an implementation that drifted from its own model while the
model's error (which the implementer does not control) is reported, not gated."""
from __future__ import annotations

import math
from pathlib import Path

from harness.core import fileio
from harness.core.errors import HarnessError
from harness.evaluate import metric_registry

DEFAULT_SIGNED = 0.25
ORDER = {"PASS": 0, "WARN": 1, "UNDECIDED": 2, "FAIL": 3}


def parse_gate(text: str | None, metric: str, option: str = "--fail") -> dict | None:
    """`0.3` or `flip=0.3,signed=0.25,rel_rmse=off` -> {metric: threshold or None (off)}."""
    if text is None:
        return None
    text = str(text).strip()
    out: dict = {}
    try:
        if "=" not in text:
            out = {metric: float(text)}
            out.setdefault("signed", DEFAULT_SIGNED)
        else:
            for part in text.split(","):
                k, _, v = part.partition("=")
                k, v = k.strip(), v.strip()
                if k not in metric_registry.GATEABLE:
                    raise HarnessError(f"{option} {text!r}: unknown metric {k!r}; known: "
                                       f"{', '.join(metric_registry.GATEABLE)}")
                out[k] = None if v == "off" else float(v)
    except ValueError:
        raise HarnessError(f"{option} {text!r}: give a number, or metric=number pairs separated by commas "
                           "(e.g. flip=0.3,signed=0.25; `off` leaves a metric out)") from None
    for k, v in out.items():
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise HarnessError(f"{option} {text!r}: {k}={v} must be a finite number >= 0")
    return out


def check_order(fail: dict | None, warn: dict | None) -> None:
    """A warn threshold must be looser than its fail threshold (inverted thresholds exit 2)."""
    for k in set(fail or {}) & set(warn or {}):
        f, w = fail[k], warn[k]
        if f is None or w is None:
            continue
        hi = metric_registry.higher_is_worse(k)
        if (hi and w > f) or (not hi and w < f):
            raise HarnessError(f"--warn {k}={w} is beyond --fail {k}={f}: a warning must come before a failure")


def _worse(metric):
    return (lambda v, t: v > t) if metric_registry.higher_is_worse(metric) else (lambda v, t: v < t)


def verdict_one(value, floor, metric: str, fail: float | None, warn: float | None) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "FAIL"      # a metric that could not be computed is not a pass
    worse, hi = _worse(metric), metric_registry.higher_is_worse(metric)
    has_floor = isinstance(floor, (int, float)) and not isinstance(floor, bool) and math.isfinite(floor)
    margin = metric_registry.noise_margin(metric, floor)
    for t, name in ((fail, "FAIL"), (warn, "WARN")):
        if t is None:
            continue
        if has_floor:
            # the reference cannot tell: a perfect method would score its floor, which reaches
            # the threshold, or the value lies within the floor's margin of the threshold
            if (floor >= t if hi else floor <= t) or abs(value - t) <= margin:
                return "UNDECIDED"
        if worse(value, t):
            return name
    return "PASS"


def judge(records: list[dict], metric: str | dict, fail, warn=None) -> list[dict]:
    """One row per record: its verdict (the worst over the gated metrics), each metric's value
    and floor, and a one-line summary that always shows FLIP and the signed error."""
    if not isinstance(fail, dict) and not isinstance(warn, dict):   # the single-metric form
        fail = None if fail is None else {metric: fail}
        warn = None if warn is None else {metric: warn}
    fail, warn = fail or {}, warn or {}
    gated = [k for k in dict.fromkeys([*fail, *warn]) if (fail.get(k) is not None or warn.get(k) is not None)]
    rows = []
    for r in records:
        name = f"{r['scene']}/{r['material']}/{r['variant']}"
        per = {}
        for k in gated:
            v, fl = r.get(k), r.get(f"noise_floor_{k}")
            per[k] = {"value": v, "floor": fl, "verdict": verdict_one(v, fl, k, fail.get(k), warn.get(k))}
        verd = max((p["verdict"] for p in per.values()), key=ORDER.get, default="PASS")
        shown = list(dict.fromkeys(["flip", *gated, "signed"]))
        parts = []
        for k in shown:
            v, fl = r.get(k), r.get(f"noise_floor_{k}")
            txt = f"{k}={v:.4f}" if isinstance(v, (int, float)) else f"{k}=n/a"
            if isinstance(fl, (int, float)):
                txt += f" (floor {fl:.4f})"
            if k in per and per[k]["verdict"] != "PASS":
                txt += f" [{per[k]['verdict']}]"
            parts.append(txt)
        sre, se = r.get("signed_rel_error"), r.get("signed_rel_error_stderr")
        if isinstance(sre, list):
            se = se if isinstance(se, list) and len(se) == len(sre) else [None] * len(sre)
            parts.append("signed RGB " + "/".join(f"{x:+.3f}" + (f"±{e:.4f}" if isinstance(e, float) and math.isfinite(e)
                                                                 else "") for x, e in zip(sre, se)))
        line = f"{verd} {name} " + " ".join(parts)
        line += f" vs {r.get('reference')} ({r.get('regime')}, {r.get('reference_spp')} spp)"
        first = gated[0] if gated else metric if isinstance(metric, str) else "flip"
        rows.append({"name": name, "verdict": verd, "value": r.get(first), "floor": r.get(f"noise_floor_{first}"),
                     "metrics": per, "line": line})
    return rows


def write_junit(path: Path, rows: list[dict], metric, fail, warn) -> None:
    """JUnit XML: one testcase per record; FAIL and UNDECIDED are <failure>s (an undecided gate
    is not a pass), WARN a <system-out> note."""
    import xml.etree.ElementTree as ET

    bad = ("FAIL", "UNDECIDED")
    suite = ET.Element("testsuite", name="tsm-harness compare", tests=str(len(rows)),
                       failures=str(sum(r["verdict"] in bad for r in rows)))
    for r in rows:
        case = ET.SubElement(suite, "testcase", classname="tsmh.compare", name=r["name"])
        if r["verdict"] in bad:
            f = ET.SubElement(case, "failure", message=f"{r['verdict']}: gate {fail}")
            f.text = r["line"]
        elif r["verdict"] == "WARN":
            ET.SubElement(case, "system-out").text = f"WARN: {r['line']} (beyond --warn {warn})"
    ET.indent(suite)
    fileio.write_atomic(Path(path), ET.tostring(suite, encoding="unicode"))


def gate_label(gate: dict) -> str:
    """`approx_signed <= 0.3 on paper, fp32`, or `flip <= 0.6` for a gate on every method."""
    text = ", ".join(f"{k} <= {v}" for k, v in gate["fail"].items())
    return text + (f" on {', '.join(gate['methods'])}" if gate.get("methods") else "")


def judge_gates(records: list[dict], gates: list[dict]) -> list[dict]:
    """One row per record that some gate judges: each gate ({"methods": [...] or None for every
    method, "fail": {metric: threshold}, "reason"}) judges the records of its methods, and a
    record's verdict is the worst of the gates that judged it; its line names them."""
    rows: dict = {}
    for g in gates:
        scope = [r for r in records if g.get("methods") is None or r.get("variant") in g["methods"]]
        for r, row in zip(scope, judge(scope, "flip", g["fail"])):
            key = (row["name"], r.get("sweep", {}).get("index") if isinstance(r.get("sweep"), dict) else None)
            row = {k: v for k, v in row.items() if k != "metrics"}
            row["gates"] = [gate_label(g)]
            if key not in rows:
                rows[key] = row
                continue
            have = rows[key]
            have["gates"] += row["gates"]
            if ORDER[row["verdict"]] > ORDER[have["verdict"]]:
                have.update({k: row[k] for k in ("verdict", "value", "floor", "line")})
    return list(rows.values())
