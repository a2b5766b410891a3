"""Bad input, as a new user makes it: every case exits 2 with a message that names the file or
option, the key and the offending value, never a traceback, and never writes a wrong result.

The matrix covers each class of bad input: non-finite or overflowing numbers, coerced types,
out-of-model eta, camera inside the object, numeric CLI options, unknown names, unreadable or
wrong files, unwritable outputs, bad suites, bad history databases. `test_matrix_size` prints
how many cases run.
"""
import sqlite3

import pytest
from click.testing import CliRunner

from harness.cli import main

GOOD = """
[camera]
origin_mm = [0.0, 0.0, 40.0]
resolution = [16, 16]
[object]
primitive = "sphere"
size_mm = 10.0
[material]
preset = "Marble"
"""

SPEC_CASES = [
    # (what is wrong, toml text, key path that must be named, value that must be named or None)
    ("density inf", GOOD + "density = inf\n", "material.density", None),
    ("density huge", GOOD + "density = 1e308\n", "material.density", None),
    ("sigma huge", GOOD.replace('preset = "Marble"', "sigma_s_prime_per_mm = [1e300, 1, 1]\nsigma_a_per_mm = [0.1, 0.1, 0.1]"),
     "material.sigma_s_prime_per_mm", "1e+300"),
    ("irradiance overflow", GOOD + "[light]\nirradiance = [1e39, 1, 1]\n", "light.irradiance", "1e+39"),
    ("nan origin", GOOD.replace("origin_mm = [0.0, 0.0, 40.0]", "origin_mm = [nan, 0.0, 40.0]"), "camera.origin_mm", "nan"),
    ("inf target", GOOD.replace("resolution = [16, 16]", "resolution = [16, 16]\ntarget_mm = [inf, 0.0, 0.0]"),
     "camera.target_mm", "inf"),
    ("nan up", GOOD.replace("resolution = [16, 16]", "resolution = [16, 16]\nup = [nan, 1.0, 0.0]"), "camera.up", "nan"),
    ("inf position", GOOD.replace("size_mm = 10.0", "size_mm = 10.0\nposition_mm = [inf, 0, 0]"), "object.position_mm", "inf"),
    ("nan rotation", GOOD.replace("size_mm = 10.0", "size_mm = 10.0\nrotation_deg = [nan, 0, 0]"), "object.rotation_deg", "nan"),
    ("bool resolution", GOOD.replace("resolution = [16, 16]", "resolution = [true, true]"), "camera.resolution", "True"),
    ("string resolution", GOOD.replace("resolution = [16, 16]", 'resolution = ["32", "32"]'), "camera.resolution", "'32'"),
    ("bool size", GOOD.replace("size_mm = 10.0", "size_mm = true"), "object.size_mm", "True"),
    ("eta beyond the model", GOOD + "eta = 5.0\n", "material.eta", None),
    ("smooth alias", GOOD + '[boundary]\nkind = "smooth"\n', "boundary.kind", "smooth"),
    ("roughness on smooth", GOOD + '[boundary]\nkind = "smooth_dielectric"\nroughness = 0.3\n', "boundary", None),
    ("rough at eta 1", GOOD + 'eta = 1.0\n[boundary]\nkind = "rough_dielectric"\nroughness = 0.3\n', "boundary.kind", None),
    # 1 + 2e-16 is 1 in float32 (the renderers'): found by the property test, refused like eta = 1
    ("rough at eta 1 + 2e-16", GOOD + 'eta = 1.0000000000000002\n[boundary]\nkind = "rough_dielectric"\nroughness = 0.3\n',
     "boundary.kind", None),
    ("name escapes", 'name = "../../escaped"\n' + GOOD, "name", "../../escaped"),
    ("name with shell characters", 'name = "a b;c<d>"\n' + GOOD, "name", "a b;c<d>"),
    ("camera inside", GOOD.replace("origin_mm = [0.0, 0.0, 40.0]", "origin_mm = [0.0, 0.0, 1.0]"), "camera.origin_mm", None),
    ("camera on the surface", GOOD.replace("origin_mm = [0.0, 0.0, 40.0]", "origin_mm = [0.0, 0.0, 5.0]"),
     "camera.origin_mm", "surface"),
    # values float32 cannot carry: refused with the reason instead of a NaN traceback or a black TSM
    ("sigma below float32", GOOD.replace('preset = "Marble"', "sigma_s_prime_per_mm = [1e-300, 1, 1]\nsigma_a_per_mm = [0.1, 0.1, 0.1]"),
     "material", "1e-300"),
    ("density leaves float32", GOOD + "density = 1e-25\n", "material", "float32"),
    ("irradiance below float32", GOOD + "[light]\nirradiance = [1e-30, 0, 0]\n", "light.irradiance", "1e-30"),
    ("object beyond float32", GOOD.replace("size_mm = 10.0", "size_mm = 10.0\nposition_mm = [1e9, 0, 0]"),
     "object.position_mm", "float32"),
    ("camera beyond float32", GOOD.replace("origin_mm = [0.0, 0.0, 40.0]", "origin_mm = [0.0, 0.0, 4e6]"),
     "camera.origin_mm", "float32"),
]


