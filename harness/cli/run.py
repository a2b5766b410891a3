"""`tsmh` commands for rendering, comparing, reporting, sweeping and benchmarking."""
from __future__ import annotations

import sys
from pathlib import Path

import click
import numpy as np

from harness.cli.base import main
from harness.core.errors import HarnessError


class PositiveFinite(click.ParamType):
    """A float > 0 (or >= 0 with allow_zero) and finite: NaN, inf and negatives exit 2."""

    name = "number"

    def __init__(self, allow_zero: bool = False):
        self.allow_zero = allow_zero

    def convert(self, value, param, ctx):
        import math

        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(x) or x < 0 or (x == 0 and not self.allow_zero):
            self.fail(f"{value!r} must be a finite number {'>= 0' if self.allow_zero else '> 0'}", param, ctx)
        return x


@main.command("variants")
@click.option("--all-settings", is_flag=True, help="print every setting, not only what differs from paper")
@click.option("--file", "files", multiple=True, type=click.Path(),
              help="instead: validate and show variant TOML file(s) (exit 2 naming the key when invalid)")
def variants_cmd(all_settings, files):
    """List the TSM variants: what each trades and how it differs from `paper` (the default).
    Your own: a TOML file with a [variant] table of switches, accepted wherever a variant name
    is (`--variants paper,./mine.toml`, suites); see README "Validate your own method"."""
    from tsm_gl import variant_files
    from tsm_gl.variants import TRADES, VARIANTS

    if files:
        for f in files:
            v = variant_files.load(f)
            d = v.settings() if all_settings else v.differences()
            d.pop("name", None)
            diff = ", ".join(f"{k}={val}" for k, val in d.items()) or "(the same settings as paper)"
            click.echo(f"{f}: ok: variant {v.name} ({variant_files.content_hash(v)[:12]})\n   {diff}")
        return
    for v in VARIANTS.values():
        d = v.settings() if all_settings else v.differences()
        d.pop("name", None)
        diff = ", ".join(f"{k}={val}" for k, val in d.items()) or "(the reference settings)"
        click.echo(f"{v.name:20s} {TRADES.get(v.name, '')}\n{'':20s}   {diff}")


@main.command("render")
@click.argument("scene_file", type=click.Path())
@click.option("--renderer", type=click.Choice(["tsm", "dipole", "mitsuba"]), default="tsm", show_default=True, help="tsm (milliseconds), dipole (its exact integral, seconds), mitsuba (the path-traced reference)")
@click.option("--variant", default="paper", show_default=True, help="TSM variant (`tsmh variants`)")
@click.option("--material", help="override the scene's material with a Jensen preset")
@click.option("--spp", type=click.IntRange(min=2), default=__import__("harness.core.settings", fromlist=["x"]).REFERENCE_SPP,
              show_default=True, help="mitsuba: sample budget (at least 2: the variance needs two independent passes)")
@click.option("--time-budget", type=PositiveFinite(), help="mitsuba: seconds budget")
@click.option("--target-noise", type=PositiveFinite(), help="mitsuba: stop at this relative noise (e.g. 0.01); "
              "dipole: add rounds of batches until it (16 rounds at most)")
@click.option("--samples", type=click.IntRange(min=0),
              help="dipole: area-uniform surface samples per half (default: chosen by the object's size; 0: none)")
@click.option("--probes", type=click.IntRange(min=0),
              help="dipole: probes per pixel per half (default: chosen by the object's size; with --samples: MIS)")
@click.option("--profile", type=click.Choice(list(__import__("harness.physics.profiles", fromlist=["x"]).NAMES)),
              default="dipole", show_default=True,
              help="dipole: the diffusion profile in Rd's role (`tsmh profiles` shows them)")
@click.option("--straight-path", type=click.Choice(["through_anything", "inside_only"]), default="through_anything",
              show_default=True, help="dipole: keep every (x_in, x_out) pair, or only those whose segment stays inside")
