"""The report end to end on a tiny suite, history atomicity and trend, the regression gate."""
import json
import re
import sqlite3

import pytest
from click.testing import CliRunner

from harness.cli import main
from harness.pipeline import history
from harness.scene import spec
from tests.conftest import tiny_sphere


@pytest.fixture
def tiny_suite(tmp_path):
    (tmp_path / "tiny.toml").write_text(spec.dump(tiny_sphere("Skin1", 16)))
    suite = tmp_path / "suite.toml"
    suite.write_text('scenes = ["tiny.toml"]\nvariants = ["paper", "tsm_256"]\nreference_spp = 64\ndipole_samples = 500\n')
    return suite


@pytest.mark.gl
def test_report_end_to_end(tmp_path, tiny_suite):
    out, db = tmp_path / "rep", tmp_path / "h.sqlite"
    r = CliRunner().invoke(main, ["report", "--suite", str(tiny_suite), "--out", str(out), "--history", str(db), "--accept"])
    assert r.exit_code == 0, r.output
    rep = json.loads((out / "report.json").read_text())
    import jsonschema

    from harness.pipeline.report import report_schema

    jsonschema.validate(rep, report_schema())
    with pytest.raises(jsonschema.ValidationError):  # the schema has teeth
        jsonschema.validate({**rep, "records": [{"scene": "s"}]}, report_schema())
    for rec in rep["records"]:
        assert rec["reference_spp"] == 64
        assert rec["versions"]["tsm_gl"] and rec["maps"]["exr:" + rec["variant"]].endswith(".exr")
    assert rep["settings"]["suite_reference_spp"] == 64 and rep["settings"]["TSMH_CACHE"]   # what the run used
    assert rep["executor"]["kind"] == "inline" and (out / "records.csv").is_file()   # what rendered it; the CSV beside
    html = (out / "index.html").read_text()
    srcs = re.findall(r'src="([^"]+)"', html)
    assert srcs and all((out / s).exists() for s in srcs)
    assert "noise floor" in html.lower()
    # a second run against the accepted baseline: same seeds, same images, no regression
    r2 = CliRunner().invoke(main, ["report", "--suite", str(tiny_suite), "--out", str(out), "--history", str(db)])
    assert r2.exit_code == 0, r2.output
    assert len({t[0] for t in history.trend(db, "flip")}) == 2


def _rec(flip, floor=0.02):
    return {"scene": "s", "material": "m", "variant": "paper", "flip": flip, "ssim": 0.9, "rmse": 0.01,
            "noise_floor_flip": floor, "noise_floor_ssim": 0.99, "noise_floor_rmse": 0.001}


def test_gate_fires_on_injected_regression_not_on_noise(tmp_path):
    db = tmp_path / "h.sqlite"
    run = history.append_run(db, "x", [_rec(0.30)], {"date": "d"}, accept=True)
    base = history.baseline(db, "x")
    assert history.regressions([_rec(0.31)], base, tolerance=0.01) == []      # within floor
    regs = history.regressions([_rec(0.40)], base, tolerance=0.01)            # injected
    assert [r["metric"] for r in regs] == ["flip"]
    assert history.baseline(db, "x", run_id=run)


def test_interrupted_history_write_leaves_no_partial_run(tmp_path, monkeypatch):
    db = tmp_path / "h.sqlite"
    history.append_run(db, "x", [_rec(0.3)], {"date": "d1"})
    real_connect = history.connect

    class Boom(Exception):
        pass

    def connect(path):
        con = real_connect(path)

        class C:
            def __getattr__(self, k):
                return getattr(con, k)

            def __enter__(self):
                return con.__enter__()

            def __exit__(self, *a):
                return con.__exit__(*a)

            def execute(self, *a):
                return con.execute(*a)

            def executemany(self, *a):
                raise Boom("killed mid-run")

        return C()

    monkeypatch.setattr(history, "connect", connect)
    with pytest.raises(Boom):
        history.append_run(db, "x", [_rec(0.5)], {"date": "d2"})
    con = sqlite3.connect(db)
    assert con.execute("SELECT COUNT(*) FROM runs").fetchone()[0] == 1
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_readme_commands_exist():
    from tests.conftest import ROOT

    readme = (ROOT / "README.md").read_text()
    assert "make report" in readme and "make test" in readme
    make = (ROOT / "Makefile").read_text()
    assert re.search(r"^report:", make, re.M) and re.search(r"^test:", make, re.M)


