"""Christensen & Burley 2015 ("Approximate reflectance profiles for efficient subsurface
scattering"): R(r) = A s (exp(-s r / l) + exp(-s r / 3l)) / (8 pi l r), whose total is exactly
A, with the searchlight scaling s = 1.85 - A + 7 |A - 0.8|^3 (their fit to brute-force Monte
Carlo under a normally incident beam) and l the mean free path 1/sigma_t'.

The fit is parameterised by the surface albedo A, not by the medium. Here A is the exact
half-space's total diffuse reflectance inside the boundary at the material's own eta (the
fraction of entering light that leaves: adding-doubling's diffuse reflectance over the entry
transmittance 1 - F0, which the walk of `halfspace_mc` reproduces), so that cb15 has the
physical total and only its shape is the fit's.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from harness.physics import oracle
from harness.physics.profiles.base import Medium, Profile


@lru_cache(maxsize=256)
def _surface_albedo(albedo: float, eta: float) -> float:
    f0 = ((eta - 1.0) / (eta + 1.0)) ** 2
    return oracle.reflectance_total(albedo, eta)["diffuse"] / (1.0 - f0)


def surface_albedo(m: Medium) -> np.ndarray:
    """A per channel (see the module docstring)."""
    return np.array([_surface_albedo(float(a), float(m.eta)) for a in m.albedo_prime])


def searchlight_scale(A) -> np.ndarray:
    A = np.asarray(A, float)
    return 1.85 - A + 7.0 * np.abs(A - 0.8) ** 3


class ChristensenBurley(Profile):
    name = "cb15"
    title = "Christensen-Burley 2015"
    source = ("Christensen & Burley 2015, searchlight configuration: s = 1.85 - A + 7|A - 0.8|^3, "
              "d = l / s with l = 1/sigma_t'; A the exact half-space's diffuse reflectance at the material's eta (adding-doubling)")
    valid_when = "an empirical fit for surface albedo A in (0, 1); its shape was fitted at one index of refraction"
    total_is_closed_form = True
    singular_near_field = True

    def radial(self, r_mm, m):
        A = surface_albedo(m)
        d = 1.0 / (m.sigma_t_prime * searchlight_scale(A))
        r = np.asarray(r_mm, float)[:, None]
        return A * (np.exp(-r / d) + np.exp(-r / (3.0 * d))) / (8.0 * np.pi * d * r)

    def total(self, m):
        return surface_albedo(m)

    def outside_validity(self, m):
        return ([f"index of refraction {m.eta:g}: the fit's shape does not change with eta (only A does)"]
                if abs(m.eta - 1.4) > 0.15 else [])
