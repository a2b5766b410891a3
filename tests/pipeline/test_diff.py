"""`tsmh diff`: a change beyond the two runs' combined floor is named (worse or better by the
metric's direction), one within it is noise; runs come from report/compare folders or the
history; records in one run only are listed."""
import json

from click.testing import CliRunner

from harness.cli import main
from harness.pipeline import diff, history


def _rec(variant, flip, floor=0.02, ssim=0.9, ssim_floor=0.99):
    return {"scene": "s", "material": "Skin1", "variant": variant, "flip": flip, "noise_floor_flip": floor,
            "ssim": ssim, "noise_floor_ssim": ssim_floor}


def test_changes_beyond_the_combined_floor_move_and_others_are_noise():
    a = diff._from_records("a", [_rec("paper", 0.30), _rec("fast", 0.40), _rec("gone", 0.5)])
    b = diff._from_records("b", [_rec("paper", 0.31), _rec("fast", 0.30, ssim=0.95), _rec("new", 0.5)])
    res = diff.compare_runs(a, b)
    by = {(r["variant"], r["metric"]): r for r in res["rows"]}
    assert abs(by[("paper", "flip")]["floor"] - (2 * 0.02 ** 2) ** 0.5) < 1e-12
    assert by[("paper", "flip")]["verdict"] == "noise"             # +0.01 within 0.028
    assert by[("fast", "flip")]["verdict"] == "better"             # -0.10, lower FLIP is better
    assert by[("fast", "ssim")]["verdict"] == "better"             # +0.05 beyond hypot(0.01, 0.01); higher SSIM is better
    assert res["only_a"] == [["s", "Skin1", "gone"]] and res["only_b"] == [["s", "Skin1", "new"]]
    worse = diff.compare_runs(b, a)
    assert {(r["variant"], r["metric"]): r["verdict"] for r in worse["rows"]}[("fast", "flip")] == "worse"


def test_diff_of_two_folders_and_of_two_history_runs(tmp_path):
    for name, flip in (("ra", 0.3), ("rb", 0.5)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "report.json").write_text(json.dumps({"records": [_rec("paper", flip)]}))
    r = CliRunner().invoke(main, ["diff", str(tmp_path / "ra"), str(tmp_path / "rb"), "--json", str(tmp_path / "d.json")])
    assert r.exit_code == 0 and "WORSE" in r.output and "+0.2000" in r.output and "1 of 2" in r.output, r.output
    assert json.loads((tmp_path / "d.json").read_text())["rows"][0]["verdict"] == "worse"
    db = tmp_path / "h.sqlite"
    meta = {"date": "2026-12-01T00:00:00", "versions": {}}
    ia = history.append_run(db, "mini", [_rec("paper", 0.3)], meta)
    ib = history.append_run(db, "mini", [_rec("paper", 0.3001)], meta)
    r = CliRunner().invoke(main, ["diff", str(ia), str(ib), "--db", str(db)])
    assert r.exit_code == 0 and "0 of 2" in r.output and "WORSE" not in r.output, r.output
    r = CliRunner().invoke(main, ["diff", "99", str(ib), "--db", str(db)])
    assert r.exit_code == 2 and "no run 99" in r.output, r.output
    r = CliRunner().invoke(main, ["diff", str(tmp_path / "nope"), str(ib), "--db", str(db)])
    assert r.exit_code == 2 and "nope" in r.output, r.output
