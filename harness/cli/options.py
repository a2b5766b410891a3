"""What the command modules share: number options that refuse NaN, inf and negatives, the
executor a --cluster option names, an image's coverage, RGB triples, and the records table."""
from __future__ import annotations

import click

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


def _executor(cluster):
    """Where reference passes run: a Dask cluster (workers' versions checked) or this machine."""
    from harness.core import executor
    from harness.reference import mitsuba

    return executor.from_address(cluster, versions=mitsuba.worker_versions)


def _coverage(scene):
    """The object's pixel coverage: the A channel of every EXR the harness writes."""
    from harness.scene import camera
    from harness.scene.case import scene_geometry

    return camera.pixel_coverage(scene.camera, scene_geometry(scene).mesh, notice=True)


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


def _rgb(text: str, option: str) -> tuple:
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    import math

    if len(v) != 3 or not all(math.isfinite(x) and x >= 0 for x in v):
        raise HarnessError(f"{option} {text}: give three finite numbers >= 0 in 1/mm, R,G,B (e.g. 2.19,2.62,3.00)")
    return v


def reference_budget(spp: int, time_budget: float | None, seed: int, force: bool = False):
    """The Mitsuba budget of a command's missing references: --spp, --time-budget (per
    reference; given without an explicit --spp, the time alone decides, as for `render`), --seed
    (0: the reference; another value: an independent replica under its own cache key)."""
    from harness.reference.mitsuba import Budget

    ctx = click.get_current_context()
    explicit_spp = ctx.get_parameter_source("spp") == click.core.ParameterSource.COMMANDLINE
    if time_budget is not None and not explicit_spp:
        spp = 1 << 30
    return Budget(spp=spp, seconds=time_budget, seed=seed, force=force)


def budget_options(f):
    """--time-budget and --seed, as every command that renders missing references takes them."""
    f = click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
                     help="mitsuba: 0 renders (or reuses) the reference; another value an independent replica "
                          "with passes of its own (its own cache entry; the sidecar's replica_seed)")(f)
    return click.option("--time-budget", type=PositiveFinite(),
                        help="mitsuba: seconds per missing reference; without --spp the time alone decides "
                             "(the default --spp no longer caps it)")(f)
