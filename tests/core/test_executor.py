"""Reference passes on a real dask.distributed LocalCluster (two worker processes, loopback)."""
import os

import numpy as np
import pytest

from harness.core import cache, executor
from harness.core.errors import HarnessError
from harness.reference import entries as entries_mod, mitsuba
from harness.scene import spec
from tests.conftest import tiny_sphere

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def cluster():
    from dask.distributed import LocalCluster

    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                     dashboard_address=None, silence_logs=40)
    yield c
    c.close()


def tiny(material):
    return tiny_sphere(material)


SCENES = [tiny("Skin1"), tiny("Ketchup")]
BUDGET = mitsuba.Budget(spp=64, spp_per_pass=16, seed=3)


def entries(root):
    out = {}
    for s in SCENES:
        arrays, meta = cache.load(entries_mod.mitsuba_key(s, mitsuba.choose_settings(s), replica=BUDGET.seed), root)
        out[s.medium.name] = (arrays, meta)
    return out


def test_dask_gives_bit_identical_cache_entries(cluster, tmp_path):
    local_root, dask_root = tmp_path / "local", tmp_path / "dask"
    mitsuba.render_many(SCENES, BUDGET, progress=False, cache_root=local_root)
    ex = executor.DaskExecutor(cluster.scheduler_address, mitsuba.worker_versions)
    try:
        assert ex.slots == 2
        mitsuba.render_many(SCENES, BUDGET, executor=ex, progress=False, cache_root=dask_root)
    finally:
        ex.close()
    a, b = entries(local_root), entries(dask_root)
    for name in a:
        for k in ("s1", "s2", "n", "seeds"):
            np.testing.assert_array_equal(a[name][0][k], b[name][0][k])
        assert a[name][1]["spp"] == b[name][1]["spp"] == 64


class KillingExecutor(executor.DaskExecutor):
    """Kills one worker process as soon as the first pass result arrives."""

    def run(self, fn, tasks, on_result, log=None):
        killed = []

        def wrapped(r, stats):
            if not killed:
                victim = sorted(self.client.scheduler_info()["workers"])[0]
                try:
                    self.client.run(os._exit, 1, workers=[victim], wait=False)
                except Exception:
                    pass
                killed.append(victim)
            on_result(r, stats)

        super().run(fn, tasks, wrapped, log)


def test_losing_a_worker_mid_run_still_completes(cluster, tmp_path):
    ex = KillingExecutor(cluster.scheduler_address)
    try:
        refs = mitsuba.render_many(SCENES, mitsuba.Budget(spp=128, spp_per_pass=16, seed=5), executor=ex,
                                   progress=False, cache_root=tmp_path / "c")
    finally:
        ex.close()
    assert all(r.sidecar["spp"] == 128 and r.sidecar["passes"] == 8 for r in refs)
    ref_local = mitsuba.render_many(SCENES[:1], mitsuba.Budget(spp=128, spp_per_pass=16, seed=5), progress=False,
                                    cache_root=tmp_path / "l")[0]
    np.testing.assert_array_equal(refs[0].mean, ref_local.mean)  # nothing lost or doubled


def test_version_mismatch_is_refused(cluster, monkeypatch):
    mine = dict(mitsuba.worker_versions(), mitsuba="0.0.0")   # this machine, pretending another Mitsuba
    with pytest.raises(HarnessError, match="other versions.*mitsuba"):
        executor.DaskExecutor(cluster.scheduler_address, mitsuba.worker_versions, coordinator_versions=mine)


def test_unreachable_scheduler_is_a_clear_error():
    with pytest.raises(HarnessError, match="cannot connect"):
        executor.DaskExecutor("tcp://127.0.0.1:9", connect_timeout_s=2.0)


@pytest.mark.gl
def test_report_with_cluster_equals_local_report(cluster, tmp_path, monkeypatch):
    import json

    from click.testing import CliRunner

    from harness.cli import main

    (tmp_path / "tiny.toml").write_text(spec.dump(tiny("Skin1")))
    suite = tmp_path / "suite.toml"
    suite.write_text('scenes = ["tiny.toml"]\nmaterials = ["Skin1"]\nvariants = ["paper"]\n'
                     'reference_spp = 64\ndipole_samples = 500\n')
    reports = {}
    for mode in ("local", "cluster"):
        monkeypatch.setenv("TSMH_CACHE", str(tmp_path / f"cache-{mode}"))
        args = ["report", "--suite", str(suite), "--out", str(tmp_path / mode), "--history", str(tmp_path / f"{mode}.sqlite")]
        if mode == "cluster":
            args += ["--cluster", cluster.scheduler_address]
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 0, r.output
        reports[mode] = json.loads((tmp_path / mode / "report.json").read_text())["records"]
    for a, b in zip(reports["local"], reports["cluster"]):
        for k in ("flip", "ssim", "rmse", "noise_floor_flip", "model_error_flip", "reference_spp"):
            assert a[k] == b[k], k


def test_a_cluster_left_with_no_worker_fails_with_a_message_in_bounded_time(tmp_path, monkeypatch):
    """Every worker gone mid-run (a SIGKILLed lone worker and its nanny): the run ends within
    NO_WORKERS_TIMEOUT_S with a message that says what to do, and the passes merged before
    are in the cache (a rerun continues from them)."""
    import time

    from dask.distributed import LocalCluster

    monkeypatch.setattr(executor, "NO_WORKERS_TIMEOUT_S", 4.0)
    monkeypatch.setattr(executor, "POLL_S", 0.5)
    c = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                     dashboard_address=None, silence_logs=50)
    ex = executor.DaskExecutor(c.scheduler_address)

    real_run = ex.run

    def run(fn, tasks, on_result, log=None):
        gone = []

        def wrapped(r, stats):
            on_result(r, stats)
            if not gone:
                gone.append(1)
                c.scale(0)
        return real_run(fn, tasks, wrapped, log)

    ex.run = run
    t0 = time.monotonic()
    try:
        with pytest.raises(HarnessError, match="no worker for 4 s.*start workers"):
            mitsuba.render_many(SCENES[:1], mitsuba.Budget(spp=256, spp_per_pass=16, seed=7), executor=ex,
                                progress=False, cache_root=tmp_path / "c")
    finally:
        ex.close()
        c.close()
    assert time.monotonic() - t0 < 120
    hit = cache.load(entries_mod.mitsuba_key(SCENES[0], mitsuba.choose_settings(SCENES[0]), replica=7), tmp_path / "c")
    assert hit is not None and int(hit[0]["passes"]) >= 1


def test_every_executor_says_what_renders_the_passes():
    from harness.core import executor

    assert executor.InlineExecutor().describe()["kind"] == "inline"
    d = executor.LocalExecutor(workers=3).describe()
    assert d["kind"] == "local processes" and d["slots"] == 3 and d["host"]
    assert executor.LocalExecutor(workers=1).describe()["kind"] == "inline"
