"""References: the dipole against the closed form, the path tracer's settings, masks and XML export, the
straight-path kernel against numpy (the cache is tests/core/test_cache.py, the committed references
tests/reference/test_committed_references.py)."""
import math
from pathlib import Path

import numpy as np
import pytest

from harness.physics import optics
from harness.reference import straight_path, mitsuba
from harness.scene import spec
from tests.conftest import ROOT, tiny_sphere


def test_dipole_reference_on_slab_matches_closed_form():
    sc = spec.load(ROOT / "scenes" / "slab.toml")
    r = straight_path.render(sc, samples=20000, progress=False)
    H, W = r.mean.shape[:2]
    B = math.pi * float(r.mean[H // 2 - 2:H // 2 + 2, W // 2 - 2:W // 2 + 2].mean())
    expected = float(optics.rd_total(1 / 1.1, 1.0))
    noise = r.sidecar["relative_noise"]
    assert B == pytest.approx(expected, rel=max(0.03, 4 * noise))


def tiny_scene(material="Skin1", res=16):
    return tiny_sphere(material, res)


def test_settings_follow_the_scene():
    grey = spec.parse({"object": {"primitive": "sphere"}, "material": {"sigma_s_prime_per_mm": [1, 1, 1], "sigma_a_per_mm": [0.1, 0.1, 0.1]}})
    assert mitsuba.choose_settings(grey).integrator == "volpath"
    chrom = tiny_scene("Ketchup")
    s = mitsuba.choose_settings(chrom)
    assert s.integrator == "volpathmis" and s.boundary == "null" and s.sample_emitters
    rough = chrom.model_copy(update={"boundary": spec.BoundarySpec(kind="rough_dielectric", roughness=0.3)})
    sr = mitsuba.choose_settings(rough)
    assert sr.boundary.startswith("roughdielectric") and not sr.sample_emitters


def test_medium_conversion_normalises_sigma_t():
    d = mitsuba.medium_dict(tiny_scene("Ketchup"))
    st = np.asarray(d["sigma_t"]["value"]) * d["scale"]
    m = tiny_scene("Ketchup").medium
    np.testing.assert_allclose(st, np.add(m.sigma_s_prime_per_mm, m.sigma_a_per_mm))
    assert max(d["sigma_t"]["value"]) == 1.0


def test_reference_masks_align_with_the_ray_cast_silhouette():
    from scipy import ndimage

    from harness.scene.camera import camera_hits
    from harness.scene.case import scene_geometry

    sc = tiny_scene("Skin1", 32)
    r = mitsuba.render(sc, mitsuba.Budget(spp=64, spp_per_pass=16), cache="off", progress=False)
    mrt, *_ = camera_hits(sc, scene_geometry(sc))
    mmi = r.mean.max(-1) > 0
    band = ndimage.binary_dilation(mrt) & ~ndimage.binary_erosion(mrt)
    # a shifted or mirrored camera would put radiance outside the silhouette; dark interior
    # pixels may still be 0 at this budget, so only coverage is required there
    assert not (mmi & ~mrt & ~band).any()
    assert (mmi & mrt).sum() >= 0.95 * (mrt & ~band).sum()


def test_export_mitsuba_xml_loads_in_mitsuba(tmp_path):
    import mitsuba as mi

    sc = tiny_scene()
    out, notes = mitsuba.export_xml(sc, tmp_path / "s.xml")
    assert notes == []          # index-matched: Mitsuba's own integrator, nothing substituted
    mitsuba.set_mitsuba_variant("scalar_rgb")
    scene = mi.load_file(str(out))
    assert len(scene.shapes()) == 1 and len(scene.emitters()) == 1


def test_drjit_pair_kernel_equals_the_numpy_estimator():
    """The Dr.Jit pair sum (uniform samples, MIS-weighted against the probes) against the same
    formula in numpy: the dipole in closed form, a tabled profile, and the probe density."""
    from harness.physics import materials
    from harness.reference import probe_sampling, straight_path_kernel
    from harness.scene import spec as spec_mod

    rng = np.random.default_rng(2)
    m = materials.preset("Skin1")
    x_out = rng.normal(size=(37, 3))
    n_out = rng.normal(size=(37, 3))
    n_out /= np.linalg.norm(n_out, axis=1, keepdims=True)
    pts = rng.normal(size=(53, 3))
    nrm = rng.normal(size=(53, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    ng = rng.normal(size=(53, 3))
    ng /= np.linalg.norm(ng, axis=1, keepdims=True)
    E = rng.random((53, 3))
    frames = (n_out, *probe_sampling.tangent_frames(n_out))
    vis = rng.random((53, 37)) > 0.5
    for profile in ("dipole", "pbd"):
        k = straight_path.Kernel(profile, m, 1.3)
        dens = k.density(12.0)
        got = straight_path_kernel.pair_sum(x_out, frames, (pts, nrm, ng, E), vis, (0.7, 3, dens), k)
        pi, po = np.repeat(np.arange(53), 37), np.tile(np.arange(37), 53)
        R = k(pts[pi], nrm[pi], x_out[po])
        pp = 3 * probe_sampling.probe_pdf(pts[pi] - x_out[po], ng[pi], np.stack(frames, 1)[po], dens)
        w = 0.7 / (0.7 ** 2 + pp ** 2) * vis.ravel()
        want = np.zeros((37, 3))
        np.add.at(want, po, E[pi] * R * w[:, None])
        np.testing.assert_allclose(got, want, rtol=2e-3, atol=1e-7 * np.abs(want).max())


def test_probe_density_is_what_it_samples():
    """RadialDensity.sample draws radii with the density RadialDensity.pdf claims: the share of
    samples in rings against the pdf's integral over them."""
    from harness.physics import materials
    from harness.reference import probe_sampling

    k = straight_path.Kernel("better_dipole", materials.preset("Marble"), 1.3)
    d = k.density(30.0)
    rho = d.sample(400_000, np.random.default_rng(5))
    edges = np.geomspace(1e-3, 60.0, 25)
    got = np.histogram(rho, edges)[0] / len(rho)
    fine = np.geomspace(1e-3, 60.0, 20001)
    dens = d.pdf(fine) * 2 * np.pi * fine
    cum = np.concatenate([[0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(fine))])
    want = np.diff(np.interp(edges, fine, cum))
    big = want > 1e-3
    np.testing.assert_allclose(got[big], want[big], rtol=0.05)


def test_inside_only_dipole_changes_nothing_on_a_convex_object_and_darkens_a_concave_one():
    sph = tiny_scene("Skin1", 24)
    a = straight_path.render(sph, 3000, progress=False)
    b = straight_path.render(sph, 3000, progress=False, straight_path="inside_only")
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-5, atol=1e-9)
    u = spec.load(ROOT / "scenes" / "u_block.toml").with_material("Ketchup")
    u = u.model_copy(update={"camera": u.camera.model_copy(update={"resolution": (32, 32)})})
    c = straight_path.render(u, 3000, progress=False)
    d = straight_path.render(u, 3000, progress=False, straight_path="inside_only")
    assert (d.mean <= c.mean + 1e-7).all() and d.mean.sum() < 0.99 * c.mean.sum()
    assert d.sidecar["straight_path"] == "inside_only"


def test_mesh_files_live_in_the_cache_and_are_verified_not_reused_by_name(tmp_path, monkeypatch):
    from harness.scene.case import scene_geometry

    monkeypatch.setenv("TSMH_CACHE", str(tmp_path / "cache"))
    sc = tiny_scene()
    geom = scene_geometry(sc)
    d = mitsuba.scene_dict(sc, geom=geom)
    ply = Path(d["object"]["filename"])
    assert ply.parent == tmp_path / "cache" / "meshes"
    good = ply.read_bytes()
    ply.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")   # swapped behind our back
    d2 = mitsuba.scene_dict(sc, geom=geom)
    assert Path(d2["object"]["filename"]).read_bytes() == good


def test_sidecar_says_whether_the_noise_target_was_reached_and_fresh_ignores_the_cache(tmp_path):
    sc = tiny_scene(res=8)
    root = tmp_path / "c"
    r = mitsuba.render(sc, mitsuba.Budget(spp=1 << 20, seconds=0.5, target_noise=1e-6, spp_per_pass=8),
                       progress=False, cache_root=root)
    assert r.sidecar["target_reached"] is False and r.sidecar["stopped_by"] == "seconds"
    again = mitsuba.render(sc, mitsuba.Budget(spp=16, spp_per_pass=8), progress=False, cache_root=root)
    assert again.sidecar["from_cache_spp"] == r.sidecar["spp"]
    fresh = mitsuba.render(sc, mitsuba.Budget(spp=16, spp_per_pass=8), progress=False, cache_root=root, cache="fresh")
    assert fresh.sidecar["from_cache_spp"] == 0 and fresh.sidecar["spp"] == 16
    ok = mitsuba.render(sc, mitsuba.Budget(spp=1 << 20, target_noise=0.9, spp_per_pass=8), progress=False,
                        cache="off")
    assert ok.sidecar["target_reached"] is True and ok.sidecar["stopped_by"] == "target noise"


def test_exported_xml_is_portable_and_renders_the_same_scene(tmp_path):
    """`tsmh export-mitsuba` writes XML with Mitsuba's own writer; the folder renders from any
    working directory with stock Mitsuba, and gives the harness's own reference within noise."""
    import subprocess
    import sys

    from click.testing import CliRunner

    from harness.cli import main
    from harness.reference.mitsuba import Budget

    sc = tiny_scene("Skin1", 16)
    src = tmp_path / "tiny.toml"
    src.write_text(spec.dump(sc))
    out = tmp_path / "export" / "tiny.xml"
    r = CliRunner().invoke(main, ["export-mitsuba", str(src), "-o", str(out), "--material", "Marble", "--spp", "64"])
    assert r.exit_code == 0, r.output
    text = out.read_text()
    assert 'name="spp" value="64"' in text and 'value="meshes/' in text and str(tmp_path) not in text
    script = ("import sys, numpy as np, mitsuba as mi; mi.set_variant('scalar_rgb'); "
              "s = mi.load_file(sys.argv[1]); np.save(sys.argv[2], np.array(mi.render(s, seed=7)))")
    npy = tmp_path / "img.npy"
    p = subprocess.run([sys.executable, "-c", script, "tiny.xml", str(npy)], cwd=out.parent, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    img = np.load(npy)
    ref = mitsuba.render(sc.with_material("Marble"), Budget(spp=256), progress=False)
    m = ref.mean.max(-1) > 0
    assert img.shape == ref.mean.shape
    assert img[m].mean() == pytest.approx(ref.mean[m].mean(), rel=0.05)


def test_a_time_budget_alone_is_not_capped_by_the_default_spp(tmp_path, monkeypatch):
    """`render --time-budget T` without --spp runs until T (the default --spp used to stop it
    after a few seconds)."""
    import json

    from click.testing import CliRunner

    from harness.cli import main
    from harness.core import settings
    from harness.scene import spec
    from tests.conftest import tiny_sphere

    monkeypatch.setenv("TSMH_CACHE", str(tmp_path / "cache"))
    scene = tmp_path / "s.toml"
    scene.write_text(spec.dump(tiny_sphere("Skin1", res=8)))
    out = tmp_path / "o.exr"
    r = CliRunner().invoke(main, ["render", str(scene), "--renderer", "mitsuba", "--time-budget", "6", "-o", str(out)])
    assert r.exit_code == 0, r.output
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["stopped_by"] == "seconds" and side["spp"] > settings.REFERENCE_SPP, (side["stopped_by"], side["spp"])
