"""The nightly accuracy report: suite -> compare -> HTML + JSON + SQLite history + gate."""
from __future__ import annotations

import datetime as dt
import json
import platform
import subprocess
from dataclasses import dataclass
from pathlib import Path

import jinja2
from pydantic import Field, ValidationError, field_validator

from typing import Optional

from harness import compare, history, plots, settings
from harness import spec as spec_mod
from harness.errors import HarnessError
from harness.meshes import PROJECT_ROOT
from harness.reference.mitsuba import Budget

SUITES_DIR = PROJECT_ROOT / "scenes" / "suites"
SCHEMA_PATH = Path(__file__).parent / "schemas" / "report.schema.json"


def report_schema() -> dict:
    """The JSON Schema of report.json (harness/schemas/report.schema.json); its records' part
    is generated from the Record model (harness/records.py) and a test keeps the file equal to it."""
    return json.loads(SCHEMA_PATH.read_text())


def generated_report_schema() -> dict:
    """report.schema.json as it must read: the committed top level with the records' items
    generated from `records.Record`."""
    from harness import records

    s = report_schema()
    s["properties"]["records"]["items"] = records.record_schema()
    return s


def validate_records(records: list, what: str = "--json") -> None:
    """The records `compare --json` and `sweep --json` write, checked against the same record
    schema as report.json's (a bug, never user input, when they do not match)."""
    import jsonschema

    from harness import images

    from harness.records import record_schema

    item = record_schema()
    for r in records:
        try:
            jsonschema.validate(json.loads(images.json_text(r)), item)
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


@dataclass(frozen=True)
class Suite:
    name: str
    scenes: list
    materials: list
    variants: list
    reference_spp: int
    reference_seconds: float | None
    dipole_samples: int | None
    renderers: dict = None          # name -> harness.external.ExternalRenderer ([[renderers]])
    base_dir: Path | None = None    # the suite file's folder: variant files and commands are relative to it
    gate: dict = None               # [gate]: metric -> absolute fail threshold (harness.thresholds)
    sweeps: list = None             # [[sweeps]]: SweepSpec, scene resolved against the suite's folder
    profiles: list | None = None    # the profile ladder (None: every profile)


class RendererSpec(spec_mod._Strict):
    """One `[[renderers]]` entry: an external renderer (harness/external.py, the protocol)."""

    name: str = Field(..., description="the method's name in records and the report")
    command: str = Field(..., description="command template: {scene_json} {out_exr} {out_json} {workdir} {python}; "
                                          "run in the suite file's folder")
    timeout_s: float = Field(600.0, gt=0, description="seconds per image before it is killed")


class SweepSpec(spec_mod._Strict):
    """One `[[sweeps]]` entry: a scene with one parameter varied (harness/sweep.py)."""

    name: str = Field(..., description="the sweep's name (its folder under sweeps/)")
    scene: str = Field(..., description="the scene spec, relative to the suite file")
    vary: str = Field(..., description="KEY=VALUES, as `tsmh sweep --vary` takes it")
    variants: Optional[tuple[str, ...]] = Field(None, description="methods; default: the suite's")
    materials: Optional[tuple[str, ...]] = Field(None, description="materials; default: the scene's")
    reference_spp: Optional[int] = Field(None, ge=2, description="reference budget per step; default: the suite's")


