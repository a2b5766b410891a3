"""Replicas and budgets that mean what they say: `--seed` renders an independent replica of a
reference (its own passes, its own cache entry; the mean agrees with the reference's within
their noise), and `--time-budget` on compare, sweep and report is a per-reference budget that
the default --spp does not cap."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from harness.cli import main
from harness.core import images
from harness.reference import entries, mitsuba
from harness.scene import spec
from tests.conftest import tiny_sphere


def _run(args):
    return CliRunner().invoke(main, args, catch_exceptions=False)


def test_seed_0_keeps_the_references_key_and_another_seed_has_its_own():
    s = tiny_sphere("Skin1", 12, boundary="smooth_dielectric")
    st = mitsuba.choose_settings(s)
    assert entries.mitsuba_key(s, st) == entries.mitsuba_key(s, st, replica=0)
    assert entries.mitsuba_key(s, st, replica=1) != entries.mitsuba_key(s, st)
    assert entries.mitsuba_key(s, st, replica=1) != entries.mitsuba_key(s, st, replica=2)


def test_a_replica_is_an_independent_estimate_of_the_same_image(tmp_path):
    """Two replicas share no pass (different seeds, different pixels), and their object means
    agree within the noise each reports (|z| < 4 per channel)."""
    p = tmp_path / "s.toml"
    p.write_text(spec.dump(tiny_sphere("Marble", 12, boundary="smooth_dielectric")))
    outs = []
    for seed in (0, 5):
        out = tmp_path / f"r{seed}.exr"
        r = _run(["render", str(p), "--renderer", "mitsuba", "--spp", "32", "--seed", str(seed), "-o", str(out)])
        assert r.exit_code == 0, r.output
        side = json.loads(out.with_suffix(".json").read_text())
        assert side["replica_seed"] == seed
        assert sum(side["passes_by_worker"].values()) == side["passes"]   # which host rendered how many passes
        outs.append((images.read_exr(out)[..., :3], images.read_exr(images.variance_path(out)), side))
    (a, va, sa), (b, vb, sb) = outs
    assert not set(sa["seeds"]) & set(sb["seeds"])
    assert np.abs(a - b).max() > 0
    m = (a.max(-1) > 0) & (b.max(-1) > 0)
    da, db = a[m].mean(0), b[m].mean(0)
    sig = np.sqrt(va[m].sum(0) + vb[m].sum(0)) / m.sum()
    assert np.all(np.abs(da - db) < 4 * sig), (da, db, sig)


@pytest.mark.parametrize("command", [["compare", "{scene}", "--dry-run"],
                                     ["sweep", "{scene}", "--vary", "material.density=1,2", "--dry-run"]])
def test_time_budget_is_per_reference_and_not_capped_by_the_default_spp(tmp_path, monkeypatch, command):
    """A probe (asked for) that says 1 s per spp: at the default --spp a reference would take 17 min; with
    --time-budget 30 alone, about 30 s each; with an explicit --spp 8 as well, 8 s (the spp
    comes first)."""
    monkeypatch.setattr(mitsuba, "probe", lambda scene, settings=None, pass_spp=None: {
        "setup_s": 0.0, "pass_s": 0.0, "spp_s": 1.0, "probe_s": 0.0, "probe_spp": [1, 2],
        "resolution": list(scene.camera.resolution)})
    p = tmp_path / "s.toml"
    p.write_text(spec.dump(tiny_sphere("Marble", 12, boundary="smooth_dielectric")))
    args = [a.format(scene=p) for a in command] + ["--out", str(tmp_path / "o"), "--probe"]
    r = _run(args)
    assert r.exit_code == 0 and "17.1 min" in r.output, r.output
    r = _run(args + ["--time-budget", "30"])
    assert r.exit_code == 0 and "-> 1,073,741,824 spp, about 30 s" in r.output, r.output
    r = _run(args + ["--time-budget", "30", "--spp", "8"])
    assert r.exit_code == 0 and "-> 8 spp, about 8 s" in r.output, r.output


def test_a_suites_budget_takes_the_time_budget_and_the_seed():
    from harness.pipeline import report, suite as suite_mod

    s = suite_mod.load_suite("default")
    b = report.suite_budget(s)
    assert (b.spp, b.seconds, b.seed) == (s.reference_spp, s.reference_seconds, 0)
    b = report.suite_budget(s, time_budget=120.0, seed=3)
    assert b.seconds == 120.0 and b.spp >= 1 << 30 and b.seed == 3
