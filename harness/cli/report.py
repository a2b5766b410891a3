"""`tsmh report`, `accept` and `history`: the accuracy report, its baseline and its trend."""
from __future__ import annotations

import sys
from pathlib import Path

import click

from harness.cli.base import main
from harness.cli.options import PositiveFinite, _executor, budget_options
from harness.core.errors import HarnessError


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
@click.option("--probe", is_flag=True, help="with --dry-run: measure each missing reference with a probe of small "
              "passes (tens of seconds each) instead of estimating it from the stored references' rates")
@click.option("--force", is_flag=True, help="do what is refused otherwise: write into an --out folder that holds "
              "files the harness did not write; render a reference estimated to take more than a day here")
@click.option("--csv", "csv_out", type=click.Path(), help="also write the records as CSV here (OUT/records.csv has "
              "them always)")
@budget_options
def report_cmd(suite, out_dir, history_path, accept, baseline, tolerance, cluster, require_baseline, dry_run, probe,
               force, csv_out, time_budget, seed):
    """The accuracy report: renders what is missing, compares, writes index.html and report.json
    (default folder: reports/<date>-<time>-<suite>/, with reports/latest-<suite> pointing at it),
    appends to the history database; exits 1 when a metric regressed (or, with
    --require-baseline, when there was no baseline to gate against)."""
    from harness.core import outputs
    from harness.pipeline import report

    if out_dir is not None:
        outputs.check_folder(out_dir, "--out", force)   # report.run marks it once the suite has loaded
    if csv_out:
        from harness.core import fileio

        fileio.check_writable(Path(csv_out))
    if dry_run:
        from harness.pipeline import compare, suite as suite_mod

        s = suite_mod.load_suite(suite)
        compare.dry_run(s.scenes, s.variants, s.materials or None, compare.Options(
            "mitsuba", budget=report.suite_budget(s, time_budget, seed, force), renderers=s.renderers,
            base_dir=s.base_dir, log=click.echo, executor=_executor(cluster) if cluster else None, probe=probe))
        return

    ex = _executor(cluster)
    gating = report.Gating(Path(history_path) if history_path else None, accept, baseline, tolerance, require_baseline)
    r = report.run(suite, Path(out_dir) if out_dir else None, gating, executor=ex,
                   budget=report.suite_budget(suite, time_budget, seed, force))
    for reg in r["regressions"]:
        click.echo(f"REGRESSION {reg['scene']}/{reg['material']}/{reg['variant']} {reg['metric']}: "
                   f"{reg['baseline']:.4f} -> {reg['now']:.4f} (floor {reg['noise_floor']:.4f})")
    gate_bad = [v for v in r.get("verdicts", []) if v["verdict"] in ("FAIL", "UNDECIDED")]
    for v in gate_bad:
        click.echo(v["line"])
    if csv_out:
        from harness.core import fileio

        fileio.write_atomic(csv_out, (r["out_dir"] / "records.csv").read_text())   # renamed over a link, never through it
        click.echo(f"wrote {csv_out}")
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
@click.option("--csv", "csv_out", type=click.Path(), help="also write the rows as CSV")
def history_cmd(metric, scene, suite, material, variant, history_path, csv_out):
    """Print the trend of a metric over report runs (filtered by suite, scene, material, variant),
    in aligned columns; `*` marks accepted (baseline) runs. Exit 2 when the filters match nothing.
    --suite takes a suite's name or its file (runs are stored under the file's stem)."""
    from harness.core import settings
    from harness.evaluate import metric_registry
    from harness.pipeline import history

    if suite and suite.endswith(".toml"):
        suite = Path(suite).stem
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
    if any(r[9] for r in rows):
        click.echo("* accepted run (the baseline its suite is gated against)")
    if csv_out:
        _history_csv(Path(csv_out), rows)


def _history_csv(path: Path, rows: list) -> None:
    import csv
    import io

    from harness.core import fileio

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run", "date", "suite", "scene", "material", "variant", "metric", "value", "noise_floor", "accepted"])
    for r in rows:
        w.writerow([r[1], r[2], r[3], r[4], r[5], r[6], r[0], r[7], "" if r[8] is None else r[8], int(bool(r[9]))])
    fileio.write_atomic(path, buf.getvalue())
    click.echo(f"wrote {path}")


@main.command("diff")
@click.argument("run_a")
@click.argument("run_b")
@click.option("--db", "history_path", type=click.Path(), help="for run ids: default reports/history.sqlite")
@click.option("--all", "show_all", is_flag=True, help="also list the changes within the noise")
@click.option("--json", "json_out", type=click.Path(), help="write every row (changes, floors, verdicts) as JSON")
def diff_cmd(run_a, run_b, history_path, show_all, json_out):
    """What changed from RUN_A to RUN_B, record by record: each metric's change beside the two
    runs' combined noise floor, and which moved beyond it (worse or better). A run is a report
    or compare folder (report.json, records.json) or a history run id. Exit 0."""
    from harness.core import settings
    from harness.core import fileio
    from harness.evaluate import metric_registry
    from harness.pipeline import diff

    path = Path(history_path or settings.DEFAULT_HISTORY)
    res = diff.compare_runs(diff.load_run(run_a, path), diff.load_run(run_b, path))
    moved = [r for r in res["rows"] if r["verdict"] != "noise"]
    click.echo(f"A: {res['a']}\nB: {res['b']}")
    shown = res["rows"] if show_all else moved
    head = ("scene", "material", "method", "metric", "A", "B", "B - A", "floor", "")
    table = [(r["scene"], r["material"], r["variant"], metric_registry.titles().get(r["metric"], r["metric"]),
              f"{r['a']:.4f}", f"{r['b']:.4f}", f"{r['change']:+.4f}", f"{r['floor']:.4f}",
              r["verdict"].upper() if r["verdict"] != "noise" else "") for r in shown]
    if table:
        widths = [max(len(str(x)) for x in col) for col in zip(head, *table)]
        for line in (head, *table):
            click.echo("  ".join(str(x).rjust(w) if 4 <= i <= 7 else str(x).ljust(w)
                                 for i, (x, w) in enumerate(zip(line, widths))).rstrip())
    n_rec = len({(r["scene"], r["material"], r["variant"]) for r in res["rows"]})
    click.echo(f"{len(moved)} of {len(res['rows'])} metric values moved beyond the combined noise floor "
               f"({sum(r['verdict'] == 'worse' for r in moved)} worse, {sum(r['verdict'] == 'better' for r in moved)} "
               f"better) over {n_rec} records in both runs")
    for side, keys in (("A", res["only_a"]), ("B", res["only_b"])):
        if keys:
            click.echo(f"only in {side}: " + ", ".join("/".join(k) for k in keys))
    if json_out:
        fileio.write_json(json_out, res, sort_keys=False)
        click.echo(f"wrote {json_out}")
