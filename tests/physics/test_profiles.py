"""The ladder of diffusion profiles against closed forms and the adding-doubling oracle.

Each profile's numeric total (2 pi integral of R r dr on its own radius grid) is checked against
an independent value: Jensen's Rd_total for the dipole, d'Eon's closed form for the better
dipole, the surface albedo A for Christensen-Burley, and adding-doubling (iadpython) for the
exact half-space walk, at materials no table was prepared for."""
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from harness.cli import main
from harness.physics import materials, optics, oracle, profiles
from harness.physics.profiles import base, halfspace_mc


def _medium(albedo, eta, sigma_t=1.0):
    a = np.asarray(albedo, float) * np.ones(3)
    return profiles.Medium(a * sigma_t, (1.0 - a) * sigma_t, float(eta))


@pytest.mark.parametrize("name", ["Marble", "Skin1", "Ketchup", "Spectralon", "Wholemilk"])
def test_dipole_total_is_jensens_closed_form(name):
    m = profiles.Medium.of(materials.preset(name), 1.3)
    want = optics.rd_total(m.albedo_prime, optics.A_of_eta(1.3))
    assert np.allclose(base.numeric_total(profiles.get("dipole"), m), want, rtol=2e-3)


@pytest.mark.parametrize("albedo,eta", [(0.999, 1.0), (0.9, 1.3), (0.5, 1.5), (0.05, 2.0), (1.0, 1.4)])
def test_better_dipole_total_is_its_closed_form(albedo, eta):
    m = _medium(albedo, eta, sigma_t=2.5)
    p = profiles.get("better_dipole")
    assert np.allclose(base.numeric_total(p, m), p.total(m), rtol=3e-3)


def test_better_dipole_conserves_energy_without_absorption_or_boundary():
    m = _medium(1.0, 1.0)
    assert np.allclose(profiles.get("better_dipole").total(m), 1.0, rtol=1e-9)


@pytest.mark.parametrize("albedo,eta", [(0.95, 1.3), (0.6, 1.6)])
def test_cb15_total_is_the_surface_albedo_it_was_given(albedo, eta):
    m = _medium(albedo, eta, sigma_t=1.7)
    p = profiles.get("cb15")
    from harness.physics.profiles.empirical import surface_albedo

    A = surface_albedo(m)
    assert np.allclose(base.numeric_total(p, m), A, rtol=3e-3)
    assert 0 < A[0] < albedo
    # A is the fraction of entering light that leaves: the walk counts it independently
    t = halfspace_mc.table(albedo, eta)
    assert abs(A[0] - t["exitance_total"]) < 4 * t["exitance_total_stderr"] + 2e-3 * A[0]


@pytest.mark.parametrize("albedo,eta", [(0.93, 1.41), (0.7, 1.0), (0.985, 1.62)])
def test_exact_walk_matches_adding_doubling_at_normal_incidence(albedo, eta):
    """Neither (albedo, eta) has a committed table: the walk runs on demand. Both of its totals
    are checked: the diffuse reflectance, and the radiance seen along the normal."""
    t = halfspace_mc.table(albedo, eta)
    f0 = ((eta - 1.0) / (eta + 1.0)) ** 2
    diffuse = (1.0 - f0) * t["exitance_total"]
    want = oracle.reflectance_total(albedo, eta)["diffuse"]
    assert abs(diffuse - want) < 4.0 * (1.0 - f0) * t["exitance_total_stderr"] + 2e-3 * want
    normal = (1.0 - f0) ** 2 / eta ** 2 * (t["radiance_up_total"] + t["delta_radiance_up"])
    want_n = oracle.radiance_normal_view(albedo, eta, 0.0)
    assert abs(normal - want_n) < 4.0 * (1.0 - f0) ** 2 / eta ** 2 * t["radiance_up_total_stderr"] + 2e-3 * want_n


@pytest.mark.parametrize("albedo,eta", [(0.93, 1.41), (0.6, 2.2)])
def test_exact_profile_gives_the_integrator_the_exact_normal_view(albedo, eta):
    """The integrator's slab value, Ft(0)^2 / pi x total R (Schlick Ft = exact at normal), is
    adding-doubling's normal view: the normalisation the profile promises."""
    m = _medium(albedo, eta, sigma_t=3.0)
    ft0 = float(optics.schlick_transmittance(eta, 1.0))
    got = ft0 ** 2 / math.pi * base.numeric_total(profiles.get("exact"), m)
    want = oracle.radiance_normal_view(albedo, eta, 0.0)
    assert np.allclose(got, want, rtol=8e-3)


