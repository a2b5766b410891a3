"""`tsmh compare` and `tsmh sweep`: methods against the references, once or over a parameter series."""
from __future__ import annotations

import sys
from pathlib import Path

import click

from harness.cli.base import main
from harness.cli.options import PositiveFinite, _executor, _print_tables, budget_options, reference_budget
from harness.core.errors import HarnessError

PROBE_HELP = ("with --dry-run: measure each missing reference with a probe of small passes on its scene (tens of "
              "seconds each) instead of estimating it from the stored references' rates (milliseconds)")
FORCE_HELP = ("do what is refused otherwise: write into an --out folder that holds files the harness did not "
              "write; render a reference estimated to take more than a day here")



@main.command("sweep")
@click.argument("scene_file", type=click.Path())
@click.option("--vary", required=True, metavar="KEY=VALUES",
              help="the parameter and its values: a list (0.25,0.5,1,2,4), a linear range START:STOP:COUNT "
                   "(0:360:13) or log:START:STOP:COUNT. KEY: material.density, material.eta, material.albedo, light.azimuth_deg, "
                   "light.elevation_deg, object.size_mm, object.rotation_deg.x|y|z")
@click.option("--variants", default="paper", show_default=True, help="comma-separated methods, as for compare")
@click.option("--materials", default="", help="comma-separated Jensen presets; default: the scene's")
@click.option("--reference", type=click.Choice(["mitsuba", "dipole"]), default="mitsuba", show_default=True,
              help="what the methods are measured against at each step")
@click.option("--spp", type=click.IntRange(min=2), default=__import__("harness.core.settings", fromlist=["x"]).REFERENCE_SPP,
              show_default=True, help="budget of a step's Mitsuba reference that is not cached")
@click.option("--out", "out_dir", type=click.Path(), default="reports/sweep", show_default=True,
              help="folder for the steps' scene files, images, plots, strips and index.html")
@click.option("--json", "json_out", type=click.Path(), help="write the records, as compare --json does")
@click.option("--csv", "csv_out", type=click.Path(), help="write the records as CSV, as compare --csv does")
@click.option("--dry-run", is_flag=True, help="print the steps, the plan and its estimated cost, and stop")
@click.option("--probe", is_flag=True, help=PROBE_HELP)
@click.option("--force", is_flag=True, help=FORCE_HELP)
@budget_options
def sweep_cmd(scene_file, vary, variants, materials, reference, spp, out_dir, json_out, csv_out, dry_run, probe, force,
              time_budget, seed):
    """Compare methods over a series of one parameter (the paper's rotating light, increasing
    density, back-lighting): every step is a scene of its own, every record carries `sweep`, and
    the page plots error (FLIP with the noise-floor band, signed error, the signed split) and
    frame time against the parameter, with an image strip per method."""
    from harness.core import fileio
    from harness.pipeline import sweep

    key, values = sweep.parse_vary(vary)
    folder = _output_folder(out_dir, force, {"--json": json_out, "--csv": csv_out})
    for f in (json_out, csv_out):
        if f:
            fileio.check_writable(Path(f))
    from harness.pipeline import compare

    res = sweep.run(scene_file, key, values, [v for v in variants.split(",") if v],
                    [m for m in materials.split(",") if m] or None, folder,
                    compare.Options(reference, budget=reference_budget(spp, time_budget, seed, force),
                                    log=click.echo, probe=probe), dry_run=dry_run)
    if res is None:
        return
    if json_out:
        from harness.pipeline import report as report_mod

        report_mod.validate_records(res.records)
        fileio.write_json(json_out, res.records, sort_keys=False)
        click.echo(f"wrote {json_out}")
    if csv_out:
        from harness.evaluate import records

        fileio.write_atomic(csv_out, records.csv_text(res.records))
        click.echo(f"wrote {csv_out}")
    click.echo(f"page: {Path(out_dir) / 'index.html'}")
    if res.failures:
        sys.exit(2)


