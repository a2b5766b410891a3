"""The TSM renderer against closed forms, the ray-cast silhouette, and numerical extremes."""
import math

import numpy as np
import pytest

from harness import optics, spec
from harness.meshes import scene_geometry
from harness.reference.dipole import camera_hits
from tests.conftest import ROOT

pytestmark = pytest.mark.gl
SLAB = ROOT / "scenes" / "slab.toml"


def slab_at(deg):
    base = spec.load(SLAB)
    t = math.radians(deg)
    return base.model_copy(update={"light": spec.LightSpec(direction=(math.sin(t), -math.cos(t), 0.0))})


def centre_B(img):
    H, W = img.shape[:2]
    return math.pi * float(img[H // 2 - 1:H // 2 + 1, W // 2 - 1:W // 2 + 1].mean())  # eta = 1: Ft(out) = 1


# Measured (llvmpipe, 2026-12): exhaustive 0.00% / 0.01% / 8.3%; paper 4.4% / 3.9% / 19%.
# At 75 degrees a light-space texel of the exhaustive level (128^2 over the slab's light-space
# extent) covers 1/cos(75) = 3.9 times more surface along x, about one source depth z_r = 0.91 mm,
# so the discretisation error grows as the footprint approaches the dipole's peak width.
@pytest.mark.parametrize("deg,tol_exhaustive,tol_paper", [(0, 0.01, 0.08), (45, 0.01, 0.08), (75, 0.12, 0.25)])
def test_slab_centre_matches_half_space_closed_form(gl, deg, tol_exhaustive, tol_paper):
    import tsm_gl.renderer as tsm

    sc = slab_at(deg)
    expected = math.cos(math.radians(deg)) * float(optics.rd_total(1 / 1.1, 1.0))  # Ft(in) = 1 at eta = 1
    b_exh = centre_B(tsm.render(sc, "exhaustive", frames=1, warmup=0).image)
    b_pap = centre_B(tsm.render(sc, "paper", frames=1, warmup=0).image)
    assert b_exh == pytest.approx(expected, rel=tol_exhaustive)
    assert b_pap == pytest.approx(expected, rel=tol_paper)


def test_object_mask_equals_ray_cast_silhouette(gl):
    import tsm_gl.renderer as tsm
    from scipy import ndimage

    for f in ("sphere.toml", "u_block.toml"):
        sc = spec.load(ROOT / "scenes" / f)
        img = tsm.render(sc, "paper", frames=1, warmup=0).image
        mask_gl = img.max(-1) > 0
        mask_rt, *_ = camera_hits(sc, scene_geometry(sc))
        diff = mask_gl ^ mask_rt
        band = ndimage.binary_dilation(mask_rt) & ~ndimage.binary_erosion(mask_rt)
        assert not (diff & ~band).any(), f"{f}: {int((diff & ~band).sum())} mismatches off the silhouette band"
        assert diff.sum() <= 0.02 * mask_rt.sum()


@pytest.mark.parametrize("variant", ["paper", "fp32", "analytic_rd", "tsm_256", "per_vertex", "exhaustive"])
def test_every_variant_renders_finite_and_nonnegative(gl, variant):
    import tsm_gl.renderer as tsm

    sc = spec.load(ROOT / "scenes" / "sphere.toml")
    res = tsm.render(sc, variant, frames=1, warmup=0)
    assert np.isfinite(res.image).all() and (res.image >= 0).all() and res.image.max() > 0
    assert res.sidecar["variant"] == variant and "pass_ms" in res.sidecar
    assert (res.image[0] == 0).all()  # background is zero


def _tiny(material=None, density=1.0, light=(0.7071, -0.7071, 0.0), **mat):
    m = {"preset": material, "density": density} if material else {**mat, "density": density}
    return spec.parse({"object": {"primitive": "sphere", "size_mm": 10.0}, "material": m,
                       "light": {"direction": list(light)},
                       "camera": {"origin_mm": [0, 0, 40], "fov_deg": 18.0, "resolution": [32, 32]}})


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
    from harness.errors import HarnessError
    from tsm_gl import shaders

    for vert, frag in [("tsm.vert", "tsm.frag"), ("gbuffer.vert", "gbuffer.frag"),
                       ("fullscreen.vert", "shade.frag"), ("forward.vert", "forward.frag")]:
        p = shaders.program(gl, vert, frag, {"N_SAMPLES": 21, "LOCAL_HALF": 3, "RD_LUT": None})
        p.release()
    with pytest.raises(HarnessError, match="unknown shader"):
        shaders.read("nope.frag")


def test_lut_variant_tracks_analytic_exhaustive_on_a_sphere(gl):
    """The paper variant is biased by design; it must stay within the error the harness reports
    for it on the default sphere (measured: mean |paper - exhaustive| / mean exhaustive ~ 0.2)."""
    import tsm_gl.renderer as tsm

    sc = spec.load(ROOT / "scenes" / "sphere.toml")
    a = tsm.render(sc, "paper", frames=1, warmup=0).image
    b = tsm.render(sc, "exhaustive", frames=1, warmup=0).image
    m = b.max(-1) > 0
    rel = np.abs(a[m] - b[m]).mean() / b[m].mean()
    assert rel < 0.35


def test_golden_image_of_the_paper_variant(gl):
    """Regression of the `paper` variant on the slab lit at 45 degrees (32 x 32).

    How the golden image was validated when it was made (2026-12-13, llvmpipe): its centre gave
    B = pi L within +3.9% of the closed-form half-space value Ft cos(theta) I Rd_total (the same
    check as test_slab_centre_matches_half_space_closed_form). Regenerate it only after that check.
    Tolerance: float16 TSM targets carry ~2^-11 relative precision per stored value; the filter sums
    many of them, so pixels may move by a few 1e-3 relative between drivers: 1% relative + 1e-5.
    """
    import tsm_gl.renderer as tsm
    from harness import images

    golden = images.read_exr(ROOT / "tests" / "golden" / "slab45_paper.exr")[..., :3]
    img = tsm.render(slab_at(45), "paper", frames=1, warmup=0).image
    np.testing.assert_allclose(img, golden, rtol=1e-2, atol=1e-5)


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
