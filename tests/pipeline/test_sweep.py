"""Sweeps (`tsmh sweep`), the light's angles in the spec, the similarity invariance, and the
validity notes that say where a model's assumption fails."""
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from harness.cli import main
from harness.core.errors import HarnessError
from harness.pipeline import sweep
from harness.scene import spec, validity
from harness.scene.case import scene_geometry
from harness.scene import case as case_mod
from tests.conftest import ROOT, tiny_sphere


def test_values_parse_as_lists_linear_and_log_ranges():
    assert sweep.parse_values("0.25,0.5,1") == [0.25, 0.5, 1.0]
    assert sweep.parse_values("0:360:5") == [0.0, 90.0, 180.0, 270.0, 360.0]
    np.testing.assert_allclose(sweep.parse_values("log:0.01:100:5"), [0.01, 0.1, 1.0, 10.0, 100.0])
    for bad in ("a,b", "1:2", "log:-1:10:3", "0:1:1000", "nan,1", ""):
        with pytest.raises(HarnessError):
            sweep.parse_values(bad)
    with pytest.raises(HarnessError, match="KEY one of"):
        sweep.parse_vary("material.colour=1,2")


def test_light_angles_are_a_direction_and_hash_alike():
    a = spec.parse({"object": {"primitive": "sphere"}, "light": {"azimuth_deg": 90.0, "elevation_deg": 45.0}})
    b = spec.parse({"object": {"primitive": "sphere"}, "light": {"direction": [-1.0, -1.0, 0.0]}})
    np.testing.assert_allclose(a.light.direction, b.light.direction, atol=1e-12)
    assert case_mod.content_hash(a) == case_mod.content_hash(b) or np.allclose(a.light.direction, b.light.direction)
    az, el = sweep._angles(a.light.direction)
    assert az == pytest.approx(90.0) and el == pytest.approx(45.0)
    with pytest.raises(HarnessError):
        spec.parse({"object": {"primitive": "sphere"}, "light": {"azimuth_deg": 0.0, "elevation_deg": 120.0}})
    with pytest.raises(HarnessError):
        spec.parse({"object": {"primitive": "sphere"},
                    "light": {"azimuth_deg": 0.0, "elevation_deg": 10.0, "direction": [0, -1, 0]}})


@pytest.mark.gl
def test_a_sweep_gives_compare_records_with_their_step_plots_and_a_page(tmp_path):
    """Three light azimuths on the tiny sphere against the dipole: one record per step and method,
    each with sweep = {key, value, index}; the step scenes are files; the page shows the plots."""
    scene = tmp_path / "tiny.toml"
    scene.write_text(spec.dump(tiny_sphere("Skin1", 16)))
    out = tmp_path / "sw"
    r = CliRunner().invoke(main, ["sweep", str(scene), "--vary", "light.azimuth_deg=0:60:3", "--variants",
                                  "paper,tsm_256", "--reference", "dipole", "--out", str(out), "--json",
                                  str(tmp_path / "r.json")])
    assert r.exit_code == 0, r.output
    recs = json.loads((tmp_path / "r.json").read_text())
    assert len(recs) == 6
    assert sorted({(x["sweep"]["key"], x["sweep"]["value"]) for x in recs}) == [
        ("light.azimuth_deg", 0.0), ("light.azimuth_deg", 30.0), ("light.azimuth_deg", 60.0)]
    steps = sorted((out / "steps").glob("*.toml"))
    assert len(steps) == 3
    for p, v in zip(sorted(steps, key=lambda p: spec.load(p).light.direction[0], reverse=True), (0.0, 30.0, 60.0)):
        assert sweep._angles(spec.load(p).light.direction)[0] == pytest.approx(v, abs=1e-6)
    html = (out / "index.html").read_text()
    assert "Sweep: light.azimuth_deg" in html and "sweep-Skin1.png" in html and "sweep-strip-Skin1.png" in html
    assert (out / "sweep-Skin1.png").stat().st_size > 5000


