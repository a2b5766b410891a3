"""The reference split into light-path classes (refracted_nee.PATH_CLASSES) against truth.

Closed form first: `single` on a thick slab behind a smooth boundary equals the Hanrahan-Krueger
single-scattering term at several light and view angles (harness.physics.oracle.single_scattering,
written from the formula, not from the integrator). Then the classes' own facts: they add up to
the image per pixel and channel; tallying them leaves the image and the cache key unchanged; at
eta = 1 no path reflects internally; on a convex object no path re-enters; on the u_block some do.
"""
import math

import numpy as np
import pytest

from harness.physics import oracle
from harness.reference import entries, mitsuba, refracted_nee
from harness.scene import slabs, spec


@pytest.mark.parametrize("albedo,eta,light_deg,view_deg", [(0.5, 1.4, 0.0, 0.0), (0.5, 1.4, 40.0, 25.0),
                                                          (0.8, 1.3, 65.0, 50.0)])
def test_single_scattering_class_equals_hanrahan_krueger_on_a_thick_slab(albedo, eta, light_deg, view_deg):
    sc = slabs.single_scattering_slab(albedo, eta, light_deg, view_deg, res=12)
    ref = mitsuba.render(sc, mitsuba.Budget(spp=2048, spp_per_pass=256), cache="off", progress=False,
                         path_classes=True)
    single = ref.paths["mean"][refracted_nee.PATH_CLASSES.index("single")][..., 0]
    var = ref.paths["variance"][refracted_nee.PATH_CLASSES.index("single")][..., 0]
    got, sigma = float(single.mean()), float(np.sqrt(var.sum()) / single.size)
    want = float(oracle.single_scattering(albedo, eta, light_deg, view_deg, optical_thickness=20.0))
    assert sigma < 0.0015 * want, (sigma, want)         # 4 sigma < 0.6%: the test can see a 1% bias
    assert abs(got - want) < 4 * sigma + 1e-3 * want, (got, want, sigma, got / want)
    total = float(ref.mean[..., 0].mean())
    assert 0.05 < got / total < 0.95                     # single scattering is a real share, not all of it


def test_single_scattering_oracle_limits():
    """The closed form itself: linear in albedo, zero at grazing light, the thin-slab limit
    (tau -> 0: L1 -> albedo tau T_i T_o cos_i / (4 pi eta^2 c_i c_o)), and at eta = 1, normal
    light and view, albedo / (8 pi)."""
    assert oracle.single_scattering(0.9, 1.0, 0.0, 0.0) == pytest.approx(0.9 / (8 * math.pi))
    assert oracle.single_scattering(0.6, 1.3, 30.0, 10.0) == pytest.approx(2 * oracle.single_scattering(0.3, 1.3, 30.0, 10.0))
    assert oracle.single_scattering(0.9, 1.3, 90.0, 0.0) == pytest.approx(0.0, abs=1e-12)
    tau, eta = 1e-6, 1.3
    ci, co = (math.sqrt(1 - math.sin(math.radians(t)) ** 2 / eta ** 2) for t in (30.0, 10.0))
    thin = oracle.single_scattering(0.9, eta, 30.0, 10.0, optical_thickness=tau)
    ti, to = (1 - float(oracle.optics.fresnel_dielectric(eta, math.cos(math.radians(t)))) for t in (30.0, 10.0))
    assert thin == pytest.approx(0.9 * tau * ti * to * math.cos(math.radians(30.0)) / (4 * math.pi * eta ** 2 * ci * co),
                                 rel=1e-5)


def _classes(sc, spp=64):
    return mitsuba.render(sc, mitsuba.Budget(spp=spp, spp_per_pass=16), cache="off", progress=False,
                          path_classes=True)


def _u_block(material="Ketchup", boundary="smooth_dielectric", res=12):
    return spec.parse({"object": {"primitive": "u_block", "size_mm": [12.0, 8.0, 6.0]}, "material": {"preset": material},
                       "boundary": {"kind": boundary}, "light": {"direction": [0.5, -0.866, 0.0]},
                       "camera": {"origin_mm": [0, 14, 40], "fov_deg": 24.0, "resolution": [res, res]}})