@click.option("-o", "--output", type=click.Path(), default="out.exr", show_default=True, help="the linear EXR to write (RGBA, A = coverage); a JSON sidecar goes beside it")
@click.option("--png", is_flag=True, help="also write a tonemapped PNG preview")
@click.option("--fresh", is_flag=True, help="mitsuba: ignore a cached reference and render anew (the cache is replaced)")
def render_cmd(scene_file, renderer, variant, material, spp, time_budget, target_noise, samples, probes, profile,
               straight_path, output, png, fresh):
    """Render SCENE_FILE; writes OUT.exr and OUT.json (mitsuba and dipole also OUT.var.exr)."""
    from harness.core import images
    from harness.core.errors import HarnessError
    from harness.scene import spec

    ctx = click.get_current_context()
    if renderer != "tsm" and ctx.get_parameter_source("variant") == click.core.ParameterSource.COMMANDLINE:
        raise HarnessError(f"--variant {variant}: variants are TSM settings; the {renderer} renderer has none "
                           "(drop --variant, or use --renderer tsm)")
    if renderer != "dipole" and ctx.get_parameter_source("profile") == click.core.ParameterSource.COMMANDLINE:
        raise HarnessError(f"--profile {profile}: profiles are the straight-path integrator's; use --renderer dipole "
                           "(the path tracer has none: it is the physics)")
    if not str(output).lower().endswith(".exr"):
        raise HarnessError(f"-o {output}: renders are linear radiance and are written as OpenEXR; name the "
                           "output *.exr (add --png for a tonemapped preview beside it)")
    images.check_writable(Path(output))
    scene = spec.load(scene_file)
    if material:
        scene = scene.with_material(material)
    if renderer == "tsm":
        import tsm_gl.renderer as tsm

        res = tsm.render(scene, variant)
        images.save_render(output, res.image, res.sidecar, png=png, coverage=_coverage(scene))
        click.echo(f"wrote {output}: {res.sidecar['frame_ms']:.1f} ms/frame (median), "
                   + ", ".join(f"{k} {v:.1f} ms" for k, v in res.sidecar["pass_ms"].items()))
        return
    if renderer == "dipole":
        from harness.reference import dipole

        if samples == 0 and probes == 0:
            raise HarnessError("--samples 0 --probes 0: the integrator needs one of them > 0")
        ref = dipole.render(scene, samples, straight_path=straight_path, profile=profile, probes=probes,
                            target_noise=target_noise, max_rounds=16 if target_noise else None)
    else:
        from harness.reference import mitsuba

        # with --target-noise and no explicit --spp, the noise target (or --time-budget) decides
        if target_noise is not None and ctx.get_parameter_source("spp") != click.core.ParameterSource.COMMANDLINE:
            spp = 1 << 30
        ref = mitsuba.render(scene, mitsuba.Budget(spp=spp, seconds=time_budget, target_noise=target_noise),
                             fresh=fresh, progress=True)
    images.save_render(output, ref.mean, ref.sidecar, variance=ref.variance, png=png, coverage=_coverage(scene))
    click.echo(f"wrote {output}: {ref.sidecar['spp']} samples, {ref.sidecar['seconds']:.1f} s, "
               f"relative noise {ref.sidecar['relative_noise']:.2%}")


def _executor(cluster):
    """Where reference passes run: a Dask cluster (workers' versions checked) or this machine."""
    from harness.core import executor
    from harness.reference import mitsuba

    return executor.from_address(cluster, versions=mitsuba.worker_versions)


def _coverage(scene):
    """The object's pixel coverage: the A channel of every EXR the harness writes."""
    from harness.scene import camera
    from harness.scene.meshes import scene_geometry

    return camera.pixel_coverage(scene.camera, scene_geometry(scene).mesh)


@main.group("references")
def references_group():
    """Build the path-traced references (e.g. the committed ones under scenes/references)."""


@references_group.command("build")
@click.option("--suite", default="default", show_default=True, help="default, index_matched, nightly, or a suite file")
@click.option("--into", type=click.Path(), default="scenes/references", show_default=True,
              help="cache folder to render into (refines what is there)")
@click.option("--seconds", type=PositiveFinite(), default=780.0, show_default=True,
              help="rendering seconds per reference, cumulative with what is cached")
@click.option("--target-noise", type=PositiveFinite(), default=0.02, show_default=True,
              help="stop a reference at this relative noise")
