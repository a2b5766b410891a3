"""Guided camera walks: Dwivedi direction and free-flight sampling toward two guide directions,
combined with the classical sampling by one-sample MIS at every scattering vertex (the config's
`guiding`).

Krivanek and d'Eon (2014) sample the walk's direction from Dwivedi's asymptotic solution of the
half-space, p(mu) = 1 / (2 pi L (nu - mu)) with L = ln((nu + 1) / (nu - 1)) and mu the cosine to
a guide direction, and its free flight with the stretched coefficient sigma' = sigma_t (1 - mu /
nu): a walk drifts toward the guide instead of diffusing deep. nu = nu_0(albedo), the root of
albedo nu / 2 L = 1 (1 / sqrt(3 (1 - albedo)) for albedo near 1), so the drift is gentle in
Marble's red and strong in Ketchup's green. Meng, Hanika and Dachsbacher (2016) show that one
guide (the entry normal) fails on thin parts under a back light, and combine guides by MIS.

Here a vertex draws one of GUIDE_TECHNIQUES with probabilities GUIDE_MIX: classical (isotropic,
sigma_t), toward the camera path's last entry point (its outward normal: the surface the path
came in by) and toward the light (minus its direction of travel: the lit side, where the beams
are). The flight after the vertex is weighted by the mixture density over the three techniques
(and, as everywhere in the camera walk, over the three channels' coefficients), so the estimate
is unbiased for any mixture with a classical share > 0 and any nu > 1; the classical share
bounds a vertex's weight by 1 / GUIDE_MIX[0]. nu is clamped to [NU_MIN, NU_MAX] (any nu > 1 is
unbiased; the clamp keeps float32 sound where albedo -> 1 sends nu_0 to infinity).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

GUIDE_TECHNIQUES = ("classical", "entry", "light")
GUIDE_MIX = (0.5, 0.25, 0.25)
NU_MIN, NU_MAX = 1.0 + 1e-4, 1e3


def dwivedi_nu(albedo: float) -> float:
    """nu_0(albedo): the root nu > 1 of albedo nu / 2 ln((nu + 1) / (nu - 1)) = 1 (float64
    bisection on log(nu - 1)), clamped to [NU_MIN, NU_MAX]."""
    a = float(albedo)
    if a >= 1.0 - 1e-12:
        return NU_MAX
    if a <= 0.0:
        return NU_MIN

    def g(nu):
        return a * nu * 0.5 * np.log1p(2.0 / (nu - 1.0)) - 1.0   # decreasing in nu

    lo, hi = np.log(1e-12), np.log(1e8)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if g(1.0 + np.exp(mid)) > 0:
            lo = mid
        else:
            hi = mid
    return float(np.clip(1.0 + np.exp(0.5 * (lo + hi)), NU_MIN, NU_MAX))


def channel_constants(sigma_s, sigma_t) -> dict:
    """Per RGB channel: nu and L = ln((nu + 1) / (nu - 1)), in float64 (host side)."""
    nu = [dwivedi_nu(s / t if t > 0 else 0.0) for s, t in zip(sigma_s, sigma_t)]
    return {"nu": nu, "L": [float(np.log1p(2.0 / (n - 1.0))) for n in nu]}


def one_minus_exp_neg(x):
    """1 - exp(-x) without float32's cancellation for small x (x >= 0)."""
    return dr.select(x < 1e-3, x * (1.0 - x * (0.5 - x * (1.0 / 6.0))), 1.0 - dr.exp(-x))


def sample_cosine(u, nu, L):
    """mu from Dwivedi's p(mu) = 1 / (L (nu - mu)) on [-1, 1]: mu = (nu + 1)(1 - e^(-u L)) - 1."""
    return dr.clip((nu + 1.0) * one_minus_exp_neg(u * L) - 1.0, -1.0, 1.0)


def relative_pdf(mu, nu, L):
    """Dwivedi's direction density over the sphere, relative to the isotropic 1 / (4 pi):
    4 pi / (2 pi L (nu - mu)) = 2 / (L (nu - mu))."""
    return 2.0 / (L * (nu - mu))


def direction_about(guide, mu, u_phi):
    """The unit direction at cosine mu to `guide`, azimuth 2 pi u_phi."""
    frame = mi.Frame3f(guide)
    sin_t = dr.safe_sqrt(1.0 - mu * mu)
    phi = 2.0 * np.pi * u_phi
    return frame.to_world(mi.Vector3f(sin_t * dr.cos(phi), sin_t * dr.sin(phi), mu))
