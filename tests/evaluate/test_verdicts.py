"""Honest verdicts: gates over several metrics, the signed error that brightness cannot game,
UNDECIDED where the reference's noise reaches the threshold, the best method per scene x
material with ties inside the noise floor, and an error split whose parts add up."""
import numpy as np
import pytest
from click.testing import CliRunner

from harness.cli import main
from harness.core import cache
from harness.core.errors import HarnessError
from harness.evaluate import metrics, thresholds
from harness.physics import profiles
from harness.evaluate import ranking, split
from harness.pipeline import compare


def _rec(variant, flip, signed_rgb, floor_flip=0.02, floor_signed=0.002, rel_rmse=None):
    signed = max(abs(x) for x in signed_rgb)
    return {"scene": "s", "material": "m", "variant": variant, "reference": "mitsuba", "regime": "smooth_dielectric",
            "reference_spp": 4096, "flip": flip, "noise_floor_flip": floor_flip, "signed": signed,
            "noise_floor_signed": floor_signed, "signed_rel_error": list(signed_rgb),
            "rel_rmse": rel_rmse if rel_rmse is not None else signed, "noise_floor_rel_rmse": 0.01,
            "ssim": 0.9, "noise_floor_ssim": 0.99}


def test_a_bare_number_gates_the_signed_error_too():
    assert thresholds.parse_gate("0.3", "flip") == {"flip": 0.3, "signed": thresholds.DEFAULT_SIGNED}
    assert thresholds.parse_gate("flip=0.3,rel_rmse=0.4", "flip") == {"flip": 0.3, "rel_rmse": 0.4}
    assert thresholds.parse_gate("flip=0.3,signed=off", "flip") == {"flip": 0.3, "signed": None}
    for bad in ("flop=0.3", "flip=abc", "flip=-1", "flip=inf", "x"):
        with pytest.raises(HarnessError):
            thresholds.parse_gate(bad, "flip")
    with pytest.raises(HarnessError, match="beyond --fail"):
        thresholds.check_order({"flip": 0.2}, {"flip": 0.3})


@pytest.mark.parametrize("gate", ["0.2", "0.25", "0.3", "0.5", "flip=0.3,signed=0.1"])
def test_a_bright_method_cannot_pass_a_gate_that_paper_fails(gate):
    """The audit's case: a +55% method had the lower FLIP (0.22, PASS) while `paper` at -33%
    (0.28) was flagged. With the default gate (FLIP and signed error), a method with +50% signed
    error never passes where paper fails."""
    paper = _rec("paper", 0.28, [-0.33, -0.32, -0.31])
    bright = _rec("bright", 0.22, [0.50, 0.52, 0.55])
    g = thresholds.parse_gate(gate, "flip")
    v = {r["name"].split("/")[-1]: r["verdict"] for r in thresholds.judge([paper, bright], "flip", g)}
    if v["paper"] == "FAIL":
        assert v["bright"] == "FAIL", (gate, v)
    assert v["bright"] == "FAIL"
    # FLIP alone is what let it through
    flip_only = {r["name"].split("/")[-1]: r["verdict"] for r in thresholds.judge([paper, bright], "flip", {"flip": 0.25})}
    assert flip_only == {"paper": "FAIL", "bright": "PASS"}


def test_a_noisy_reference_gives_undecided_never_pass():
    """Against a 17% bunny reference the FLIP floor was 0.12: a halved radiance 'passed' a FLIP
    gate of 0.3. With the floor above the threshold, or the value within the floor of it, the
    verdict is UNDECIDED."""
    halved = _rec("halved", 0.25, [-0.5, -0.5, -0.5], floor_flip=0.12)
    assert thresholds.judge([halved], "flip", {"flip": 0.3})[0]["verdict"] == "UNDECIDED"
    assert thresholds.judge([halved], "flip", {"flip": 0.1})[0]["verdict"] == "UNDECIDED"   # floor >= threshold
    assert thresholds.judge([halved], "flip", {"flip": 0.6})[0]["verdict"] == "PASS"
    assert thresholds.judge([halved], "flip", thresholds.parse_gate("0.6", "flip"))[0]["verdict"] == "FAIL"
    clean = _rec("clean", 0.25, [-0.01, 0.0, 0.01], floor_flip=0.01)
    assert thresholds.judge([clean], "flip", {"flip": 0.3})[0]["verdict"] == "PASS"


