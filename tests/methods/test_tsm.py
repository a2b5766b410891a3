"""The TSM renderer against closed forms, the ray-cast silhouette, and numerical extremes."""
import math

import numpy as np
import pytest

from harness.physics import materials
from harness.scene import spec
from harness.scene.camera import camera_hits
from harness.scene.case import scene_geometry
from tests.conftest import ROOT, tiny_sphere

pytestmark = pytest.mark.gl
SLAB = ROOT / "scenes" / "slab.toml"


def slab_at(deg):
    base = spec.load(SLAB)
    t = math.radians(deg)
    return base.model_copy(update={"light": spec.LightSpec(direction=(math.sin(t), -math.cos(t), 0.0))})


def centre_B(img):
    H, W = img.shape[:2]
    return math.pi * float(img[H // 2 - 1:H // 2 + 1, W // 2 - 1:W // 2 + 1].mean())  # eta = 1: Ft(out) = 1


from harness.scene.slabs import centre_B_rgb, half_space_slab  # noqa: E402

HALF_SPACE_MATERIALS = [m for m in materials.jensen2001() if min(materials.preset(m).sigma_a_per_mm) > 0]
# Measured (llvmpipe, 2026-12, after the fidelity fixes of BENCHMARKS.md "TSM implementation
# error"): paper within 1.3% at 0, 30 and 60 degrees for every material below but Cream (texel
# 3.9 mean free paths: unresolved); 4-24% high at 75 degrees, where the 7 x 7 local response's
# constant weights (the paper's own simplification) no longer hold. Exhaustive within 1.3%.
TOL_PAPER = {0: 0.03, 30: 0.03, 60: 0.06}


def _check_slab(material, degs, variants_tol):
    import tsm_gl.renderer as tsm

    for deg in degs:
        sc, expected, ratio = half_space_slab(material, deg)
        if ratio > 2.0:
            pytest.skip(f"{material}: a TSM texel is {ratio:.1f} mean free paths on its half-space slab")
        for variant, tol in variants_tol(deg):
            b = centre_B_rgb(tsm.render(sc, variant, frames=1, warmup=0).image)
            np.testing.assert_allclose(b, expected, rtol=tol, err_msg=f"{material} {deg} deg {variant}")


@pytest.mark.parametrize("material", ["Marble", "Skin1", "Ketchup", "Wholemilk", "Potato"])
def test_paper_on_a_half_space_slab_matches_the_closed_form(gl, material):
    _check_slab(material, (0, 30, 60), lambda deg: [("paper", TOL_PAPER[deg])])


@pytest.mark.parametrize("deg", [0, 60, 75])
def test_exhaustive_is_the_tsm_integral(gl, deg):
    """The exhaustive filter (no pattern, no LUT) on the slab: what is left is the TSM's own
    discretisation, within 1.5% at every angle (measured <= 1.3%, Skin1)."""
    _check_slab("Skin1", (deg,), lambda d: [("exhaustive", 0.015)])


@pytest.mark.slow
@pytest.mark.parametrize("material", HALF_SPACE_MATERIALS)
def test_paper_and_exhaustive_on_half_space_slabs_dense(gl, material):
    _check_slab(material, (0, 30, 45, 60), lambda deg: [("paper", TOL_PAPER.get(deg, 0.06)), ("exhaustive", 0.02)])


def test_object_mask_equals_ray_cast_silhouette(gl):
    from scipy import ndimage

    import tsm_gl.renderer as tsm

    for f in ("sphere.toml", "u_block.toml"):
        sc = spec.load(ROOT / "scenes" / f)
        img = tsm.render(sc, "paper", frames=1, warmup=0).image
        mask_gl = img.max(-1) > 0
        mask_rt, *_ = camera_hits(sc, scene_geometry(sc))
        diff = mask_gl ^ mask_rt
        band = ndimage.binary_dilation(mask_rt) & ~ndimage.binary_erosion(mask_rt)
        assert not (diff & ~band).any(), f"{f}: {int((diff & ~band).sum())} mismatches off the silhouette band"
        assert diff.sum() <= 0.02 * mask_rt.sum()


@pytest.mark.parametrize("variant", ["paper", "fp32", "analytic_rd", "tsm_256", "per_vertex", "exhaustive", "lut_s64",
                                     "local_5", "local_3", "samples_13", "samples_9", "tsm_128", "lut_small", "fast",
                                     "fastest", "global_half", "global_quarter", "fast_half", "paper_single"])
def test_every_variant_renders_finite_and_nonnegative(gl, variant):
    import tsm_gl.renderer as tsm

    sc = spec.load(ROOT / "scenes" / "sphere.toml")
    res = tsm.render(sc, variant, frames=1, warmup=0)
    assert np.isfinite(res.image).all() and (res.image >= 0).all() and res.image.max() > 0
    assert res.sidecar["variant"] == variant and "pass_ms" in res.sidecar
    assert (res.image[0] == 0).all()  # background is zero


def _tiny(material=None, density=1.0, light=(0.7071, -0.7071, 0.0), **mat):
    m = {"preset": material, "density": density} if material else {**mat, "density": density}
    return tiny_sphere(m, 32, light=light)


@pytest.mark.parametrize("material", [m for m in ["Apple", "Chicken1", "Chicken2", "Cream", "Ketchup", "Marble",
                                                  "Potato", "Skimmilk", "Skin1", "Skin2", "Spectralon", "Wholemilk"]])
def test_no_nan_for_any_material(gl, material):
    import tsm_gl.renderer as tsm

    img = tsm.render(_tiny(material), "paper", frames=1, warmup=0).image
    assert np.isfinite(img).all() and (img >= 0).all()


@pytest.mark.parametrize("density", [0.01, 100.0])
def test_no_nan_at_density_extremes(gl, density):
    import tsm_gl.renderer as tsm

    for v in ("paper", "analytic_rd"):
        img = tsm.render(_tiny("Skin1", density), v, frames=1, warmup=0).image
        assert np.isfinite(img).all() and (img >= 0).all()


def test_grazing_light_and_rough_boundary_are_finite(gl):
    import tsm_gl.renderer as tsm

    # a box lit exactly edge-on on its top face: N.w_in = 0 there
    sc = spec.parse({"object": {"primitive": "box", "size_mm": [20.0, 5.0, 20.0]}, "material": {"preset": "Marble"},
                     "boundary": {"kind": "rough_dielectric", "roughness": 0.3},
                     "light": {"direction": [1.0, 0.0, 0.0]},
                     "camera": {"origin_mm": [0, 40, 20], "fov_deg": 40.0, "resolution": [32, 32]}})
    img = tsm.render(sc, "paper", frames=1, warmup=0).image
    assert np.isfinite(img).all() and (img >= 0).all()


def test_shaders_compile_and_unknown_shader_is_an_error(gl):
    import tsm_gl.renderer as tsm
    from harness.core.errors import HarnessError
    from tsm_gl import shaders

    for vert, frag in [("tsm.vert", "tsm.frag"), ("gbuffer.vert", "gbuffer.frag"),
                       ("fullscreen.vert", "shade.frag"), ("forward.vert", "forward.frag")]:
        p = shaders.program(gl, vert, frag, {"N_SAMPLES": 21, "LOCAL_HALF": 3, "RD_LUT": None,
                                             "TERM_LOCAL": tsm.TERM_LOCAL, "TERM_GLOBAL": tsm.TERM_GLOBAL})
        p.release()
    with pytest.raises(HarnessError, match="unknown shader"):
        shaders.read("nope.frag")


def test_lut_variant_tracks_analytic_exhaustive_on_a_sphere(gl):
    """The paper variant is biased by design (pattern, LUT, local/global split); it must stay
    within what was measured for it on the default sphere: mean |paper - exhaustive| / mean
    exhaustive = 0.065 (2026-12-14, llvmpipe, with the lod cap of lut.pattern; 0.136 with the
    zero-border sampler alone, 0.169 before either)."""
    import tsm_gl.renderer as tsm

    sc = spec.load(ROOT / "scenes" / "sphere.toml")
    a = tsm.render(sc, "paper", frames=1, warmup=0).image
    b = tsm.render(sc, "exhaustive", frames=1, warmup=0).image
    m = b.max(-1) > 0
    rel = np.abs(a[m] - b[m]).mean() / b[m].mean()
    assert rel < 0.1


def test_golden_image_of_the_paper_variant(gl):
    """Regression of the `paper` variant on the slab lit at 45 degrees (32 x 32).

    How the golden image was validated when it was made (2026-12-14, llvmpipe, after the fidelity
    fixes): its centre gave B = pi L within +0.66% of the closed-form half-space value
    Ft cos(theta) I Rd_total (0.999 / 1.005 / 1.003 / 1.118 of it at 0 / 30 / 60 / 75 degrees; the
    same check as test_paper_on_a_half_space_slab_matches_the_closed_form). Regenerate it only
    after that check.
    Tolerance: the float16 irradiance target carries ~2^-11 relative precision per stored value
    (depth and normals are float32); the filter sums many of them, so pixels may move by a few
    1e-3 relative between drivers: 0.5% relative + 1e-6.
    """
    import tsm_gl.renderer as tsm
    from harness.core import images

    golden = images.read_exr(ROOT / "tests" / "golden" / "slab45_paper.exr")[..., :3]
    img = tsm.render(slab_at(45), "paper", frames=1, warmup=0).image
    np.testing.assert_allclose(img, golden, rtol=5e-3, atol=1e-6)


@pytest.mark.parametrize("variant", ["paper_forward", "paper_forward_nocull"])
def test_performance_switches_do_not_change_the_image(gl, variant):
    """Forward vs deferred camera pass and back-face culling are speed choices only."""
    import tsm_gl.renderer as tsm

    sc = spec.load(ROOT / "scenes" / "sphere.toml")
    a = tsm.render(sc, "paper", frames=1, warmup=0).image
    b = tsm.render(sc, variant, frames=1, warmup=0).image
    m = (a.max(-1) > 0) & (b.max(-1) > 0)
    assert ((a.max(-1) > 0) ^ (b.max(-1) > 0)).sum() == 0
    np.testing.assert_allclose(b[m], a[m], rtol=2e-3, atol=1e-6)


@pytest.mark.parametrize("variant", ["global_half", "global_quarter"])
def test_low_resolution_global_response_keeps_the_energy(gl, variant):
    """The global response at 1/2 or 1/4 resolution, joint-bilateral upsampled: the same mean
    radiance as `paper` within 3% (the global response is smooth; the upsampling only moves it
    within a block), the same object mask, a separate timed pass, and not the same image."""
    import tsm_gl.renderer as tsm

    sc = spec.load(ROOT / "scenes" / "sphere.toml").with_material("Skin1")
    a = tsm.render(sc, "paper", frames=1, warmup=0)
    b = tsm.render(sc, variant, frames=1, warmup=0)
    ma, mb = a.image.max(-1) > 0, b.image.max(-1) > 0
    assert (ma == mb).all()
    np.testing.assert_allclose(b.image[mb].mean(0), a.image[ma].mean(0), rtol=0.03)
    assert "global" in b.sidecar["pass_ms"] and np.abs(b.image - a.image).max() > 0


def test_global_response_has_no_jumps_on_a_smooth_sphere(gl):
    """B is smooth on a smooth sphere under parallel light. The global response used to drop a
    pattern sample the moment it left the map, so the image jumped wherever lo.xy + offset
    crossed the map's edge (rings and lines of constant light-space x or y; max |second
    difference| / mean was 0.79 at 128^2). With the zero-border sampler a sample fades out
    instead (measured 0.11). Checked on analytic Rd (the LUT's normal bins are steps of their own)."""
    from scipy import ndimage

    from tsm_gl.renderer import TSMRenderer

    sc = spec.load(ROOT / "scenes" / "sphere.toml")
    sc = sc.model_copy(update={"camera": sc.camera.model_copy(update={"resolution": (128, 128)})})
    r = TSMRenderer(sc, "analytic_rd")
    try:
        r.frame(terms=2)
        img = r.read().mean(-1)
    finally:
        r.release()
    m = ndimage.binary_erosion(img > 0, iterations=3)
    d2 = np.abs(img[:, 2:] - 2 * img[:, 1:-1] + img[:, :-2])
    inner = m[:, 1:-1] & m[:, 2:] & m[:, :-2]
    assert d2[inner].max() / img[m].mean() < 0.25


def test_single_scattering_needs_the_deferred_pass():
    from dataclasses import replace

    from harness.core.errors import HarnessError
    from tsm_gl.variants import VARIANTS, Variant

    with pytest.raises(HarnessError, match="single_scattering"):
        replace(VARIANTS["paper_single"], camera_pass="forward")
    assert "single_scattering" not in Variant().settings()   # every other method keeps its hash
