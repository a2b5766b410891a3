"""`tsmh references build`: the committed references of a suite, rendered or refined to a noise target."""
from __future__ import annotations

from pathlib import Path

import click

from harness.cli.base import main
from harness.cli.options import PositiveFinite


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
@click.option("--paths", "paths_resolution", type=click.IntRange(min=4, max=256), default=None,
              help="instead: N x N references that carry each case's light-path classes (the report shows them; "
                   "e.g. --paths 32 --target-noise 0.05)")
@click.option("--quiet", is_flag=True, help="no progress: only the line per reference (else a bar on a terminal, "
                                            "or a line per pass on stderr)")
def references_build(suite, into, seconds, target_noise, scenes, materials, paths_resolution, quiet):
    """Render every missing or too-noisy reference of SUITE into INTO, one line per reference,
    with its progress (spp, seconds, noise, time left) while it renders."""
    from harness.core import fileio
    from harness.pipeline import suite as suite_mod
    from harness.reference import store

    fileio.check_writable_dir(Path(into))
    from harness.reference.budget import Budget

    store.build(suite_mod.load_suite(suite), Path(into), Budget(spp=1 << 24, seconds=seconds, target_noise=target_noise),
                     scenes=scenes.split(",") if scenes else None,
                     materials=materials.split(",") if materials else None, log=click.echo, progress=not quiet,
                     paths_resolution=paths_resolution)