class SuiteSpec(spec_mod._Strict):
    """A suite file, validated like a scene spec: unknown keys, wrong types and unknown
    materials or variants are errors naming the file and the key."""

    description: str = ""
    scenes: tuple[str, ...] = Field(..., min_length=1, description="scene spec paths, relative to the suite file")
    materials: tuple[str, ...] = ()
    variants: tuple[str, ...] = ("paper",)
    reference_spp: int = Field(settings.REFERENCE_SPP, ge=2, description="budget of a reference that is not cached (>= 2 passes)")
    reference_seconds: Optional[float] = Field(None, gt=0)
    dipole_samples: int | None = Field(None, ge=1)   # None: the integrator picks its strategy
    profiles: tuple[str, ...] = Field((), description="diffusion profiles of the ladder (default: all of "
                                                      "harness/profiles; dipole and exact are always integrated)")
    renderers: tuple[RendererSpec, ...] = Field((), description="external renderers; each is also a method unless "
                                                                 "`variants` names them")
    sweeps: tuple[SweepSpec, ...] = Field((), description="series of one parameter (the paper's Figs. 7-9): "
                                                          "[[sweeps]] name, scene, vary, [variants, materials, "
                                                          "reference_spp]")
    gate: dict[str, float] = Field({}, description="absolute fail thresholds, metric = value (e.g. flip = 0.6, "
                                                   "signed = 0.25): a record worse than one fails the report; one the "
                                                   "reference's noise floor cannot decide is UNDECIDED, not a pass")

    @field_validator("gate")
    @classmethod
    def _known_gate_metrics(cls, v):
        import math

        from harness import metric_registry

        for k, t in v.items():
            if k not in metric_registry.METRICS:
                raise ValueError(f"unknown metric {k!r}; known: {', '.join(metric_registry.METRICS)}")
            if not (math.isfinite(t) and t >= 0):
                raise ValueError(f"{k} = {t}: a threshold is a finite number >= 0")
        return v

    @field_validator("materials")
    @classmethod
    def _known_materials(cls, v):
        from harness import materials as materials_mod

        return tuple(materials_mod.check_name(m) for m in v)


def load_suite(name_or_path: str) -> Suite:
    p = Path(name_or_path)
    if not p.suffix:
        p = SUITES_DIR / f"{name_or_path}.toml"
    if not p.is_file():
        known = ", ".join(sorted(x.stem for x in SUITES_DIR.glob("*.toml")))
        what = "is a directory" if p.is_dir() else "no such suite"
        raise HarnessError(f"{p}: {what} (known suites: {known}, or give a suite TOML file)")
    d = spec_mod.read_toml(p, "a suite")
    try:
        ss = SuiteSpec.model_validate(d)
    except ValidationError as e:
        raise spec_mod.SpecError(p, spec_mod.problems_of(
            e, unknown_key=f"unknown key; allowed: {', '.join(SuiteSpec.model_fields)}")) from None
    scenes = [str((p.parent / s).resolve()) for s in ss.scenes]
    for s in scenes:
        if not Path(s).is_file():
            raise spec_mod.SpecError(p, [("scenes", f"{s}: no such scene file")])
    from harness import external, methods

    renderers = {}
    for i, r in enumerate(ss.renderers):
        try:
            if r.name in renderers:
                raise HarnessError(f"renderer {r.name} declared twice")
            renderers[r.name] = external.ExternalRenderer(r.name, r.command, r.timeout_s, str(p.parent.resolve()),
                                                          declared_in=f"{p}: renderers[{i}]")
        except HarnessError as e:
            raise spec_mod.SpecError(p, [(f"renderers[{i}]", str(e).split(": ", 2)[-1])]) from None
    variants = list(ss.variants) + [n for n in renderers if n not in ss.variants]
    try:
        methods.resolve_all(variants, renderers, p.parent.resolve())
    except spec_mod.SpecError:
        raise
    except HarnessError as e:
        raise spec_mod.SpecError(p, [("variants", str(e))]) from None
    sweeps = []
    from harness import names, sweep as sweep_mod

    for i, sw in enumerate(ss.sweeps):
        where = f"sweeps[{i}]"
        try:
            names.check(sw.name, "name")
            sweep_mod.parse_vary(sw.vary)
        except HarnessError as e:
            raise spec_mod.SpecError(p, [(where, str(e))]) from None
        sp = (p.parent / sw.scene).resolve()
        if not sp.is_file():
            raise spec_mod.SpecError(p, [(f"{where}.scene", f"{sp}: no such scene file")])
        sweeps.append(sw.model_copy(update={"scene": str(sp)}))
    from harness import profiles as prof

    try:
        ladder = prof.parse_models(",".join(ss.profiles)) if ss.profiles else None
    except ValueError as e:
        raise spec_mod.SpecError(p, [("profiles", str(e))]) from None
    return Suite(p.stem, scenes, list(ss.materials), variants, ss.reference_spp,
                 ss.reference_seconds, ss.dipole_samples, renderers, p.parent.resolve(), dict(ss.gate), sweeps, ladder)


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=PROJECT_ROOT, capture_output=True,
                              text=True, timeout=5).stdout.strip() or None
    except Exception:
        return None


def _fmt(v, digits=4):
    return f"{v:.{digits}f}" if isinstance(v, (int, float)) else "–"


