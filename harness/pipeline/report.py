"""The nightly accuracy report: suite -> compare -> HTML + JSON + SQLite history + gate."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import datetime as dt
import json
import platform
from pathlib import Path

from harness.core import outputs, settings
from harness.core import fileio
from harness.core.errors import HarnessError
from harness.evaluate import ranking, records, split as error_split, thresholds
from harness.evaluate.records import record_schema
from harness.physics import materials as materials_mod
from harness.physics.profiles import slab_table
from harness.pipeline import compare, history, pages, suite as suite_mod, sweep as sweep_mod
from harness.present import plots
from harness.reference.mitsuba import Budget
from harness.scene.meshes import PROJECT_ROOT

SCHEMA_PATH = Path(__file__).resolve().parents[1] / "schemas" / "report.schema.json"


def report_schema() -> dict:
    """The JSON Schema of report.json (harness/schemas/report.schema.json); its records' part
    is generated from the Record model (harness/evaluate/records.py) and a test keeps the file equal to it."""
    return json.loads(SCHEMA_PATH.read_text())


def generated_report_schema() -> dict:
    """report.schema.json as it must read: the committed top level with the records' items
    generated from `records.Record`."""
    s = report_schema()
    s["properties"]["records"]["items"] = records.record_schema()
    return s


def validate_records(records: list, what: str = "--json") -> None:
    """The records `compare --json` and `sweep --json` write, checked against the same record
    schema as report.json's (a bug, never user input, when they do not match)."""
    import jsonschema

    item = record_schema()
    for r in records:
        try:
            jsonschema.validate(json.loads(fileio.json_text(r)), item)
        except jsonschema.ValidationError as e:
            raise HarnessError(f"{what}: record {r.get('scene')}/{r.get('material')}/{r.get('variant')} does not match "
                               f"the record schema at {list(e.absolute_path)}: {e.message}") from None


def validate_report(report: dict) -> None:
    """Raise HarnessError if a report does not match its schema (a bug, never user input)."""
    import jsonschema

    try:
        jsonschema.validate(json.loads(json.dumps(report, default=str)), report_schema())
    except jsonschema.ValidationError as e:
        raise HarnessError(f"report.json does not match its schema at {list(e.absolute_path)}: {e.message}") from None


def default_out_dir(suite_name: str, now) -> Path:
    """reports/<date>-<time>-<suite>[-n]/: every run its own folder, two concurrent runs never share."""
    root = PROJECT_ROOT / "reports"
    base = f"{now:%Y-%m-%d-%H%M%S}-{suite_name}"
    for n in range(1000):
        p = root / (base if n == 0 else f"{base}-{n}")
        try:
            p.mkdir(parents=True)
            return p
        except FileExistsError:
            continue
    raise HarnessError(f"{root}: cannot find a free report folder name for {base}")


def _link_latest(out_dir: Path, suite_name: str) -> None:
    """reports/latest-<suite> -> the newest run's folder (replaced atomically; best effort)."""
    import os

    link = out_dir.parent / f"latest-{suite_name}"
    tmp = out_dir.parent / f".latest-{suite_name}.{os.getpid()}"
    try:
        if tmp.is_symlink():
            tmp.unlink()
        os.symlink(out_dir.name, tmp)
        os.replace(tmp, link)
    except OSError:
        pass


def _meta(suite, now, executor=None) -> dict:
    """What the run was: date, commit, machine, versions, the settings and budgets it used, and
    what rendered its references' passes (`executor`: inline, local processes, or a Dask
    scheduler with its workers)."""
    from harness.core.executor import InlineExecutor

    import drjit
    import mitsuba

    return {"date": now.isoformat(timespec="seconds"), "git_commit": pages._git_commit(), "machine": platform.node(),
            "versions": {"mitsuba": mitsuba.__version__, "drjit": drjit.__version__, "python": platform.python_version()},
            "settings": {**settings.snapshot(), "suite_reference_spp": suite.reference_spp,
                         "suite_reference_seconds": suite.reference_seconds,
                         "suite_dipole_samples": suite.dipole_samples},
            "executor": (executor or InlineExecutor()).describe()}


