"""`tsmh requires`: which light-path classes a scene's radiance needs, at a tolerance."""
from __future__ import annotations

from pathlib import Path

import click

from harness.cli.base import main
from harness.cli.options import PositiveFinite
from harness.core.errors import HarnessError


@main.command("requires")
@click.argument("scene_file", type=click.Path())
@click.option("--material", help="override the scene's material with a Jensen preset")
@click.option("--tolerance", type=PositiveFinite(), default=0.05, show_default=True,
              help="a class is required where leaving it out misses more than this share of the radiance")
@click.option("--resolution", type=click.IntRange(min=4, max=1024),
              help="render at N x N instead of the scene's camera resolution (shares need few pixels)")
@click.option("--target-noise", type=PositiveFinite(), default=0.05, show_default=True,
              help="the reference's relative noise to stop at (every share carries its standard error)")
@click.option("--time-budget", type=PositiveFinite(), default=900.0, show_default=True,
              help="seconds per reference at most")
@click.option("--no-models", is_flag=True,
              help="only the classes: skip the index-matched reference and the exact-profile straight-path integral")
@click.option("--json", "json_out", type=click.Path(), help="write the document as JSON")
def requires_cmd(scene_file, material, tolerance, resolution, target_noise, time_budget, no_models, json_out):
    """Say which physics SCENE_FILE requires: the path-traced reference split into light-path
    classes (single, multiple, internal_reflection, reentry), each class's share of the object's
    radiance per channel with its standard error, and whether a method that leaves it out would
    miss more than --tolerance ("required"), would not, or whether the noise cannot decide. Also
    what the cheaper models cost against it: the index-matched boundary (is the boundary needed?)
    and the straight-path integral with the exact half-space profile (the geometry part).
    References come from the cache where they hold the classes, else they are rendered."""
    from harness.core import fileio
    from harness.evaluate import requirements
    from harness.reference import mitsuba
    from harness.scene import spec

    if json_out:
        fileio.check_writable(Path(json_out))
    if tolerance >= 1:
        raise HarnessError(f"--tolerance {tolerance:g}: a share of the radiance, in (0, 1) (e.g. 0.05)")
    scene = spec.load(scene_file)
    if material:
        scene = scene.with_material(material)
    if resolution:
        scene = scene.with_resolution(resolution)
    budget = mitsuba.Budget(spp=1 << 30, seconds=time_budget, target_noise=target_noise)
    doc = requirements.assess(scene, budget, tolerance, models=not no_models)
    for line in requirements.text(doc):
        click.echo(line)
    if json_out:
        fileio.write_atomic(Path(json_out), fileio.json_text(doc))
        click.echo(f"wrote {json_out}")
