"""The path tracer against Chandrasekhar's exact solution for an isotropically scattering,
index-matched half-space, through the same scene-spec conversion as every other scene.

L = E w mu0 H(mu) H(mu0) / (4 pi (mu + mu0)), E the irradiance normal to the beam, w the
single-scattering albedo, mu and mu0 the view and light cosines, H Chandrasekhar's H-function,
solved here from its integral equation in the form 1/H(mu) = sqrt(1 - w) + (w/2) int mu' H(mu') /
(mu + mu') dmu' (which converges also at w = 1, where H(1) = 2.9078 checks the solver).
"""
import math

import numpy as np
import pytest

from harness.physics import optics
from harness.reference import mitsuba
from harness.scene import spec


def chandrasekhar_H(w: float, n: int = 128):
    x, wt = np.polynomial.legendre.leggauss(n)
    mu, wt = 0.5 * (x + 1.0), 0.5 * wt
    s = math.sqrt(1.0 - w)
    H = np.ones(n)
    for _ in range(20000):
        Hn = 1.0 / (s + 0.5 * w * np.sum(wt * mu * H / (mu[:, None] + mu[None, :]), axis=1))
        if np.max(np.abs(Hn - H)) < 1e-14:
            H = Hn
            break
        H = 0.5 * (H + Hn)
    return lambda m: float(1.0 / (s + 0.5 * w * np.sum(wt * mu * H / (m + mu))))


def test_H_solver_reproduces_the_conservative_value():
    assert chandrasekhar_H(1.0)(1.0) == pytest.approx(2.9078, abs=2e-4)
    assert chandrasekhar_H(0.0)(0.5) == pytest.approx(1.0)


def half_space(w: float, light_deg: float, view_deg: float, sigma_t: float = 5.0) -> spec.Scene:
    """An 80 x 10 x 80 mm slab (400 x 50 mean free paths, at least 8 diffusion lengths deep for
    w <= 0.99): a half-space seen through a 4 degree camera aimed at the centre of its top face,
    which lies 5 mm from the origin (Mitsuba's float32 ray offsets grow with |coordinates|)."""
    t, v = math.radians(light_deg), math.radians(view_deg)
    origin = [0.0, 5.0 + 40.0 * math.cos(v), 40.0 * math.sin(v) + 1e-3]
    return spec.parse({
        "object": {"primitive": "box", "size_mm": [80.0, 10.0, 80.0]},
        "material": {"sigma_s_prime_per_mm": [sigma_t * w] * 3, "sigma_a_per_mm": [sigma_t * (1 - w)] * 3, "eta": 1.0},
        "light": {"direction": [math.sin(t), -math.cos(t), 0.0], "irradiance": [1.0, 1.0, 1.0]},
        "camera": {"origin_mm": origin, "target_mm": [0.0, 5.0, 0.0], "up": [0.0, 0.0, -1.0] if view_deg < 5 else [0.0, 1.0, 0.0],
                   "fov_deg": 4.0, "resolution": [8, 8]}})


@pytest.mark.parametrize("w", [0.9, 0.99])
@pytest.mark.parametrize("light_deg,view_deg", [(0.0, 0.0), (60.0, 30.0)])
def test_path_tracer_matches_chandrasekhar(w, light_deg, view_deg):
    sc = half_space(w, light_deg, view_deg)
    r = mitsuba.render(sc, mitsuba.Budget(spp=2048, spp_per_pass=128), cache="off", progress=False)
    mu, mu0 = math.cos(math.radians(view_deg)), math.cos(math.radians(light_deg))
    H = chandrasekhar_H(w)
    expected = w * mu0 * H(mu) * H(mu0) / (4.0 * math.pi * (mu + mu0))
    got = float(r.mean.mean())
    # std. error of the pixel mean; the medium is grey, so the three channels are one estimate
    sigma = math.sqrt(float(r.variance[..., 0].mean()) / r.variance[..., 0].size)
    assert abs(got - expected) < 4.0 * sigma, (got, expected, sigma)
    assert sigma < 0.005 * expected  # the check has teeth: 4 sigma < 2%
    assert np.allclose(r.mean[..., 0], r.mean[..., 1]) and np.allclose(r.mean[..., 0], r.mean[..., 2])


def test_dipole_total_reflectance_vs_exact_at_normal_incidence():
    """Where the diffusion model is known to be good (normal incidence and view, high albedo),
    the dipole's Lambertian radiance mu0 Rd_total / pi must lie near the exact value; it is the
    grazing geometry where it is not (that is the model error the report measures)."""
    for w in (0.9, 0.99):
        H = chandrasekhar_H(w)
        exact = w * H(1.0) ** 2 / (8.0 * math.pi)
        dip = float(optics.rd_total(w, 1.0)) / math.pi
        assert dip == pytest.approx(exact, rel=0.02)
        grazing_exact = w * 0.2 * H(0.2) ** 2 / (4 * math.pi * 0.4)
        assert 0.2 * dip < 0.8 * grazing_exact  # the dipole misses the limb brightening


@pytest.mark.slow
@pytest.mark.parametrize("w", [0.5, 0.9, 0.99, 0.999])
@pytest.mark.parametrize("light_deg,view_deg", [(0.0, 0.0), (30.0, 60.0), (60.0, 30.0), (75.0, 0.0)])
def test_path_tracer_matches_chandrasekhar_dense(w, light_deg, view_deg):
    """The same check over more albedos and angles at 4x the samples (make test-slow)."""
    sc = half_space(w, light_deg, view_deg, sigma_t=20.0 if w > 0.995 else 5.0)
    r = mitsuba.render(sc, mitsuba.Budget(spp=8192, spp_per_pass=512), cache="off", progress=False)
    mu, mu0 = math.cos(math.radians(view_deg)), math.cos(math.radians(light_deg))
    H = chandrasekhar_H(w)
    expected = w * mu0 * H(mu) * H(mu0) / (4.0 * math.pi * (mu + mu0))
    sigma = math.sqrt(float(r.variance[..., 0].mean()) / r.variance[..., 0].size)  # grey: one channel
    assert abs(float(r.mean.mean()) - expected) < 4.0 * sigma + 1e-3 * expected