@click.option("--scenes", help="comma-separated scene file stems of the suite (default: all)")
@click.option("--materials", help="comma-separated materials of the suite (default: all)")
def references_build(suite, into, seconds, target_noise, scenes, materials):
    """Render every missing or too-noisy reference of SUITE into INTO, one line per reference."""
    from harness.core import images
    from harness.pipeline import suite as suite_mod
    from harness.reference import store

    images.check_writable_dir(Path(into))
    store.build(suite_mod.load_suite(suite), Path(into), seconds, target_noise,
                     scenes=scenes.split(",") if scenes else None,
                     materials=materials.split(",") if materials else None, log=click.echo)


@main.command("export-mitsuba")
@click.argument("scene_file", type=click.Path())
@click.option("-o", "--output", type=click.Path(), required=True, help="the XML file; the mesh goes into meshes/ beside it")
@click.option("--material", help="override the scene's material with a Jensen preset")
@click.option("--spp", type=click.IntRange(min=1), default=__import__("harness.core.settings", fromlist=["x"]).REFERENCE_SPP,
              show_default=True, help="the sampler's sample_count")
def export_mitsuba(scene_file, output, material, spp):
    """Write SCENE_FILE as portable Mitsuba 3 XML (Mitsuba's own writer, the same conversion as
    the reference renderer): the mesh is copied beside it and referenced relatively, so the
    folder renders anywhere with `mitsuba OUTPUT`."""
    from harness.core import images
    from harness.reference import mitsuba
    from harness.scene import spec

    images.check_writable(Path(output))
    scene = spec.load(scene_file)
    if material:
        scene = scene.with_material(material)
    path, notes = mitsuba.export_xml(scene, Path(output), spp)
    click.echo(f"wrote {output} (mesh in {path.parent / 'meshes'})")
    for n in notes:
        click.echo(f"note: {n}")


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
@click.option("--dry-run", is_flag=True, help="print the steps, the plan and its estimated cost, and stop")
def sweep_cmd(scene_file, vary, variants, materials, reference, spp, out_dir, json_out, dry_run):
    """Compare methods over a series of one parameter (the paper's rotating light, increasing
    density, back-lighting): every step is a scene of its own, every record carries `sweep`, and
    the page plots error (FLIP with the noise-floor band, signed error, the signed split) and
    frame time against the parameter, with an image strip per method."""
    from harness.core import images
    from harness.pipeline import sweep
    from harness.reference.mitsuba import Budget

    key, values = sweep.parse_vary(vary)
    if json_out:
        images.check_writable(Path(json_out))
    res = sweep.run(scene_file, key, values, [v for v in variants.split(",") if v],
                    [m for m in materials.split(",") if m] or None, reference, Path(out_dir), Budget(spp=spp),
                    log=click.echo, dry_run=dry_run)
    if res is None:
        return
    if json_out:
        from harness.pipeline import report as report_mod

        report_mod.validate_records(res.records)
        images.write_json(json_out, res.records, sort_keys=False)
        click.echo(f"wrote {json_out}")
    click.echo(f"page: {Path(out_dir) / 'index.html'}")
    if res.failures:
        sys.exit(2)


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


def _write_compare_outputs(res, json_out, out_dir) -> None:
    """--json (checked against the record model, like report.json) and the page."""
    from harness.core import images
    from harness.pipeline import pages, report as report_mod

    if json_out:
        report_mod.validate_records(res.records)
        images.write_json(json_out, res.records, sort_keys=False)
        click.echo(f"wrote {json_out}")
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
@click.option("--dry-run", is_flag=True, help="print the plan and its estimated cost (references cached or to "
              "render, from each scene's own rate or a probe of a few small passes) and render nothing else")