def _share(ref, name):
    """(share of the object's radiance per channel, its standard error)."""
    k = refracted_nee.PATH_CLASSES.index(name)
    obj = ref.mean.max(-1) > 0
    total = ref.mean[obj].sum(0)
    return ref.paths["mean"][k][obj].sum(0) / total, np.sqrt(ref.paths["variance"][k][obj].sum(0)) / total


def test_the_classes_add_up_to_the_reference_and_leave_it_unchanged():
    """Per pixel and channel the classes sum to the image (float rounding); with and without the
    tallies, the same seeds give the same image and the same cache key."""
    sc = _u_block()
    plain = mitsuba.render(sc, mitsuba.Budget(spp=32, spp_per_pass=8), cache="off", progress=False)
    ref = mitsuba.render(sc, mitsuba.Budget(spp=32, spp_per_pass=8), cache="off", progress=False,
                         path_classes=True)
    assert ref.paths["names"] == list(refracted_nee.PATH_CLASSES)
    np.testing.assert_allclose(ref.paths["mean"].sum(0), ref.mean, rtol=1e-5, atol=1e-7 * ref.mean.max())
    np.testing.assert_allclose(ref.mean, plain.mean, rtol=1e-5, atol=1e-9)   # the light part's atomic adds
    assert (ref.paths["variance"] >= 0).all() and np.isfinite(ref.paths["variance"]).all()
    st = mitsuba.choose_settings(sc)
    assert entries.mitsuba_key(sc, st) == entries.mitsuba_key(sc, mitsuba.with_path_classes(sc, st))
    assert ref.sidecar["path_classes"] == list(refracted_nee.PATH_CLASSES)


def test_no_internal_reflection_at_eta_1_and_reentry_on_the_u_block():
    """At eta = 1 (the index-matched u_block, rendered by refracted NEE for its classes) no path
    reflects internally, and some light leaves one prong and re-enters the other."""
    ref = _classes(_u_block(boundary="index_matched"))
    assert ref.sidecar["settings"]["integrator"] == refracted_nee.NAME
    ir, _ = _share(ref, "internal_reflection")
    assert np.all(ir == 0.0)
    re, re_err = _share(ref, "reentry")
    assert np.all(re > 5 * re_err), (re, re_err)


def test_no_reentry_on_a_convex_object(tmp_path):
    """On a sphere (an icosphere of 320 faces: small beam tables) no path leaves and re-enters,
    while internal reflection carries a share."""
    import trimesh

    mesh = tmp_path / "ico.ply"
    trimesh.creation.icosphere(subdivisions=2, radius=5.0).export(str(mesh))
    sc = spec.parse({"object": {"mesh": str(mesh), "size_mm": 10.0}, "material": {"preset": "Skin1"},
                     "boundary": {"kind": "smooth_dielectric"}, "light": {"direction": [0.7071, -0.7071, 0.0]},
                     "camera": {"origin_mm": [0, 0, 40], "fov_deg": 18.0, "resolution": [10, 10]}})
    ref = _classes(sc)
    re, _ = _share(ref, "reentry")
    assert np.all(re == 0.0)
    ir, ir_err = _share(ref, "internal_reflection")
    assert np.all(ir > 5 * ir_err)


def test_a_rough_dielectric_has_no_path_classes():
    from harness.core.errors import HarnessError

    sc = _u_block()
    sc = sc.model_copy(update={"boundary": spec.parse({"object": {"primitive": "sphere"}, "boundary": {
        "kind": "rough_dielectric", "roughness": 0.1}}).boundary})
    with pytest.raises(HarnessError, match="light-path classes need"):
        mitsuba.with_path_classes(sc, mitsuba.choose_settings(sc))


