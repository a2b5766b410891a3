"""The methods' side of a plan: steps measured by real runs replace the priors, a fixed cost and
a per-pixel cost are told apart where the samples span two image sizes, and past plans say how
they held."""
from types import SimpleNamespace

import pytest

from harness.pipeline import method_costs
from tests.conftest import tiny_sphere


def _case(res):
    return SimpleNamespace(scene=tiny_sphere("Skin1", res))


def test_measured_steps_replace_the_priors(tmp_path):
    path = tmp_path / "costs.json"
    meths = [SimpleNamespace(name="paper", kind="tsm"), SimpleNamespace(name="mine", kind="external")]
    prior = method_costs.estimate([_case(16)], meths, lambda sc: False, path)
    assert prior["how"] == ["case step (built): prior", "methods: prior"]
    a, b = method_costs.PRIOR_CASE_S["built"]
    assert prior["cases"] == pytest.approx(a + b * 256)
    rec = method_costs.Recorder(planned_s=10.0)
    rec.case(256, 4.0, built=True)
    rec.method("paper", "tsm", 256, 1.0)
    rec.method("mine", "external", 256, 3.0)
    rec.save(path)
    est = method_costs.estimate([_case(32)], meths, lambda sc: False, path)   # 4x the pixels, one size measured
    assert est["cases"] == pytest.approx(8.0) and est["methods"] == pytest.approx(8.0), est   # sqrt(4) = 2x
    assert "methods: measured" in est["how"]
    # a method never measured takes its kind's samples; a cached case has no sample yet
    other = method_costs.estimate([_case(16)], [SimpleNamespace(name="tsm_256", kind="tsm")], lambda sc: True, path)
    assert other["methods"] == pytest.approx(1.0) and "case step (cached): prior" in other["how"]
    h = method_costs.held(path)
    assert h["runs"] == 1 and h["median_ratio"] > 0


def test_a_fixed_cost_and_a_per_pixel_cost_are_told_apart():
    """2 s a frame plus 1 ms a pixel, sampled at two sizes, extrapolates to a third exactly;
    scaling by pixels alone would be 5x high at 128 x 128 from 48 x 48."""
    samples = [[48 * 48, 2.0 + 1e-3 * 48 * 48], [64 * 64, 2.0 + 1e-3 * 64 * 64], [48 * 48, 2.0 + 1e-3 * 48 * 48]]
    assert method_costs.seconds_at(samples, 128 * 128) == pytest.approx(2.0 + 1e-3 * 128 * 128, rel=1e-6)


def test_an_unreadable_costs_file_falls_back_to_the_priors(tmp_path):
    path = tmp_path / "costs.json"
    path.write_text("{not json")
    est = method_costs.estimate([_case(16)], [SimpleNamespace(name="paper", kind="tsm")], lambda sc: False, path)
    assert est["seconds"] > 0 and method_costs.held(path) is None