def compare_cmd(scene_files, variants, renderer_cmds, renderer_timeout, materials, reference, spp, no_render_missing,
                ladder, json_out, out_dir, cluster, metric, fail_at, warn_at, allow_undecided, junit_out, dry_run):
    """Compare methods with the references: SSIM, FLIP, RMSE, signed error, noise floors, error
    split, and the best method per scene x material under each metric. Methods are TSM variants,
    variant files and your own renderers (--renderer-cmd).
    With --fail/--warn: one PASS/WARN/UNDECIDED/FAIL line per record (FLIP and the signed error
    always shown) and exit 1 on any FAIL or UNDECIDED. A renderer that fails is named with the
    tail of its stderr; the other records are kept and the command exits 2."""
    from harness.evaluate import thresholds
    from harness.pipeline import compare
    from harness.reference.mitsuba import Budget

    fail_gate = thresholds.parse_gate(fail_at, metric, "--fail")
    warn_gate = thresholds.parse_gate(warn_at, metric, "--warn")
    if warn_gate and fail_gate is not None and "=" not in str(warn_at):
        warn_gate.pop("signed", None)   # a bare --warn number warns on --metric only
    thresholds.check_order(fail_gate, warn_gate)

    from harness.core import images

    mats = [m for m in materials.split(",") if m] or None
    renderers = _cli_renderers(renderer_cmds, renderer_timeout)
    names = _method_names(variants, renderers)
    if dry_run:
        compare.dry_run(scene_files, names, mats, reference, Budget(spp=spp), renderers, Path.cwd(), log=click.echo)
        return
    # compare.plan checks scenes, materials, variants and --out before any work; the files
    # only this command writes are checked here
    for f in (json_out, junit_out):
        if f:
            images.check_writable(Path(f))
    from harness.physics import profiles as prof

    try:
        ladder_names = prof.parse_models(ladder) if ladder else None
    except ValueError as e:
        raise HarnessError(f"--profiles: {e}") from None
    res = compare.run(scene_files, names, mats, reference, Path(out_dir),
                      Budget(spp=spp), render_missing=not no_render_missing,
                      executor=_executor(cluster), renderers=renderers, base_dir=Path.cwd(), profiles=ladder_names)
    _print_tables(res.records)
    _write_compare_outputs(res, json_out, out_dir)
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
            parts.append(f"object {v['optical_thickness']:.3g} transport mfp thick (diffusion {v.get('diffusion')})")
        click.echo(f"{r['scene']}/{r['material']}: " + ", ".join(parts))


def _print_best(records) -> None:
    """The best method per scene x material under each metric (ties within the noise floor)."""
    from harness.pipeline import compare

    for b in compare.best_methods(records):
        names = ", ".join(b["best"])
        tie = " (tied within the noise floor)" if len(b["best"]) > 1 else ""
        click.echo(f"best {b['scene']}/{b['material']} by {b['metric']}: {names}{tie}")
        if b.get("disagree"):
            click.echo(f"  note: {b['disagree']}")


def _print_tables(records) -> None:
    """One rich table per scene: the records' main columns (compare.table_rows)."""
    from rich.console import Console
    from rich.table import Table

    from harness.pipeline import compare

    # fit the terminal without cutting a number: where the columns do not fit, the table is split
    # into parts that each repeat the material and the variant
    console = Console()
    for scene_name in dict.fromkeys(r["scene"] for r in records):
        cols, rows = compare.table_rows([r for r in records if r["scene"] == scene_name])
        cells = [[_cell(v) for v in row] for row in rows]
        titles = [compare.COLUMN_TITLES.get(c, c) for c in cols]
        width = [max([len(titles[i])] + [len(r[i]) for r in cells]) + 3 for i in range(len(cols))]
        keys = [i for i, c in enumerate(cols) if c in ("material", "variant")]
        rest = [i for i in range(len(cols)) if i not in keys]
        room = max(console.width - sum(width[i] for i in keys) - 4, 20)
        parts, cur, used = [], [], 0
        for i in rest:
            if cur and used + width[i] > room:
                parts.append(cur)
                cur, used = [], 0
            cur.append(i)
            used += width[i]
        parts.append(cur)
        for n, part in enumerate(parts):
            idx = keys + part
            suffix = f" ({n + 1}/{len(parts)})" if len(parts) > 1 else ""
            t = Table(title=f"{scene_name}: methods vs reference (object pixels, silhouette band excluded){suffix}")
            for i in idx:
                t.add_column(titles[i], min_width=width[i] - 3, no_wrap=True, overflow="ignore")
            for r in cells:
                t.add_row(*[r[i] for i in idx])
            console.print(t)