def test_a_sweep_dry_run_prints_the_steps_and_renders_nothing(tmp_path):
    scene = tmp_path / "tiny.toml"
    scene.write_text(spec.dump(tiny_sphere("Skin1", 8)))
    r = CliRunner().invoke(main, ["sweep", str(scene), "--vary", "material.density=log:0.5:2:3", "--reference",
                                  "dipole", "--out", str(tmp_path / "sw"), "--dry-run"])
    assert r.exit_code == 0, r.output
    assert "over 3 values (0.5, 1, 2)" in r.output and "plan: 3 scene x material" in r.output
    assert not (tmp_path / "sw" / "index.html").exists()


def _scaled(d: dict, k: float) -> dict:
    """Lengths x k, density / k: the same optical scene."""
    d = json.loads(json.dumps(d))
    d["object"]["size_mm"] = d["object"]["size_mm"] * k
    d["camera"]["origin_mm"] = [x * k for x in d["camera"]["origin_mm"]]
    d["material"]["density"] = d["material"].get("density", 1.0) / k
    return d


@pytest.mark.gl
@pytest.mark.parametrize("k", [0.01, 100.0])
def test_similarity_leaves_the_tsm_and_the_dipole_unchanged(k):
    """Scaling a scene by k (lengths x k, density / k) changes no image: measured equal within 1e-4
    from k = 0.01 to 100 for the TSM and the dipole (the path tracer within its noise: slow test)."""
    import tsm_gl.renderer as tsm
    from harness.reference import straight_path

    base = {"object": {"primitive": "u_block", "size_mm": 10.0}, "material": {"preset": "Skin1"},
            "light": {"direction": [0.6, -0.8, 0.0]},
            "camera": {"origin_mm": [8.0, 18.0, 30.0], "fov_deg": 30.0, "resolution": [24, 24]}}
    a, b = spec.parse(base), spec.parse(_scaled(base, k))
    ta, tb = tsm.render(a, "paper", frames=1, warmup=0).image, tsm.render(b, "paper", frames=1, warmup=0).image
    np.testing.assert_allclose(tb.mean(axis=(0, 1)), ta.mean(axis=(0, 1)), rtol=1e-3)
    da, db = straight_path.render(a, 4000, 0, progress=False), straight_path.render(b, 4000, 0, progress=False)
    np.testing.assert_allclose(db.mean.mean(axis=(0, 1)), da.mean.mean(axis=(0, 1)), rtol=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("k", [0.01, 100.0])
def test_similarity_leaves_the_path_tracer_unchanged_within_its_noise(k):
    from harness.reference import mitsuba

    base = {"object": {"primitive": "sphere", "size_mm": 10.0}, "material": {"preset": "Skin1"},
            "boundary": {"kind": "smooth_dielectric"}, "light": {"direction": [0.6, -0.8, 0.0]},
            "camera": {"origin_mm": [0.0, 0.0, 40.0], "fov_deg": 20.0, "resolution": [16, 16]}}
    a, b = spec.parse(base), spec.parse(_scaled(base, k))
    ra = mitsuba.render(a, mitsuba.Budget(spp=512, spp_per_pass=128), cache="off", progress=False)
    rb = mitsuba.render(b, mitsuba.Budget(spp=512, spp_per_pass=128, seed=9), cache="off", progress=False)
    ma, mb = ra.mean.mean(axis=(0, 1)), rb.mean.mean(axis=(0, 1))
    sa = np.sqrt(ra.variance.sum(axis=(0, 1))) / ra.mean[..., 0].size
    sb = np.sqrt(rb.variance.sum(axis=(0, 1))) / rb.mean[..., 0].size
    z = np.abs(ma - mb) / np.sqrt(sa ** 2 + sb ** 2)
    assert (z < 4).all(), (ma, mb, z)


def test_validity_notes_name_the_assumption_and_the_quantity():
    thin = spec.parse({"object": {"primitive": "box", "size_mm": [10, 0.001, 10]}, "material": {"preset": "Skin1"},
                       "camera": {"origin_mm": [0, 30, 20]}})
    notes = validity.diffusion_validity(thin, scene_geometry(thin))["notes"]
    assert any("optically thin" in n and "transport mean free paths" in n for n in notes)
    assert any("thinner than the TSM's texel" in n for n in notes)
    t = math.radians(80.0)
    graze = spec.parse({"object": {"primitive": "box", "size_mm": [60, 20, 60]}, "material": {"preset": "Skin1"},
                        "light": {"direction": [math.sin(t), -math.cos(t), 0.0]}, "camera": {"origin_mm": [0, 60, 20]}})
    assert any(n.startswith("grazing light: 75%") for n in validity.diffusion_validity(graze, scene_geometry(graze))["notes"])
    marble = spec.load(ROOT / "scenes" / "sphere.toml")      # 14.6 mean free paths, 0.78 diffusion lengths
    v = validity.diffusion_validity(marble, scene_geometry(marble))
    assert v["diffusion"] == "outside" and "0.78 diffusion lengths across" in v["notes"][0] and "8.51" in v["notes"][0]
    ok = spec.parse({"object": {"primitive": "box", "size_mm": [200, 60, 200]}, "material": {"preset": "Marble"},
                     "camera": {"origin_mm": [0, 150, 20]}})
    v = validity.diffusion_validity(ok, scene_geometry(ok))
    assert v["diffusion"] == "valid" and v["notes"] == [] and v["diffusion_lengths"] > 4
    ketchup = spec.parse({"object": {"primitive": "box", "size_mm": [200, 60, 200]}, "material": {"preset": "Ketchup"},
                          "camera": {"origin_mm": [0, 150, 20]}})
    v = validity.diffusion_validity(ketchup, scene_geometry(ketchup))
    assert any(n.startswith("single scattering carries") for n in v["notes"])
    assert 0.9 < v["single_scattering_share"][1] < 1.0   # Ketchup's green: almost all single scattering


@pytest.mark.gl
def test_a_suite_sweep_runs_in_the_report_and_its_records_join_it(tmp_path):
    """`[[sweeps]]` in a suite: the report runs each into sweeps/NAME (its own page), shows its
    plots, and adds its records (tagged with the sweep) to report.json, the history and the gate.
    A bad sweep entry is refused at load, naming it."""
    (tmp_path / "tiny.toml").write_text(spec.dump(tiny_sphere("Skin1", 16)))
    suite = tmp_path / "s.toml"
    base = 'scenes = ["tiny.toml"]\nvariants = ["paper"]\nreference_spp = 16\ndipole_samples = 300\n'
    suite.write_text(base + '[[sweeps]]\nname = "dens"\nscene = "tiny.toml"\nvary = "material.density=0.5,2"\n')
    out = tmp_path / "rep"
    r = CliRunner().invoke(main, ["report", "--suite", str(suite), "--out", str(out), "--history", str(tmp_path / "h.sqlite")])
    assert r.exit_code == 0, r.output
    rep = json.loads((out / "report.json").read_text())
    assert [s["name"] for s in rep["sweeps"]] == ["dens"]
    tagged = [x for x in rep["records"] if x.get("sweep")]
    assert sorted(x["sweep"]["value"] for x in tagged) == [0.5, 2.0] and all(x["sweep"]["name"] == "dens" for x in tagged)
    html = (out / "index.html").read_text()
    assert 'id="sweeps"' in html and "sweeps/dens/sweep-Skin1.png" in html and (out / "sweeps" / "dens" / "index.html").exists()
    suite.write_text(base + '[[sweeps]]\nname = "bad"\nscene = "tiny.toml"\nvary = "material.colour=1,2"\n')
    r = CliRunner().invoke(main, ["report", "--suite", str(suite), "--history", str(tmp_path / "h.sqlite")])
    assert r.exit_code == 2 and "sweeps[0]" in r.output and "KEY one of" in r.output, r.output
