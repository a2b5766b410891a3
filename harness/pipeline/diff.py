"""`tsmh diff A B`: what changed between two runs, record by record, beyond their noise.

A run is a report folder (its report.json), a compare or sweep folder (its records.json), or
a run id in the history database. Per (scene, material, method) present in both, each tracked
metric's change B - A is set beside its combined floor: the two runs' noise margins
(metric_registry.noise_margin of each run's floor) added in quadrature, since the two
references' noise is independent. A change beyond the combined floor "moved" (better or worse
by the metric's direction); a change within it is noise. Records in only one run are listed.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from harness.core.errors import HarnessError
from harness.evaluate import metric_registry
from harness.pipeline import history

Key = tuple[str, str, str]   # scene, material, method


@dataclass
class Run:
    """What a run measured: {key: {metric: (value, floor)}} and where it came from."""

    label: str
    values: dict[Key, dict[str, tuple[float, float | None]]] = field(default_factory=dict)


def _from_records(label: str, records: list[dict]) -> Run:
    run = Run(label)
    for r in records:
        key = (r["scene"], r["material"], r["variant"])
        for m in metric_registry.tracked():
            v = r.get(m)
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                run.values.setdefault(key, {})[m] = (float(v), r.get(f"noise_floor_{m}"))
    return run


def load_run(spec: str, history_path: Path) -> Run:
    """A report or compare folder (or its report.json / records.json), or a history run id."""
    if spec.isdigit():
        return _from_history(int(spec), history_path)
    p = Path(spec)
    if p.is_dir():
        p = next((p / n for n in ("report.json", "records.json") if (p / n).is_file()), p / "report.json")
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise HarnessError(f"{spec}: neither a history run id nor a folder with report.json or records.json "
                           f"({p} does not exist)") from None
    except (OSError, ValueError) as e:
        raise HarnessError(f"{p}: not readable as a report ({e})") from None
    recs = data.get("records") if isinstance(data, dict) else data
    if not isinstance(recs, list):
        raise HarnessError(f"{p}: has no records list (a report.json, a compare records.json or a --json file)")
    return _from_records(str(p), recs)


def _from_history(run_id: int, path: Path) -> Run:
    con = history.connect(path, create=False)
    try:
        row = con.execute("SELECT suite, date FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None:
            raise HarnessError(f"{path}: no run {run_id} (`tsmh history --db {path} --metric all` lists them)")
        run = Run(f"run {run_id} ({row[0]}, {row[1]})")
        for scene, material, variant, metric, value, floor in con.execute(
                "SELECT scene, material, variant, metric, value, noise_floor FROM records WHERE run_id = ?", (run_id,)):
            run.values.setdefault((scene, material, variant), {})[metric] = (float(value), floor)
        return run
    finally:
        con.close()


def compare_runs(a: Run, b: Run) -> dict:
    """{rows: [{scene, material, variant, metric, a, b, change, floor, verdict}], only_a, only_b};
    verdict: "worse", "better" (beyond the combined floor) or "noise"."""
    rows = []
    for key in sorted(set(a.values) & set(b.values)):
        for m in metric_registry.tracked():
            if m not in a.values[key] or m not in b.values[key]:
                continue
            (va, fa), (vb, fb) = a.values[key][m], b.values[key][m]
            floor = math.hypot(metric_registry.noise_margin(m, fa), metric_registry.noise_margin(m, fb))
            change = vb - va
            worse = change > 0 if metric_registry.higher_is_worse(m) else change < 0
            verdict = "noise" if abs(change) <= floor else "worse" if worse else "better"
            rows.append({"scene": key[0], "material": key[1], "variant": key[2], "metric": m, "a": va, "b": vb,
                         "change": change, "floor": floor, "verdict": verdict})
    return {"a": a.label, "b": b.label, "rows": rows,
            "only_a": [list(k) for k in sorted(set(a.values) - set(b.values))],
            "only_b": [list(k) for k in sorted(set(b.values) - set(a.values))]}