def run_sweeps(suite, out_dir: Path, budget, render_missing: bool, log) -> list[dict]:
    """The suite's [[sweeps]], each into OUT/sweeps/NAME (its own page, plots and strips); their
    records join the report's (so history, gates and the best table cover them)."""
    done = []
    for sw in suite.sweeps or []:
        key, values = sweep_mod.parse_vary(sw.vary)
        b = dataclasses.replace(budget, spp=sw.reference_spp or budget.spp)
        folder = Path(out_dir) / "sweeps" / sw.name
        log(f"sweep {sw.name}: {key} over {len(values)} values")
        res = sweep_mod.run(sw.scene, key, values, list(sw.variants or suite.variants),
                            list(sw.materials) if sw.materials else None, folder, compare.Options(
                                "mitsuba", budget=b, dipole_samples=suite.dipole_samples, render_missing=render_missing,
                                renderers=suite.renderers, log=log, base_dir=suite.base_dir))
        for r in res.records:
            r["sweep"]["name"] = sw.name
        done.append({"name": sw.name, "key": key, "values": values, "records": res.records,
                     "page": f"sweeps/{sw.name}/index.html",
                     "images": [f"sweeps/{sw.name}/{q.name}" for q in sorted(folder.glob("sweep-*.png"))]})
    return done


def suite_budget(suite, time_budget: float | None = None, seed: int = 0, force: bool = False) -> Budget:
    """A suite's reference budget (a suite object or its name): its reference_spp and
    reference_seconds; `time_budget` replaces the seconds and lifts the spp cap (the time alone
    decides); `seed` other than 0 renders independent replicas; `force` what check_request
    refuses."""
    if isinstance(suite, str):
        suite = suite_mod.load_suite(suite)
    if time_budget is not None:
        return Budget(spp=1 << 30, seconds=time_budget, seed=seed, force=force)
    return Budget(spp=suite.reference_spp, seconds=suite.reference_seconds, seed=seed, force=force)


def gate_of(base_info, regs, require_baseline: bool) -> dict:
    return {"gated": bool(base_info), "baseline_run": base_info and base_info["run_id"],
            "baseline_date": base_info and base_info["date"], "require_baseline": require_baseline,
            "status": ("regressed" if regs else "passed") if base_info else
                      ("failed: no baseline" if require_baseline else "not gated: no accepted baseline")}


@dataclass(frozen=True)
class Gating:
    """The run's history and its gate: the SQLite file (None: settings.DEFAULT_HISTORY), whether
    this run becomes the accepted baseline, which run is the baseline (None: the last accepted),
    the regression tolerance, and whether a missing baseline fails the gate."""

    history_path: Path | None = None
    accept: bool = False
    baseline_run: int | None = None
    tolerance: float = 0.01
    require_baseline: bool = False