def _run(args):
    r = CliRunner().invoke(main, args)
    assert r.exception is None or isinstance(r.exception, SystemExit), f"traceback: {r.exception!r}\n{r.output}"
    assert "Traceback" not in r.output
    return r


@pytest.mark.parametrize("what,text,key,value", SPEC_CASES, ids=[c[0] for c in SPEC_CASES])
def test_bad_spec_exits_2_naming_file_key_and_value(tmp_path, what, text, key, value):
    p = tmp_path / "s.toml"
    p.write_text(text)
    r = _run(["render", str(p), "-o", str(tmp_path / "o.exr")])
    assert r.exit_code == 2, r.output
    assert key in r.output and "s.toml" in r.output, r.output
    if value:
        assert value in r.output, r.output
    assert not (tmp_path / "o.exr").exists()


def _good(tmp_path):
    p = tmp_path / "good.toml"
    p.write_text(GOOD)
    return p


CLI_CASES = [
    ("spp 0", ["--renderer", "mitsuba", "--spp", "0"], "--spp"),
    ("spp negative", ["--renderer", "mitsuba", "--spp", "-5"], "--spp"),
    ("spp 1", ["--renderer", "mitsuba", "--spp", "1"], "--spp"),
    ("samples 0", ["--renderer", "dipole", "--samples", "0", "--probes", "0"], "--samples"),
    ("profile for tsm", ["--profile", "exact"], "--profile"),
    ("samples negative", ["--renderer", "dipole", "--samples", "-1"], "--samples"),
    ("target noise negative", ["--renderer", "mitsuba", "--target-noise", "-0.1"], "--target-noise"),
    ("target noise nan", ["--renderer", "mitsuba", "--target-noise", "nan"], "--target-noise"),
    ("time budget 0", ["--renderer", "mitsuba", "--time-budget", "0"], "--time-budget"),
    ("variant with mitsuba", ["--renderer", "mitsuba", "--variant", "fp32"], "--variant"),
    ("unknown material", ["--material", "Nope"], "Nope"),
    ("png output", ["-o", "x.png"], "x.png"),
    # days of work with nothing to stop it: refused up front with the estimate (--force runs it)
    ("spp 1e9", ["--renderer", "mitsuba", "--spp", "1000000000"], "days"),
    ("target noise 1e-5", ["--renderer", "mitsuba", "--target-noise", "1e-5"], "--time-budget"),
]