@pytest.mark.gl
def test_compare_cli_end_to_end_json_keys(tmp_path, tiny_suite):
    scene = tiny_suite.parent / "tiny.toml"
    out_json, out_dir = tmp_path / "out.json", tmp_path / "cmp"
    r = CliRunner().invoke(main, ["compare", str(scene), "--variants", "paper,tsm_256", "--materials", "Skin1,Marble",
                                  "--spp", "32", "--json", str(out_json), "--out", str(out_dir),
                                  "--profiles", "dipole,exact"])   # the smallest ladder (the full one: test_verdicts)
    assert r.exit_code == 0, r.output
    recs = json.loads(out_json.read_text())
    assert len(recs) == 4
    keys = {"scene", "material", "variant", "frame_ms", "ssim", "flip", "rmse", "noise_floor_ssim", "noise_floor_flip",
            "approx_error_flip", "model_error_flip", "flagged_fraction", "flip_flagged", "flip_unflagged"}
    for rec in recs:
        assert keys <= set(rec)
        assert rec["reference"] == "mitsuba" and rec["reference_spp"] == 32
        assert rec["flagged_fraction"] == 0.0  # a sphere is convex
    assert {x["material"] for x in recs} == {"Skin1", "Marble"}
    assert (out_dir / "tiny-Skin1.pareto.png").exists() and (out_dir / "tiny-Skin1-paper.strip.png").exists()
    from harness.core import images

    flags = images.read_exr(out_dir / "tiny-Skin1.flags.exr", ("flag", "segment_score", "crossings"))
    assert flags[..., 0].max() == 0.0  # convex: nothing flagged
    # every render is RGBA with A = the object's coverage, and says what it is in its header
    import OpenImageIO as oiio

    for name in ("tiny-Skin1-paper.exr", "tiny-Skin1-mitsuba.exr", "tiny-Skin1-dipole.exr"):
        inp = oiio.ImageInput.open(str(out_dir / name))
        sp = inp.spec()
        inp.close()
        assert sp.channelnames == ("R", "G", "B", "A"), name
        assert sp.getattribute("tsmh:renderer") and sp.getattribute("tsmh:scene_hash") and sp.getattribute("tsmh:units")
    a = images.read_exr(out_dir / "tiny-Skin1-paper.exr")[..., 3]
    assert a.max() == 1.0 and a.min() == 0.0 and ((a > 0) & (a < 1)).any()   # fractional at the silhouette
    assert images.read_exr(out_dir / "tiny-Skin1-paper.flip.exr", ("flip",)).shape[-1] == 1
    assert "flip" in r.output.lower()


@pytest.mark.gl
def test_report_exits_1_and_lists_an_injected_regression(tmp_path, tiny_suite):
    out, db = tmp_path / "rep", tmp_path / "h.sqlite"
    r = CliRunner().invoke(main, ["report", "--suite", str(tiny_suite), "--out", str(out), "--history", str(db), "--accept"])
    assert r.exit_code == 0, r.output
    con = sqlite3.connect(db)
    with con:  # pretend the accepted run was much better than what the code now gives (5x lower FLIP: far
        # beyond the 64-spp reference's own FLIP floor, 0.15-0.22 depending on how its passes fall)
        con.execute("UPDATE records SET value = value * 0.2 WHERE metric = 'flip'")
    con.close()
    r = CliRunner().invoke(main, ["report", "--suite", str(tiny_suite), "--out", str(out), "--history", str(db)])
    assert r.exit_code == 1
    assert "REGRESSION" in r.output and "flip" in r.output
    html = (out / "index.html").read_text()
    assert html.index("regression(s)") < html.index("Worst")


