"""Same inputs, same numbers: a smooth-dielectric reference does not depend on where its passes
ran or how fast. The choices its pilot makes (channel probabilities, light paths per camera
sample) come from variances and counted work, never from seconds, and the light tracer's splats
are summed in fixed point, so in-process, process-pool and Dask renders give the same bytes."""
from dataclasses import replace

import numpy as np
import pytest

from harness.core import cache, executor
from harness.reference import entries, mitsuba, refracted_nee
from harness.reference.refracted_nee import light_tracer
from tests.conftest import tiny_sphere

pytestmark = pytest.mark.timeout(600)

# chromatic (Ketchup): the pilot chooses both the channel probabilities and the light fraction
SCENE = tiny_sphere("Ketchup", res=24, boundary="smooth_dielectric")
BUDGET = mitsuba.Budget(spp=48, spp_per_pass=16, seed=11)
CHOICES = ("channel_pdf", "channel_pdf_from", "light_fraction", "light_fraction_from", "work", "light_splats")
ARRAYS = ("s1", "s2", "n", "seeds")


def _render(root, ex=None):
    mitsuba.render_many([SCENE], BUDGET, executor=ex, progress=False, cache_root=root)
    return cache.load(entries.mitsuba_key(SCENE, mitsuba.choose_settings(SCENE), replica=BUDGET.seed), root)


def _same(a, b):
    for k in ARRAYS:
        np.testing.assert_array_equal(a[0][k], b[0][k], err_msg=k)
    for k in CHOICES:
        assert a[1][k] == b[1][k], k


class SkewedClock(executor.InlineExecutor):
    """Runs passes in-process but reports them as if the camera part had taken `camera_x` times
    and the light-traced part `light_x` times as long (a loaded machine, a faster GPU)."""

    def __init__(self, camera_x: float, light_x: float):
        self.camera_x, self.light_x = camera_x, light_x

    def run(self, fn, tasks, on_result, log=None):
        def skewed(r, stats):
            cam = (r.seconds - r.seconds_light) * self.camera_x
            light = r.seconds_light * self.light_x
            on_result(replace(r, seconds=cam + light, seconds_light=light), stats)
        super().run(fn, tasks, skewed, log)


@pytest.fixture(scope="module")
def inline_entry(tmp_path_factory):
    return _render(tmp_path_factory.mktemp("inline"))


def test_the_choices_are_recorded_with_what_they_were_computed_from(inline_entry):
    meta = inline_entry[1]
    assert meta["light_fraction"] in refracted_nee.LIGHT_FRACTIONS
    src = meta["light_fraction_from"]
    assert src["cost_model"] == refracted_nee.work.COST_MODEL and src["pilot_passes"] == mitsuba.PILOT_PASSES
    assert src["cost_camera_s"] > 0 and src["cost_light_s"] > 0 and src["var_camera"] > 0
    assert refracted_nee.light_fraction_from(src["var_camera"], src["var_light"], src["cost_camera_s"],
                                             src["cost_light_s"]) == meta["light_fraction"]
    assert len(meta["channel_pdf_from"]["channel_variance"]) == 3
    assert meta["light_splats"] == ["fixed"]
    w = meta["work"]
    assert w["camera_samples"] == BUDGET.spp * 24 * 24   # every sample of every pass, counted once
    assert w["camera_vertices"] > w["camera_samples"] // 2 and w["light_walk_steps"] > 0


def test_pass_timings_do_not_change_what_a_pass_computes(inline_entry, tmp_path):
    """Timings a clock-based rule reads differently (camera 100x slower, or light part 100x
    slower) give the same reference, bit for bit."""
    src = inline_entry[1]["light_fraction_from"]
    clock = [refracted_nee.light_fraction_from(src["var_camera"], src["var_light"], cx, lx)
             for cx, lx in ((100.0, 1.0), (1.0, 100.0))]
    assert clock[0] != clock[1]   # a rule that read these seconds would choose differently
    for i, (cx, lx) in enumerate(((100.0, 1.0), (1.0, 100.0))):
        _same(inline_entry, _render(tmp_path / str(i), SkewedClock(cx, lx)))


def test_process_pool_gives_the_same_bytes_and_choices(inline_entry, tmp_path):
    _same(inline_entry, _render(tmp_path / "pool", executor.LocalExecutor(workers=2)))


@pytest.mark.slow   # 90 s on 2 cores (each worker compiles the kernels); `make test-slow` runs it
def test_dask_cluster_gives_the_same_bytes_and_choices(inline_entry, tmp_path):
    from dask.distributed import LocalCluster

    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                     dashboard_address=None, silence_logs=40)
    ex = executor.DaskExecutor(c.scheduler_address, mitsuba.worker_versions)
    try:
        entry = _render(tmp_path / "dask", ex)
    finally:
        ex.close()
        c.close()
    _same(inline_entry, entry)


# ---------------------------------------------------------------- the light tracer's splats
@pytest.fixture(scope="module")
def pass_scene():
    """A pass big enough that the light tracer's lanes run on several threads (float32 atomics
    then differ between runs in a few pixels at 1e-7)."""
    sc = tiny_sphere("Ketchup", res=48, boundary="smooth_dielectric")
    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    return mitsuba._instantiate(mitsuba.scene_dict(sc, st))


def test_fixed_point_splats_are_order_independent_and_match_float_sums(pass_scene):
    a = refracted_nee.render_parts(pass_scene, 64, 5)
    b = refracted_nee.render_parts(pass_scene, 64, 5)
    assert a["splat"] == b["splat"] == "fixed"
    np.testing.assert_array_equal(a["light"], b["light"])
    np.testing.assert_array_equal(a["camera"], b["camera"])
    assert a["work"] == b["work"]
    # against float32 atomic sums of the same splats: the fixed point's rounding is far below float32's
    integ = pass_scene.integrator()
    n = refracted_nee.light_paths_for(64, 48 * 48, 1.0)
    with integ.pass_settings(refracted_nee.PassSettings(refracted_nee.UNIFORM_CHANNELS, None, n / 64)):
        f = integ._light_trace_once(pass_scene, n, 5, False, None)
    assert a["light"].max() > 0
    assert np.abs(a["light"] - f).max() <= 1e-5 * a["light"].max()


def test_a_splat_beyond_the_fixed_point_range_falls_back_to_float_sums(pass_scene, monkeypatch):
    ref = refracted_nee.render_parts(pass_scene, 16, 9)
    monkeypatch.setattr(light_tracer, "SPLAT_UNITS_MAX", 1.0)   # every splat is "too big"
    p = refracted_nee.render_parts(pass_scene, 16, 9)
    assert p["splat"].startswith("float")
    assert np.abs(p["light"] - ref["light"]).max() <= 1e-5 * ref["light"].max()
