"""Mesh checks and repair on the shared test meshes, and the procedural solids."""
import numpy as np
import pytest

from harness.core.errors import MeshError
from harness.scene import meshes, spec
from harness.scene import case as case_mod


@pytest.mark.parametrize("name", ["sphere", "box", "torus", "u_block", "bowl"])
def test_primitives_are_closed_outward_volumes(name):
    rep = meshes.check(meshes.primitive(name))
    assert rep.closed_volume and rep.volume > 0


def test_shared_meshes_have_the_documented_properties(shared_meshes):
    horse = meshes.check(meshes.load_file(shared_meshes / "horse.ply"))
    assert horse.watertight and not horse.outward
    bunny = meshes.check(meshes.load_file(shared_meshes / "stanford-bunny.obj"))
    assert not bunny.watertight and bunny.open_edges > 0
    cow = meshes.check(meshes.load_file(shared_meshes / "cow.obj"))
    assert cow.closed_volume
    teapot = meshes.check(meshes.load_file(shared_meshes / "teapot.obj"))
    assert not teapot.closed_volume


def test_repair_flips_the_horse_and_closes_the_bunny(shared_meshes):
    horse, log = meshes.repair(meshes.load_file(shared_meshes / "horse.ply"))
    assert meshes.check(horse).closed_volume and any("flipped" in line for line in log)
    bunny, log = meshes.repair(meshes.load_file(shared_meshes / "stanford-bunny.obj"), allow_reconstruction=False)
    assert meshes.check(bunny).closed_volume


def test_open_teapot_is_refused_for_a_medium(shared_meshes, tmp_path, monkeypatch):
    monkeypatch.setenv("TSMH_MESH_PATH", str(shared_meshes))
    p = tmp_path / "t.toml"
    p.write_text('[object]\nmesh = "teapot.obj"\nsize_mm = 20.0\n')
    s = spec.load(p)
    with pytest.raises(MeshError, match="cannot bound a medium.*open"):
        case_mod.scene_geometry(s, require_closed=True)


def test_mesh_cli_finds_names_on_the_mesh_search_path(shared_meshes, monkeypatch, tmp_path):
    from click.testing import CliRunner

    from harness.cli import main

    monkeypatch.setenv("TSMH_MESH_PATH", str(shared_meshes))
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(main, ["mesh", "check", "horse.ply"])
    assert r.exit_code == 1 and "inward" in r.output          # found by name; its known defect named
    r = CliRunner().invoke(main, ["mesh", "repair", "horse.ply", "-o", str(tmp_path / "h.ply")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["mesh", "check", "nosuch.ply"])
    assert r.exit_code == 2 and "TSMH_MESH_PATH" in r.output and "Traceback" not in r.output


TETRA_V = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
TETRA_F = "f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
BAD_MESHES = {
    # name: (OBJ text, words the refusal must contain)
    "open": (TETRA_V + "f 1 3 2\nf 1 2 4\nf 1 4 3\n", "3 open (boundary) edges"),
    "inverted": (TETRA_V + "f 1 2 3\nf 1 4 2\nf 1 3 4\nf 2 4 3\n", "faces point inward"),
    # two tetrahedra sharing the edge (0,0,0)-(1,0,0): four faces on one edge
    "non-manifold": (TETRA_V + TETRA_F + "v 0 -1 0\nv 0 0 -1\nf 1 5 6\nf 1 2 5\nf 1 6 2\nf 2 6 5\n",
                     "non-manifold: 1 edges are shared by more than two faces"),
}


@pytest.mark.parametrize("kind", sorted(BAD_MESHES))
@pytest.mark.parametrize("renderer", ["tsm", "dipole", "mitsuba"])
def test_one_mesh_check_serves_every_renderer(tmp_path, kind, renderer):
    """Open, inverted and non-manifold meshes are refused by every renderer with the same
    message as `scene validate` (the TSM used to render them with exit 0 and no warning), and
    the non-manifold one no longer reads "not closed: 0 open edges"."""
    from click.testing import CliRunner

    from harness.cli import main

    text, words = BAD_MESHES[kind]
    (tmp_path / "m.obj").write_text(text)
    (tmp_path / "s.toml").write_text('[object]\nmesh = "m.obj"\nsize_mm = 10.0\n[material]\npreset = "Skin1"\n'
                                     '[camera]\norigin_mm = [20.0, 30.0, 40.0]\nresolution = [8, 8]\n')
    r = CliRunner().invoke(main, ["render", str(tmp_path / "s.toml"), "--renderer", renderer, "--spp", "4",
                                  "--samples", "100", "-o", str(tmp_path / "o.exr")])
    assert r.exit_code == 2, r.output
    assert words in r.output and "m.obj" in r.output and "tsmh mesh repair" in r.output, r.output
    assert "0 open" not in r.output
    assert not (tmp_path / "o.exr").exists()
    v = CliRunner().invoke(main, ["scene", "validate", str(tmp_path / "s.toml")])
    assert v.exit_code == 2 and words in v.output, v.output


@pytest.mark.parametrize("fmt", ["ply", "obj"])
def test_meshes_over_the_face_limit_are_refused_before_loading(tmp_path, fmt):
    """A mesh above MAX_FACES is refused from its declared count (PLY header, OBJ face lines)
    in well under a second, naming the limit and how to decimate."""
    import time

    n = meshes.MAX_FACES + 1
    p = tmp_path / f"big.{fmt}"
    if fmt == "ply":   # the header alone: refused before any face is read
        p.write_text(f"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                     f"property float z\nelement face {n}\nproperty list uchar int vertex_indices\nend_header\n")
    else:
        p.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\n" + b"f 1 2 3\n" * n)
    t0 = time.monotonic()
    with pytest.raises(meshes.MeshError) as e:
        meshes.load_file(p)
    assert time.monotonic() - t0 < 5
    assert f"{n:,} faces" in str(e.value) and "Decimate" in str(e.value) and f"{meshes.MAX_FACES:,}" in str(e.value)


def test_pixel_coverage_in_blocks_of_rows_is_the_same_image(monkeypatch):
    """Coverage is traced in blocks of rows (flat memory at 8192 x 8192): any block size gives
    the same image."""
    from harness.scene import camera
    from harness.scene.case import scene_geometry
    from tests.conftest import tiny_sphere

    sc = tiny_sphere("Skin1", res=24)
    mesh = scene_geometry(sc).mesh
    whole = camera.pixel_coverage(sc.camera, mesh)
    monkeypatch.setattr(camera, "COVERAGE_RAYS_PER_BLOCK", 3 * 24 * 16)   # three rows a block
    np.testing.assert_array_equal(camera.pixel_coverage(sc.camera, mesh), whole)
    assert 0 < whole.sum() < whole.size