@pytest.mark.gl
@pytest.mark.parametrize("fault", ["history-append", "report-json"])
def test_kill_9_while_writing_history_or_report_leaves_no_partial_state(tmp_path, tiny_suite, fault):
    """SIGKILL inside the history transaction or between report.json's write and its rename:
    the history has no partial run (and stays a valid database), report.json is either absent or
    complete, and a rerun succeeds."""
    import os
    import sqlite3
    import subprocess
    import sys

    suite = tiny_suite
    suite.write_text('scenes = ["tiny.toml"]\nvariants = ["paper"]\nreference_spp = 8\ndipole_samples = 200\n')
    db, out = tmp_path / "h.sqlite", tmp_path / "rep"
    cmd = [sys.executable, "-m", "harness", "report", "--suite", str(suite), "--out", str(out), "--history", str(db)]
    env = dict(os.environ, TSMH_FAULT=fault, TSMH_CACHE=str(tmp_path / "cache"))
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == -9, p.stderr[-2000:]
    if db.exists():
        con = sqlite3.connect(db)
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        runs = con.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
        assert runs == (0 if fault == "history-append" else 1)
        con.close()
    if (out / "report.json").exists():
        import json

        json.loads((out / "report.json").read_text())     # complete, never half-written
    assert fault != "report-json" or not (out / "report.json").exists()
    env.pop("TSMH_FAULT")
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    assert (out / "report.json").exists()


@pytest.mark.gl
def test_gate_without_baseline_says_so_and_accept_sets_one(tmp_path, tiny_suite, monkeypatch):
    """No baseline: amber "Nothing was gated" on the page, gate.gated false in the JSON, exit 0
    (exit 1 with --require-baseline). `tsmh accept RUN_ID` accepts a past run without re-running;
    the next run is gated against it and names it. Unknown run ids exit 2. Every output file is
    world-readable, each run gets its own folder, and latest-<suite> points at the newest."""
    import os
    import stat

    from harness.pipeline import report as report_mod

    monkeypatch.setattr(report_mod, "PROJECT_ROOT", tmp_path)
    db = str(tmp_path / "h.sqlite")
    r = CliRunner().invoke(main, ["report", "--suite", str(tiny_suite), "--history", db])
    assert r.exit_code == 0, r.output
    folders = sorted(p for p in (tmp_path / "reports").glob("*-suite") if not p.is_symlink())
    assert len(folders) == 1
    rep = json.loads((folders[0] / "report.json").read_text())
    assert rep["gate"]["gated"] is False and rep["gate"]["status"].startswith("not gated")
    assert "Nothing was gated" in (folders[0] / "index.html").read_text()
    for f in [folders[0] / "report.json", folders[0] / "index.html", *list((folders[0] / "images").glob("*.exr"))[:3]]:
        assert stat.S_IMODE(os.stat(f).st_mode) & 0o044 == 0o044, f
    assert (tmp_path / "reports" / "latest-suite").resolve() == folders[0].resolve()
    r = CliRunner().invoke(main, ["report", "--suite", str(tiny_suite), "--history", db, "--require-baseline"])
    assert r.exit_code == 1, r.output
    assert len(list((tmp_path / "reports").glob("*-suite*"))) == 2 + 1   # two run folders + the link
    r = CliRunner().invoke(main, ["accept", "99", "--history", db])
    assert r.exit_code == 2 and "no run 99" in r.output
    r = CliRunner().invoke(main, ["accept", str(rep["run_id"]), "--history", db])
    assert r.exit_code == 0 and "accepted run" in r.output, r.output
    out = tmp_path / "third"
    r = CliRunner().invoke(main, ["report", "--suite", str(tiny_suite), "--history", db, "--out", str(out),
                                  "--require-baseline"])
    assert r.exit_code == 0, r.output
    rep3 = json.loads((out / "report.json").read_text())
    assert rep3["gate"]["gated"] and rep3["gate"]["baseline_run"] == rep["run_id"]
    assert f"Gated against run {rep['run_id']}" in (out / "index.html").read_text()
    r = CliRunner().invoke(main, ["report", "--suite", str(tiny_suite), "--history", db, "--out", str(out),
                                  "--baseline", "12345"])
    assert r.exit_code == 2 and "12345" in r.output


