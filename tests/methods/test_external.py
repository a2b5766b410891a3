"""Bring your own method: variant files, the external-renderer protocol, plugins, bad renderers,
and the worked example (screen-space separable SSS) against the half-space closed form."""
import json
import sys
import textwrap

import numpy as np
import pytest
from click.testing import CliRunner

from harness.cli import main
from harness.core.errors import HarnessError, SpecError
from harness.methods import external, registry as methods
from harness.methods.examples import ssss_blur
from harness.physics import optics
from harness.pipeline import compare, suite as suite_mod
from harness.scene import spec
from harness.scene.case import scene_geometry
from tests.conftest import ROOT, tiny_sphere
from tsm_gl import variant_files

EXAMPLE_CMD = "{python} -m harness.methods.examples.ssss_blur {scene_json} {out_exr} {out_json}"


def _scene_file(tmp_path, res=16, material="Skin1"):
    p = tmp_path / "tiny.toml"
    p.write_text(spec.dump(tiny_sphere(material, res)))
    return p


# ------------------------------------------------------------------ variant files

def test_variant_file_equals_the_builtin_it_spells_out(tmp_path, gl):
    f = tmp_path / "mine.toml"
    f.write_text('[variant]\nname = "mine"\ntsm_resolution = 256\n')
    m_file, m_builtin = methods.resolve(str(f)), methods.resolve("tsm_256")
    assert m_file.kind == "tsm_file" and m_file.name == "mine"
    assert m_file.content_hash == m_builtin.content_hash      # same switches, same hash
    other = tmp_path / "other.toml"
    other.write_text('[variant]\ntsm_resolution = 128\n')
    assert methods.resolve(str(other)).content_hash != m_builtin.content_hash
    sc = tiny_sphere("Marble", 24)
    g = scene_geometry(sc)
    a, b = m_file.render(sc, g), m_builtin.render(sc, g)
    assert np.array_equal(a.image, b.image)


@pytest.mark.parametrize("text,key", [
    ('[variant]\ntsm_resoluton = 256\n', "variant.tsm_resoluton"),
    ('[variant]\ntsm_resolution = "256"\n', "variant.tsm_resolution"),
    ('[variant]\ntsm_resolution = 300\n', "variant.tsm_resolution"),
    ('[variant]\nsamples = 10\n', "variant.samples"),
    ('[variant]\nprecision = "float64"\n', "variant.precision"),
    ('[variant]\nbase = "nope"\n', "variant.base"),
    ('[variant]\nname = "paper"\n', "variant.name"),
    ('tsm_resolution = 256\n', "(top level)"),
    ('[variant\n', "(toml)"),
])
def test_bad_variant_files_exit_2_naming_file_and_key(tmp_path, text, key):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(SpecError) as e:
        variant_files.load(f)
    assert str(f) in str(e.value) and key in str(e.value)
    r = CliRunner().invoke(main, ["variants", "--file", str(f)])
    assert r.exit_code == 2 and key in r.output and "Traceback" not in r.output


