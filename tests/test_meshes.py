"""Mesh checks and repair on the shared test meshes, and the procedural solids."""
import pytest

from harness import meshes, spec
from harness.errors import MeshError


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
        meshes.scene_geometry(s, require_closed=True)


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