@pytest.mark.gl
def test_compare_thresholds_exit_codes_and_junit(tmp_path, tiny_suite):
    """idiff-style: --fail above every record's FLIP passes (exit 0), --fail below one fails or is
    undecided (exit 1 either way); one verdict line per record with FLIP, its floor and the signed
    error; JUnit XML with a failure element per failing or undecided record."""
    import xml.etree.ElementTree as ET

    scene = tiny_suite.parent / "tiny.toml"
    base = ["compare", str(scene), "--variants", "paper", "--materials", "Skin1", "--spp", "16",
            "--out", str(tmp_path / "cmp"), "--json", str(tmp_path / "r.json"), "--profiles", "dipole,exact"]
    r = CliRunner().invoke(main, base + ["--fail", "flip=0.99", "--warn", "flip=0.98"])
    assert r.exit_code == 0, r.output
    assert re.search(r"^PASS tiny/Skin1/paper flip=\d\.\d{4} \(floor \d\.\d{4}\) signed=", r.output, re.M), r.output
    assert "signed RGB " in r.output
    flip = json.loads((tmp_path / "r.json").read_text())[0]["flip"]
    r = CliRunner().invoke(main, base + ["--fail", f"flip={flip / 2:.6f}", "--junit", str(tmp_path / "j.xml")])
    assert r.exit_code == 1, r.output
    assert re.search(r"^(FAIL|UNDECIDED) tiny/Skin1/paper", r.output, re.M), r.output
    root = ET.parse(tmp_path / "j.xml").getroot()
    assert root.get("failures") == "1" and root.find("testcase/failure") is not None
    r = CliRunner().invoke(main, base + ["--metric", "ssim", "--warn", "0.9999"])
    assert r.exit_code == 0 and re.search(r"^(WARN|UNDECIDED) tiny/Skin1/paper", r.output, re.M), r.output


def test_compare_plans_before_any_rendering(tmp_path, tiny_suite, monkeypatch):
    """An unknown variant or material fails at once: no reference, dipole or TSM work first."""
    from harness.core.errors import HarnessError
    from harness.pipeline import compare
    from harness.reference.store import ReferenceStore

    def boom(*a, **k):
        raise AssertionError("rendering started before the plan was checked")

    monkeypatch.setattr(ReferenceStore, "dipole", boom)
    monkeypatch.setattr(ReferenceStore, "render_missing", boom)
    scene = tiny_suite.parent / "tiny.toml"
    for variants, mats in ((["paper", "nope"], None), (["paper"], ["Skin1", "Nope"])):
        with pytest.raises(HarnessError):
            compare.run([str(scene)], variants, mats, compare.Options("mitsuba", tmp_path / "o"))


def test_references_build_renders_a_suite_into_a_folder(tmp_path, tiny_suite):
    r = CliRunner().invoke(main, ["references", "build", "--suite", str(tiny_suite), "--into", str(tmp_path / "refs"),
                                  "--seconds", "1", "--target-noise", "0.9"])
    assert r.exit_code == 0, r.output
    assert "tiny" in r.output and "spp" in r.output
    assert list((tmp_path / "refs").glob("*.npz")) and list((tmp_path / "refs").glob("*.json"))
