"""The HTML pages: a report's or a compare's index.html (jinja2, harness/present/templates), its
sections per scene x material, the regime summary, and what a run was (date, commit, machine,
versions). `report` and `sweep` both write their pages here."""
from __future__ import annotations

import datetime as dt
import platform
import subprocess
from pathlib import Path

import jinja2
import markupsafe

from harness.core import outputs
from harness.core import fileio
from harness.evaluate import ranking, records
from harness.evaluate.split import signed_with_stderr
from harness.pipeline import compare
from harness.present import viewer
from harness.scene.meshes import PROJECT_ROOT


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
                    "noise_floor_flip": mean("noise_floor_flip"),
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
            # the case's own strip (references, flags) first, then one per method, then the charts
            "images": [rel(p) for k, p in sorted(arts.items(), key=lambda kv: kv[0] != "strip:case")
                       if k.startswith("strip:") or k in ("pareto", "equal_error", "profiles", "path_classes")],
            "ladder": s0.get("profile_ladder") or [],
            "files": [(k.removeprefix("exr:"), rel(p)) for k, p in arts.items() if k.startswith("exr:")],
            "viewer_js": rel(arts["viewer"]) if "viewer" in arts else None,
            "reference": s0["reference"], "spp": s0["reference_spp"], "noise": s0["reference_noise"],
            "seconds": s0["reference_seconds"], "flagged": s0["flagged_fraction"],
            "regime": s0["regime"], "eta": s0["eta"], "integrator": s0.get("reference_integrator"),
            "omitted": s0.get("reference_omitted_source"), "validity": s0.get("validity") or {},
            "geometry": _geometry_part(srec),
            "geometry_by_class": next((r["geometry_by_class"] for r in srec if r.get("geometry_by_class")), None)})
    return sections


def _geometry_part(srec) -> list | None:
    """The case's geometry part of the split (the exact profile's integral against the path
    tracer: the same for every method), R, G, B, or None without one."""
    for r in srec:
        split = r.get("split_signed") or {}
        if split.get("geometry") is not None:
            return split["geometry"]
    return None


def write_compare_page(res, out_dir: Path, extra: dict | None = None) -> Path:
    """`tsmh compare --out DIR`: DIR/index.html, the same page as a report's sections (viewer,
    strips, best table, validity), with no gate or history, and DIR/records.json beside it."""
    import drjit
    import mitsuba

    out_dir = Path(out_dir)
    recs = res.records
    meta = {"date": dt.datetime.now().isoformat(timespec="seconds"), "git_commit": _git_commit(),
            "machine": platform.node(),
            "versions": {"mitsuba": mitsuba.__version__, "drjit": drjit.__version__, "python": platform.python_version()}}
    fileio.write_json(out_dir / "records.json", {"records": recs, "failures": res.failures,
                                                 "best": ranking.best_methods(recs), **meta, **(extra or {})},
                      sort_keys=False)
    fileio.write_atomic(out_dir / "records.csv", records.csv_text(recs))
    best, yards = ranking.best_methods(recs), ranking.yardstick_notes(recs)
    glance = glance_rows(recs, best, yards)
    write_page(out_dir, dict(
        suite=(extra or {}).get("page_title", "ad-hoc compare"), records=recs, regressions=[], worst=sorted(recs, key=lambda r: -(r["flip"] or 0))[:5],
        sections=sections_of(res, out_dir), summary_plots=[], has_baseline=False, tolerance=0.0,
        regime_summary=summarise_regimes(recs), slab_rows=[], failures=res.failures, report_errors=[],
        gate={"gated": False, "adhoc": True, "require_baseline": False}, best=best, yardsticks=yards,
        glance=glance, split_plot=split_figure(out_dir, "", glance),
        data_file="records.json",
        gl_renderer=next((r["gl_renderer"] for r in recs if r.get("method_kind", "tsm").startswith("tsm")), ""),
        **meta, **(extra or {})))
    return out_dir / "index.html"