def test_render_paths_writes_named_class_images_and_says_when_the_cache_lacks_them(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from harness.cli import main
    from harness.core import images

    monkeypatch.setenv("TSMH_CACHE", str(tmp_path / "cache"))
    scene = tmp_path / "ub.toml"
    scene.write_text('[object]\nprimitive = "u_block"\nsize_mm = [12.0, 8.0, 6.0]\n[material]\npreset = "Skin1"\n'
                     '[boundary]\nkind = "smooth_dielectric"\n[light]\ndirection = [0.5, -0.866, 0.0]\n'
                     '[camera]\norigin_mm = [0.0, 14.0, 40.0]\nfov_deg = 24.0\nresolution = [10, 10]\n')
    run = CliRunner().invoke
    r = run(main, ["render", str(scene), "--renderer", "mitsuba", "--spp", "8", "-o", str(tmp_path / "a.exr")])
    assert r.exit_code == 0, r.output
    r = run(main, ["render", str(scene), "--renderer", "mitsuba", "--spp", "8", "--paths", "-o", str(tmp_path / "b.exr")])
    assert r.exit_code == 0, r.output
    assert "has no light-path classes" in r.output and "reentry" in r.output
    names = tuple(f"{c}.{ch}" for c in refracted_nee.PATH_CLASSES for ch in "RGB")
    parts = images.read_exr(tmp_path / "b.paths.exr", names)
    var = images.read_exr(tmp_path / "b.paths.var.exr", names)
    rgb = images.read_exr(tmp_path / "b.exr")[..., :3]
    assert parts.shape == (10, 10, 12) and var.shape == (10, 10, 12) and (var >= 0).all()
    np.testing.assert_allclose(parts.reshape(10, 10, 4, 3).sum(2), rgb, rtol=1e-5, atol=1e-7 * rgb.max())
    r = run(main, ["render", str(scene), "--renderer", "mitsuba", "--spp", "8", "--paths", "-o", str(tmp_path / "c.exr")])
    assert r.exit_code == 0 and "has no light-path classes" not in r.output   # now cached with them
    r = run(main, ["render", str(scene), "--paths", "-o", str(tmp_path / "d.exr")])
    assert r.exit_code == 2 and "--renderer mitsuba" in r.output


def test_a_verdict_is_made_only_beyond_the_noise():
    from harness.evaluate import requirements

    assert requirements.verdict([0.20, 0.01, 0.06], [0.01, 0.001, 0.01], 0.05) == [True, False, None]
    assert requirements.verdict([0.05 + 3.01 * 0.002], [0.002], 0.05) == [True]
    assert requirements.verdict([0.05 + 2.99 * 0.002], [0.002], 0.05) == [None]


def test_requires_says_which_classes_the_u_block_needs(tmp_path, monkeypatch):
    """`tsmh requires` on the index-matched u_block: JSON with every class's share, standard error
    and verdict per channel, the shares adding up to 1; no internal reflection at eta = 1 (not
    required); the geometry part beside them."""
    import json

    from click.testing import CliRunner

    from harness.cli import main

    monkeypatch.setenv("TSMH_CACHE", str(tmp_path / "cache"))
    scene = tmp_path / "ub.toml"
    scene.write_text('[object]\nprimitive = "u_block"\nsize_mm = [12.0, 8.0, 6.0]\n[material]\npreset = "Ketchup"\n'
                     '[boundary]\nkind = "index_matched"\n[light]\ndirection = [0.5, -0.866, 0.0]\n'
                     '[camera]\norigin_mm = [0.0, 14.0, 40.0]\nfov_deg = 24.0\nresolution = [64, 64]\n')
    out = tmp_path / "req.json"
    r = CliRunner().invoke(main, ["requires", str(scene), "--resolution", "12", "--target-noise", "0.1",
                                  "--json", str(out)])
    assert r.exit_code == 0, r.output
    doc = json.loads(out.read_text())
    assert doc["tolerance"] == 0.05 and set(doc["classes"]) == set(refracted_nee.PATH_CLASSES)
    total = np.sum([c["share"] for c in doc["classes"].values()], axis=0)
    np.testing.assert_allclose(total, 1.0, atol=1e-5)
    assert doc["classes"]["internal_reflection"]["required"] == [False, False, False]
    assert doc["classes"]["single"]["required"] == [True, True, True]      # Ketchup: mostly single scattering
    assert all(len(c["stderr"]) == 3 for c in doc["classes"].values())
    assert "geometry" in doc["models"] and "index_matched" not in doc["models"]   # already index-matched
    assert "reentry" in r.output and "geometry" in r.output
    # the geometry part by class adds up to it, and the u_block's re-entry is part of what it misses
    geo = doc["models"]["geometry"]
    np.testing.assert_allclose(np.sum([v["part"] for v in geo["by_class"].values()], axis=0), geo["signed"], atol=1e-6)
    assert np.all(np.asarray(geo["by_class"]["reentry"]["part"]) < -3 * np.asarray(geo["by_class"]["reentry"]["stderr"]))
    r = CliRunner().invoke(main, ["requires", str(scene), "--tolerance", "1.5"])
    assert r.exit_code == 2 and "--tolerance" in r.output


def test_a_report_reads_a_cases_classes_from_its_small_class_reference(tmp_path, monkeypatch):
    """`requirements.cached_shares`: None until the case's CLASS_RESOLUTION reference with its
    classes is in the cache (nothing is rendered), then its shares with standard errors and
    verdicts; the stacked-bar figure is written from them."""
    from harness.evaluate import requirements
    from harness.present import plots

    monkeypatch.setenv("TSMH_CACHE", str(tmp_path / "cache"))
    sc = _u_block("Apple", res=64)     # no committed class reference for it
    assert requirements.cached_shares(sc) is None
    mitsuba.render(requirements.class_scene(sc), mitsuba.Budget(spp=16, spp_per_pass=4), progress=False)
    assert requirements.cached_shares(sc) is None            # a reference without its classes
    mitsuba.render(requirements.class_scene(sc), mitsuba.Budget(spp=16, spp_per_pass=4), progress=False,
                   path_classes=True)
    doc = requirements.cached_shares(sc)
    assert doc["resolution"] == [requirements.CLASS_RESOLUTION] * 2 and doc["spp"] == 16
    assert list(doc["classes"]) == list(refracted_nee.PATH_CLASSES)
    np.testing.assert_allclose(np.sum([c["share"] for c in doc["classes"].values()], axis=0), 1.0, atol=1e-5)
    png = plots.path_classes_png(tmp_path / "c.png", doc, "u_block")
    assert png.stat().st_size > 1000


def test_a_signed_layer_is_blue_where_darker_and_red_where_brighter():
    """The viewer's signed-difference layer: (method - reference) luminance over the reference's
    object mean, on a symmetric range; a method 20% too dark everywhere reads -0.2."""
    import numpy as np

    from harness.present import artifacts

    ref = np.ones((8, 8, 3), np.float32)
    cov = np.ones((8, 8))
    dark, bright = ref * 0.8, ref.copy()
    bright[:4] *= 1.5
    layers = artifacts.signed_layers([("dark", dark, None, None), ("bright", bright, None, None)], ref, cov, "mitsuba")
    assert [l["name"] for l in layers] == ["signed dark", "signed bright"] and layers[0]["kind"] == "signed"
    np.testing.assert_allclose(layers[0]["image"], -0.2, rtol=1e-5)
    assert layers[1]["image"][:4].min() > 0.49 and abs(layers[1]["image"][4:]).max() < 1e-6
    assert layers[0]["range"] == [-0.5, 0.5]    # the 99th percentile of |difference| over both methods


def test_the_class_reference_shows_as_viewer_layers_that_add_up_to_it():
    """A case with a cached class reference gets one viewer layer per class at the case's
    resolution (nearest pixel), labelled with the class reference's size and samples; the layers
    add up to that reference's image shown the same way."""
    import numpy as np

    from harness.evaluate import requirements
    from harness.scene import spec
    from tests.conftest import ROOT

    sc = spec.load(ROOT / "scenes" / "sphere.toml")
    ref = requirements.cached_class_reference(sc)
    assert ref is not None, "the committed sphere/Marble class reference is missing"
    layers = requirements.class_layers(ref, (64, 96))
    assert [l["name"] for l in layers] == [f"class {n}" for n in ref.paths["names"]]
    assert all(l["image"].shape == (64, 96, 3) and "class reference" in l["label"] for l in layers)
    total = np.sum([l["image"] for l in layers], axis=0)
    ch, cw = ref.mean.shape[:2]
    rows = np.minimum((np.arange(64) + 0.5) * ch / 64, ch - 1).astype(int)
    cols = np.minimum((np.arange(96) + 0.5) * cw / 96, cw - 1).astype(int)
    np.testing.assert_allclose(total, ref.mean[rows][:, cols], rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("albedo, eta", [(0.9, 1.3), (0.5, 1.5), (0.99, 1.0)])
def test_the_exact_profiles_local_part_is_single_scattering_at_normal_light_and_view(albedo, eta):
    """The first-collision (local) term of the `exact` profile, imaged as the straight-path
    integrator adds it (dipole.local_part), equals the Hanrahan-Krueger single scattering of a
    half-space lit and seen along its normal (oracle.single_scattering, from the formula). This is
    what lets the geometry part be split by class: that term is the model's single scattering."""
    from harness.reference import straight_path

    sc = slabs.single_scattering_slab(albedo, eta, 0.0, 0.0, res=4)
    img = straight_path.local_part(sc, "exact")
    E = 1.0    # the scene's irradiance, normal to the top face
    want = float(oracle.single_scattering(albedo, eta, 0.0, 0.0))
    got = img[..., :3].reshape(-1, 3)
    assert got.min() > 0 and np.allclose(got / E, want, rtol=0.01), (got.mean(0), want)


def test_the_geometry_parts_by_class_add_up_to_the_geometry_part():
    from harness.evaluate import requirements

    classes = {"single": {"share": [0.1, 0.3, 0.5], "stderr": [0.01] * 3},
               "multiple": {"share": [0.5, 0.4, 0.3], "stderr": [0.01] * 3},
               "internal_reflection": {"share": [0.3, 0.2, 0.1], "stderr": [0.01] * 3},
               "reentry": {"share": [0.1, 0.1, 0.1], "stderr": [0.005] * 3}}
    geometry, local = np.array([-0.2, -0.4, -0.1]), np.array([0.05, 0.2, 0.45])
    parts = requirements.geometry_by_class(geometry, [0.002] * 3, local, classes)
    total = sum(np.asarray(p["part"]) for p in parts.values())
    assert np.allclose(total, geometry, atol=1e-12)
    assert np.allclose(parts["reentry"]["part"], [-0.1] * 3) and np.allclose(parts["single"]["part"], local - [0.1, 0.3, 0.5])
    assert all(np.all(np.asarray(p["stderr"]) > 0) for p in parts.values())


def test_on_a_half_space_at_normal_light_and_view_the_model_misses_no_single_scattering(tmp_path, monkeypatch):
    """On the wide, thick slab lit and seen along its normal (where the exact profile's
    first-collision term is Hanrahan-Krueger's), the single-scattering part of the geometry part
    is zero within its noise: the path tracer's `single` class and the model's local term agree
    through the whole pipeline (reference, classes, straight-path local image)."""
    import json

    from click.testing import CliRunner

    from harness.cli import main
    from tests.conftest import ROOT

    monkeypatch.setenv("TSMH_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "req.json"
    r = CliRunner().invoke(main, ["requires", str(ROOT / "scenes" / "slab.toml"), "--material", "Skimmilk",
                                  "--resolution", "12", "--time-budget", "60", "--json", str(out)])
    assert r.exit_code == 0, r.output
    single = json.loads(out.read_text())["models"]["geometry"]["by_class"]["single"]
    part, se = np.asarray(single["part"]), np.asarray(single["stderr"])
    assert np.all(np.abs(part) < 0.005 + 3 * se), single
    assert json.loads(out.read_text())["classes"]["single"]["share"][0] > 0.1   # and there is single scattering
