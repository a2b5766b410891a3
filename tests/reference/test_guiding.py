"""Guided camera walks (refracted_nee/guiding.py, the config's `guiding`): Dwivedi's sampling
against its own closed forms, and the guided estimator against the adding-doubling slab and the
classical estimator (same expectation, per channel and image quadrant)."""
import numpy as np
import pytest

from harness.physics import oracle
from harness.reference import mitsuba, refracted_nee
from harness.scene import slabs
from tests.conftest import tiny_sphere

pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="module")
def guiding():
    mitsuba.set_mitsuba_variant("llvm_ad_rgb", refracted_nee.NAME)
    from harness.reference.refracted_nee import guiding as g

    return g


@pytest.mark.parametrize("albedo", [0.3, 0.9, 0.99, 0.999])
def test_nu_solves_dwivedis_equation(guiding, albedo):
    nu = guiding.dwivedi_nu(albedo)
    assert abs(albedo * nu / 2 * np.log((nu + 1) / (nu - 1)) - 1) < 1e-9
    if albedo >= 0.99:   # the diffusion limit: nu_0 -> 1 / sqrt(3 (1 - albedo))
        assert nu == pytest.approx(1 / np.sqrt(3 * (1 - albedo)), rel=0.02)


def test_nu_is_clamped_where_float32_cannot_follow(guiding):
    assert guiding.dwivedi_nu(1.0) == guiding.NU_MAX
    assert guiding.dwivedi_nu(0.0) == guiding.NU_MIN
    assert guiding.NU_MIN <= guiding.dwivedi_nu(1e-6) <= 1.0 + 1e-3


@pytest.mark.parametrize("albedo", [0.5, 0.99, 0.99999])
def test_sampled_cosines_follow_the_density(guiding, albedo):
    """A histogram of mu drawn by sample_cosine against the density p(mu) = 1 / (L (nu - mu))
    integrated over each bin, ln((nu - a) / (nu - b)) / L: within 3% per bin; and relative_pdf
    (the density over the sphere relative to the isotropic one) integrates to 1."""
    import mitsuba as mi

    c = guiding.channel_constants([albedo], [1.0])
    nu, L = c["nu"][0], c["L"][0]
    n = 2_000_000
    u = (np.arange(n) + 0.5) / n
    mu = np.asarray(guiding.sample_cosine(mi.Float(u), mi.Float(nu), mi.Float(L)), np.float64)
    hist, edges = np.histogram(mu, bins=20, range=(-1, 1))
    want = np.log((nu - edges[:-1]) / (nu - edges[1:])) / L
    np.testing.assert_allclose(hist / n, want, rtol=0.03, atol=1e-6)
    grid = np.linspace(-1, 1, 20001)
    dens = np.asarray(guiding.relative_pdf(mi.Float(grid), mi.Float(nu), mi.Float(L)), np.float64) / 2
    assert np.trapezoid(dens, grid) == pytest.approx(1.0, rel=1e-3)


def _guided(sc, on=True):
    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    d = mitsuba.scene_dict(sc, st)
    return mitsuba._instantiate(dict(d, integrator=dict(d["integrator"], config=refracted_nee.config_with(
        d["integrator"]["config"], guiding=on))))


@pytest.mark.parametrize("albedo,eta,theta", [(0.9, 1.3, 0.0),
                                               pytest.param(0.99, 1.5, 50.0, marks=pytest.mark.slow)])
def test_guided_slab_matches_adding_doubling(albedo, eta, theta):
    """The closed form: the guided walk's radiance off the oracle slab (normal view) equals
    adding-doubling's within 3 sigma + 0.5%."""
    sc, tau = slabs.oracle_slab(albedo, eta, theta)
    scene = _guided(sc)
    imgs = np.stack([refracted_nee.render_image(scene, 256, 100 + i)[..., 0] for i in range(16)]).astype(np.float64)
    means = imgs.mean((1, 2))
    mean, sigma = float(means.mean()), float(means.std(ddof=1) / np.sqrt(len(means)))
    want = oracle.radiance_normal_view(albedo, eta, theta, tau)
    assert abs(mean - want) < 3 * sigma + 5e-3 * want, (mean, want, sigma)


@pytest.mark.parametrize("scene_file,material", [pytest.param("sphere.toml", "Ketchup", marks=pytest.mark.slow),
                                                 ("u_block_backlit.toml", "Skin1")])
def test_guiding_changes_the_variance_not_the_mean(scene_file, material):
    """Guided against classical walks, independent passes: |z| < 4 per channel and quadrant
    (24 comparisons over both cases; the bench's table holds the 3-sigma figures)."""
    from harness.pipeline.bench.guiding import quadrant_z
    from harness.scene import spec

    sc = spec.load(f"scenes/{scene_file}").with_material(material).with_resolution(20)
    a, b = _guided(sc, False), _guided(sc, True)
    ia = [refracted_nee.render_image(a, 64, 300 + i).astype(np.float64) for i in range(16)]
    ib = [refracted_nee.render_image(b, 64, 900 + i).astype(np.float64) for i in range(16)]
    z = np.abs(np.array(quadrant_z(ia, ib)))
    assert z.max() < 4, z
    assert not np.array_equal(ia[0], refracted_nee.render_image(b, 64, 300))   # guiding did change the paths