def test_variants_file_command_shows_the_differences(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text('[variant]\nbase = "fast_half"\nsamples = 13\n')
    r = CliRunner().invoke(main, ["variants", "--file", str(f)])
    assert r.exit_code == 0, r.output
    assert "tsm_resolution=256" in r.output and "global_scale=2" in r.output and "samples=13" in r.output


# ------------------------------------------------------------------ the protocol's scene document

def test_scene_document_matrices_project_each_hit_to_its_pixel(tmp_path):
    """Independent of the renderers: the document's view and projection matrices send the point
    that the harness's primary ray of pixel (i, j) hits back to that pixel's centre."""
    from harness.scene.camera import camera_hits

    sc = tiny_sphere("Marble", 24)
    g = scene_geometry(sc)
    doc = json.loads(json.dumps(external.scene_document(sc, g, tmp_path)))
    mask, pos, _, _ = camera_hits(sc, g)
    V, P = np.array(doc["camera"]["view_matrix"]), np.array(doc["camera"]["projection_matrix"])
    clip = (P @ V @ np.c_[pos, np.ones(len(pos))].T).T
    ndc = clip[:, :2] / clip[:, 3:4]
    W, H = doc["camera"]["resolution"]
    px = np.c_[(ndc[:, 0] + 1) / 2 * W - 0.5, (1 - ndc[:, 1]) / 2 * H - 0.5]
    rows, cols = np.nonzero(mask)
    assert np.allclose(px, np.c_[cols, rows], atol=1e-6)
    # the PLY holds the world-space mesh the harness renders, with its normals
    import trimesh

    m = trimesh.load(doc["geometry"]["ply"], process=False)
    assert np.allclose(m.vertices, g.vertices_mm) and np.allclose(m.vertex_normals, g.normals, atol=1e-6)
    d = doc["material"]["derived"]
    mat = sc.medium
    assert d["rd_total"] == pytest.approx(list(optics.rd_total(
        optics.albedo_prime(np.array(mat.sigma_s_prime_per_mm), np.array(mat.sigma_a_per_mm)),
        optics.A_of_eta(sc.eta_effective))))


# ------------------------------------------------------------------ the worked example vs closed form

@pytest.mark.parametrize("eta,theta_deg", [(1.0, 0.0), (1.3, 0.0), (1.3, 45.0), (1.5, 60.0)])
def test_ssss_on_a_half_space_matches_the_closed_form(tmp_path, eta, theta_deg):
    """A wide slab (a half-space for this material) under parallel light at theta, seen from
    above: the centre is L = Ft(0) / pi * Rd_total * Ft(theta) cos(theta) E (Schlick Fresnel), with
    Rd_total from the closed form (the example integrates its own profile numerically)."""
    t = np.radians(theta_deg)
    sc = spec.parse({"object": {"primitive": "box", "size_mm": [60.0, 20.0, 60.0]},
                     "material": {"sigma_s_prime_per_mm": [1.0, 2.0, 0.5], "sigma_a_per_mm": [0.1, 0.01, 0.3],
                                  "eta": eta},
                     "boundary": {"kind": "smooth_dielectric" if eta > 1 else "index_matched"},
                     "light": {"direction": [float(np.sin(t)), float(-np.cos(t)), 0.0]},
                     "camera": {"origin_mm": [0.0, 60.0, 0.001], "target_mm": [0.0, 10.0, 0.0],
                                "up": [0.0, 0.0, -1.0], "fov_deg": 10.0, "resolution": [32, 32]}})
    doc = json.loads(json.dumps(external.scene_document(sc, scene_geometry(sc), tmp_path)))
    img, side = ssss_blur.render(doc)
    m = sc.medium
    alb = optics.albedo_prime(np.array(m.sigma_s_prime_per_mm), np.array(m.sigma_a_per_mm))
    rd = optics.rd_total(alb, optics.A_of_eta(eta))
    expected = (optics.schlick_transmittance(eta, 1.0) / np.pi * rd
                * optics.schlick_transmittance(eta, np.cos(t)) * np.cos(t))
    assert img[16, 16, :3] == pytest.approx(expected, rel=2e-3)
    assert img[16, 16, 3] == 1.0 and side["frame_ms"] > 0


# ------------------------------------------------------------------ through compare and the CLI

def test_external_command_appears_with_every_field_of_a_builtin(tmp_path, gl):
    scene = _scene_file(tmp_path)
    r = external.ExternalRenderer("ssss", EXAMPLE_CMD, 120)
    res = compare.run([str(scene)], ["paper", "ssss"], None, compare.Options(
        "dipole", tmp_path / "out", dipole_samples=2000, progress=False, log=lambda *a: None, renderers={"ssss": r}))
    assert not res.failures
    paper, ext = res.records
    assert ext["variant"] == "ssss" and ext["method_kind"] == "external" and paper["method_kind"] == "tsm"
    assert set(paper) == set(ext)
    for k in ("flip", "ssim", "rmse", "noise_floor_flip", "flagged_fraction", "frame_ms", "pareto_optimal"):
        assert ext[k] is not None, k
    assert ext["frame_ms_source"] == "the renderer's own sidecar"
    from harness.core import images

    alpha = images.read_exr(tmp_path / "out" / "tiny-Skin1-ssss.exr")[..., 3]   # the renderer's own coverage
    assert set(np.unique(alpha)) == {0.0, 1.0}
    assert (tmp_path / "out" / "tiny-Skin1-ssss.strip.png").exists()


def test_cli_renderer_cmd_is_measured_and_added_to_the_methods(tmp_path, gl):
    scene = _scene_file(tmp_path)
    out = tmp_path / "r.json"
    r = CliRunner().invoke(main, ["compare", str(scene), "--reference", "dipole", "--out", str(tmp_path / "o"),
                                  "--renderer-cmd", f"mine={EXAMPLE_CMD}", "--json", str(out)])
    assert r.exit_code == 0, r.output
    recs = json.loads(out.read_text())
    assert [x["variant"] for x in recs] == ["paper", "mine"]


BAD_RENDERER = textwrap.dedent('''
    import sys, time
    import numpy as np
    import OpenImageIO as oiio
    mode, scene_json, out = sys.argv[1], sys.argv[2], sys.argv[3]
    print("bad renderer starting", mode, file=sys.stderr)
    def write(a):
        o = oiio.ImageOutput.create(out)
        o.open(out, oiio.ImageSpec(a.shape[1], a.shape[0], a.shape[2], oiio.FLOAT))
        o.write_image(a.astype(np.float32)); o.close()
    if mode == "crash":
        print("ValueError: my shader did not compile", file=sys.stderr); sys.exit(3)
    if mode == "hang":
        time.sleep(60)
    if mode == "size":
        write(np.zeros((5, 7, 3)))
    if mode == "nan":
        a = np.zeros((16, 16, 3)); a[3, 4, 1] = np.nan; write(a)
    if mode == "negative":
        a = np.zeros((16, 16, 3)); a[3, 4, 1] = -1.0; write(a)
    if mode == "garbage":
        open(out, "w").write("not an exr")
''')


@pytest.mark.parametrize("mode,what", [
    ("crash", "exited with status 3"), ("hang", "timed out after 2 s"), ("missing", "wrote no image"),
    ("size", "7 x 5 pixels; the camera is 16 x 16"), ("nan", "NaN or inf"), ("negative", "negative values"),
    ("garbage", "not a readable EXR"),
])
def test_bad_renderers_are_named_with_their_stderr_and_the_run_is_kept(tmp_path, gl, mode, what):
    script = tmp_path / "bad.py"
    script.write_text(BAD_RENDERER)
    scene = _scene_file(tmp_path)
    r = CliRunner().invoke(main, ["compare", str(scene), "--reference", "dipole", "--out", str(tmp_path / "o"),
                                  "--variants", "paper", "--renderer-timeout", "2", "--json", str(tmp_path / "r.json"),
                                  "--renderer-cmd", f"broken={sys.executable} {script} {mode} {{scene_json}} {{out_exr}}"])
    assert r.exit_code == 2, r.output
    assert "renderer broken" in r.output and what in r.output and "Traceback" not in r.output
    assert "bad renderer starting" in r.output               # the tail of its stderr
    if mode == "crash":
        assert "my shader did not compile" in r.output
    recs = json.loads((tmp_path / "r.json").read_text())
    assert [x["variant"] for x in recs] == ["paper"]          # the rest of the run is kept


ODD_RENDERER = textwrap.dedent('''
    import json, os, subprocess, sys
    import numpy as np
    import OpenImageIO as oiio
    from harness.methods.examples import ssss_blur
    mode, scene_json, out, out_json = sys.argv[1:5]
    doc = json.load(open(scene_json))
    img, side = ssss_blur.render(doc)
    def write(a, names=None, path=out):
        spec = oiio.ImageSpec(a.shape[1], a.shape[0], a.shape[2], oiio.FLOAT)
        if names:
            spec.channelnames = names
        o = oiio.ImageOutput.create(path)
        o.open(path, spec); o.write_image(np.ascontiguousarray(a, np.float32)); o.close()
    if mode == "flip":
        write(img[::-1])
    elif mode == "mirror":
        write(img[:, ::-1])
    elif mode == "xyz":
        write(img[..., :3], ("X", "Y", "Z"))
    elif mode == "png":
        tmp = out + ".png"
        spec = oiio.ImageSpec(img.shape[1], img.shape[0], 3, oiio.UINT8)
        o = oiio.ImageOutput.create(tmp); o.open(tmp, spec)
        o.write_image(np.clip(img[..., :3] * 255, 0, 255).astype(np.uint8)); o.close(); os.replace(tmp, out)
    elif mode == "huge":
        a = img.copy(); a[2, 3, 0] = 3e38; write(a)
    else:
        write(img)
    sc = {"frame_ms": 1.0}
    if mode == "pass_garbage":
        sc["pass_ms"] = "garbage"
    if mode == "pass_nan":
        open(out_json, "w").write('{"frame_ms": 1.0, "pass_ms": {"blur": NaN}}'); sys.exit(0)
    if mode == "frame_true":
        sc["frame_ms"] = True
    if mode == "frame_huge":
        sc["frame_ms"] = 1e308
    json.dump(sc, open(out_json, "w"))
    if mode == "orphans":   # one child in its group, one escaped by setsid: both outlive the command
        subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
        subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"], start_new_session=True)
    if mode == "ghost":   # a grandchild in a new session with an empty environment: neither group nor token
        g = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"], start_new_session=True, env={})
        open(out + ".ghost", "w").write(str(g.pid))
''')


def _odd_scene(tmp_path):
    """A sphere off the image centre: its silhouette is not symmetric, so a flip shows."""
    p = tmp_path / "odd.toml"
    sc = tiny_sphere("Skin1", 24)
    sc = sc.model_copy(update={"camera": sc.camera.model_copy(update={"target_mm": (4.0, 3.0, 0.0)})})
    p.write_text(spec.dump(sc))
    return p


def _run_odd(tmp_path, mode):
    """`tsmh compare` of the off-centre sphere with `paper` and the odd renderer in `mode`."""
    script = tmp_path / "odd.py"
    script.write_text(ODD_RENDERER)
    out = tmp_path / "r.json"
    r = CliRunner().invoke(main, ["compare", str(_odd_scene(tmp_path)), "--reference", "dipole", "--out",
                                  str(tmp_path / "o"), "--variants", "paper", "--json", str(out), "--renderer-cmd",
                                  f"odd={{python}} {script} {mode} {{scene_json}} {{out_exr}} {{out_json}}"])
    return r, out


@pytest.mark.parametrize("mode,what", [
    ("flip", "upside down"), ("mirror", "mirrored left to right"),
    ("xyz", "channels X, Y, Z"), ("png", "not OpenEXR"), ("huge", "more than 1000 x the light's irradiance"),
    ("pass_garbage", "pass_ms must be an object"), ("pass_nan", "pass_ms['blur'] must be a number"),
    ("frame_true", "frame_ms must be a number"), ("frame_huge", "frame_ms must be a number"),
])
def test_wrong_images_and_sidecars_are_refused_naming_the_fault(tmp_path, gl, mode, what):
    """The audit's silently wrong external results: each is a named failure, the rest of the run
    is kept and --json stays valid JSON."""
    r, out = _run_odd(tmp_path, mode)
    assert r.exit_code == 2, r.output
    assert "renderer odd" in r.output and what in r.output and "Traceback" not in r.output, r.output
    recs = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"invalid JSON token {c}"))
    assert [x["variant"] for x in recs] == ["paper"]


