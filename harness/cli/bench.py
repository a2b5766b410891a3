"""`tsmh bench`: timings and fidelity measurements written to BENCHMARKS.md."""
from __future__ import annotations

import click

from harness.cli.base import main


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
@click.option("--measure", type=click.Choice(["grids", "parts", "variance", "strategies", "samplers", "channels", "speed", "lanes", "guiding", "levers"]), default="grids", show_default=True,
              help="with --integrator: grids (candidates, time, same image), parts (the cost of the light walk and "
                   "of the tabled beams), variance (which strategy carries the noise), strategies (the "
                   "camera part split by strategy: each one's share of the mean and of the variance), samplers (mean z-test, noise "
                   "per second), channels (uniform free-flight channel probabilities against those chosen from "
                   "pilot passes), speed (time to 2% and 1% noise, old integrator against new, at the scene's "
                   "resolution), lanes (lane use and time, Mitsuba's loop against path regeneration), guiding "
                   "(guided camera walks against classical: speed-up, tail share, z per quadrant) or levers "
                   "(every speed lever against the estimator without them, at the production choices: time "
                   "to 2% and 1%, tail share, skipped ray casts, z per quadrant)")
@click.option("--cost-model", "cost_model", is_flag=True,
              help="instead: fit the counted-work cost model (what a reference's pilot weighs instead of seconds) "
                   "on the --on scenes x --materials, and compare its choices with the clock's")
@click.option("--fidelity", type=click.Choice(["oracle", "slab", "scenes", "frames"]),
              help="instead: a fidelity measurement of BENCHMARKS.md (path tracer vs adding-doubling, TSM vs the "
                   "slab closed form, TSM vs dipole on the default scenes, frame times)")
def bench_cmd(json_out, frames, variant, pair_variants, on_scenes, bench_materials, sweep, ref_scene, material,
              integ_scene, measure, cost_model, fidelity):
    """The paper's Table 1 on this machine (512x512 TSM and camera), per-pass GL timer times;
    with --references, the cost and bias of each Mitsuba boundary/integrator choice; with
    --integrator, where the smooth-dielectric integrator's time goes."""
    if cost_model:
        from harness.pipeline.bench import cost_model as bench_cost_model

        if not on_scenes:
            raise click.UsageError("--cost-model needs the scenes to fit on: --on SCENE (repeatable), e.g. "
                                   "--on scenes/sphere.toml --on scenes/u_block.toml")
        rows = bench_cost_model.run(list(on_scenes), [m for m in bench_materials.split(",") if m] or
                                    ["Skin1", "Marble", "Ketchup"], log=click.echo)
    elif integ_scene:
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
        from harness.core import fileio

        fileio.write_json(json_out, rows, sort_keys=False)