@pytest.mark.parametrize("what,extra,named", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_bad_render_options_exit_2(tmp_path, what, extra, named):
    args = ["render", str(_good(tmp_path))]
    if "-o" not in extra:
        args += ["-o", str(tmp_path / "o.exr")]
    r = _run(args + extra)
    assert r.exit_code == 2, r.output
    assert named in r.output, r.output


@pytest.mark.parametrize("name", ["../../../../../escaped_deep", "a b;c<d>", "x/y", "..", ".hidden", "a" * 65, ""])
def test_a_name_never_leaves_its_folder(tmp_path, name):
    """A variant file's or a renderer's name becomes part of output file names: one rule
    (harness.core.names) refuses every name that could leave --out, with exit 2 naming the key."""
    out = tmp_path / "A" / "B"
    v = tmp_path / "mine.toml"
    v.write_text(f'[variant]\nname = "{name}"\nsamples = 13\n')
    r = _run(["compare", str(_good(tmp_path)), "--variants", str(v), "--out", str(out), "--reference", "dipole"])
    assert r.exit_code == 2, r.output
    assert "variant.name" in r.output and "mine.toml" in r.output, r.output
    r = _run(["compare", str(_good(tmp_path)), "--variants", "paper", "--out", str(out), "--reference", "dipole",
              "--renderer-cmd", f"{name}=python x.py {{scene_json}} {{out_exr}}"])
    assert r.exit_code == 2 and "renderer name" in r.output, r.output
    written = [p for p in tmp_path.rglob("*") if p.is_file() and p.suffix in (".exr", ".png", ".json")]
    assert not written, written


EXH = 'filter = "exhaustive"\nrd = "analytic"\nprecision = "float32"\n'
VARIANT_CASES = [
    # (what is wrong, [variant] body, key that must be named, a word of the fix that must appear)
    ("exhaustive level -1 (looped forever)", EXH + "exhaustive_tsm_max = -1", "exhaustive_tsm_max", ">= 1"),
    ("exhaustive level 0 (rendered black)", EXH + "exhaustive_tsm_max = 0", "exhaustive_tsm_max", ">= 1"),
    ("exhaustive level 1e9 (7.5x too dark)", EXH + "exhaustive_tsm_max = 1000000000", "exhaustive_tsm_max", "32 to 128"),
    ("exhaustive level too fine", EXH + "exhaustive_tsm_max = 8", "exhaustive_tsm_max", "32 to 128"),
    ("TSM of 1048576 (framebuffer incomplete)", "tsm_resolution = 1048576", "tsm_resolution", "4096"),
    ("TSM not a power of two", "tsm_resolution = 500", "tsm_resolution", "power of two"),
    ("LUT of 28.6 GiB", "lut_shape = [40000, 2000, 32]", "lut_shape", "33"),
    ("LUT too many entries", "lut_shape = [1089, 256, 32]", "lut_shape", "entries"),
    ("LUT of 2 x 2 normal bins (+41% on the slab)", "lut_shape = [4, 64, 32]", "lut_shape", "odd"),
    ("LUT of two numbers", "lut_shape = [81, 64]", "lut_shape", None),
    ("2001 samples (no result in 120 s)", "samples = 2001", "samples", "101"),
    ("samples beyond the LUT", "samples = 41", "lut_shape", "R (sample index)"),
    ("201 x 201 window (GLSL link error)", "local_size = 201", "local_size", "31"),
    ("even window", "local_size = 4", "local_size", "odd"),
    ("proximity inf", "proximity_mfp = inf", "proximity_mfp", "finite"),
    ("proximity 1e6", "proximity_mfp = 1e6", "proximity_mfp", "10"),
    ("proximity nan", "proximity_mfp = nan", "proximity_mfp", None),
    ("peel layers 9", "peel_layers = 9", "peel_layers", "1..4"),
]


@pytest.mark.parametrize("what,body,key,fix", VARIANT_CASES, ids=[c[0] for c in VARIANT_CASES])
def test_bad_variant_files_exit_2_before_any_work(tmp_path, what, body, key, fix):
    """Every switch has a bounded range (tsm_gl.variants.LIMITS), checked by `tsmh variants
    --file` and by render before anything is built: the cases the audit found validated and then
    hung, rendered black or too dark, or gave GL tracebacks."""
    v = tmp_path / "mine.toml"
    v.write_text(f"[variant]\n{body}\n")
    for args in (["variants", "--file", str(v)],
                 ["render", str(_good(tmp_path)), "--variant", str(v), "-o", str(tmp_path / "o.exr")]):
        r = _run(args)
        assert r.exit_code == 2, (args[0], r.output)
        assert f"variant.{key}" in r.output and "mine.toml" in r.output, r.output
        if fix:
            assert fix in r.output, r.output
    assert not (tmp_path / "o.exr").exists()


def test_a_built_in_cannot_be_replaced_by_a_renderer(tmp_path):
    r = _run(["compare", str(_good(tmp_path)), "--variants", "paper", "--out", str(tmp_path / "o"),
              "--reference", "dipole", "--renderer-cmd", "paper=python x.py {scene_json} {out_exr}"])
    assert r.exit_code == 2, r.output
    assert "'paper'" in r.output and "built-in" in r.output and "--renderer-cmd" in r.output, r.output


def test_output_paths_are_checked_to_lie_inside_the_output_folder(tmp_path):
    from harness.core import names
    from harness.core.errors import HarnessError

    names.inside(tmp_path, tmp_path / "a" / "b.exr")
    with pytest.raises(HarnessError, match="outside the output folder"):
        names.inside(tmp_path / "out", tmp_path / "out" / ".." / "x.exr")


def test_unwritable_outputs_exit_2_before_any_work(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    for args in (["render", str(_good(tmp_path)), "-o", str(f / "o.exr")],
                 ["compare", str(_good(tmp_path)), "--out", str(f / "d")],
                 ["compare", str(_good(tmp_path)), "--out", str(tmp_path / "ok"), "--json", str(f / "r.json")],
                 ["report", "--out", str(f / "rep")],
                 ["report", "--out", str(tmp_path / "rep"), "--history", str(tmp_path)]):
        r = _run(args)
        assert r.exit_code == 2, (args, r.output)
        assert "afile" in r.output or str(tmp_path) in r.output, r.output


@pytest.mark.parametrize("kind", ["binary", "directory"])
def test_unreadable_scene_files_exit_2(tmp_path, kind):
    if kind == "binary":
        p = tmp_path / "s.toml"
        p.write_bytes(bytes(range(256)) * 4)
    else:
        p = tmp_path / "adir"
        p.mkdir()
    r = _run(["scene", "validate", str(p)])
    assert r.exit_code == 2 and str(p) in r.output, r.output


def test_directory_as_mesh_is_named_as_a_directory(tmp_path):
    (tmp_path / "meshdir").mkdir()
    p = tmp_path / "s.toml"
    p.write_text(GOOD.replace('primitive = "sphere"', 'mesh = "meshdir"'))
    r = _run(["scene", "validate", str(p)])
    assert r.exit_code == 2 and "object.mesh" in r.output and "directory" in r.output, r.output


SUITE_CASES = [
    ("syntax", "scenes = [", "(toml)"),
    ("binary", None, "(file)"),
    ("spp string", 'scenes = ["S"]\nreference_spp = "many"', "reference_spp"),
    ("spp zero", 'scenes = ["S"]\nreference_spp = 0', "reference_spp"),
    ("scenes a string", 'scenes = "x.toml"', "scenes"),
    ("unknown material", 'scenes = ["S"]\nmaterials = ["Nope"]', "materials"),
    ("unknown variant", 'scenes = ["S"]\nvariants = ["nope"]', "variants"),
    ("unknown key", 'scenes = ["S"]\nreferense_spp = 3', "referense_spp"),
    ("missing scene", 'scenes = ["missing.toml"]', "scenes"),
    # checked at load, before any work (a typo here used to throw away a finished nightly)
    ("sweep variant typo", 'scenes = ["S"]\n[[sweeps]]\nname = "w"\nscene = "S"\nvary = "light.azimuth_deg=0,90"\n'
     'variants = ["papr"]', "sweeps[0].variants"),
    ("sweep variants empty", 'scenes = ["S"]\n[[sweeps]]\nname = "w"\nscene = "S"\nvary = "light.azimuth_deg=0,90"\n'
     'variants = []', "sweeps[0].variants"),
    ("sweep material typo", 'scenes = ["S"]\n[[sweeps]]\nname = "w"\nscene = "S"\nvary = "light.azimuth_deg=0,90"\n'
     'materials = ["Marbel"]', "sweeps[0].materials[0]"),
    ("two sweeps, one name", 'scenes = ["S"]\n' + '[[sweeps]]\nname = "w"\nscene = "S"\nvary = "light.azimuth_deg=0,90"\n' * 2,
     "sweeps[1].name"),
    ("sweep value repeated", 'scenes = ["S"]\n[[sweeps]]\nname = "w"\nscene = "S"\nvary = "light.azimuth_deg=0,90,0"\n',
     "given more than once"),
    ("scene twice", 'scenes = ["S", "S"]', "scenes[1]"),
    ("variant twice", 'scenes = ["S"]\nvariants = ["paper", "paper"]', "variants[1]"),
    ("material twice", 'scenes = ["S"]\nmaterials = ["Skin1", "Skin1"]', "materials[1]"),
    ("no method", 'scenes = ["S"]\nvariants = []', "variants"),
]


@pytest.mark.parametrize("what,text,key", SUITE_CASES, ids=[c[0] for c in SUITE_CASES])
def test_bad_suites_exit_2_naming_the_key(tmp_path, what, text, key):
    good = _good(tmp_path)
    p = tmp_path / "suite.toml"
    if text is None:
        p.write_bytes(b"\xff\xfe\x00" * 100)
    else:
        p.write_text(text.replace('"S"', f'"{good.name}"'))
    for extra in ([], ["--dry-run"]):   # the dry run checks what the run checks
        r = _run(["report", "--suite", str(p), "--out", str(tmp_path / "r"), "--history", str(tmp_path / "h.sqlite")] + extra)
        assert r.exit_code == 2, r.output
        assert "suite.toml" in r.output and key in r.output, r.output
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").iterdir())


def test_two_scenes_with_one_name_are_refused_naming_both_files(tmp_path):
    """a/x.toml and b/x.toml would share one set of images (the page would show the second twice)."""
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        (tmp_path / sub / "x.toml").write_text(GOOD)
    p = tmp_path / "suite.toml"
    p.write_text('scenes = ["a/x.toml", "b/x.toml"]\n')
    r = _run(["report", "--suite", str(p), "--out", str(tmp_path / "r"), "--dry-run"])
    assert r.exit_code == 2, r.output
    assert "a/x.toml" in r.output and "b/x.toml" in r.output and "name" in r.output, r.output


def test_sweep_steps_equal_to_six_digits_are_named_apart():
    from harness.pipeline import sweep

    vals = sweep.parse_values("0.1,0.1000001,0.2")
    d = sweep.step_digits(vals)
    assert len({sweep.step_name("s", "light.azimuth_deg", v, d) for v in vals}) == 3
    assert sweep.step_name("s", "light.azimuth_deg", 0.25, sweep.step_digits([0.25, 0.5])) == "s-azimuth_deg0.25"


@pytest.mark.parametrize("kind", ["corrupt", "other schema", "other runs table", "directory", "missing"])
def test_bad_history_databases_exit_2(tmp_path, kind):
    db = tmp_path / "h.sqlite"
    if kind == "corrupt":
        db.write_bytes(b"this is not sqlite" * 100)
    elif kind == "other schema":
        con = sqlite3.connect(db)
        con.execute("CREATE TABLE records (x INTEGER)")
        con.commit()
        con.close()
    elif kind == "other runs table":
        con = sqlite3.connect(db)
        con.execute("CREATE TABLE runs (name TEXT)")
        con.commit()
        con.close()
    elif kind == "directory":
        db.mkdir()
    r = _run(["history", "--db", str(db)])
    assert r.exit_code == 2 and "h.sqlite" in r.output, r.output
    if kind == "missing":
        assert not db.exists()   # asking for a trend never creates an empty database


def test_a_busy_history_database_is_waited_for_then_named_busy(tmp_path, monkeypatch):
    """Another process holding the lock: waited for (BUSY_TIMEOUT_S), then `busy`, not `unusable`,
    and the file is left as it was."""
    from harness.pipeline import history

    db = tmp_path / "h.sqlite"
    history.connect(db).close()
    holder = sqlite3.connect(db)
    holder.execute("BEGIN EXCLUSIVE")
    monkeypatch.setattr(history, "BUSY_TIMEOUT_S", 0.5)
    try:
        r = _run(["history", "--db", str(db)])
    finally:
        holder.rollback()
        holder.close()
    assert r.exit_code == 2 and "busy" in r.output and "new file" not in r.output, r.output
    assert _run(["history", "--db", str(db)]).exit_code in (0, 2)   # usable again once released


def test_matrix_size():
    n = len(SPEC_CASES) + len(CLI_CASES) + len(VARIANT_CASES) + 5 + 2 + 1 + len(SUITE_CASES) + 5 + 3 + 1 + 4 + 2 + 2 + 1
    print(f"bad-input matrix: {n} cases")
    assert n >= 45


@pytest.mark.parametrize("size_mm,distance_mm", [(10000.0, 40000.0), (2000.0, 12000.0), (0.001, 0.004)])
def test_path_tracer_is_not_black_for_big_or_tiny_scenes(size_mm, distance_mm):
    """The clip planes follow the scene's bounds (Mitsuba's defaults, 0.01 to 10^4 units,
    rendered these black)."""
    from harness.reference import mitsuba
    from harness.scene import spec as spec_mod

    sc = spec_mod.parse({"object": {"primitive": "sphere", "size_mm": size_mm},
                         "material": {"sigma_s_prime_per_mm": [10.0 / size_mm] * 3, "sigma_a_per_mm": [1.0 / size_mm] * 3,
                                      "eta": 1.0},
                         "camera": {"origin_mm": [0.0, 0.0, distance_mm], "fov_deg": 20.0, "resolution": [8, 8]}})
    r = mitsuba.render(sc, mitsuba.Budget(spp=8, spp_per_pass=4), cache="off", progress=False)
    assert (r.mean.max(-1) > 0).mean() > 0.2


def test_overlapping_closed_bodies_are_not_a_closed_volume(tmp_path):
    import trimesh

    from harness.scene import meshes

    a = trimesh.creation.box(extents=(1, 1, 1))
    b = trimesh.creation.box(extents=(1, 1, 1))
    b.apply_translation((0.5, 0, 0))
    both = trimesh.util.concatenate([a, b])
    rep = meshes.check(both)
    assert rep.bodies == 2 and rep.overlapping and not rep.closed_volume
    assert any("overlap" in p for p in rep.problems())
    apart = trimesh.util.concatenate([a, b.copy().apply_translation((2, 0, 0))])
    assert not meshes.check(apart).overlapping
    p = tmp_path / "two.ply"
    both.export(p)
    (tmp_path / "s.toml").write_text(GOOD.replace('primitive = "sphere"', f'mesh = "{p}"'))
    r = _run(["scene", "validate", str(tmp_path / "s.toml")])
    assert r.exit_code == 2 and "overlap" in r.output, r.output


@pytest.mark.parametrize("content", [b"hello, this is text\n", bytes(range(256)) * 8, b"",
                                     b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                                     b"property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n"])
def test_scene_validate_loads_the_mesh(tmp_path, content):
    """Text, random bytes, an empty file and a vertices-only PLY are not meshes a medium fills."""
    m = tmp_path / "m.ply"
    m.write_bytes(content)
    (tmp_path / "s.toml").write_text(GOOD.replace('primitive = "sphere"', 'mesh = "m.ply"'))
    r = _run(["scene", "validate", str(tmp_path / "s.toml")])
    assert r.exit_code == 2 and "m.ply" in r.output, r.output


def test_unwritable_export_and_repair_outputs_exit_2(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    r = _run(["export-mitsuba", str(_good(tmp_path)), "-o", str(f / "s.xml")])
    assert r.exit_code == 2 and "afile" in r.output, r.output
    import trimesh

    trimesh.creation.box().export(tmp_path / "b.ply")
    r = _run(["mesh", "repair", str(tmp_path / "b.ply"), "-o", str(f / "fixed.ply")])
    assert r.exit_code == 2 and "afile" in r.output, r.output


def test_scene_new_checks_the_mesh_and_never_overwrites_silently(tmp_path):
    m = tmp_path / "notes.obj"
    m.write_text("these are not vertices\n")
    out = tmp_path / "new.toml"
    r = _run(["scene", "new", "--mesh", str(m), "-o", str(out)])
    assert r.exit_code == 2 and "notes.obj" in r.output and not out.exists(), r.output
    r = _run(["scene", "new", "--primitive", "sphere", "-o", str(out)])
    assert r.exit_code == 0, r.output
    r = _run(["scene", "new", "--primitive", "box", "-o", str(out)])
    assert r.exit_code == 2 and "--force" in r.output
    assert "sphere" in out.read_text()
    r = _run(["scene", "new", "--primitive", "box", "-o", str(out), "--force"])
    assert r.exit_code == 0 and "box" in out.read_text()


def test_an_optically_thin_object_is_said_to_be_outside_the_models_validity(tmp_path):
    """The audit's 10 x 0.001 x 10 mm box (path tracer 1600x below the TSM and the dipole, no
    warning): the record's `validity` says outside, with the thickness in transport mean free
    paths, and the log says so; the default sphere is not called thin (its note is its size in
    diffusion lengths)."""
    import json

    thin = tmp_path / "thin.toml"
    thin.write_text('[object]\nprimitive = "box"\nsize_mm = [10.0, 0.001, 10.0]\n[material]\npreset = "Skin1"\n'
                    '[camera]\norigin_mm = [0.0, 30.0, 20.0]\nresolution = [16, 16]\n')
    r = _run(["compare", str(thin), str(_good(tmp_path)), "--variants", "paper", "--reference", "dipole",
              "--out", str(tmp_path / "o"), "--json", str(tmp_path / "r.json")])
    assert r.exit_code == 0, r.output
    recs = {x["scene"]: x for x in json.loads((tmp_path / "r.json").read_text())}
    v = recs["thin"]["validity"]
    assert v["diffusion"] == "outside" and v["optical_thickness"] < 0.01 and "optically thin" in v["note"]
    assert "optically thin" in r.output
    good = recs["good"]["validity"]   # the Marble sphere: 14.6 mean free paths thick, yet under one diffusion length
    assert good["optical_thickness"] > 8 and "optically thin" not in " ".join(good["notes"])
    assert good["diffusion_lengths"] < 1 and any("diffusion lengths across" in n for n in good["notes"])


def test_an_all_zero_reference_half_says_to_render_more_samples():
    import numpy as np

    from harness.core.errors import ImageError
    from harness.evaluate import metrics

    a = np.zeros((8, 8, 3))
    b = np.zeros((8, 8, 3))
    a[3, 3] = 1.0
    with pytest.raises(ImageError) as e:
        metrics.noise_floor(a, b, coverage=np.ones((8, 8)), samples=64, what="the path-traced (mitsuba) reference")
    msg = str(e.value)
    assert "half B" in msg and "at 64 samples" in msg and "more samples" in msg and "--spp" in msg, msg


def test_scene_new_writes_an_explicit_boundary(tmp_path):
    import tomllib

    for extra, kind in [([], "smooth_dielectric"), (["--boundary", "index_matched"], "index_matched")]:
        out = tmp_path / f"{kind}.toml"
        r = _run(["scene", "new", "--primitive", "sphere", "-o", str(out)] + extra)
        assert r.exit_code == 0, r.output
        assert tomllib.loads(out.read_text())["boundary"]["kind"] == kind
        v = _run(["scene", "validate", str(out)])
        assert v.exit_code == 0 and f"boundary {kind}" in v.output and "the default" not in v.output, v.output


def _extreme(case):
    import math

    d = {"object": {"primitive": "sphere", "size_mm": 10.0}, "material": {"preset": "Skin1"},
         "boundary": {"kind": "smooth_dielectric"}, "light": {"direction": [0.7071, -0.7071, 0.0]},
         "camera": {"origin_mm": [0, 0, 40], "fov_deg": 18.0, "resolution": [12, 12]}}
    t = math.radians(89.9)
    if case == "albedo 0.9999":
        d["material"] = {"sigma_s_prime_per_mm": [0.9999] * 3, "sigma_a_per_mm": [1e-4] * 3}
    elif case == "albedo 1e-3":
        d["material"] = {"sigma_s_prime_per_mm": [1e-3] * 3, "sigma_a_per_mm": [1.0] * 3}
    elif case == "light at 89.9 degrees":
        d["light"] = {"direction": [math.sin(t), -math.cos(t), 0.0]}
    elif case == "camera 1e4 sizes away":
        d["camera"] = {"origin_mm": [0, 0, 1e5], "fov_deg": 0.0072, "resolution": [12, 12]}
    elif case == "1 x 1":
        d["camera"]["resolution"] = [1, 1]
    elif case == "1 x N":
        d["camera"]["resolution"] = [1, 12]
    elif case == "N x 1":
        d["camera"] = {"origin_mm": [0, 0, 40], "fov_deg": 60.0, "resolution": [12, 1]}
    return d


# three in `make test`, the rest in `make test-slow` (each renders with all three renderers)
EXTREMES = ["albedo 0.9999", "light at 89.9 degrees", "1 x N"] + [
    pytest.param(c, marks=pytest.mark.slow) for c in ("albedo 1e-3", "camera 1e4 sizes away", "1 x 1", "N x 1")]


@pytest.mark.gl
@pytest.mark.parametrize("case", EXTREMES)
def test_extremes_render_finite_and_the_metrics_are_finite_or_say_why_not(tmp_path, case):
    """Albedo near 1 and near 0 with a smooth boundary, grazing light, a far camera, 1 x 1 and
    1 x N images: every renderer gives finite, non-negative images; compare exits 0 with finite
    metrics, or with None and `metrics_undefined` saying why (never a traceback)."""
    import json

    import numpy as np
    import tomli_w

    from harness.core import images

    p = tmp_path / "x.toml"
    p.write_text(tomli_w.dumps(_extreme(case)))
    for renderer in ("tsm", "dipole", "mitsuba"):
        o = tmp_path / f"{renderer}.exr"
        r = _run(["render", str(p), "--renderer", renderer, "--spp", "4", "--samples", "500", "-o", str(o)])
        assert r.exit_code == 0, (renderer, r.output)
        a = images.read_exr(o)
        assert np.isfinite(a).all() and (a >= 0).all(), renderer
    r = _run(["compare", str(p), "--variants", "paper", "--reference", "dipole", "--out", str(tmp_path / "c"),
              "--json", str(tmp_path / "r.json")])
    if r.exit_code == 2:    # refused before any metric: it must say what to change
        assert "camera" in r.output and "raise camera.resolution" in r.output, r.output
        return
    assert r.exit_code == 0, r.output
    rec = json.loads((tmp_path / "r.json").read_text())[0]
    for k in ("flip", "rmse", "ssim"):
        assert rec[k] is None or np.isfinite(rec[k]), (k, rec[k])
    if rec["flip"] is None or rec["ssim"] is None:
        assert rec["metrics_undefined"], rec


def test_albedo_0_is_refused_with_the_absorbing_limit_as_the_fix(tmp_path):
    p = tmp_path / "a0.toml"
    p.write_text(GOOD.replace('preset = "Marble"', "sigma_s_prime_per_mm = [0.0, 0.0, 0.0]\nsigma_a_per_mm = [1.0, 1.0, 1.0]"))
    r = _run(["render", str(p), "-o", str(tmp_path / "o.exr")])
    assert r.exit_code == 2 and "material.sigma_s_prime_per_mm" in r.output and "1e-3 x sigma_a_per_mm" in r.output