def _pct(v):
    return f"{100 * v:.2f}%" if isinstance(v, (int, float)) else "–"


def _write_atomic(path: Path, text: str, fault: str | None = None) -> None:
    """Write a whole file or nothing (harness.images.write_atomic)."""
    from harness import images

    images.write_atomic(path, text, fault)


def summarise_regimes(recs: list[dict]) -> list[dict]:
    """Per boundary regime: how many comparisons, mean FLIP against the reference, mean FLIP of
    each part of the error (approximation: TSM vs the integral with its profile; profile: that
    integral vs the exact profile's; geometry: the exact profile's integral vs the path tracer;
    model = profile + geometry), and how often each part dominates."""
    out = []
    for regime in sorted({r["regime"] for r in recs}):
        rs = [r for r in recs if r["regime"] == regime]

        def mean(key):
            v = [r[key] for r in rs if isinstance(r.get(key), (int, float))]
            return float(sum(v) / len(v)) if v else None

        out.append({"regime": regime, "comparisons": len(rs), "flip": mean("flip"),
                    "approx_error_flip": mean("approx_error_flip"), "model_error_flip": mean("model_error_flip"),
                    "profile_error_flip": mean("profile_error_flip"), "geometry_error_flip": mean("geometry_error_flip"),
                    "approximation_dominates": sum(1 for r in rs if r.get("dominant") == "approximation"),
                    "profile_dominates": sum(1 for r in rs if r.get("dominant") == "profile"),
                    "geometry_dominates": sum(1 for r in rs if r.get("dominant") == "geometry"),
                    "model_dominates": sum(1 for r in rs if r.get("dominant") in ("profile", "geometry"))})
    return out


def missing_artefacts(out_dir: Path, sections: list, summary_plots: list) -> list[str]:
    """Every file the page refers to that is not there (shown as a labelled placeholder on
    the page and counted in report.json `report_errors`)."""
    refs = list(summary_plots)
    for sec in sections:
        refs += sec["images"] + [f for _, f in sec["files"]] + ([sec["viewer_js"]] if sec["viewer_js"] else [])
    return [f"missing artefact: {r}" for r in refs if not (out_dir / r).is_file()]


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


def _meta(suite, now) -> dict:
    """What the run was: date, commit, machine, versions, and the settings and budgets it used."""
    import drjit
    import mitsuba

    return {"date": now.isoformat(timespec="seconds"), "git_commit": _git_commit(), "machine": platform.node(),
            "versions": {"mitsuba": mitsuba.__version__, "drjit": drjit.__version__, "python": platform.python_version()},
            "settings": {**settings.snapshot(), "suite_reference_spp": suite.reference_spp,
                         "suite_reference_seconds": suite.reference_seconds,
                         "suite_dipole_samples": suite.dipole_samples}}


def sections_of(res, out_dir: Path) -> list[dict]:
    """One page section per (scene, material) with records: its images, files, viewer data and
    the reference it was measured against."""
    sections = []
    for (scene, mat), arts in res.artifacts.items():
        srec = [r for r in res.records if r["scene"] == scene and r["material"] == mat]
        if not srec:   # every method failed here (report.json `failures` says why)
            continue
        rel = lambda p: str(Path(p).relative_to(out_dir))  # noqa: E731
        s0 = srec[0]
        sections.append({
            "scene": scene, "material": mat, "records": srec, "key": f"{scene}-{mat}",
            "images": [rel(p) for k, p in arts.items() if k.startswith("strip:") or k in ("pareto", "equal_error", "profiles")],
            "ladder": s0.get("profile_ladder") or [],
            "files": [(k.removeprefix("exr:"), rel(p)) for k, p in arts.items() if k.startswith("exr:")],
            "viewer_js": rel(arts["viewer"]) if "viewer" in arts else None,
            "reference": s0["reference"], "spp": s0["reference_spp"], "noise": s0["reference_noise"],
            "seconds": s0["reference_seconds"], "flagged": s0["flagged_fraction"],
            "regime": s0["regime"], "eta": s0["eta"], "integrator": s0.get("reference_integrator"),
            "omitted": s0.get("reference_omitted_source"), "validity": s0.get("validity") or {}})
    return sections