def test_best_table_ties_within_the_floor_and_flags_disagreeing_metrics():
    recs = [_rec("paper", 0.30, [-0.33, -0.32, -0.31]), _rec("close", 0.31, [-0.30, -0.30, -0.30]),
            _rec("bright", 0.22, [0.50, 0.52, 0.55])]
    best = {b["metric"]: b for b in ranking.best_methods(recs)}
    assert best["flip"]["best"] == ["bright"]
    assert sorted(best["signed"]["best"]) == ["close"]
    assert "disagree" in best["flip"]["disagree"] and "bright" in best["flip"]["disagree"]
    recs[0]["flip"] = 0.225   # within bright's floor of 0.02: tied
    assert sorted(ranking.best_methods(recs)[0]["best"]) == ["bright", "paper"]
    ranking.mark_rank_disagreement(recs)
    assert recs[2]["rank_disagreement"]["signed"]["rank"] == 3


def test_the_error_split_adds_up_to_the_signed_error(tmp_path):
    """`split_signed`: approximation + profile + geometry = total = the record's signed relative
    error, per channel, exactly (model = profile + geometry); `dominant` is the part with the
    largest magnitude; each part has a finite noise; the ladder has every profile."""
    import json

    from tests.conftest import ROOT

    out = tmp_path / "r.json"
    r = CliRunner().invoke(main, ["compare", str(ROOT / "scenes" / "sphere.toml"), "--variants", "paper,fastest",
                                  "--no-render-missing", "--out", str(tmp_path / "o"), "--json", str(out)])
    assert r.exit_code == 0, r.output
    for rec in json.loads(out.read_text()):
        sp = rec["split_signed"]
        parts = ("approximation", "profile", "geometry")
        np.testing.assert_allclose(np.sum([sp[k] for k in parts], axis=0), sp["total"], atol=1e-12)
        np.testing.assert_allclose(np.add(sp["profile"], sp["geometry"]), sp["model"], atol=1e-12)
        np.testing.assert_allclose(sp["total"], rec["signed_rel_error"], atol=1e-6)
        assert rec["dominant"] == max(parts, key=lambda k: np.abs(sp[k]).mean())
        assert all(np.isfinite(sp["noise"][k]).all() and min(sp["noise"][k]) >= 0 for k in parts)
        assert [row["profile"] for row in rec["profile_ladder"]] == list(profiles.NAMES)
        for k in ("profile_error_flip", "geometry_error_flip", "noise_floor_profile_flip"):
            assert isinstance(rec[k], float)
        # the parts as gateable metrics, each with its own floor
        assert rec["profile_signed"] == pytest.approx(np.abs(sp["profile"]).max())
        assert rec["geometry_signed"] == pytest.approx(np.abs(sp["geometry"]).max())
        assert rec["noise_floor_geometry_signed"] == pytest.approx(2 * max(sp["noise"]["geometry"]))
        assert rec["approx_flip"] == rec["approx_error_flip"]
        assert rec["approx_signed"] > 0 and 0 <= rec["noise_floor_approx_signed"] < rec["approx_signed"]
    assert "best sphere/Marble by signed:" in r.output


def test_the_approximation_part_gates_apart_from_the_model(tmp_path):
    """`--fail approx_signed=...` judges the method against the integral of its own profile,
    beside that integral's own floor: a threshold between the floor and paper's approximation
    error fails it (exit 1, the line names the part), one above passes it, whatever the model's
    error (not gated: signed=off)."""
    import json

    from tests.conftest import ROOT

    args = ["compare", str(ROOT / "scenes" / "sphere.toml"), "--variants", "paper", "--no-render-missing",
            "--out", str(tmp_path / "o")]
    loose = CliRunner().invoke(main, args + ["--fail", "approx_signed=0.9,approx_flip=0.9,signed=off",
                                             "--json", str(tmp_path / "r.json")])
    assert loose.exit_code == 0, loose.output
    assert "PASS sphere/Marble/paper" in loose.output, loose.output
    rec = json.loads((tmp_path / "r.json").read_text())[0]
    value, floor = rec["approx_signed"], rec["noise_floor_approx_signed"]
    assert value > 2 * floor, (value, floor)   # paper's own error is resolved by these committed references
    tight = thresholds.judge([rec], "flip", thresholds.parse_gate(f"approx_signed={value / 2:.6f},signed=off", "flip"))
    assert tight[0]["verdict"] == "FAIL" and "approx_signed=" in tight[0]["line"], tight[0]["line"]
    assert thresholds.parse_gate("geometry_signed=0.3,profile_signed=0.2", "flip") == {
        "geometry_signed": 0.3, "profile_signed": 0.2}