def _cell(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "/".join(f"{x:+.3f}" for x in v)
    return str(v)


@main.command("report")
@click.option("--suite", default="default", show_default=True, help="default, nightly, or a suite TOML file")
@click.option("--out", "out_dir", type=click.Path(), help="default: reports/<date>-<suite>/")
@click.option("--history", "history_path", type=click.Path(), help="default: reports/history.sqlite")
@click.option("--accept", is_flag=True, help="mark this run as the new baseline")
@click.option("--baseline", type=int, help="compare with this run id instead of the last accepted")
@click.option("--tolerance", type=PositiveFinite(allow_zero=True), default=0.01, show_default=True,
              help="allowed worsening beyond the noise floor")
@click.option("--cluster", envvar="TSMH_CLUSTER", help="Dask scheduler address (tcp://HOST:PORT) for reference passes")
@click.option("--require-baseline", is_flag=True,
              help="exit 1 when no accepted baseline exists (nothing could be gated): for nightly jobs")
@click.option("--dry-run", is_flag=True, help="print the suite's plan and its estimated cost and render nothing "
              "(but a probe of a few small passes per missing reference)")
def report_cmd(suite, out_dir, history_path, accept, baseline, tolerance, cluster, require_baseline, dry_run):
    """The accuracy report: renders what is missing, compares, writes index.html and report.json
    (default folder: reports/<date>-<time>-<suite>/, with reports/latest-<suite> pointing at it),
    appends to the history database; exits 1 when a metric regressed (or, with
    --require-baseline, when there was no baseline to gate against)."""
    from harness.pipeline import report

    if dry_run:
        from harness.pipeline import compare, suite as suite_mod
        from harness.reference.mitsuba import Budget

        s = suite_mod.load_suite(suite)
        compare.dry_run(s.scenes, s.variants, s.materials or None, "mitsuba",
                        Budget(spp=s.reference_spp, seconds=s.reference_seconds), s.renderers, s.base_dir,
                        log=click.echo)
        return

    ex = _executor(cluster)
    r = report.run(suite, Path(out_dir) if out_dir else None, Path(history_path) if history_path else None,
                   accept, baseline, tolerance, executor=ex, require_baseline=require_baseline)
    for reg in r["regressions"]:
        click.echo(f"REGRESSION {reg['scene']}/{reg['material']}/{reg['variant']} {reg['metric']}: "
                   f"{reg['baseline']:.4f} -> {reg['now']:.4f} (floor {reg['noise_floor']:.4f})")
    gate_bad = [v for v in r.get("verdicts", []) if v["verdict"] in ("FAIL", "UNDECIDED")]
    for v in gate_bad:
        click.echo(v["line"])
    g = r["gate"]
    click.echo(f"report: {r['out_dir'] / 'index.html'} (run {r['run_id']}{', accepted' if accept else ''}); "
               + (f"gated against run {g['baseline_run']}: {g['status']}" if g["gated"] else g["status"]))
    for f in r["failures"]:
        click.echo(f"FAILED {f['variant']} on {f['scene']}/{f['material']}: {f['error']}", err=True)
    if r["failures"]:
        sys.exit(2)
    sys.exit(1 if r["regressions"] or gate_bad or (require_baseline and not g["gated"]) else 0)


@main.command("accept")
@click.argument("run_id", type=int)
@click.option("--history", "history_path", type=click.Path(), help="default: reports/history.sqlite")
def accept_cmd(run_id, history_path):
    """Accept past run RUN_ID as the baseline of its suite, without re-running it."""
    from harness.core import settings
    from harness.pipeline import history

    info = history.accept(Path(history_path or settings.DEFAULT_HISTORY), run_id)
    click.echo(f"accepted run {info['run_id']} ({info['suite']}, {info['date']}) as the baseline")


@main.command("history")
@click.option("--metric", default="flip", show_default=True,
              type=click.Choice(list(__import__("harness.evaluate.metric_registry", fromlist=["tracked"]).tracked()) + ["all"]),
              help="the metric whose trend to print, or `all` for every registered one")
@click.option("--scene", help="only this scene")
@click.option("--suite", help="only this suite")
@click.option("--material", help="only this material")
@click.option("--variant", help="only this method")
@click.option("--db", "history_path", type=click.Path(), help="default: reports/history.sqlite")
def history_cmd(metric, scene, suite, material, variant, history_path):
    """Print the trend of a metric over report runs (filtered by suite, scene, material, variant),
    in aligned columns; `*` marks accepted (baseline) runs. Exit 2 when the filters match nothing."""
    from harness.core import settings
    from harness.evaluate import metric_registry
    from harness.pipeline import history

    path = Path(history_path or settings.DEFAULT_HISTORY)
    metrics_ = list(metric_registry.tracked()) if metric == "all" else [metric]
    rows = []
    for m in metrics_:
        for row in history.trend(path, m, scene, create=False, suite=suite, material=material, variant=variant,
                                 with_accepted=True):
            rows.append((m, *row))
    if not rows:
        given = ", ".join(f"{k} {v!r}" for k, v in (("suite", suite), ("scene", scene), ("material", material),
                                                     ("variant", variant)) if v) or "no filter"
        raise HarnessError(f"{path}: no {metric} records match ({given}); `tsmh history --db {path} --metric all` "
                           "lists what is there")
    head = ("run", "date", "suite", "scene", "material", "variant", "metric", "value", "noise floor")
    table = [(f"{r[1]}{'*' if r[9] else ''}", r[2], r[3], r[4], r[5], r[6], r[0], f"{r[7]:.4f}",
              f"{r[8]:.4f}" if r[8] is not None else "–") for r in rows]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *table)]
    right = {0, 7, 8}
    for line in (head, *table):
        click.echo("  ".join(str(x).rjust(w) if i in right else str(x).ljust(w)
                             for i, (x, w) in enumerate(zip(line, widths))).rstrip())
    click.echo("* accepted run (the baseline its suite is gated against)")


