"""Scene spec strictness, hashing, and the CLI's help and exit codes."""
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from harness.cli import main
from harness.scene import spec
from harness.scene import case as case_mod
from tests.conftest import ROOT

GOOD = """
[object]
primitive = "sphere"
size_mm = 10.0
[material]
preset = "Marble"
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_committed_scenes_validate():
    files = [str(p) for p in sorted((ROOT / "scenes").glob("*.toml"))]
    r = CliRunner().invoke(main, ["scene", "validate", *files])
    assert r.exit_code == 0, r.output


def test_hash_is_stable_across_key_order_and_round_trip(tmp_path):
    a = spec.load(write(tmp_path, GOOD, "a.toml"))
    b = spec.load(write(tmp_path, '[material]\npreset = "Marble"\n[object]\nsize_mm = 10.0\nprimitive = "sphere"\n', "b.toml"))
    assert case_mod.content_hash(a) == case_mod.content_hash(b)
    c = spec.load(write(tmp_path, spec.dump(a), "c.toml"))
    assert case_mod.content_hash(c) == case_mod.content_hash(a)
    d = spec.load(write(tmp_path, GOOD.replace("10.0", "11.0"), "d.toml"))
    assert case_mod.content_hash(d) != case_mod.content_hash(a)


@pytest.mark.parametrize("text,key", [
    (GOOD + "[camera]\nfov = 30\n", "camera.fov"),
    (GOOD.replace('preset = "Marble"', "sigma_s_prime_per_mm = [1, 1, -1]\nsigma_a_per_mm = [0, 0, 0]"), "material.sigma_s_prime_per_mm"),
    (GOOD + "eta = 0.9\n", "material.eta"),
    (GOOD.replace('primitive = "sphere"', 'mesh = "nope.obj"'), "object.mesh"),
    (GOOD + "[camera]\nresolution = [0, 64]\n", "camera.resolution"),
    (GOOD + "[light]\ndirection = [0, 0, 0]\n", "light.direction"),
    (GOOD.replace("Marble", "Marbel"), "material.preset"),
    (GOOD + '[boundary]\nkind = "dielectric"\n', "boundary.kind"),
])
def test_bad_specs_exit_2_and_name_the_key(tmp_path, text, key):
    p = write(tmp_path, text)
    r = CliRunner().invoke(main, ["scene", "validate", str(p)])
    assert r.exit_code == 2
    assert f"{p}: {key}" in r.output, r.output


def test_schema_is_json_and_lists_sections():
    r = CliRunner().invoke(main, ["scene", "schema"])
    s = json.loads(r.output)
    assert {"object", "material", "light", "camera", "boundary"} <= set(s["properties"])


def test_scene_new_writes_a_valid_spec(tmp_path):
    out = tmp_path / "new.toml"
    r = CliRunner().invoke(main, ["scene", "new", "--primitive", "torus", "--material", "Skin1", "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert spec.load(out).medium.name == "Skin1"


def test_materials_json_has_the_documented_keys():
    r = CliRunner().invoke(main, ["materials", "--json"])
    rows = json.loads(r.output)
    assert len(rows) == 12
    for row in rows:
        assert set(row) == {"name", "sigma_s_prime_per_mm", "sigma_a_per_mm", "eta", "albedo_prime",
                            "sigma_tr_per_mm", "mfp_mm", "rd_total"}
        assert all(len(row[k]) == 3 for k in row if k not in ("name", "eta"))


def _commands(group, prefix=()):
    for name, cmd in group.commands.items():
        yield (*prefix, name)
        if hasattr(cmd, "commands"):
            yield from _commands(cmd, (*prefix, name))


@pytest.mark.parametrize("cmd", list(_commands(main)), ids=lambda c: " ".join(c))
def test_every_command_has_help(cmd):
    """Each command's help has a summary sentence that is not cut mid-phrase in `tsmh --help`
    (click cuts the list at the first period), and documents every option it takes."""
    r = CliRunner().invoke(main, [*cmd, "--help"])
    assert r.exit_code == 0 and "Usage" in r.output
    c = main
    for part in cmd:
        c = c.commands[part]
    short = c.get_short_help_str(limit=200)
    assert len(short.split()) >= 4 and not short.endswith((" et al.", " e.g.", " i.e.")), short
    for p in c.params:
        if isinstance(p, __import__("click").Option) and not p.hidden:
            assert p.help and p.opts[-1] in r.output, (cmd, p.opts)


def test_materials_table_fits_80_columns_and_matches_the_data_table():
    from harness.physics import materials

    r = CliRunner().invoke(main, ["materials"])
    assert r.exit_code == 0
    lines = r.output.splitlines()
    assert max(len(line) for line in lines) <= 80
    for name, m in materials.jensen2001().items():
        i = next(i for i, ln in enumerate(lines) if ln.startswith(name + " "))
        for c, line in enumerate(lines[i:i + 3]):
            cols = line.split()[-8:] if c == 0 else line.split()[-7:]   # [channel, sigma_s_p, sigma_a, ...]
            assert float(cols[1]) == pytest.approx(m.sigma_s_prime_per_mm[c], rel=1e-3)
            assert float(cols[2]) == pytest.approx(m.sigma_a_per_mm[c], rel=1e-3, abs=1e-12)


def test_density_multiplies_both_coefficients(tmp_path):
    s = spec.load(write(tmp_path, GOOD + "density = 10.0\n"))
    assert s.medium.sigma_s_prime_per_mm[0] == pytest.approx(21.9)
    assert s.medium.sigma_a_per_mm[0] == pytest.approx(0.021)


def test_bench_skips_absent_meshes_with_a_message(monkeypatch, tmp_path):
    from harness.pipeline import bench

    monkeypatch.setenv("TSMH_MESH_PATH", str(tmp_path))
    msgs = []
    names = [n for n, _ in bench.available(bench.MODELS, msgs.append)]
    if not (ROOT / "scenes" / "meshes" / "horse.ply").exists():
        assert "Horse-100k" not in names and any("horse.ply" in m for m in msgs)
    assert "Simple Cube" in names


def test_interrupt_is_a_message_not_a_traceback(monkeypatch):
    from harness.physics import materials

    def boom():
        raise KeyboardInterrupt

    monkeypatch.setattr(materials, "jensen2001", boom)
    r = CliRunner().invoke(main, ["materials"])
    assert r.exit_code == 130 and "interrupted" in r.output and "Traceback" not in r.output


QUICK = ("scene new", "scene validate", "scene schema", "materials", "variants", "export-mitsuba")


def test_readme_quick_examples_run(tmp_path, monkeypatch):
    """The README's cheap `tsmh` examples run as written; the rendering ones
    are exercised by their own tests."""
    import shlex

    monkeypatch.chdir(ROOT)
    readme = (ROOT / "README.md").read_text()
    # the README's variant file, as written there ("# mine.toml" opens its block)
    block = readme.split("# mine.toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "mine.toml").write_text(block)
    lines = [ln.split("#")[0].strip() for ln in readme.splitlines()]
    ran = 0
    for ln in lines:
        if not ln.startswith("tsmh ") or "|" in ln or "[" in ln or ln.endswith("\\"):
            continue
        args = shlex.split(ln.split(">")[0])[1:]  # shell redirection is not part of the command
        if not any(" ".join(args).startswith(q) for q in QUICK):
            continue
        args = [str(tmp_path / a) if a.endswith((".xml", ".json")) or a in ("my.toml", "mine.toml") else a for a in args]
        if args[:2] == ["scene", "validate"]:
            args = args[:2] + [str(p) for p in sorted((ROOT / "scenes").glob("*.toml"))]
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 0, (ln, r.output)
        ran += 1
    assert ran >= 5


def test_every_project_file_the_readme_names_exists():
    """README "Where things live" and the prose name files; each must exist (a bare name in a
    table row is relative to the row's previous path)."""
    import re

    missing = []
    for line in (ROOT / "README.md").read_text().splitlines():
        base = None
        for name in re.findall(r"`([A-Za-z0-9_./-]+\.(?:py|toml|md|html|js|json|glsl|csv))`", line):
            if "/" in name:
                base = Path(name).parent
                path = ROOT / name
            elif base is not None:
                path = ROOT / base / name
            else:
                continue   # a bare file name of the user's (scene.json, report.json, my.toml)
            if name.startswith(("reports/",)) or not path.parent.exists() and not name.startswith(
                    ("harness/", "tsm_gl/", "tests/", "scenes/")):
                continue
            if not path.exists():
                missing.append(name)
    assert not missing, missing