def test_signed_metric_and_its_floor_are_in_every_comparison():
    rng = np.random.default_rng(0)
    a = rng.random((16, 16, 3)) + 0.5
    c = metrics.compare(a * 1.5, a, coverage=np.ones((16, 16)))
    assert c.signed == pytest.approx(0.5) and c.summary()["signed"] == pytest.approx(0.5)
    f = metrics.noise_floor(a, a * 1.01, coverage=np.ones((16, 16)))
    assert f["signed"] == pytest.approx(0.01 / 1.01, rel=1e-6)


def test_dry_run_prints_the_plan_and_its_cost_and_renders_nothing(tmp_path, monkeypatch):
    """`compare --dry-run`: every scene x material with its reference's state (cached: spp and
    noise; to render: the estimate from its own rate or a probe) and nothing rendered beyond the
    probe: no method, no dipole, no reference pass merged into the cache."""
    from harness.reference import mitsuba
    from harness.reference.store import ReferenceStore
    from harness.scene import spec
    from tests.conftest import ROOT, tiny_sphere

    def boom(*a, **k):
        raise AssertionError("a dry run rendered")

    monkeypatch.setattr(ReferenceStore, "dipole", boom)
    monkeypatch.setattr(ReferenceStore, "render_missing", boom)
    monkeypatch.setenv("TSMH_CACHE", str(tmp_path / "cache"))
    (tmp_path / "tiny.toml").write_text(spec.dump(tiny_sphere("Skin1", 8)))
    r = CliRunner().invoke(main, ["compare", str(ROOT / "scenes" / "sphere.toml"), str(tmp_path / "tiny.toml"),
                                  "--variants", "paper,fastest", "--spp", "64", "--dry-run", "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    assert "plan: 2 scene x material, 2 method(s): paper, fastest" in r.output
    committed = ReferenceStore(cache.COMMITTED_ROOT).mitsuba(spec.load(ROOT / "scenes" / "sphere.toml"), None,
                                                             render_missing=False)
    assert committed is not None, "the committed sphere/Marble reference is missing"
    assert f"sphere/Marble: cached: {committed.sidecar['spp']:,} spp" in r.output
    assert "tiny/Skin1: to render: 0 -> 64 spp, about" in r.output and "stored reference(s)" in r.output
    assert "nothing was rendered" in r.output
    r = CliRunner().invoke(main, ["compare", str(ROOT / "scenes" / "sphere.toml"), str(tmp_path / "tiny.toml"),
                                  "--variants", "paper,fastest", "--spp", "64", "--dry-run", "--probe",
                                  "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    assert "tiny/Skin1: to render: 0 -> 64 spp, about" in r.output and "a probe on the scene" in r.output
    assert not (tmp_path / "o").exists()
    assert not list((tmp_path / "cache").glob("*.npz"))     # the probe's passes are not a reference


def test_the_probe_estimate_holds_on_the_default_sphere():
    """The probe's rate against a real render of the same scene and budget, in one process:
    within 2x (measured 1.01x on the sphere, 0.99x on the u_block; the bunny in BENCHMARKS.md)."""
    import time

    from harness.reference import mitsuba
    from harness.scene import spec
    from tests.conftest import tiny_sphere

    sc = tiny_sphere("Skin1", 24)
    b = mitsuba.Budget(spp=96, spp_per_pass=32)
    est = mitsuba.estimate_seconds(mitsuba.probe(sc, pass_spp=32), b)
    t0 = time.perf_counter()
    ref = mitsuba.render(sc, b, cache="off", progress=False)
    took = ref.sidecar["seconds"]
    assert time.perf_counter() - t0 >= took
    assert 0.5 < est / took < 2.0, (est, took)


def test_history_prints_aligned_columns_marks_the_baseline_and_refuses_empty_filters(tmp_path):
    from harness.pipeline import history

    db = tmp_path / "h.sqlite"
    rec = {"scene": "sphere", "material": "Marble", "variant": "paper", "flip": 0.31, "noise_floor_flip": 0.02,
           "ssim": 0.8, "noise_floor_ssim": 0.97, "rmse": 0.02, "noise_floor_rmse": 0.001, "rel_rmse": 0.4,
           "noise_floor_rel_rmse": 0.01, "signed": 0.33, "noise_floor_signed": 0.001}
    history.append_run(db, "default", [rec], {"date": "2026-12-15T08:00:00"}, accept=True)
    history.append_run(db, "default", [dict(rec, flip=0.30)], {"date": "2026-12-15T09:00:00"})
    r = CliRunner().invoke(main, ["history", "--db", str(db), "--metric", "all"])
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip() and not ln.startswith("*")]
    assert "1*" in r.output and "signed" in r.output and "rel_rmse" in r.output
    assert len({ln.index("sphere") for ln in lines[1:]}) == 1      # aligned
    r = CliRunner().invoke(main, ["history", "--db", str(db), "--scene", "nope"])
    assert r.exit_code == 2 and "no flip records match (scene 'nope')" in r.output, r.output


def test_inverted_thresholds_exit_2():
    from tests.conftest import ROOT

    r = CliRunner().invoke(main, ["compare", str(ROOT / "scenes" / "sphere.toml"), "--fail", "flip=0.2",
                                  "--warn", "flip=0.3", "--no-render-missing", "--profiles", "dipole,exact"])
    assert r.exit_code == 2 and "beyond --fail" in r.output, r.output


def test_a_suite_gate_fails_the_report_and_says_undecided_where_the_reference_cannot_tell(tmp_path):
    """A suite's [gate] judges every record (FLIP and the signed error beside it): a threshold the
    tiny 16-spp reference's noise floor reaches is UNDECIDED, never PASS, and the report exits 1;
    a loose gate passes. An unknown gate metric is refused naming the key."""
    import json

    from harness.scene import spec
    from tests.conftest import tiny_sphere

    (tmp_path / "tiny.toml").write_text(spec.dump(tiny_sphere("Skin1", 16)))
    base = 'scenes = ["tiny.toml"]\nvariants = ["paper"]\nreference_spp = 16\ndipole_samples = 300\n'
    suite = tmp_path / "s.toml"
    suite.write_text(base + "[gate]\nflip = 0.001\n")
    r = CliRunner().invoke(main, ["report", "--suite", str(suite), "--out", str(tmp_path / "a"),
                                  "--history", str(tmp_path / "h.sqlite")])
    assert r.exit_code == 1, r.output
    rep = json.loads((tmp_path / "a" / "report.json").read_text())
    assert rep["verdicts"][0]["verdict"] == "UNDECIDED", rep["verdicts"]
    assert "Suite gate" in (tmp_path / "a" / "index.html").read_text()
    suite.write_text(base + "[gate]\nflip = 0.99\nsigned = 0.99\n")
    r = CliRunner().invoke(main, ["report", "--suite", str(suite), "--out", str(tmp_path / "b"),
                                  "--history", str(tmp_path / "h.sqlite")])
    assert r.exit_code == 0, r.output
    suite.write_text(base + "[gate]\nflop = 0.3\n")
    r = CliRunner().invoke(main, ["report", "--suite", str(suite), "--history", str(tmp_path / "h.sqlite")])
    assert r.exit_code == 2 and "gate" in r.output and "flop" in r.output, r.output


def test_stored_rates_take_the_nearest_tier_and_say_so(tmp_path):
    """The plan's default estimate: the same scene and material's stored cost per sample where
    one is stored, else the same scene's, else the material's, else every entry's median; scaled
    by the image's pixels; None without any entry of the integrator."""
    import json as _json
    import platform

    from harness.reference import rates
    from tests.conftest import tiny_sphere

    def entry(name, scene, material, seconds, spp=100, res=(10, 10), integrator="refracted_nee"):
        (tmp_path / f"{name}.json").write_text(_json.dumps({
            "renderer": "mitsuba", "scene": scene, "material": material, "resolution": list(res), "spp": spp,
            "seconds": seconds, "passes": 2, "machine": platform.node(), "settings": {"integrator": integrator}}))

    entry("a", "tiny", "Skin1", 11.0)      # (11 - 1) / 1e4 = 1e-3 s per sample
    entry("b", "other", "Skin1", 21.0)     # 2e-3
    entry("c", "other", "Marble", 41.0)    # 4e-3
    entry("d", "other", "Ketchup", 1e6, integrator="volpathmis")
    costs = rates.stored_costs([tmp_path])
    sc = tiny_sphere("Skin1", 20)          # 400 pixels
    r = rates.rate_from_stored(sc.model_copy(update={"name": "tiny"}), "refracted_nee", costs)
    assert abs(r["spp_s"] - 1e-3 * 400) < 1e-9 and "the same scene and material" in r["how"]
    r = rates.rate_from_stored(sc.model_copy(update={"name": "new"}), "refracted_nee", costs)
    assert abs(r["spp_s"] - 1.5e-3 * 400) < 1e-9 and "Skin1 on other scenes" in r["how"]   # median of 1, 2
    r = rates.rate_from_stored(tiny_sphere("Apple", 20).model_copy(update={"name": "new"}), "refracted_nee", costs)
    assert abs(r["spp_s"] - 2e-3 * 400) < 1e-9 and "every stored reference" in r["how"]   # median of 1, 2, 4
    assert rates.rate_from_stored(sc, "path", costs) is None


def test_a_tie_says_what_would_separate_its_top_two():
    """Two methods 0.01 apart under a 0.04 FLIP floor are tied; the floor falls as 1/sqrt(spp),
    so 16x the reference's 1000 spp (and its 100 s) would separate them. Equal values: no budget."""

    def rec(v, flip):
        return {"scene": "s", "material": "m", "variant": v, "flip": flip, "noise_floor_flip": 0.04,
                "reference_spp": 1000, "reference_seconds": 100.0}

    row = next(b for b in ranking.best_methods([rec("a", 0.30), rec("b", 0.31), rec("c", 0.50)]) if b["metric"] == "flip")
    assert row["best"] == ["a", "b"]
    sep = row["separate"]
    assert sep["between"] == ["a", "b"] and sep["spp"] == 16000 and abs(sep["seconds"] - 1600.0) < 1e-6
    assert "16,000 reference spp" in sep["text"]
    row = next(b for b in ranking.best_methods([rec("a", 0.30), rec("b", 0.30)]) if b["metric"] == "flip")
    assert row["separate"]["spp"] is None and "equal" in row["separate"]["text"]
    row = next(b for b in ranking.best_methods([rec("a", 0.30), rec("c", 0.50)]) if b["metric"] == "flip")
    assert "separate" not in row


def test_scoped_gates_judge_only_their_methods_and_the_worst_gate_decides():
    """A [[gates]] entry judges the methods it names, [gate] every method; a record judged by
    both takes the worse verdict, and its row names both gates."""
    from harness.evaluate import thresholds

    def rec(v, approx, flip=0.2):
        return {"scene": "s", "material": "m", "variant": v, "flip": flip, "noise_floor_flip": 0.01,
                "approx_signed": approx, "noise_floor_approx_signed": 0.01, "signed": 0.1, "noise_floor_signed": 0.01}

    recs = [rec("paper", 0.2), rec("ssss", 0.9), rec("fp32", 0.05)]
    gates = [{"methods": None, "fail": {"flip": 0.5}, "reason": ""},
             {"methods": ["paper", "fp32"], "fail": {"approx_signed": 0.1}, "reason": "implementation"}]
    rows = {r["name"].split("/")[-1]: r for r in thresholds.judge_gates(recs, gates)}
    assert rows["paper"]["verdict"] == "FAIL" and len(rows["paper"]["gates"]) == 2
    assert rows["ssss"]["verdict"] == "PASS" and rows["ssss"]["gates"] == ["flip <= 0.5"]
    assert rows["fp32"]["verdict"] == "PASS"
    # the same ssss record under a gate that names it fails
    gates[1]["methods"].append("ssss")
    assert {r["name"]: r["verdict"] for r in thresholds.judge_gates(recs, gates)}["s/m/ssss"] == "FAIL"


def test_a_scoped_gate_naming_a_method_the_suite_lacks_is_refused(tmp_path):
    from harness.pipeline import suite as suite_mod
    from harness.scene import spec
    from tests.conftest import tiny_sphere

    (tmp_path / "tiny.toml").write_text(spec.dump(tiny_sphere("Skin1", 16)))
    p = tmp_path / "s.toml"
    p.write_text('scenes = ["tiny.toml"]\nvariants = ["paper"]\n[[gates]]\nmethods = ["paper", "fp23"]\n'
                 'fail = { approx_signed = 0.3 }\n')
    with pytest.raises(spec.SpecError) as e:
        suite_mod.load_suite(str(p))
    assert "gates[0].methods[1]" in str(e.value) and "fp23" in str(e.value)
    p.write_text('scenes = ["tiny.toml"]\nvariants = ["paper"]\n[[gates]]\nmethods = ["paper"]\n'
                 'fail = { approx_sigend = 0.3 }\n')
    with pytest.raises(spec.SpecError) as e:
        suite_mod.load_suite(str(p))
    assert "approx_sigend" in str(e.value)
    p.write_text('scenes = ["tiny.toml"]\nvariants = ["paper"]\n[[gates]]\nmethods = ["paper"]\n'
                 'fail = { approx_signed = 0.3 }\nreason = "r"\n')
    s = suite_mod.load_suite(str(p))
    assert s.all_gates() == [{"methods": ["paper"], "fail": {"approx_signed": 0.3}, "reason": "r"}]


def test_a_method_that_adds_single_scattering_is_measured_against_its_own_model(tmp_path):
    """paper_single's model is the dipole plus single scattering: its approximation part is
    measured against the dipole integral plus the exact single-scattering integral, so the term
    it adds is not counted as its implementation's error. On Ketchup (single scattering is most
    of green and blue) paper_single minus its model equals paper minus the dipole integral within
    2% of that integral (the shader's term agrees with the exact one), whereas against the dipole
    alone it would be off by the whole single-scattering share."""
    import numpy as np

    from harness.methods import registry
    from harness.reference.store import ReferenceStore
    from harness.scene.case import Case
    from tests.conftest import tiny_sphere

    sc = tiny_sphere("Ketchup", 20, boundary="smooth_dielectric")
    a = compare.against(Case.of(sc), compare.Options("dipole", dipole_samples=4000, render_missing=False, progress=False,
                                                      log=lambda *_: None, store=ReferenceStore(tmp_path)))
    mask = a.coverage >= 0.5
    dip_sum = a.dip.mean[..., :3][mask].sum(0)
    off = {}
    for name in ("paper", "paper_single"):
        meth = registry.resolve(name)
        model, ref = split.own_model(a, meth)
        assert model == ("dipole+single" if name == "paper_single" else "dipole")
        img = np.asarray(meth.render(sc, a.geom).image)[..., :3]
        off[name] = (img[mask].sum(0) - ref.mean[..., :3][mask].sum(0)) / dip_sum
        if name == "paper_single":
            alone = (img[mask].sum(0) - dip_sum) / dip_sum
    assert np.all(np.abs(off["paper_single"] - off["paper"]) < 0.02), off
    assert np.all(alone[1:] > off["paper_single"][1:] + 0.5), (alone, off)


def test_the_nightly_gates_the_approximation_part_and_never_the_models():
    """The nightly suite gates each calibrated TSM variant's approximation part (what an
    implementer controls) and no part of the model's error; a black image (approx_signed 1)
    fails every such gate."""
    from harness.pipeline import suite as suite_mod

    gates = suite_mod.load_suite("nightly").all_gates()
    gated = {m: g["fail"] for g in gates for m in g["methods"]}
    assert "paper" in gated and set(gated["paper"]) == {"approx_signed"}
    assert all(set(f) <= {"approx_signed", "approx_flip"} for f in gated.values()), gated
    assert "paper_exact" not in gated and all(g["reason"] for g in gates)
    black = {"scene": "s", "material": "m", "flip": 0.9, "approx_signed": 1.0, "noise_floor_approx_signed": 0.03}
    rows = thresholds.judge_gates([dict(black, variant=m) for m in gated], gates)
    assert rows and all(r["verdict"] == "FAIL" for r in rows), rows