def run_sweeps(suite, out_dir: Path, budget, render_missing: bool, log) -> list[dict]:
    """The suite's [[sweeps]], each into OUT/sweeps/NAME (its own page, plots and strips); their
    records join the report's (so history, gates and the best table cover them)."""
    from harness import sweep as sweep_mod
    from harness.reference.mitsuba import Budget

    done = []
    for sw in suite.sweeps or []:
        key, values = sweep_mod.parse_vary(sw.vary)
        b = Budget(spp=sw.reference_spp or budget.spp, seconds=budget.seconds)
        folder = Path(out_dir) / "sweeps" / sw.name
        log(f"sweep {sw.name}: {key} over {len(values)} values")
        res = sweep_mod.run(sw.scene, key, values, list(sw.variants or suite.variants),
                            list(sw.materials) if sw.materials else None, "mitsuba", folder, b,
                            suite.dipole_samples, suite.renderers, log=log, base_dir=suite.base_dir)
        for r in res.records:
            r["sweep"]["name"] = sw.name
        done.append({"name": sw.name, "key": key, "values": values, "records": res.records,
                     "page": f"sweeps/{sw.name}/index.html",
                     "images": [f"sweeps/{sw.name}/{q.name}" for q in sorted(folder.glob("sweep-*.png"))]})
    return done


def write_compare_page(res, out_dir: Path, extra: dict | None = None) -> Path:
    """`tsmh compare --out DIR`: DIR/index.html, the same page as a report's sections (viewer,
    strips, best table, validity), with no gate or history, and DIR/records.json beside it."""
    import drjit
    import mitsuba

    from harness import images

    out_dir = Path(out_dir)
    recs = res.records
    meta = {"date": dt.datetime.now().isoformat(timespec="seconds"), "git_commit": _git_commit(),
            "machine": platform.node(),
            "versions": {"mitsuba": mitsuba.__version__, "drjit": drjit.__version__, "python": platform.python_version()}}
    images.write_json(out_dir / "records.json", {"records": recs, "failures": res.failures,
                                                 "best": compare.best_methods(recs), **meta, **(extra or {})},
                      sort_keys=False)
    write_page(out_dir, dict(
        suite=(extra or {}).get("page_title", "ad-hoc compare"), records=recs, regressions=[], worst=sorted(recs, key=lambda r: -(r["flip"] or 0))[:5],
        sections=sections_of(res, out_dir), summary_plots=[], has_baseline=False, tolerance=0.0,
        regime_summary=summarise_regimes(recs), slab_rows=[], failures=res.failures, report_errors=[],
        gate={"gated": False, "adhoc": True, "require_baseline": False}, best=compare.best_methods(recs),
        data_file="records.json",
        gl_renderer=next((r["gl_renderer"] for r in recs if r.get("method_kind", "tsm").startswith("tsm")), ""),
        **meta, **(extra or {})))
    return out_dir / "index.html"


def gate_of(base_info, regs, require_baseline: bool) -> dict:
    return {"gated": bool(base_info), "baseline_run": base_info and base_info["run_id"],
            "baseline_date": base_info and base_info["date"], "require_baseline": require_baseline,
            "status": ("regressed" if regs else "passed") if base_info else
                      ("failed: no baseline" if require_baseline else "not gated: no accepted baseline")}


def write_page(out_dir: Path, context: dict) -> None:
    """index.html (jinja2, templates/report.html) and the viewer's script beside it."""
    import shutil

    from harness import viewer

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(Path(__file__).parent / "templates"), autoescape=True)
    html = env.get_template("report.html").render(fmt=_fmt, pct=_pct, exists=lambda rel: (out_dir / rel).is_file(),
                                                  **context)
    shutil.copyfile(viewer.VIEWER_JS, out_dir / "viewer.js")
    (out_dir / "viewer.js").chmod(0o644)
    _write_atomic(out_dir / "index.html", html)


