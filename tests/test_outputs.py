"""Files the harness did not write are never replaced without --force: an --out folder holding
the user's files, an empty --out, one path given to two outputs, a render's sidecar path
holding a file that is not a sidecar. Each refusal exits 2 before any work, names the file and
the fix, and leaves the user's file byte for byte as it was."""
import json

import pytest
from click.testing import CliRunner

from harness.cli import main
from harness.core import outputs

SCENE = """
[camera]
origin_mm = [0.0, 0.0, 40.0]
resolution = [12, 12]
[object]
primitive = "sphere"
size_mm = 10.0
[material]
preset = "Marble"
"""


def _run(args):
    return CliRunner().invoke(main, args, catch_exceptions=False)


@pytest.fixture
def scene(tmp_path):
    p = tmp_path / "scene.toml"
    p.write_text(SCENE)
    return p


@pytest.mark.parametrize("command", [
    ["compare", "{scene}", "--reference", "dipole"],
    ["compare", "{scene}", "--reference", "dipole", "--dry-run"],
    ["sweep", "{scene}", "--vary", "material.density=1,2", "--reference", "dipole"],
    ["report"],
    ["report", "--dry-run"],
])
def test_an_out_folder_of_the_users_files_is_refused_and_left_alone(tmp_path, scene, command):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "index.html").write_text("<p>my own page</p>")
    (out / "records.json").write_text('{"mine": true}')
    before = sorted(p.name for p in out.iterdir())
    r = _run([a.format(scene=scene) for a in command] + ["--out", str(out)])
    assert r.exit_code == 2, r.output
    assert "did not write" in r.output and "index.html" in r.output and "--force" in r.output, r.output
    assert sorted(p.name for p in out.iterdir()) == before
    assert (out / "index.html").read_text() == "<p>my own page</p>"


@pytest.mark.parametrize("command", [["compare", "{scene}"], ["sweep", "{scene}", "--vary", "material.density=1,2"],
                                     ["report"]])
def test_an_empty_out_is_refused(tmp_path, scene, command, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = _run([a.format(scene=scene) for a in command] + ["--out", ""])
    assert r.exit_code == 2 and "--out is empty" in r.output, r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.toml"]


@pytest.mark.parametrize("pair", [("--json", "--junit"), ("--json", "OUT/records.json")])
def test_one_path_for_two_outputs_is_refused(tmp_path, scene, pair):
    out = tmp_path / "out"
    args = ["compare", str(scene), "--reference", "dipole", "--out", str(out)]
    if pair[1] == "OUT/records.json":
        args += ["--json", str(out / "records.json")]
    else:
        args += ["--json", str(tmp_path / "a.xml"), "--junit", str(tmp_path / "a.xml")]
    r = _run(args)
    assert r.exit_code == 2 and "both name" in r.output, r.output
    assert not (tmp_path / "a.xml").exists() and not out.exists()


def test_a_folder_the_harness_wrote_is_written_again_and_force_writes_into_a_users(tmp_path, scene):
    out = tmp_path / "out"
    args = ["compare", str(scene), "--variants", "paper", "--reference", "dipole", "--out", str(out)]
    assert _run(args).exit_code == 0
    assert (out / outputs.MARKER).is_file() and (out / "index.html").is_file()
    assert _run(args).exit_code == 0, "the harness's own folder is its to write again"
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    assert _run(args[:-1] + [str(mine)]).exit_code == 2
    r = _run(args[:-1] + [str(mine), "--force"])
    assert r.exit_code == 0, r.output
    assert (mine / "notes.txt").read_text() == "keep" and (mine / "index.html").is_file()


def test_pages_from_before_the_marker_are_recognised_by_their_title(tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    (old / "index.html").write_text('<!doctype html>\n<html lang="en"><head><meta charset="utf-8">'
                                    "<title>TSM accuracy report: ad-hoc compare 2026-01-01</title>")
    (old / "records.json").write_text("{}")
    assert outputs.foreign_entries(old) == []
    (old / "index.html").write_text("<title>My report</title>")
    assert outputs.foreign_entries(old) == ["index.html", "records.json"]


def test_a_sidecar_path_holding_another_file_is_refused(tmp_path, scene):
    out = tmp_path / "x.exr"
    (tmp_path / "x.json").write_text('{"my": "settings"}')
    args = ["render", str(scene), "--renderer", "dipole", "--samples", "64", "--probes", "0", "-o", str(out)]
    r = _run(args)
    assert r.exit_code == 2 and "x.json" in r.output and "not a render's sidecar" in r.output, r.output
    assert json.loads((tmp_path / "x.json").read_text()) == {"my": "settings"} and not out.exists()
    assert _run(args + ["--force"]).exit_code == 0
    assert outputs.is_sidecar(tmp_path / "x.json")
    assert _run(args).exit_code == 0, "a render may replace its own sidecar"


def test_a_derived_image_path_holding_another_file_is_refused(tmp_path, scene):
    out = tmp_path / "y.exr"
    (tmp_path / "y.var.exr").write_text("not an image")
    r = _run(["render", str(scene), "--renderer", "dipole", "--samples", "64", "--probes", "0", "-o", str(out)])
    assert r.exit_code == 2 and "y.var.exr" in r.output, r.output
    assert (tmp_path / "y.var.exr").read_text() == "not an image"