def test_a_good_external_image_passes_the_coverage_check(tmp_path, gl):
    r, out = _run_odd(tmp_path, "good")
    assert r.exit_code == 0, r.output
    rec = json.loads(out.read_text())[1]
    assert rec["coverage_check"]["source"] == "alpha" and rec["coverage_check"]["mismatch"] < 0.1


def test_processes_a_renderer_leaves_behind_are_killed_and_do_not_hold_the_run(tmp_path, gl):
    """A child in the command's group and one escaped by setsid, both sleeping 120 s: the render
    returns when the command exits (not when they do, nor as a timeout), and both are killed."""
    import time

    script = tmp_path / "odd.py"
    script.write_text(ODD_RENDERER)
    r = external.ExternalRenderer("odd", f"{{python}} {script} orphans {{scene_json}} {{out_exr}} {{out_json}}", 60)
    sc = spec.load(_odd_scene(tmp_path))
    t0 = time.monotonic()
    rgb, cov, side = r.render(sc, scene_geometry(sc))
    assert time.monotonic() - t0 < 50
    assert side["processes_left_running"] == 2
    time.sleep(0.5)
    left = [d for d in __import__("pathlib").Path("/proc").iterdir() if d.name.isdigit()
            and b"TSMH_RENDER_TOKEN=" in _environ(d)]
    assert not left, left


