"""The reference at the noise where a 0.2% bias shows, against closed forms, on the two ways a
float32 ray offset can bias it.

A ray spawned at a surface starts (1 + |p|) x Mitsuba's RayEpsilon off it (micrometres); a walk
that measures its flight from that origin skips the layer between and reads about sigma_t x
offset low per crossing (the camera walk and the light walk measure from the surface point
instead). A visibility test made on masked lanes read a negative length as a hit and dropped
every direct beam term within the integrator's offset (1e-5 x the object's size) of its lit face.
Both grow with the scene's size and with sigma_t, so the checks use a chromatic medium (Ketchup's
sigma_t, one albedo: single scattering is nearly all of it, and its closed form does not depend
on sigma_t) on slabs wide enough for the offsets to matter.
"""
import math

import numpy as np
import pytest

from harness.physics import oracle
from harness.reference import mitsuba
from harness.scene import slabs, spec

SIGMA_T = (0.24, 1.04, 1.48)   # Ketchup's, 1/mm


def _chromatic_slab(light_deg: float, view_deg: float, width_over_depth: float, albedo: float = 0.067,
                    eta: float = 1.3):
    st = np.array(SIGMA_T)
    H = 20.0 / st.min()
    W = width_over_depth * H
    th, tv = math.radians(light_deg), math.radians(view_deg)
    return spec.parse({
        "object": {"primitive": "box", "size_mm": [W, H, W]},
        "material": {"sigma_s_prime_per_mm": list(albedo * st), "sigma_a_per_mm": list((1 - albedo) * st), "eta": eta},
        "boundary": {"kind": "smooth_dielectric"},
        "light": {"direction": [math.sin(th), -math.cos(th), 0.0]},
        "camera": {"origin_mm": [0.0, H / 2 + 40.0 * math.cos(tv), 40.0 * math.sin(tv)], "target_mm": [0.0, H / 2, 0.0],
                   "up": [1.0, 0.0, 0.0], "fov_deg": 0.5, "resolution": [8, 8]}})


def _single_scattering_camera_part(sc, spp: int, passes: int):
    """Per channel: the first-vertex beam terms of the camera walk (uniform channel
    probabilities, no light tracing), mean over the image and its standard error over passes."""
    from harness.pipeline.bench.measure import _with_config

    st = mitsuba.choose_settings(sc)
    mi = mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    scene = _with_config(mitsuba.scene_dict(sc, st), single_scattering_only=True)
    means = np.array([np.asarray(mi.render(scene, spp=spp, seed=100 + k), np.float64)[..., :3].mean((0, 1))
                      for k in range(passes)])
    return means.mean(0), means.std(0, ddof=1) / math.sqrt(passes)


@pytest.mark.parametrize("light_deg,view_deg,width", [(0.0, 0.0, 4.0), (40.0, 0.0, 8.0), (40.0, 25.0, 4.0)])
def test_single_scattering_of_a_chromatic_slab_is_exact_per_channel(light_deg, view_deg, width):
    """Normal light (the spawn offset alone) and oblique light on a wide slab (the masked
    visibility test as well): every channel within 4 standard errors of Hanrahan-Krueger, at
    standard errors of at most 0.07%. Before the fixes: 0.9988 / 0.9966 / 0.9950 at normal
    light and 0.9952 in every channel of a grey medium at 40 degrees on the wide slab (z -9 to
    -17)."""
    sc = _chromatic_slab(light_deg, view_deg, width)
    got, se = _single_scattering_camera_part(sc, spp=4096, passes=16)
    want = float(oracle.single_scattering(0.067, 1.3, light_deg, view_deg, optical_thickness=20.0))
    assert (se < 7e-4 * want).all(), se / want
    z = (got - want) / se
    assert (np.abs(z) < 4.0).all(), (got / want, z)


def test_direct_beams_reach_the_lit_face():
    """The beam term just under a lit face, within the integrator's ray offset of it, equals
    E T cos_i / cos_t e^(-sigma_t depth / cos_t) (it read 0 there on an object with chains)."""
    from harness.pipeline.bench.measure import _with_config
    from harness.physics import optics

    sc = _chromatic_slab(40.0, 0.0, 8.0)
    st = mitsuba.choose_settings(sc)
    mi = mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    scene = _with_config(mitsuba.scene_dict(sc, st), single_scattering_only=True)
    mi.render(scene, spp=1)
    integrator = scene.integrator()
    integrator.prepare(scene)
    H = float(sc.object.size_mm[1])
    depths = np.array([1e-5, 1e-4, 5e-4, 1e-3, 1e-2])
    assert depths[-2] < integrator.data.eps      # the layer the masked test dropped
    x = mi.Point3f(mi.Float(0.0), mi.Float((H / 2 - depths).astype(np.float32)), mi.Float(0.0))
    c = np.asarray(integrator.beams_at(scene, x, mi.Bool(True)).x, np.float64)
    ci = math.cos(math.radians(40.0))
    ct = math.sqrt(1.0 - (math.sin(math.radians(40.0)) / 1.3) ** 2)
    T = 1.0 - float(optics.fresnel_dielectric(1.3, ci))
    want = T * ci / ct * np.exp(-SIGMA_T[0] * depths / ct)
    np.testing.assert_allclose(c, want, rtol=1e-4)


@pytest.mark.parametrize("albedo,eta,theta", [(0.95, 1.0, 70.0), pytest.param(0.95, 1.4, 40.0, marks=pytest.mark.slow),
                                              pytest.param(0.99, 1.5, 50.0, marks=pytest.mark.slow)])
def test_grazing_light_on_a_slab_at_a_noise_that_sees_0_2_percent(albedo, eta, theta):
    """The whole production estimator (pilot-chosen channels, light walk, light tracing) against
    adding-doubling, at a relative standard error below 0.07% (a 0.2% bias would be 3 sigma):
    within 3 sigma. Before the fixes, 0.9992 (z -1.3) at index-matched 70 degrees, 0.9992 at
    eta 1.4 and 40 degrees, 0.9980 (z -3.4) at albedo 0.99, eta 1.5, 50 degrees."""
    sc, tau = slabs.oracle_slab(albedo, eta, theta, res=8)
    r = mitsuba.render(sc, mitsuba.Budget(spp=32768, spp_per_pass=4096), cache="off", progress=False)
    v = r.mean[..., 0]
    mean, sigma = float(v.mean()), float(np.sqrt(r.variance[..., 0].mean() / v.size))
    want = oracle.radiance_normal_view(albedo, eta, theta, tau)
    assert sigma < 7e-4 * want, sigma / want
    assert abs(mean - want) < 3 * sigma, (mean / want, (mean - want) / sigma)