@main.command("bench")
@click.option("--json", "json_out", type=click.Path(), help="write the measurements as JSON")
@click.option("--frames", type=int, default=10, show_default=True, help="frames timed per measurement (the median is reported)")
@click.option("--variant", default="paper", show_default=True, help="TSM variant to time")
@click.option("--variants", "pair_variants", help="instead: time these comma-separated variants side by side")
@click.option("--on", "on_scenes", multiple=True, type=click.Path(),
              help="with --variants: time them on these scene files instead, interleaved round by round "
                   "(repeatable; --materials narrows), with the speed-up over the first variant")
@click.option("--materials", "bench_materials", default="", help="with --on: comma-separated Jensen presets")
@click.option("--sweep", is_flag=True, help="also sweep camera and TSM resolution 256..2048 on one model")
@click.option("--references", "ref_scene", type=click.Path(), help="instead: measure the reference rules on this scene")
@click.option("--material", default="Marble", show_default=True, help="with --references or --integrator")
@click.option("--integrator", "integ_scene", type=click.Path(),
              help="instead: where the smooth-dielectric integrator's time goes on this scene (--measure)")
@click.option("--measure", type=click.Choice(["grids", "parts", "samplers"]), default="grids", show_default=True,
              help="with --integrator: candidate grids (time, candidates, same image), the cost of the light walk "
                   "and of the tabled beams, or samplers (mean z-test, noise per second)")
@click.option("--fidelity", type=click.Choice(["oracle", "slab", "scenes", "frames"]),
              help="instead: a fidelity measurement of BENCHMARKS.md (path tracer vs adding-doubling, TSM vs the "
                   "slab closed form, TSM vs dipole on the default scenes, frame times)")
def bench_cmd(json_out, frames, variant, pair_variants, on_scenes, bench_materials, sweep, ref_scene, material,
              integ_scene, measure, fidelity):
    """The paper's Table 1 on this machine (512x512 TSM and camera), per-pass GL timer times;
    with --references, the cost and bias of each Mitsuba boundary/integrator choice; with
    --integrator, where the smooth-dielectric integrator's time goes."""
    if integ_scene:
        from harness.pipeline.bench import integrator as bench_integrator

        rows = bench_integrator.WHAT[measure](integ_scene, material, log=click.echo)
    elif fidelity:
        from harness.pipeline.bench import fidelity as bench_fidelity

        rows = bench_fidelity.WHAT[fidelity](log=click.echo)
    elif pair_variants:
        from harness.pipeline import bench

        if on_scenes:
            rows = bench.interleaved(list(on_scenes), pair_variants.split(","), rounds=frames,
                                     materials=[m for m in bench_materials.split(",") if m] or None, log=click.echo)
        else:
            rows = bench.compare_variants(pair_variants.split(","), frames=frames, log=click.echo)
    elif ref_scene:
        from harness.pipeline.bench import references as bench_references

        rows = bench_references.run(ref_scene, material, log=click.echo)
    else:
        from harness.pipeline import bench

        rows = bench.run(frames=frames, variant=variant, log=click.echo)
        if sweep:
            rows += bench.sweep(frames=frames, variant=variant, log=click.echo)
    if json_out:
        from harness.core import images

        images.write_json(json_out, rows, sort_keys=False)