def test_a_descendant_in_a_new_session_with_an_empty_environment_is_killed(tmp_path, gl):
    """Neither the process group nor the environment token finds it: this process adopts it as
    child subreaper when the command exits, kills it and collects it (no zombie)."""
    import os
    import time

    if not __import__("sys").platform.startswith("linux"):
        pytest.skip("child subreapers are Linux's")
    script = tmp_path / "odd.py"
    script.write_text(ODD_RENDERER)
    seen = {}
    real = external.reap

    def spy(pgid, token):   # the ghost's pid, read before the workdir (and the file) are removed
        ghost = next(__import__("pathlib").Path(__import__("tempfile").gettempdir()).glob("tsmh-odd-*/out.exr.ghost"), None)
        if ghost and "pid" not in seen:
            seen["pid"] = int(ghost.read_text())
        return real(pgid, token)

    external.reap = spy
    try:
        r = external.ExternalRenderer("odd", f"{{python}} {script} ghost {{scene_json}} {{out_exr}} {{out_json}}", 60)
        sc = spec.load(_odd_scene(tmp_path))
        rgb, cov, side = r.render(sc, scene_geometry(sc))
    finally:
        external.reap = real
    assert "pid" in seen
    assert side["processes_left_running"] >= 1
    time.sleep(0.2)
    with pytest.raises(ProcessLookupError):
        os.kill(seen["pid"], 0)


