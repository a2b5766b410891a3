"""The camera walk's control variates (the diagnostics' `control_variates`) and their fluence grid.

The terms draw no random number, so at one seed the walk with them and without them follows the
same paths, and the difference of the two images is exactly the terms' sum. That sum must have
zero mean: tested per channel and image quadrant on scenes, poses and lights the default scenes
do not use, convex and concave, with a deliberately biased term as the negative control (the test
can see a bias of the size a wrong term would make). The diffusion solve that builds the field is
checked against closed forms: the infinite-medium fluence S / sigma_a deep inside a large cube,
and the conjugate gradients against a direct solve.
"""
import math

import numpy as np
import pytest

from harness.reference import fluence_grid, mitsuba, refracted_nee
from harness.scene import spec

pytestmark = pytest.mark.timeout(900)


def test_the_diffusion_solve_gives_the_infinite_medium_fluence_deep_inside():
    """A cube 40 diffusion lengths wide with a uniform first-collision source: Phi = sigma_s
    Phi_unc / sigma_a at its centre (the boundary's influence decays as e^(-20)), within 0.5%; and
    phi = Phi_total / (4 pi) with Phi_total = Phi_unc + Phi_coll."""
    n = 24
    sigma_s, sigma_a = 1.0, 0.05                     # diffusion length 1 / sqrt(3 sigma_a sigma_t) = 2.5 mm
    h = 40 * 2.5 / n
    dims = np.array([n, n, n])
    inside = np.ones(n ** 3, bool)
    phi_unc = np.full((n ** 3, 3), 2.0)
    g = fluence_grid.build(np.zeros(3), h, dims, inside, phi_unc, [sigma_s] * 3, [sigma_a] * 3, 1.3)
    centre = (n // 2 * n + n // 2) * n + n // 2
    want = (2.0 + sigma_s * 2.0 / sigma_a) / (4 * np.pi)
    assert abs(g.phi[centre, 0] / want - 1) < 5e-3, g.phi[centre, 0] / want
    assert np.all(g.grad[centre] == 0) or np.abs(g.grad[centre]).max() < 1e-6 * want


def test_the_conjugate_gradients_match_a_direct_solve():
    """The reproducible CG against scipy's sparse direct solve on a random inside mask."""
    import scipy.sparse.linalg as spl

    rng = np.random.default_rng(3)
    dims = np.array([9, 7, 5])
    inside = rng.uniform(size=dims.prod()) < 0.8
    m = fluence_grid.diffusion_operator(inside, dims, 0.3, 2.0, 0.01, 1.4)
    b = rng.uniform(size=m.shape[0])
    x = fluence_grid.conjugate_gradient(m, b, rtol=1e-10)
    assert np.allclose(x, spl.spsolve(m.tocsc(), b), rtol=1e-7, atol=0)


def test_the_channel_rule_keeps_high_albedo_channels_only():
    from harness.reference.refracted_nee.control_variates import MIN_ALBEDO, channel_weights

    assert channel_weights([2.19, 0.74, 0.0], [2.1921, 0.772, 0.5]) == [1.0, 0.0, 0.0]
    assert channel_weights([MIN_ALBEDO], [1.0]) == [1.0]


def _scene(primitive, material, light, **changes):
    """The scene with the terms on (they are off by default), light tracing off."""
    from harness.pipeline.bench.measure import _with_config

    changes = {"control_variates": True, **changes}

    sc = spec.parse({"object": {"primitive": primitive, "size_mm": 8.0, "rotation_deg": [20.0, -35.0, 0.0]},
                     "material": {"preset": material} if isinstance(material, str) else material,
                     "boundary": {"kind": "smooth_dielectric"}, "light": {"direction": light},
                     "camera": {"origin_mm": [-5.0, 6.0, 34.0], "target_mm": [0.0, 0.0, 0.0], "fov_deg": 20.0,
                                "resolution": [16, 16]}})
    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    return _with_config(mitsuba.scene_dict(sc, st), light_trace=False, **changes)


def _term_sums(on, off, passes: int, seed0: int):
    """Per pass, the terms' sum: the camera part without them minus with them (same seed)."""
    return [refracted_nee.render_parts(off, 64, seed0 + i)["camera"] - refracted_nee.render_parts(on, 64, seed0 + i)["camera"]
            for i in range(passes)]


def _quadrant_z(sums):
    """z of the mean of the sums per channel and image quadrant (their standard errors over passes)."""
    s = np.stack(sums)
    h, w = s.shape[1:3]
    out = []
    for rows in (slice(0, h // 2), slice(h // 2, h)):
        for cols in (slice(0, w // 2), slice(w // 2, w)):
            q = s[:, rows, cols].mean((1, 2))
            out.append(q.mean(0) / (q.std(0, ddof=1) / math.sqrt(len(q)) + 1e-30))
    return np.abs(np.array(out))


MARBLE_LIKE = {"sigma_s_prime_per_mm": [1.6, 2.4, 3.1], "sigma_a_per_mm": [0.004, 0.002, 0.02], "eta": 1.4}


@pytest.mark.parametrize("primitive,material,light", [
    ("sphere", MARBLE_LIKE, [0.3, -0.8, -0.52]),
    ("u_block", "Marble", [-0.5, -0.7, 0.5])], ids=["sphere", "u_block"])
def test_the_terms_have_zero_mean(primitive, material, light):
    """The terms' sum over 12 passes: |z| < 4 per channel and quadrant, and it is not zero (the
    terms ran). The negative control: the Fresnel term with 0.9 R in place of R (a bias of a tenth
    of one term) reads |z| > 6 somewhere."""
    on = _scene(primitive, material, light)
    off = _scene(primitive, material, light, control_variates=False)
    sums = _term_sums(on, off, 12, 500)
    assert np.abs(np.stack(sums)).max() > 0
    z = _quadrant_z(sums)
    assert z.max() < 4, z

    from harness.reference.refracted_nee.control_variates import ControlVariates

    honest = ControlVariates.fresnel_control

    def biased(self, si, ray, path, refl, r, lanes, qch):
        return honest(self, si, ray, path, refl, 0.9 * r, lanes, qch)

    integ = on.integrator()
    try:
        type(integ).fresnel_control = biased
        z_bad = _quadrant_z(_term_sums(_scene(primitive, material, light), off, 12, 500))
    finally:
        type(integ).fresnel_control = honest
    assert z_bad.max() > 6, z_bad


def test_a_low_albedo_medium_builds_no_grid():
    """Skin1 (albedo at most 0.96): no channel uses the terms, so no grid and the same image."""
    on = _scene("sphere", "Skin1", [0.3, -0.8, -0.52])
    off = _scene("sphere", "Skin1", [0.3, -0.8, -0.52], control_variates=False)
    a = refracted_nee.render_parts(on, 16, 3)["camera"]
    assert on.integrator().data.cv is None
    assert np.array_equal(a, refracted_nee.render_parts(off, 16, 3)["camera"])


def test_the_tallies_and_the_classes_still_add_up_with_the_terms():
    """At one seed the strategy tallies sum to the camera part, the path classes sum to it, and
    tallying classes leaves it unchanged, with the terms on (they go with the beams' tally and
    with the class of the path as it stands)."""
    from harness.reference.refracted_nee import TALLIES

    light = [0.3, -0.8, -0.52]
    whole = refracted_nee.render_parts(_scene("sphere", MARBLE_LIKE, light), 32, 5)["camera"]
    tallies = sum(refracted_nee.render_parts(_scene("sphere", MARBLE_LIKE, light, tally=[t]), 32, 5)["camera"]
                  for t in TALLIES)
    np.testing.assert_allclose(tallies, whole, rtol=1e-4, atol=1e-7)
    parts = refracted_nee.render_parts(_scene("sphere", MARBLE_LIKE, light, path_classes=True), 32, 5)
    np.testing.assert_allclose(parts["camera"], whole, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(parts["camera_classes"].sum(0), whole, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("albedo,eta,theta", [(0.995, 1.5, 50.0), (0.999, 1.3, 0.0)])
def test_a_slab_with_the_terms_matches_adding_doubling(albedo, eta, theta):
    """The closed form with the terms on (every channel's albedo above MIN_ALBEDO): the slab's
    normal-view radiance equals adding-doubling within 3 sigma + 0.01% and 0.5% (8 passes of 512 spp)."""
    from harness.physics import oracle
    from harness.scene import slabs

    from harness.pipeline.bench.measure import _with_config

    sc, tau = slabs.oracle_slab(albedo, eta, theta)
    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    scene = _with_config(mitsuba.scene_dict(sc, st), control_variates=True)
    m = np.array([refracted_nee.render_image(scene, 512, 60 + k)[..., 0].astype(np.float64).mean() for k in range(8)])
    assert scene.integrator().data.cv is not None   # the terms ran
    mean, sigma = float(m.mean()), float(m.std(ddof=1) / np.sqrt(len(m)))
    want = oracle.radiance_normal_view(albedo, eta, theta, tau)
    assert abs(mean - want) < 3 * sigma + 1e-4 * want and abs(mean / want - 1) < 0.005, (mean / want, sigma / want)