def column_header(field: str, suffix: str = "") -> markupsafe.Markup:
    """A record table's header cell, from the Record model: the field's title (the CLI's column
    title too), its description as the tooltip."""
    title = compare.COLUMN_TITLES.get(field, field) + suffix
    doc = records.column_descriptions().get(field, "")
    return markupsafe.Markup(f'<th title="{markupsafe.escape(doc)}">{markupsafe.escape(title)}</th>')


def write_page(out_dir: Path, context: dict) -> None:
    """index.html (jinja2, templates/report.html) and the viewer's script beside it, both written
    atomically (renamed over whatever is there: a link planted at either name is replaced, never
    followed)."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(viewer.TEMPLATES_DIR), autoescape=True)
    html = env.get_template("report.html").render(fmt=_fmt, pct=_pct, pm=signed_with_stderr, exists=lambda rel: (out_dir / rel).is_file(),
                                                  th=column_header, **context)
    outputs.mark_folder(out_dir)
    fileio.write_atomic(out_dir / "viewer.js", Path(viewer.VIEWER_JS).read_bytes())
    fileio.write_atomic(out_dir / "index.html", html)


def glance_rows(records: list[dict], best: list[dict], yardsticks: list[dict]) -> list[dict]:
    """One row per case for the summary: the best method by FLIP and by signed error (signs and
    floors kept), the first real-time method's error split with its noise, the validity band
    and the methods worse than the Lambertian yardstick."""
    cases: dict = {}
    for r in records:
        if r.get("sweep"):
            continue
        cases.setdefault((r["scene"], r["material"]), []).append(r)
    out = []
    for (scene, mat), rs in cases.items():
        b = {x["metric"]: x for x in best if x["scene"] == scene and x["material"] == mat}
        lead = next((x for x in rs if str(x.get("method_kind", "")).startswith("tsm") and x.get("split_signed")), None)
        split = None
        if lead:
            s = lead["split_signed"]
            split = {"method": lead["variant"], "parts": {k: s[k] for k in ("approximation", "profile", "geometry")},
                     "total": s["total"], "total_stderr": lead.get("signed_rel_error_stderr") or [0.0, 0.0, 0.0],
                     "noise": s.get("noise") or {}}
            split["shown"] = {k: _mean_pm(v, split["noise"].get(k)) for k, v in split["parts"].items()}
        exact = next((row for x in rs for row in (x.get("profile_ladder") or []) if row.get("profile") == "exact"), None)
        exact_shown = (f"{exact['flip']:.3f}; " + _mean_pm(exact["signed"], exact.get("signed_noise"))
                       if exact and isinstance(exact.get("flip"), (int, float)) else None)
        out.append({"scene": scene, "material": mat, "key": f"{scene}-{mat}", "exact_integral": exact_shown,
                    "diffusion": (rs[0].get("validity") or {}).get("diffusion"),
                    "best_flip": b.get("flip"), "best_signed": b.get("signed"), "split": split,
                    "worse_than_lambert": [y["method"] for y in yardsticks if y["scene"] == scene and y["material"] == mat]})
    return out


def split_figure(out_dir: Path, sub: str, glance: list[dict]) -> str | None:
    """OUT/SUB/split_by_case.png (and .svg) from the glance rows, as the page's relative path;
    None when no case has a split."""
    from harness.present import plots

    if not any(g.get("split") for g in glance):
        return None
    rel = f"{sub}/split_by_case.png" if sub else "split_by_case.png"
    plots.split_by_case_png(out_dir / rel, glance, "error split per case: approximation + profile + geometry = total")
    return rel


def _mean_pm(values, stderrs) -> str:
    """`+0.042 ± 0.001`: the mean over the channels and its standard error (the channels'
    errors taken as independent)."""
    import math

    m = sum(values) / len(values)
    if not stderrs:
        return f"{m:+.3f}"
    return f"{m:+.3f} ± {math.sqrt(sum(e * e for e in stderrs)) / len(stderrs):.1g}"