def _output_folder(out_dir, force: bool, files: dict) -> Path:
    """--out checked: never empty, never a folder of the user's files without --force; the
    single-file outputs apart from each other and from the page's. (compare.plan marks the folder
    as the harness's once the scenes have loaded.)"""
    from harness.core import outputs

    folder = outputs.check_folder(out_dir, "--out", force)
    outputs.check_distinct({"--out's index.html": folder / "index.html", "--out's records.json": folder / "records.json",
                            **files})
    return folder


def _cli_renderers(renderer_cmds, timeout_s) -> dict:
    """--renderer-cmd declarations as external renderers, by name (a name declared twice is refused)."""
    from harness.methods import external

    renderers = {}
    for decl in renderer_cmds:
        r = external.parse_cli(decl, timeout_s=timeout_s)
        if r.name in renderers:
            raise HarnessError(f"--renderer-cmd: renderer {r.name} declared twice")
        renderers[r.name] = r
    return renderers


def _method_names(variants: str, renderers: dict) -> list:
    """--variants (or `all`: every built-in variant but the slow exhaustive one), then the
    declared renderers not named there."""
    from tsm_gl.variants import VARIANTS

    every = variants.strip() == "all"
    names = [n for n in VARIANTS if n != "exhaustive"] if every else [v for v in variants.split(",") if v]
    return names + [n for n in renderers if n not in names]


def _judge(records, metric, fail_gate, warn_gate, junit_out) -> list:
    """One verdict line per record under the gates (and the JUnit file); [] without gates."""
    from harness.evaluate import thresholds

    if fail_gate is None and warn_gate is None and not junit_out:
        return []
    rows = thresholds.judge(records, metric, fail_gate if fail_gate is not None else {metric: None}, warn_gate)
    for r in rows:
        click.echo(r["line"])
    if any(r["verdict"] == "UNDECIDED" for r in rows):
        click.echo("UNDECIDED: the reference's noise floor reaches the threshold, or the value is within the "
                   "floor of it; render the reference with more samples (--spp) to decide", err=True)
    if junit_out:
        thresholds.write_junit(Path(junit_out), rows, metric, fail_gate, warn_gate)
        click.echo(f"wrote {junit_out}")
    return rows


def _write_compare_outputs(res, json_out, out_dir, csv_out=None) -> None:
    """--json (checked against the record model, like report.json), --csv and the page."""
    from harness.core import fileio
    from harness.evaluate import records
    from harness.pipeline import pages, report as report_mod

    if json_out:
        report_mod.validate_records(res.records)
        fileio.write_json(json_out, res.records, sort_keys=False)
        click.echo(f"wrote {json_out}")
    if csv_out:
        fileio.write_atomic(csv_out, records.csv_text(res.records))
        click.echo(f"wrote {csv_out}")
    if res.records:
        page = pages.write_compare_page(res, Path(out_dir))
        click.echo(f"page: {page} (open it in a browser); images and plots in {out_dir}")
    else:
        click.echo(f"images and plots in {out_dir}")


@main.command("compare")
@click.argument("scene_files", nargs=-1, required=True, type=click.Path())
@click.option("--variants", default="paper", show_default=True,
              help="comma-separated methods: TSM variants (`tsmh variants`), variant files (*.toml), renderers "
                   "declared with --renderer-cmd, installed plugins; or `all` (every built-in TSM variant but the "
                   "offline `exhaustive`)")
@click.option("--renderer-cmd", "renderer_cmds", multiple=True, metavar='NAME="CMD {scene_json} {out_exr}"',
              help="declare an external renderer (repeatable); it is measured like a variant and added to "
                   "--variants unless named there. Placeholders: {scene_json} {out_exr} {out_json} {workdir} {python}")
@click.option("--renderer-timeout", type=PositiveFinite(), default=600.0, show_default=True,
              help="seconds an external renderer may take per image")
