"""Files the harness did not write are never replaced without --force: an --out folder holding
the user's files, an empty --out, one path given to two outputs, a render's sidecar path
holding a file that is not a sidecar. Each refusal exits 2 before any work, names the file and
the fix, and leaves the user's file byte for byte as it was."""
import json

import pytest
from click.testing import CliRunner

from harness.cli import main
from harness.core import outputs
from tests.cli.test_bad_input import GOOD

SCENE = GOOD   # the bad-input matrix's valid scene: a 16 x 16 Marble sphere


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


# ------------------------------------------------------------------ cost guards before any work

BIG = SCENE.replace("resolution = [16, 16]", "resolution = [8192, 8192]")


@pytest.mark.parametrize("command", [["compare", "{scene}", "--dry-run"], ["compare", "{scene}"],
                                     ["sweep", "{scene}", "--vary", "material.density=1,2", "--dry-run"]])
def test_a_reference_no_machine_here_would_finish_is_refused_before_any_work(tmp_path, command, monkeypatch):
    """8192 x 8192 at the default spp: about a week on 2 cores. Refused with the estimate and
    --force, before the pixel coverage (a billion rays) or a probe pass (half an hour) runs."""
    from harness.reference import mitsuba
    from harness.scene import camera

    def never(*a, **k):
        raise AssertionError("image-sized work before the refusal")

    monkeypatch.setattr(camera, "pixel_coverage", never)
    monkeypatch.setattr(mitsuba, "probe", never)
    p = tmp_path / "big.toml"
    p.write_text(BIG)
    r = _run([a.format(scene=p) for a in command] + ["--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "days" in r.output and "--force" in r.output and "big" in r.output, r.output


@pytest.mark.slow   # 23 s: the probe builds the integrator's tables and compiles its kernels
def test_a_big_image_is_probed_small_and_its_cost_scaled_by_pixels(tmp_path, monkeypatch):
    """The dry run's probe of an image above PROBE_PIXELS_MAX runs at a smaller resolution of
    the same view; the per-sample cost it reports is the full image's (scaled by pixel counts)."""
    from harness.reference import mitsuba
    from harness.scene import spec

    monkeypatch.setattr(mitsuba, "PROBE_PIXELS_MAX", 8 * 8)
    monkeypatch.setattr(mitsuba, "PROBE_SECONDS", 0.5)
    s = spec.parse({**__import__("tomllib").loads(SCENE), "boundary": {"kind": "smooth_dielectric"}}, "s.toml")
    s = s.with_resolution(32, 16)
    seen = []
    from harness.reference import passes

    real = passes.render_pass
    monkeypatch.setattr(passes, "render_pass", lambda task: seen.append(task) or real(task))
    rate = mitsuba.probe(s)
    assert rate["resolution"] == [32, 16] and rate["probe_resolution"] == [11, 6]
    assert rate["spp_s"] > 0 and len(seen) == 3


def test_a_slow_tsm_frame_is_timed_once_and_says_so(monkeypatch, capsys):
    import tsm_gl.renderer as tsm

    from tests.conftest import tiny_sphere

    monkeypatch.setattr(tsm, "SLOW_FRAME_S", 0.0)
    res = tsm.render(tiny_sphere("Skin1", 12), "paper")
    assert len(res.sidecar["frame_ms_all"]) == 1
    assert "timing one frame" in capsys.readouterr().err


def test_a_users_png_beside_the_output_is_not_replaced_by_the_preview(tmp_path, scene):
    """-o photo.exr --png with the user's own photo.png there and no sidecar: refused; after a
    finished render (its sidecar written) the next one may replace its own preview."""
    from PIL import Image

    Image.new("RGB", (4, 4), (200, 10, 10)).save(tmp_path / "photo.png")
    before = (tmp_path / "photo.png").read_bytes()
    args = ["render", str(scene), "--renderer", "dipole", "--samples", "64", "--probes", "0", "--png",
            "-o", str(tmp_path / "photo.exr")]
    r = _run(args)
    assert r.exit_code == 2 and "photo.png" in r.output and "no sidecar" in r.output, r.output
    assert (tmp_path / "photo.png").read_bytes() == before
    (tmp_path / "photo.png").unlink()
    assert _run(args).exit_code == 0 and _run(args).exit_code == 0