def _rgb(text: str, option: str) -> tuple:
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    import math

    if len(v) != 3 or not all(math.isfinite(x) and x >= 0 for x in v):
        raise HarnessError(f"{option} {text}: give three finite numbers >= 0 in 1/mm, R,G,B (e.g. 2.19,2.62,3.00)")
    return v


@main.command("profiles")
@click.argument("preset", required=False)
@click.option("--sigma-s-prime", help="instead of PRESET: reduced scattering R,G,B in 1/mm")
@click.option("--sigma-a", help="instead of PRESET: absorption R,G,B in 1/mm")
@click.option("--eta", type=PositiveFinite(), help="relative index of refraction (default: the preset's)")
@click.option("--models", help="comma-separated profiles (default: all of dipole, better_dipole, pbd, cb15, exact)")
@click.option("--json", "json_out", type=click.Path(), help="write every profile's R(r) and totals as JSON")
@click.option("--png", "png_out", type=click.Path(), help="write the log-log plot of r R(r), profiles side by side")
def profiles_cmd(preset, sigma_s_prime, sigma_a, eta, models, json_out, png_out):
    """The ladder of diffusion profiles for one medium: R(r) and its total per channel.

    PRESET is a Jensen 2001 material (`Skin1`), or give --sigma-s-prime, --sigma-a and --eta.
    `exact` is the half-space by Monte Carlo (seconds to a minute per channel the first time,
    then cached). Prints each profile's total beside the exact one, and where the medium lies
    outside the profile's published validity."""
    from harness.core import images
    from harness.physics import materials, profiles as prof
    from harness.present import plots

    if preset and (sigma_s_prime or sigma_a):
        raise HarnessError("give PRESET or --sigma-s-prime/--sigma-a, not both")
    if preset:
        try:
            mat = materials.preset(preset)
        except KeyError as e:
            raise HarnessError(f"PRESET {preset}: {e.args[0]}") from None
        m = prof.Medium.of(mat, eta if eta is not None else mat.eta)
    elif sigma_s_prime and sigma_a:
        ss, sa = _rgb(sigma_s_prime, "--sigma-s-prime"), _rgb(sigma_a, "--sigma-a")
        if eta is None:
            raise HarnessError("--eta is required with --sigma-s-prime/--sigma-a (e.g. --eta 1.3)")
        if any(s + a <= 0 for s, a in zip(ss, sa)):
            raise HarnessError("--sigma-s-prime + --sigma-a must be > 0 in every channel (an empty medium has no profile)")
        m = prof.Medium(np.asarray(ss, float), np.asarray(sa, float), float(eta))
    else:
        raise HarnessError("give a PRESET (e.g. Skin1) or --sigma-s-prime R,G,B --sigma-a R,G,B --eta E")
    if not 1.0 <= m.eta <= 10.0:
        raise HarnessError(f"--eta {m.eta:g}: the profiles need a relative index in [1, 10]")
    try:
        names = prof.parse_models(models)
    except ValueError as e:
        raise HarnessError(f"--models: {e}") from None
    doc = prof.document(m, names)
    click.echo(f"{m.name}: albedo' {', '.join(f'{a:.4f}' for a in m.albedo_prime)}, eta {m.eta:g}")
    click.echo(f"  {'profile':<14} {'total R':>9} {'total G':>9} {'total B':>9}  notes")
    for d in doc["profiles"]:
        notes = "; ".join(d["outside_validity"]) or "-"
        click.echo(f"  {d['name']:<14} " + " ".join(f"{t:>9.4f}" for t in d["total"]) + f"  {notes}")
    if json_out:
        images.write_atomic(Path(json_out), images.json_text(doc))
        click.echo(f"wrote {json_out}")
    if png_out:
        plots.profiles_png(Path(png_out), doc["profiles"], m.name)
        click.echo(f"wrote {png_out}")
