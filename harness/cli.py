"""`tsmh`: the command line. A thin layer: each command parses, calls one library function,
prints. Errors the user can fix print as `FILE: key: message` and exit 2, never a traceback."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from harness.errors import HarnessError


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except HarnessError as e:
            click.echo(str(e), err=True)
            sys.exit(e.exit_code)
        except KeyboardInterrupt:
            click.echo("interrupted: every finished reference pass is kept in the cache; the history "
                       "database has no partial run. Run the same command again to continue.", err=True)
            sys.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="tsm-harness")
def main():
    """Ground-truth validation of Translucent Shadow Maps (TSM) against Mitsuba 3 path tracing.

    Renders one scene spec with the TSM (tsm_gl), the exact dipole integral and a volumetric
    path tracer, and measures the difference (SSIM, FLIP, error maps, concavity flags).
    """


# ------------------------------------------------------------------------------------ scene
@main.group()
def scene():
    """Author and check scene specs (TOML)."""


@scene.command("validate")
@click.argument("files", nargs=-1, required=True, type=click.Path())
def scene_validate(files):
    """Validate scene FILES, their meshes included (readable, a closed outward volume, the camera
    outside it); exit 0 if all are valid, 2 otherwise (`FILE: key.path: message`)."""
    from harness import meshes, spec

    bad = 0
    for f in files:
        try:
            s = spec.load(f)
            # the mesh itself: readable, a closed volume the path tracer can fill, camera outside
            meshes.scene_geometry(s, require_closed=True)
            click.echo(f"{f}: ok ({spec.content_hash(s)[:12]})")
        except HarnessError as e:
            bad += 1
            msg = str(e)
            click.echo(msg if msg.startswith(str(f)) else f"{f}: object: {msg}", err=True)
    sys.exit(2 if bad else 0)


@scene.command("schema")
def scene_schema():
    """Print the scene spec's JSON Schema (for editor completion)."""
    from harness import spec

    click.echo(json.dumps(spec.json_schema(), indent=2))


@scene.command("new")
@click.option("--mesh", type=click.Path(), help="mesh file for the object")
@click.option("--primitive", type=click.Choice(["sphere", "box", "torus", "u_block", "bowl"]))
@click.option("--material", default="Marble", show_default=True, help="Jensen 2001 preset name")
@click.option("--size-mm", type=float, default=10.0, show_default=True, help="largest extent in mm")
@click.option("--resolution", type=int, default=128, show_default=True, help="square image size")
@click.option("-o", "--output", required=True, type=click.Path(), help="spec file to write")
@click.option("--force", is_flag=True, help="overwrite OUTPUT if it exists")
def scene_new(mesh, primitive, material, size_mm, resolution, output, force):
    """Write a valid starting spec: camera framing the object, light at 45 degrees. The mesh is
    checked (readable, a closed volume) before anything is written."""
    from harness import authoring

    if Path(output).exists() and not force:
        raise HarnessError(f"{output}: exists; give --force to overwrite it")
    path = authoring.new_scene(Path(output), mesh=mesh, primitive=primitive, material=material,
                               size_mm=size_mm, resolution=resolution)
    click.echo(f"wrote {path}")


# ------------------------------------------------------------------------------------ materials
@main.command("materials")
@click.option("--json", "as_json", is_flag=True, help="JSON list of objects instead of a table")
def materials_cmd(as_json):
    """The Jensen et al. 2001 measured materials with derived quantities (1/mm, mm)."""
    from harness import materials

    rows = [m.derived() for m in materials.jensen2001().values()]
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title="Jensen et al. 2001 (reduced, isotropic); Rd_total at the material's eta")
    for col in ("name", "sigma_s' 1/mm", "sigma_a 1/mm", "eta", "albedo'", "sigma_tr 1/mm",
                "mfp mm", "Rd_total"):
        t.add_column(col)
    f3 = lambda v: "/".join(f"{x:.3g}" for x in v)  # noqa: E731
    for r in rows:
        t.add_row(r["name"], f3(r["sigma_s_prime_per_mm"]), f3(r["sigma_a_per_mm"]), f"{r['eta']:g}",
                  f3(r["albedo_prime"]), f3(r["sigma_tr_per_mm"]), f3(r["mfp_mm"]), f3(r["rd_total"]))
    Console().print(t)


# ------------------------------------------------------------------------------------ meshes
@main.group()
def mesh():
    """Check and repair meshes for use as closed volumes."""


@mesh.command("check")
@click.argument("file", type=click.Path(exists=True, dir_okay=False))
def mesh_check(file):
    """Report closedness, winding, orientation; exit 0 if FILE can bound a medium, 1 if not."""
    from harness import meshes

    rep = meshes.check(meshes.load_file(Path(file)), file)
    click.echo(f"{file}: {rep.triangles} triangles, watertight={rep.watertight}, "
               f"winding_consistent={rep.winding_consistent}, outward={rep.outward}, "
               f"open_edges={rep.open_edges}, bodies={rep.bodies}")
    for p in rep.problems():
        click.echo(f"  problem: {p}")
    click.echo("  closed volume: " + ("yes" if rep.closed_volume else "no"))
    sys.exit(0 if rep.closed_volume else 1)


@mesh.command("repair")
@click.argument("file", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path())
@click.option("--no-reconstruct", is_flag=True, help="never fall back to voxel reconstruction")
def mesh_repair(file, output, no_reconstruct):
    """Fix winding and orientation, fill holes; reconstruct watertight if that is not enough."""
    from harness import images, meshes

    images.check_writable(Path(output))
    fixed, log = meshes.repair(meshes.load_file(Path(file)), allow_reconstruction=not no_reconstruct)
    for line in log or ["nothing to repair"]:
        click.echo(f"  {line}")
    rep = meshes.check(fixed, output)
    fixed.export(output)
    click.echo(f"wrote {output}: closed volume: {'yes' if rep.closed_volume else 'no'}")
    for p in rep.problems():
        click.echo(f"  could not fix: {p}")
    sys.exit(0 if rep.closed_volume else 1)


def _register_optional():
    """Commands of the upper layers register themselves here (render, compare, report...)."""
    from harness import cli_render  # noqa: F401


_register_optional()
