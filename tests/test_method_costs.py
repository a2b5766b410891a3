"""The methods' side of a plan: rates measured by real runs replace the priors, scale with the
image's pixels, and past plans say how they held."""
from types import SimpleNamespace

from harness.pipeline import method_costs
from tests.conftest import tiny_sphere


def _case(res):
    return SimpleNamespace(scene=tiny_sphere("Skin1", res))


def test_measured_rates_replace_the_priors_and_scale_with_pixels(tmp_path):
    path = tmp_path / "costs.json"
    meths = [SimpleNamespace(name="paper", kind="tsm"), SimpleNamespace(name="mine", kind="external")]
    prior = method_costs.estimate([_case(16)], meths, lambda sc: False, path)
    assert prior["how"] == ["case step (built): prior", "methods: prior"]
    px = 16 * 16
    assert abs(prior["cases"] - method_costs.PRIOR_CASE_S_PER_PIXEL["built"] * px) < 1e-9
    rec = method_costs.Recorder(planned_s=10.0)
    rec.case(px, 4.0, built=True)
    rec.method("paper", "tsm", px, 1.0)
    rec.method("mine", "external", px, 3.0)
    rec.save(path)
    est = method_costs.estimate([_case(32)], meths, lambda sc: False, path)   # 4x the pixels
    assert abs(est["cases"] - 16.0) < 1e-6 and abs(est["methods"] - 16.0) < 1e-6, est
    assert "methods: measured" in est["how"]
    # a method never measured takes its kind's rate
    other = method_costs.estimate([_case(16)], [SimpleNamespace(name="tsm_256", kind="tsm")], lambda sc: True, path)
    assert abs(other["methods"] - 1.0) < 1e-6 and "case step (cached): prior" in other["how"]
    h = method_costs.held(path)
    assert h["runs"] == 1 and h["median_ratio"] > 0


def test_an_unreadable_costs_file_falls_back_to_the_priors(tmp_path):
    path = tmp_path / "costs.json"
    path.write_text("{not json")
    est = method_costs.estimate([_case(16)], [SimpleNamespace(name="paper", kind="tsm")], lambda sc: False, path)
    assert est["seconds"] > 0 and method_costs.held(path) is None