def run(suite_name: str, out_dir: Path | None = None, gating: Gating = Gating(), render_missing: bool = True,
        progress: bool = True, log=print, executor=None, budget: Budget | None = None) -> dict:
    """load the suite -> check every output -> compare.run -> history and gate -> report.json,
    index.html."""
    history_path, accept, baseline_run = gating.history_path, gating.accept, gating.baseline_run
    tolerance, require_baseline = gating.tolerance, gating.require_baseline
    suite = suite_mod.load_suite(suite_name)
    now = dt.datetime.now()
    own_folder = out_dir is None
    out_dir = Path(out_dir) if out_dir else default_out_dir(suite.name, now)
    history_path = Path(history_path or settings.DEFAULT_HISTORY)
    img_dir = out_dir / "images"
    # every output and the baseline are checked before any work (hours, on a nightly suite)
    fileio.check_writable_dir(out_dir)
    history.connect(history_path).close()
    base = history.baseline(history_path, suite.name, run_id=baseline_run)
    base_info = history.baseline_info(history_path, suite.name, baseline_run)
    outputs.mark_folder(out_dir)   # its files are the harness's from here on (a rerun may replace them)
    budget = budget or suite_budget(suite)
    res = compare.run(suite.scenes, suite.variants, suite.materials or None, compare.Options(
        "mitsuba", img_dir, budget, suite.dipole_samples, render_missing, progress, log, executor,
        renderers=suite.renderers, base_dir=suite.base_dir, profiles=tuple(suite.profiles or ())))
    sweeps_done = run_sweeps(suite, out_dir, budget, render_missing, log)
    recs = res.records + [r for sw in sweeps_done for r in sw["records"]]
    meta = _meta(suite, now, executor)
    regs = history.regressions(recs, base, tolerance)
    sections = pages.sections_of(res, out_dir)
    run_id = _append_history(history_path, suite.name, recs, meta, accept, log)
    summary_plots = _summary_plots(img_dir, recs, history_path, suite.name, base_info)
    found = _findings(suite, recs)
    glance = pages.glance_rows(recs, found["best"], found["yardsticks"])
    split_plot = pages.split_figure(out_dir, "images", glance)
    gate = gate_of(base_info, regs, require_baseline)
    report_errors = pages.missing_artefacts(out_dir, sections, summary_plots + ([split_plot] if split_plot else []))
    for e in report_errors:
        log(f"report error: {e}")
    report = {"suite": suite.name, "run_id": run_id, **meta, "records": recs, "regressions": regs,
              "report_errors": report_errors, "baseline_present": bool(base), "tolerance": tolerance, "gate": gate,
              "regime_summary": found["regime_summary"], "slab_closed_forms": found["slab_closed_forms"],
              "failures": res.failures, "best": found["best"], "suite_gate": suite.gate or {},
              "suite_gates": suite.gates or [], "verdicts": found["verdicts"], "yardsticks": found["yardsticks"],
              "sweeps": [{k: v for k, v in sw.items() if k != "records"} for sw in sweeps_done]}
    validate_report(report)
    out_dir.mkdir(parents=True, exist_ok=True)
    fileio.write_atomic(out_dir / "report.json", fileio.json_text(report, sort_keys=False), "report-json")
    fileio.write_atomic(out_dir / "records.csv", records.csv_text(recs))
    pages.write_page(out_dir, dict(
        suite=suite.name, records=recs, regressions=regs, worst=sorted(recs, key=lambda r: -(r["flip"] or 0))[:5],
        sections=sections, summary_plots=summary_plots, has_baseline=bool(base), tolerance=tolerance,
        regime_summary=report["regime_summary"], slab_rows=report["slab_closed_forms"], gate=gate,
        failures=res.failures, report_errors=report_errors, best=report["best"], verdicts=report["verdicts"],
        yardsticks=report["yardsticks"], glance=glance, split_plot=split_plot,
        suite_gate=suite.gate or {}, suite_gates=suite.gates or [], suite_sweeps=sweeps_done,
        gl_renderer=next((r["gl_renderer"] for r in recs if r.get("method_kind", "tsm").startswith("tsm")), ""), **meta))
    if own_folder:
        _link_latest(out_dir, suite.name)
    return {"out_dir": out_dir, "report": report, "regressions": regs, "run_id": run_id, "gate": gate,
            "failures": res.failures, "verdicts": report["verdicts"]}


def _findings(suite, recs: list[dict]) -> dict:
    """What the records say together: the gate's verdicts, the regime summary, the best methods
    and the closed-form slab rows for the suite's materials and regimes."""
    verdicts = thresholds.judge_gates(recs, suite.all_gates())
    mats = sorted({r["material"] for r in recs if r["material"] in materials_mod.jensen2001()})
    regimes = sorted({r["regime"] for r in recs if r["regime"] != "rough_dielectric"})
    return {"regime_summary": pages.summarise_regimes(recs),
            "slab_closed_forms": slab_table.slab_closed_forms(mats, regimes, error_split.ladder_profiles(suite.profiles)),
            "best": ranking.best_methods(recs), "verdicts": verdicts, "yardsticks": ranking.yardstick_notes(recs)}


def _append_history(history_path: Path, suite_name: str, recs, meta, accept: bool, log) -> int | None:
    """The run's records into the history; when that fails, the report is still written."""
    try:
        return history.append_run(history_path, suite_name, recs, meta, accept=accept)
    except (history.HistoryError, OSError) as e:   # nothing computed is lost
        log(f"warning: the run was not added to the history ({e}); report.json keeps every record")
        return None


def _summary_plots(img_dir: Path, recs, history_path: Path, suite_name: str, base_info) -> list[str]:
    """FLIP by material, and the history's small multiples per metric (this suite's runs)."""
    out = []
    if recs:
        plots.error_by_material_png(img_dir / "flip_by_material.png", recs, "flip")
        out.append("images/flip_by_material.png")
    for metric in ("flip", "ssim"):
        tr = history.trend(history_path, metric, suite=suite_name)
        name = "history.png" if metric == "flip" else f"history_{metric}.png"
        if plots.history_png(img_dir / name, tr, metric, base_info and base_info["run_id"]):
            out.append(f"images/{name}")
    return out
