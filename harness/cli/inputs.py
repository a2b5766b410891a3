"""`tsmh` commands over the inputs: scene specs (scene), meshes (mesh), the external-renderer
protocol (external) and the material table (materials)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from harness.cli.base import main
from harness.core.errors import HarnessError
from harness.scene import case as case_mod


# ------------------------------------------------------------------------------------ scene
@main.group()
def scene():
    """Author and check scene specs (TOML)."""


@scene.command("validate")
@click.argument("files", nargs=-1, required=True, type=click.Path())
def scene_validate(files):
    """Validate scene FILES, their meshes included (readable, a closed outward volume, the camera
    outside it); exit 0 if all are valid, 2 otherwise (`FILE: key.path: message`)."""
    from harness.scene import spec

    bad = 0
    for f in files:
        try:
            s = spec.load(f)
            # the mesh itself: readable, a closed volume the path tracer can fill, camera outside
            case_mod.scene_geometry(s, require_closed=True)
            implicit = "" if "boundary" in (s.model_fields_set or set()) else " (no [boundary] table: the default)"
            click.echo(f"{f}: ok ({case_mod.content_hash(s)[:12]}); boundary {s.boundary.kind}{implicit}, eta "
                       f"{s.eta_effective:g}")
        except HarnessError as e:
            bad += 1
            msg = str(e)
            click.echo(msg if msg.startswith(str(f)) else f"{f}: object: {msg}", err=True)
    sys.exit(2 if bad else 0)


@main.group()
def external():
    """The external-renderer protocol (README "Validate your own method"): the schemas of the
    documents it exchanges, and a check of your renderer on a tiny scene."""


@external.command("schema")
@click.option("--doc", type=click.Choice(["scene.json", "out.json", "both"]), default="both", show_default=True,
              help="which document's JSON Schema to print")
def external_schema(doc):
    """Print the JSON Schema of scene.json (what the harness writes for your renderer) and of
    out.json (your renderer's optional sidecar), generated from the code that builds them."""
    from harness.methods.external_protocol import schemas

    s = schemas()
    click.echo(json.dumps(s if doc == "both" else s[doc], indent=2))


@external.command("check")
@click.argument("command")
@click.option("--timeout", type=float, default=120.0, show_default=True, help="seconds the command may take")
def external_check(command, timeout):
    """Run COMMAND (a template: {scene_json} {out_exr} {out_json} {workdir} {python}) once on a
    24 x 24 off-centre sphere and report its image's size, alpha, radiance range, coverage
    agreement and orientation, and its timing. Exit 0 when a comparison would accept it, 2 with
    the reason when not."""
    from harness.methods import external as ext

    rep = ext.check_renderer(command, timeout)
    c = rep["coverage"]
    click.echo(f"image: {rep['resolution'][0]} x {rep['resolution'][1]} pixels, "
               f"{'RGBA (alpha = coverage)' if rep['alpha'] else 'RGB (no alpha: coverage from non-zero pixels)'}")
    mean = rep["radiance_mean_on_object"]
    click.echo(f"radiance: max {rep['radiance_max']:.4g}, mean on the object "
               f"{mean:.4g}" if mean is not None else f"radiance: max {rep['radiance_max']:.4g}")
    if c.get("mismatch") is not None:
        click.echo(f"coverage: {c['source']} differs from the object's on {c['mismatch']:.1%} of its area; "
                   "orientation: as expected (row 0 at the top)")
    else:
        click.echo(f"coverage: {c.get('note')}")
    if c.get("note") and c.get("mismatch") is not None:
        click.echo(f"  note: {c['note']}")
    fm = rep["frame_ms"]
    click.echo(f"timing: {rep['wall_s']:.2f} s for the command; frame_ms {fm:.3g} ({rep['frame_ms_source']})")
    if rep["processes_left_running"]:
        click.echo(f"  note: it left {rep['processes_left_running']} process(es) running; they were killed")
    click.echo("ok: a comparison would accept this renderer's output")


@scene.command("schema")
def scene_schema():
    """Print the scene spec's JSON Schema (for editor completion)."""
    from harness.scene import spec

    click.echo(json.dumps(spec.json_schema(), indent=2))


@scene.command("new")
@click.option("--mesh", type=click.Path(), help="mesh file for the object")
@click.option("--primitive", type=click.Choice(["sphere", "box", "torus", "u_block", "bowl"]), help="procedural object instead of a mesh")
@click.option("--material", default="Marble", show_default=True, help="Jensen 2001 preset name")
@click.option("--size-mm", type=float, default=10.0, show_default=True, help="largest extent in mm")
@click.option("--resolution", type=int, default=128, show_default=True, help="square image size")
@click.option("--boundary", type=click.Choice(["smooth_dielectric", "index_matched", "rough_dielectric"]),
              default="smooth_dielectric", show_default=True,
              help="the object's boundary, written as an explicit [boundary] table: smooth_dielectric (the "
                   "material's own eta, the default validation regime), index_matched (eta = 1), "
                   "rough_dielectric (GGX, roughness 0.3; edit it)")
@click.option("-o", "--output", required=True, type=click.Path(), help="spec file to write")
@click.option("--force", is_flag=True, help="overwrite OUTPUT if it exists")
def scene_new(mesh, primitive, material, size_mm, resolution, boundary, output, force):
    """Write a valid starting spec: camera framing the object, light at 45 degrees, the boundary
    explicit. The mesh is checked (readable, a closed volume) before anything is written."""
    from harness.scene import authoring

    if Path(output).exists() and not force:
        raise HarnessError(f"{output}: exists; give --force to overwrite it")
    path = authoring.new_scene(Path(output), mesh=mesh, primitive=primitive, material=material,
                               size_mm=size_mm, resolution=resolution, boundary=boundary)
    click.echo(f"wrote {path}")


# ------------------------------------------------------------------------------------ materials
@main.command("materials")
@click.option("--json", "as_json", is_flag=True, help="JSON list of objects instead of a table")
def materials_cmd(as_json):
    """List Jensen 2001's measured materials, with derived quantities (1/mm, mm).

    One line per colour channel (R, G, B), readable at 80 columns. Rd_total is the dipole's
    total diffuse reflectance at the material's own eta."""
    from harness.physics import materials

    rows = [m.derived() for m in materials.jensen2001().values()]
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    click.echo("Jensen et al. 2001: reduced isotropic coefficients; Rd_total at its own eta")
    head = f"{'material':<11}{'ch':<3}{'sigma_s_p':>10}{'sigma_a':>9}{'eta':>5}{'albedo_p':>9}{'sigma_tr':>9}" \
           f"{'mfp':>8}{'Rd_total':>9}"
    click.echo(head)
    click.echo(f"{'':<14}{'1/mm':>10}{'1/mm':>9}{'':>5}{'':>9}{'1/mm':>9}{'mm':>8}")
    for r in rows:
        for c, ch in enumerate("RGB"):
            name = r["name"] if c == 0 else ""
            eta = f"{r['eta']:g}" if c == 0 else ""
            click.echo(f"{name:<11}{ch:<3}{r['sigma_s_prime_per_mm'][c]:>10.4g}{r['sigma_a_per_mm'][c]:>9.4g}"
                       f"{eta:>5}{r['albedo_prime'][c]:>9.4f}{r['sigma_tr_per_mm'][c]:>9.4g}{r['mfp_mm'][c]:>8.3g}"
                       f"{r['rd_total'][c]:>9.4f}")


# ------------------------------------------------------------------------------------ meshes
@main.group()
def mesh():
    """Check and repair meshes for use as closed volumes."""


def _mesh_arg(file) -> Path:
    """A mesh file given as a path, or a name found on the mesh search path (like a spec's
    `object.mesh`: here, scenes/meshes, TSMH_MESH_PATH)."""
    from harness.scene import meshes

    try:
        return meshes.find_mesh(file, Path.cwd())
    except FileNotFoundError as e:
        raise HarnessError(f"{file}: {e}") from None


@mesh.command("check")
@click.argument("file")
def mesh_check(file):
    """Report closedness, winding, orientation; exit 0 if FILE can bound a medium, 1 if not.
    FILE is a path or a name on the mesh search path (scenes/meshes, TSMH_MESH_PATH)."""
    from harness.scene import meshes

    rep = meshes.check(meshes.load_file(_mesh_arg(file)), file)
    click.echo(f"{file}: {rep.triangles} triangles, watertight={rep.watertight}, "
               f"winding_consistent={rep.winding_consistent}, outward={rep.outward}, "
               f"open_edges={rep.open_edges}, nonmanifold_edges={rep.nonmanifold_edges}, "
               f"degenerate_faces={rep.degenerate_faces}, bodies={rep.bodies}, cavities={rep.cavities}")
    if rep.cavities:
        click.echo(f"  note: a hollow solid with {rep.cavities} cavit{'y' if rep.cavities == 1 else 'ies'}: {rep.CAVITY_NOTE}")
    for p in rep.problems():
        click.echo(f"  problem: {p}")
    click.echo("  closed volume: " + ("yes" if rep.closed_volume else "no"))
    if not rep.closed_volume:
        click.echo(f"  fix: tsmh mesh repair {file} -o {Path(file).stem}-closed.ply (then point object.mesh at it)")
    sys.exit(0 if rep.closed_volume else 1)


@mesh.command("repair")
@click.argument("file")
@click.option("-o", "--output", required=True, type=click.Path(), help="the repaired mesh file (PLY, OBJ or STL)")
@click.option("--no-reconstruct", is_flag=True, help="never fall back to voxel reconstruction")
def mesh_repair(file, output, no_reconstruct):
    """Fix winding and orientation, fill holes; reconstruct watertight if that is not enough.
    FILE is a path or a name on the mesh search path (scenes/meshes, TSMH_MESH_PATH)."""
    from harness.core import fileio
    from harness.scene import meshes

    src = _mesh_arg(file)
    meshes.check_export_path(Path(output))
    fileio.check_writable(Path(output))
    loaded = meshes.load_file(src)
    fixed, log = meshes.repair(loaded, allow_reconstruction=not no_reconstruct)
    for line in log or ["nothing to repair"]:
        click.echo(f"  {line}")
    rep = meshes.check(fixed, output)
    meshes.export(meshes.in_file_units(fixed, loaded), Path(output))
    click.echo(f"wrote {output}: closed volume: {'yes' if rep.closed_volume else 'no'}")
    for p in rep.problems():
        click.echo(f"  could not fix: {p}")
    sys.exit(0 if rep.closed_volume else 1)
