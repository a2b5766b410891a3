"""idiff-style pass / warn / fail thresholds over comparison records (`tsmh compare --fail X
--warn Y --metric M`), and a JUnit XML view of them for CI systems.

A record fails when its metric is worse than `fail` (above it for metrics where higher is worse,
below it for SSIM), warns when worse than `warn`, and passes otherwise. The reference's noise floor
is printed beside every value so that a threshold below it is visibly meaningless."""
from __future__ import annotations

from pathlib import Path

from harness import metric_registry


def verdict(value, metric: str, fail: float | None, warn: float | None) -> str:
    if value is None:
        return "FAIL"      # a metric that could not be computed is not a pass
    worse = (lambda v, t: v > t) if metric_registry.higher_is_worse(metric) else (lambda v, t: v < t)
    if fail is not None and worse(value, fail):
        return "FAIL"
    if warn is not None and worse(value, warn):
        return "WARN"
    return "PASS"


def judge(records: list[dict], metric: str, fail: float | None, warn: float | None) -> list[dict]:
    """One row per record: verdict, value, floor and a one-line summary."""
    rows = []
    for r in records:
        v = r.get(metric)
        floor = r.get(f"noise_floor_{metric}")
        verd = verdict(v, metric, fail, warn)
        name = f"{r['scene']}/{r['material']}/{r['variant']}"
        line = (f"{verd} {name} {metric}={v:.4f}" if v is not None else f"{verd} {name} {metric}=n/a")
        line += (f" (noise floor {floor:.4f})" if isinstance(floor, (int, float)) else "")
        line += f" vs {r.get('reference')} ({r.get('regime')}, {r.get('reference_spp')} spp)"
        rows.append({"name": name, "verdict": verd, "value": v, "floor": floor, "line": line})
    return rows


def write_junit(path: Path, rows: list[dict], metric: str, fail, warn) -> None:
    """JUnit XML: one testcase per record; FAIL is a <failure>, WARN a <system-out> note."""
    import xml.etree.ElementTree as ET

    from harness.report import _write_atomic

    suite = ET.Element("testsuite", name="tsm-harness compare", tests=str(len(rows)),
                       failures=str(sum(r["verdict"] == "FAIL" for r in rows)))
    for r in rows:
        case = ET.SubElement(suite, "testcase", classname="tsmh.compare", name=r["name"])
        if r["verdict"] == "FAIL":
            f = ET.SubElement(case, "failure", message=f"{metric} beyond --fail {fail}")
            f.text = r["line"]
        elif r["verdict"] == "WARN":
            ET.SubElement(case, "system-out").text = f"WARN: {r['line']} (beyond --warn {warn})"
    ET.indent(suite)
    _write_atomic(Path(path), ET.tostring(suite, encoding="unicode"))