def _environ(d):
    try:
        return (d / "environ").read_bytes()
    except OSError:
        return b""


@pytest.mark.parametrize("how", ["bare", "not executable"])
def test_a_script_that_cannot_start_is_told_how(tmp_path, how):
    """`lambert.py ...` (a file here, but a bare name is looked up on PATH) and a file without
    the executable bit: the message says to start it through {python}."""
    script = tmp_path / "lambert.py"
    script.write_text("print('hi')\n")
    cmd = "lambert.py {scene_json} {out_exr}" if how == "bare" else "./lambert.py {scene_json} {out_exr}"
    r = external.ExternalRenderer("lam", cmd, 30, str(tmp_path))
    sc = tiny_sphere("Skin1", 8)
    with pytest.raises(external.RendererError) as e:
        r.render(sc, scene_geometry(sc))
    assert "{python}" in str(e.value) and "lambert.py ..." in str(e.value), str(e.value)


def test_renderer_declarations_are_checked_before_any_work(tmp_path):
    for decl, what in [("noequals", "NAME="), ("x=run {scene_json}", "{out_exr}"),
                       ("x=run {out_exr} {sceen_json}", "unknown placeholder"), ("b@d=run {out_exr}", "renderer name")]:
        r = CliRunner().invoke(main, ["compare", str(_scene_file(tmp_path)), "--renderer-cmd", decl,
                                      "--out", str(tmp_path / "o")])
        assert r.exit_code == 2 and what in r.output, (decl, r.output)
    r = CliRunner().invoke(main, ["compare", str(_scene_file(tmp_path)), "--variants", "nosuch",
                                  "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "unknown method 'nosuch'" in r.output and "--renderer-cmd" in r.output


def test_plugin_entry_point_is_a_method(monkeypatch, tmp_path, gl):
    from importlib import metadata

    ep = metadata.EntryPoint(name="ssss_inproc", value="harness.methods.examples.ssss_blur:render", group=external.PLUGIN_GROUP)
    real = metadata.entry_points
    monkeypatch.setattr(metadata, "entry_points", lambda **kw: [ep] if kw.get("group") == external.PLUGIN_GROUP
                        else real(**kw))
    m = methods.resolve("ssss_inproc")
    assert m.kind == "plugin"
    res = compare.run([str(_scene_file(tmp_path))], ["ssss_inproc"], None, compare.Options(
        "dipole", dipole_samples=1000, progress=False, log=lambda *a: None))
    assert res.records[0]["method_kind"] == "plugin" and res.records[0]["flip"] is not None


# ------------------------------------------------------------------ suites

def test_suite_renderers_and_variant_files_resolve_relative_to_the_suite(tmp_path):
    (tmp_path / "tiny.toml").write_text(spec.dump(tiny_sphere("Skin1")))
    (tmp_path / "mine.toml").write_text("[variant]\nlocal_size = 5\n")
    suite = tmp_path / "s.toml"
    suite.write_text('scenes = ["tiny.toml"]\nvariants = ["paper", "mine.toml"]\n'
                     f'[[renderers]]\nname = "ssss"\ncommand = "{EXAMPLE_CMD}"\n')
    s = suite_mod.load_suite(str(suite))
    assert s.variants == ["paper", "mine.toml", "ssss"] and s.renderers["ssss"].cwd == str(tmp_path)
    suite.write_text('scenes = ["tiny.toml"]\nvariants = ["paper", "nosuch"]\n')
    with pytest.raises(SpecError) as e:
        suite_mod.load_suite(str(suite))
    assert "variants" in str(e.value) and "nosuch" in str(e.value)
    suite.write_text('scenes = ["tiny.toml"]\n[[renderers]]\nname = "x"\ncommand = "run {scene_json}"\n')
    with pytest.raises(SpecError) as e:
        suite_mod.load_suite(str(suite))
    assert "renderers[0]" in str(e.value) and "{out_exr}" in str(e.value)


def test_default_suite_has_the_worked_example():
    s = suite_mod.load_suite("default")
    assert "ssss" in s.variants and s.renderers["ssss"].command.startswith("{python} -m harness.methods.examples.ssss_blur")


def test_check_image_refuses_coverage_above_one():
    with pytest.raises(HarnessError, match="coverage"):
        external.check_image("r", np.full((2, 2, 4), 2.0), (2, 2))
    rgb, cov = external.check_image("r", np.full((2, 2, 4), 0.5), (2, 2))
    assert rgb.shape == (2, 2, 3) and cov.shape == (2, 2)
    _ = ROOT


def test_variant_files_work_in_render_and_bench(tmp_path, gl):
    scene = _scene_file(tmp_path)
    f = tmp_path / "mine.toml"
    f.write_text('[variant]\nname = "mine"\ntsm_resolution = 128\nglobal_scale = 4\n')
    out = tmp_path / "o.exr"
    r = CliRunner().invoke(main, ["render", str(scene), "--variant", str(f), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert json.loads(out.with_suffix(".json").read_text())["variant"] == "mine"
    j = tmp_path / "b.json"
    r = CliRunner().invoke(main, ["bench", "--variants", f"paper,{f}", "--on", str(scene), "--frames", "3",
                                  "--json", str(j)])
    assert r.exit_code == 0, r.output
    rows = json.loads(j.read_text())
    assert [x["variant"] for x in rows] == ["paper", str(f)] and rows[0]["speedup_vs_first"] == 1.0
    assert all(x["frame_ms_q1"] <= x["frame_ms"] <= x["frame_ms_q3"] for x in rows)


def test_the_committed_protocol_schema_is_the_codes_and_every_document_meets_it(tmp_path):
    """harness/schemas/external_protocol.schema.json is what `tsmh external schema` prints (from
    harness/methods/external_protocol.py, through which every scene.json is built), and a real
    scene.json validates against it."""
    import jsonschema

    from harness.methods.external_protocol import schemas

    committed = json.loads((ROOT / "harness" / "schemas" / "external_protocol.schema.json").read_text())
    assert committed == json.loads(json.dumps(schemas())), "regenerate: tsmh external schema > harness/schemas/external_protocol.schema.json"
    sc = spec.load(ROOT / "scenes" / "u_block.toml")
    doc = external.scene_document(sc, scene_geometry(sc), tmp_path)
    jsonschema.validate(doc, committed["scene.json"])
    jsonschema.validate({"frame_ms": 3.0, "pass_ms": {"a": 1.0}, "device": "gpu"}, committed["out.json"])


def test_external_check_reports_a_good_renderer_and_names_a_bad_one(tmp_path):
    r = CliRunner().invoke(main, ["external", "check", EXAMPLE_CMD])
    assert r.exit_code == 0, r.output
    assert "image: 24 x 24 pixels, RGBA" in r.output and "orientation: as expected" in r.output and "timing:" in r.output
    script = tmp_path / "odd.py"
    script.write_text(ODD_RENDERER)
    r = CliRunner().invoke(main, ["external", "check", f"{{python}} {script} flip {{scene_json}} {{out_exr}} {{out_json}}"])
    assert r.exit_code == 2 and "upside down" in r.output, r.output


def test_a_failing_tsm_variant_is_a_reported_failure_and_the_run_goes_on(tmp_path, gl, monkeypatch):
    """Any kind of method that fails (here a TSM variant whose renderer raises an unforeseen
    error) becomes a MethodError: one entry in `failures`, every other record kept."""
    import tsm_gl.renderer as tsm

    real = tsm.render

    def flaky(scene, variant):
        if getattr(variant, "name", variant) == "tsm_256":
            raise RuntimeError("GL_OUT_OF_MEMORY (simulated)")
        return real(scene, variant)

    monkeypatch.setattr(tsm, "render", flaky)
    res = compare.run([str(_scene_file(tmp_path))], ["paper", "tsm_256", "fastest"], None, compare.Options(
        "dipole", dipole_samples=1000, progress=False, log=lambda *a: None))
    assert [r["variant"] for r in res.records] == ["paper", "fastest"]
    assert len(res.failures) == 1 and res.failures[0]["variant"] == "tsm_256"
    assert "GL_OUT_OF_MEMORY" in res.failures[0]["error"]


# in `make test-slow`: on a loaded 2-core CI run the command once outlived the 60 s wait after
# SIGTERM. The window then suspected (a signal while Popen returns, before the guarded wait) is now
# guarded, and repeated runs beside three CPU hogs pass; the failure itself was not reproduced.
@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP"])
def test_sigterm_kills_the_renderer_tree_and_removes_its_folder(tmp_path, sig):
    """SIGTERM and SIGHUP unwind like SIGINT: the external renderer (in its own session) and its
    children are killed, its temporary folder is removed, the exit status is 128 + the signal and
    the message says what was kept."""
    import os
    import signal
    import subprocess
    import time

    scene = tmp_path / "s.toml"
    scene.write_text(spec.dump(tiny_sphere("Skin1")))
    pidfile = tmp_path / "pid"
    sleeper = tmp_path / "sleeper.py"
    sleeper.write_text("import os, sys, time\nopen(sys.argv[1], 'w').write(str(os.getpid()))\ntime.sleep(300)\n")
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    env = dict(os.environ, TMPDIR=str(tmpdir))
    cmd = [sys.executable, "-m", "harness", "compare", str(scene), "--variants", "slow", "--reference", "dipole",
           "--out", str(tmp_path / "out"), "--renderer-cmd", f"slow={{python}} {sleeper} {pidfile} {{out_exr}}"]
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not pidfile.exists() or not pidfile.read_text():
        assert p.poll() is None, p.communicate()
        assert time.monotonic() - t0 < 240, "the renderer never started"
        time.sleep(0.2)
    child = int(pidfile.read_text())
    p.send_signal(getattr(signal, sig))
    out, err = p.communicate(timeout=60)
    assert p.returncode == 128 + getattr(signal, sig), (p.returncode, err[-2000:])
    assert f"terminated ({sig})" in err and "Traceback" not in err, err[-2000:]
    time.sleep(0.5)
    with pytest.raises(ProcessLookupError):
        os.kill(child, 0)
    assert not [d for d in tmpdir.iterdir() if d.name.startswith("tsmh-slow-")]


def test_a_renderers_control_characters_are_printed_escaped(tmp_path):
    """A failing renderer's stderr reaches the terminal with its control characters escaped (an
    escape sequence could retitle or rewrite the user's terminal)."""
    scene = tmp_path / "s.toml"
    scene.write_text(spec.dump(tiny_sphere("Skin1")))
    bad = tmp_path / "bad.py"
    bad.write_text("import sys\nsys.stderr.write('boom \\x1b]0;owned\\x07 \\x1b[2J done\\n')\nsys.exit(3)\n")
    r = CliRunner().invoke(main, ["compare", str(scene), "--variants", "bad", "--reference", "dipole",
                                  "--out", str(tmp_path / "o"), "--renderer-cmd", f"bad={{python}} {bad} {{out_exr}}"])
    assert "\x1b" not in r.output and "\x07" not in r.output, repr(r.output[-500:])
    assert "boom \\x1b]0;owned\\x07" in r.output, r.output[-800:]