@click.option("--materials", default="", help="comma-separated Jensen presets, or `all`; default: the scene's")
@click.option("--reference", type=click.Choice(["mitsuba", "dipole"]), default="mitsuba", show_default=True, help="what the methods are measured against: the path tracer, or the dipole's exact integral (no path tracer)")
@click.option("--spp", type=click.IntRange(min=2), default=__import__("harness.core.settings", fromlist=["x"]).REFERENCE_SPP,
              show_default=True, help="budget for a missing Mitsuba reference (at least 2)")
@click.option("--no-render-missing", is_flag=True, help="never render a missing Mitsuba reference")
@click.option("--profiles", "ladder", default="", help="comma-separated diffusion profiles for the ladder (default: "
              "all; dipole and exact are always integrated, for the three-way error split)")
@click.option("--json", "json_out", type=click.Path(), help="write one record per (scene, material, variant)")
@click.option("--out", "out_dir", type=click.Path(), default="reports/compare", show_default=True, help="folder for the EXRs, error maps, strips and plots")
@click.option("--cluster", envvar="TSMH_CLUSTER", help="Dask scheduler address (tcp://HOST:PORT) for reference passes")
@click.option("--metric", default="flip", show_default=True, type=click.Choice(list(__import__(
    "harness.evaluate.metric_registry", fromlist=["METRICS"]).METRICS)), help="the metric a bare --fail/--warn number judges")
@click.option("--fail", "fail_at", metavar="GATE",
              help="exit 1 when a record is worse: metric=threshold pairs (flip=0.3,signed=0.25,rel_rmse=0.4; "
                   "`off` leaves one out), or a bare number for --metric, which also gates the signed error at "
                   "0.25 so that brightness alone cannot pass")
@click.option("--warn", "warn_at", metavar="GATE", help="say WARN when worse than this (same form as --fail)")
@click.option("--allow-undecided", is_flag=True,
              help="exit 0 when a verdict is UNDECIDED (the reference's noise floor reaches the threshold); "
                   "by default an undecided gate exits 1 like a failure")
@click.option("--junit", "junit_out", type=click.Path(), help="write the verdicts as JUnit XML (one testcase per record)")
@click.option("--csv", "csv_out", type=click.Path(), help="write the records as CSV (one row per record, nested fields "
              "as table.key, channels as key.r/.g/.b; OUT/records.csv has the same)")
@click.option("--dry-run", is_flag=True, help="print the plan and its estimated cost (references cached or to "
              "render, from each scene's own rate or a probe of a few small passes) and render nothing else")