@pytest.mark.parametrize("albedo", [0.01, 0.3, 0.9, 0.999, 0.9999])
@pytest.mark.parametrize("eta", [1.0, 1.3, 3.0])
@pytest.mark.parametrize("name", ["dipole", "better_dipole", "pbd", "cb15"])
def test_profiles_positive_and_finite_over_the_material_range(name, albedo, eta):
    m = _medium(albedo, eta, sigma_t=4.0)
    p = profiles.get(name)
    R = p.radial(profiles.radii_mm(m), m)
    assert np.isfinite(R).all() and (R > 0).all()
    assert np.isfinite(p.total(m)).all() and (p.total(m) > 0).all()


@pytest.mark.parametrize("albedo,eta", [(0.01, 1.0), (0.5, 3.0), (0.999, 1.3)])
def test_exact_profile_positive_and_finite_at_the_extremes(albedo, eta):
    m = _medium(albedo, eta, sigma_t=4.0)
    R = profiles.get("exact").radial(profiles.radii_mm(m), m)
    assert np.isfinite(R).all() and (R > 0).all()


def test_outside_validity_is_said_not_clamped():
    m = _medium(0.2, 1.3)
    notes = profiles.get("dipole").outside_validity(m)
    assert notes and "0.200" in notes[0]
    # the profile is still evaluated at the medium given
    assert profiles.get("dipole").total(m)[0] == pytest.approx(float(optics.rd_total(0.2, optics.A_of_eta(1.3))))


def test_cli_profiles_writes_json_and_png(tmp_path):
    j, png = tmp_path / "p.json", tmp_path / "p.png"
    r = CliRunner().invoke(main, ["profiles", "--sigma-s-prime", "1.2,1.0,0.8", "--sigma-a", "0.01,0.05,0.2",
                                  "--eta", "1.45", "--models", "dipole,better_dipole,cb15", "--json", str(j),
                                  "--png", str(png)])
    assert r.exit_code == 0, r.output
    doc = json.loads(j.read_text())
    assert [p["name"] for p in doc["profiles"]] == ["dipole", "better_dipole", "cb15"]
    d = doc["profiles"][0]
    r_mm, R = np.array(d["radii_mm"]), np.array(d["R_per_mm2"]["G"])
    assert len(r_mm) == len(R) and (np.diff(r_mm) > 0).all()
    m = profiles.Medium(np.array([1.2, 1.0, 0.8]), np.array([0.01, 0.05, 0.2]), 1.45)
    assert d["total"] == pytest.approx(optics.rd_total(m.albedo_prime, optics.A_of_eta(1.45)).tolist())
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args,needle", [
    (["Nope"], "unknown material"),
    (["Skin1", "--models", "dipole,bogus"], "bogus"),
    (["--sigma-s-prime", "1,1", "--sigma-a", "0,0,0", "--eta", "1.3"], "three finite numbers"),
    (["--sigma-s-prime", "1,1,1", "--sigma-a", "0,0,0"], "--eta is required"),
    (["--sigma-s-prime", "0,1,1", "--sigma-a", "0,0,0", "--eta", "1.3"], "must be > 0"),
    ([], "give a PRESET"),
])
def test_cli_profiles_bad_input(args, needle):
    r = CliRunner().invoke(main, ["profiles", *args])
    assert r.exit_code == 2 and needle in r.output and "Traceback" not in r.output