def run(suite_name: str, out_dir: Path | None = None, history_path: Path | None = None,
        accept: bool = False, baseline_run: int | None = None, tolerance: float = 0.01,
        render_missing: bool = True, progress: bool = True, log=print, executor=None,
        require_baseline: bool = False) -> dict:
    """load the suite -> check every output -> compare.run -> history and gate -> report.json,
    index.html."""
    from harness import images
    from harness import materials as materials_mod

    suite = load_suite(suite_name)
    now = dt.datetime.now()
    own_folder = out_dir is None
    out_dir = Path(out_dir) if out_dir else default_out_dir(suite.name, now)
    history_path = Path(history_path or settings.DEFAULT_HISTORY)
    img_dir = out_dir / "images"
    # every output and the baseline are checked before any work (hours, on a nightly suite)
    images.check_writable_dir(out_dir)
    history.connect(history_path).close()
    base = history.baseline(history_path, suite.name, run_id=baseline_run)
    base_info = history.baseline_info(history_path, suite.name, baseline_run)
    budget = Budget(spp=suite.reference_spp, seconds=suite.reference_seconds)
    res = compare.run(suite.scenes, suite.variants, suite.materials or None, "mitsuba", img_dir, budget,
                      suite.dipole_samples, render_missing, progress, log, executor,
                      renderers=suite.renderers, base_dir=suite.base_dir, profiles=suite.profiles)
    recs = res.records
    sweeps_done = run_sweeps(suite, out_dir, budget, render_missing, log)
    for sw in sweeps_done:
        recs = recs + sw["records"]
    meta = _meta(suite, now)
    regs = history.regressions(recs, base, tolerance)
    from harness import thresholds

    verdicts = ([{k: v for k, v in row.items() if k != "metrics"} for row in thresholds.judge(recs, "flip", suite.gate)]
                if suite.gate else [])
    regime_summary = summarise_regimes(recs)
    best = compare.best_methods(recs)
    mats = sorted({r["material"] for r in recs if r["material"] in materials_mod.jensen2001()})
    from harness.profiles import slab_table

    slab_rows = slab_table.slab_closed_forms(mats, sorted({r["regime"] for r in recs if r["regime"] != "rough_dielectric"}),
                                             compare.ladder_profiles(suite.profiles))
    summary_plots = []
    if recs:
        plots.error_by_material_png(img_dir / "flip_by_material.png", recs, "flip")
        summary_plots.append("images/flip_by_material.png")
    sections = sections_of(res, out_dir)
    try:
        run_id = history.append_run(history_path, suite.name, recs, meta, accept=accept)
    except (history.HistoryError, OSError) as e:   # the report is still written: nothing computed is lost
        log(f"warning: the run was not added to the history ({e}); report.json keeps every record")
        run_id = None
    for metric in ("flip", "ssim"):   # small multiples per metric, this suite's runs only
        tr = history.trend(history_path, metric, suite=suite.name)
        name = "history.png" if metric == "flip" else f"history_{metric}.png"
        if plots.history_png(img_dir / name, tr, metric, base_info and base_info["run_id"]):
            summary_plots.append(f"images/{name}")
    gate = gate_of(base_info, regs, require_baseline)
    report_errors = missing_artefacts(out_dir, sections, summary_plots)
    for e in report_errors:
        log(f"report error: {e}")
    report = {"suite": suite.name, "run_id": run_id, **meta, "records": recs, "regressions": regs,
              "report_errors": report_errors,
              "baseline_present": bool(base), "tolerance": tolerance, "gate": gate,
              "regime_summary": regime_summary, "slab_closed_forms": slab_rows, "failures": res.failures,
              "best": best, "suite_gate": suite.gate or {}, "verdicts": verdicts,
              "sweeps": [{k: v for k, v in sw.items() if k != "records"} for sw in sweeps_done]}
    validate_report(report)
    out_dir.mkdir(parents=True, exist_ok=True)
    from harness import images

    _write_atomic(out_dir / "report.json", images.json_text(report, sort_keys=False), "report-json")
    write_page(out_dir, dict(
        suite=suite.name, records=recs, regressions=regs, worst=sorted(recs, key=lambda r: -(r["flip"] or 0))[:5],
        sections=sections, summary_plots=summary_plots, has_baseline=bool(base), tolerance=tolerance,
        regime_summary=regime_summary, slab_rows=slab_rows, gate=gate, failures=res.failures,
        report_errors=report_errors, best=best, verdicts=verdicts, suite_gate=suite.gate or {},
        suite_sweeps=sweeps_done,
        gl_renderer=next((r["gl_renderer"] for r in recs if r.get("method_kind", "tsm").startswith("tsm")), ""), **meta))
    if own_folder:
        _link_latest(out_dir, suite.name)
    return {"out_dir": out_dir, "report": report, "regressions": regs, "run_id": run_id, "gate": gate,
            "failures": res.failures, "verdicts": verdicts}