@click.option("--probe", is_flag=True, help=PROBE_HELP)
@click.option("--force", is_flag=True, help=FORCE_HELP)
@budget_options
def compare_cmd(scene_files, variants, renderer_cmds, renderer_timeout, materials, reference, spp, no_render_missing,
                ladder, json_out, out_dir, cluster, metric, fail_at, warn_at, allow_undecided, junit_out, csv_out, dry_run,
                probe, force, time_budget, seed):
    """Compare methods with the references: SSIM, FLIP, RMSE, signed error, noise floors, error
    split, and the best method per scene x material under each metric. Methods are TSM variants,
    variant files and your own renderers (--renderer-cmd).
    With --fail/--warn: one PASS/WARN/UNDECIDED/FAIL line per record (FLIP and the signed error
    always shown) and exit 1 on any FAIL or UNDECIDED. A renderer that fails is named with the
    tail of its stderr; the other records are kept and the command exits 2."""
    from harness.evaluate import thresholds
    from harness.pipeline import compare

    fail_gate = thresholds.parse_gate(fail_at, metric, "--fail")
    warn_gate = thresholds.parse_gate(warn_at, metric, "--warn")
    if warn_gate and fail_gate is not None and "=" not in str(warn_at):
        warn_gate.pop("signed", None)   # a bare --warn number warns on --metric only
    thresholds.check_order(fail_gate, warn_gate)

    from harness.core import fileio

    mats = [m for m in materials.split(",") if m] or None
    renderers = _cli_renderers(renderer_cmds, renderer_timeout)
    names = _method_names(variants, renderers)
    out_dir = _output_folder(out_dir, force, {"--json": json_out, "--junit": junit_out, "--csv": csv_out})
    if dry_run:
        compare.dry_run(scene_files, names, mats, compare.Options(
            reference, budget=reference_budget(spp, time_budget, seed, force), renderers=renderers,
            base_dir=Path.cwd(), log=click.echo, executor=_executor(cluster) if cluster else None, probe=probe))
        return
    # compare.plan checks scenes, materials, variants and --out before any work; the files
    # only this command writes are checked here
    for f in (json_out, junit_out, csv_out):
        if f:
            fileio.check_writable(Path(f))
    from harness.physics import profiles as prof

    try:
        ladder_names = prof.parse_models(ladder) if ladder else None
    except ValueError as e:
        raise HarnessError(f"--profiles: {e}") from None
    res = compare.run(scene_files, names, mats, compare.Options(
        reference, Path(out_dir), reference_budget(spp, time_budget, seed, force), render_missing=not no_render_missing,
        executor=_executor(cluster), renderers=renderers, base_dir=Path.cwd(), profiles=tuple(ladder_names or ())))
    _print_tables(res.records)
    _write_compare_outputs(res, json_out, out_dir, csv_out)
    _print_references(res.records)
    _print_best(res.records)
    rows = _judge(res.records, metric, fail_gate, warn_gate, junit_out)
    if res.failures:   # before the verdicts' exit 1: a broken renderer is not a measured failure
        click.echo(f"{len(res.failures)} render(s) failed: "
                   + "; ".join(f"{f['variant']} on {f['scene']}/{f['material']}: {f['error']}" for f in res.failures), err=True)
        sys.exit(2)
    if fail_gate is not None and any(r["verdict"] == "FAIL" for r in rows):
        sys.exit(1)
    if fail_gate is not None and not allow_undecided and any(r["verdict"] == "UNDECIDED" for r in rows):
        sys.exit(1)


def _print_references(records) -> None:
    """What each scene x material was measured against: the reference, its samples, its noise,
    the light it does not table, and the object's optical thickness."""
    seen = set()
    for r in records:
        k = (r["scene"], r["material"])
        if k in seen:
            continue
        seen.add(k)
        noise = r.get("reference_noise")
        omitted = r.get("reference_omitted_source")
        v = r.get("validity") or {}
        parts = [f"reference {r.get('reference')}" + (f" ({r['reference_integrator']})" if r.get("reference_integrator") else ""),
                 f"{r.get('reference_spp')} spp",
                 f"relative noise {100 * noise:.2f}%" if isinstance(noise, (int, float)) else "noise n/a"]
        if isinstance(omitted, (int, float)):
            parts.append(f"untabled first-collision source {100 * omitted:.2g}% (carried by the light walk and tracing)")
        if isinstance(v.get("optical_thickness"), (int, float)):
            size = (f", {v['diffusion_lengths']:.3g} diffusion lengths across"
                    if isinstance(v.get("diffusion_lengths"), (int, float)) else "")
            parts.append(f"object {v['optical_thickness']:.3g} transport mfp thick{size} (diffusion {v.get('diffusion')})")
        if v.get("single_scattering_share"):
            parts.append("single scattering " + "/".join(f"{100 * x:.0f}" for x in v["single_scattering_share"])
                         + "% of a half-space (R/G/B)")
        click.echo(f"{r['scene']}/{r['material']}: " + ", ".join(parts))


def _print_best(records) -> None:
    """The best method per scene x material under each metric (ties within the noise floor)."""
    from harness.evaluate import ranking

    for b in ranking.best_methods(records):
        names = ", ".join(b["best"])
        tie = " (tied within the noise floor)" if len(b["best"]) > 1 else ""
        click.echo(f"best {b['scene']}/{b['material']} by {b['metric']}: {names}{tie}")
        if b.get("separate"):
            click.echo(f"  {b['separate']['text']}")
        if b.get("disagree"):
            click.echo(f"  note: {b['disagree']}")
    for note in ranking.yardstick_notes(records):
        click.echo(f"yardstick: {note['text']}")