@pytest.mark.parametrize("profile", ["exact", "dipole", "cb15"])
def test_integrator_with_a_profile_reproduces_its_slab_value(profile):
    """The straight-path integrator on a wide smooth-dielectric slab lit and viewed along the
    normal, at an (albedo, eta) no table was prepared for: with `exact` it is adding-doubling's
    value; with any profile it is Ft(0)^2 / pi x the profile's total (its own closed form)."""
    from harness.reference import straight_path
    from harness.scene import slabs

    albedo, eta = 0.91, 1.37
    sc, _ = slabs.oracle_slab(albedo, eta, 0.0, res=8)
    ref = straight_path.render(sc, progress=False, profile=profile)
    assert ref.sidecar["strategy"].startswith("probes")
    H, W = ref.mean.shape[:2]
    c = ref.mean[H // 2 - 2:H // 2 + 2, W // 2 - 2:W // 2 + 2].reshape(-1, 3).mean(0)
    se = np.sqrt(ref.variance[H // 2 - 2:H // 2 + 2, W // 2 - 2:W // 2 + 2].reshape(-1, 3).mean(0) / 16)
    m = _medium(albedo, eta)
    ft0 = float(optics.schlick_transmittance(eta, 1.0))
    want = ft0 ** 2 / math.pi * profiles.get(profile).total(m)
    assert np.all(np.abs(c - want) < 4 * se + 0.01 * want), (c, want, se)
    if profile == "exact":
        ad = oracle.radiance_normal_view(albedo, eta, 0.0)
        assert np.all(np.abs(c - ad) < 4 * se + 0.012 * ad), (c, ad)


@pytest.mark.parametrize("variant", ["paper_better_dipole", "paper_pbd", "paper_cb15", "paper_exact"])
def test_tsm_with_a_profile_in_its_lut_reproduces_that_profiles_slab_total(gl, variant):
    """The real-time side: a TSM variant with another profile in its LUT and local window
    gives, on the index-matched half-space lit along its normal, that profile's own total."""
    import tsm_gl.renderer as tsm
    from harness.scene import slabs
    from tsm_gl.variants import get_variant

    sc, _, _ = slabs.half_space_slab("Skin1", 0.0)
    B = slabs.centre_B_rgb(tsm.render(sc, variant).image)
    m = profiles.Medium.of(materials.preset("Skin1"), 1.0)
    want = profiles.get(get_variant(variant).profile).total(m)
    np.testing.assert_allclose(B, want, rtol=0.015)


def test_a_profile_the_shader_cannot_evaluate_is_refused():
    from dataclasses import replace

    from harness.core.errors import HarnessError
    from tsm_gl.variants import get_variant

    with pytest.raises(HarnessError, match="profile"):
        replace(get_variant("paper"), name="x", profile="cb15", rd="analytic")
    with pytest.raises(HarnessError, match="profile"):
        replace(get_variant("paper"), name="x", profile="nope")


@pytest.mark.parametrize("scene_name,material,profile", [("sphere", "Marble", "dipole"), ("u_block", "Skin1", "cb15")])
def test_the_integrators_strategies_agree(scene_name, material, profile):
    """Area-uniform samples, probes and their MIS are three estimators of one integral: their
    totals over the image agree within their spread (independent seeds), on a convex and on a
    concave planar object, for a smooth profile and a peaked one."""
    from harness.reference import straight_path
    from harness.scene import spec
    from tests.conftest import ROOT

    sc = spec.load(ROOT / "scenes" / f"{scene_name}.toml").with_material(material)
    sc = sc.model_copy(update={"camera": sc.camera.model_copy(update={"resolution": (16, 16)})})
    means, errs = [], []
    for n, p in ((6000, 0), (0, 24), (1500, 8)):
        s = np.array([straight_path.render(sc, n, seed=k, progress=False, probes=p, profile=profile).mean.sum()
                      for k in range(4)])
        means.append(s.mean())
        errs.append(s.std(ddof=1) / 2.0)
    for i in range(3):
        for j in range(i + 1, 3):
            z = (means[i] - means[j]) / np.hypot(errs[i], errs[j])
            assert abs(z) < 4.0, (means, errs)


def test_unknown_profiles_in_a_suite_or_compare_name_the_field(tmp_path):
    from tests.methods.test_external import _scene_file

    _scene_file(tmp_path)
    suite = tmp_path / "s.toml"
    suite.write_text('scenes = ["tiny.toml"]\nvariants = ["paper"]\nprofiles = ["dipole", "bogus"]\n')
    r = CliRunner().invoke(main, ["report", "--suite", str(suite), "--history", str(tmp_path / "h.sqlite")])
    assert r.exit_code == 2 and "profiles" in r.output and "bogus" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(main, ["compare", str(tmp_path / "tiny.toml"), "--profiles", "dipole,nope",
                                  "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--profiles" in r.output and "nope" in r.output
