"""`exact`: the half-space's radially resolved reflectance under a normally incident beam through
the smooth boundary at eta, by Monte Carlo (`halfspace_mc`), in the role Rd plays in the
integrator's formula.

Its normalisation: the integrator computes L = Ft(w_out)/pi * integral of R Ft(w_in) E dA. The
walk gives the radiance leaving along the normal at radius r, (1 - F0) L_up(r) / eta^2 per
entering photon. So R(r) = pi L_up(r) / eta^2 (times sigma_t'^2, r scaled by sigma_t'), and the
integrator lit and viewed along the normal of a flat half-space reproduces the exact value (the
adding-doubling one). Its `local` part is the first collision's share, on the beam's axis:
albedo / (8 eta^2).

Between bin edges R is the derivative of a monotone cubic (PCHIP) through the walk's cumulative
integral in log r, so that R integrates to the walk's own value over every bin, and is positive.
Past the first bin beyond 1 mfp whose standard error exceeds 20%, R continues as the better
dipole's shape, scaled so that the tail holds the walk's remaining total (`describe` says where).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.interpolate import PchipInterpolator

import harness.physics.profiles.halfspace_mc as halfspace_mc
from harness.physics.profiles.base import Medium, Profile
from harness.physics.profiles.diffusion import BetterDipole
from harness.physics.profiles.halfspace_mc import LONG_WALK_ALBEDO

TAIL_STDERR = 0.2


@lru_cache(maxsize=64)
def _channel(albedo: float, eta: float) -> dict:
    """One channel's table in mfp units: the cumulative fit, the tail's start and weight, local."""
    t = halfspace_mc.table(albedo, eta)
    e = t["edges"]
    area = np.pi * (e[1:] ** 2 - e[:-1] ** 2)
    R = np.pi * t["radiance_up"] / eta ** 2
    se = np.pi * t["radiance_up_stderr"] / eta ** 2
    per_bin = R * area
    centres = np.sqrt(np.maximum(e[:-1], 1e-300) * e[1:])
    bad = np.flatnonzero(((per_bin <= 0) | (se > TAIL_STDERR * np.maximum(R, 1e-300))) & (centres > 1.0))
    n = int(bad[0]) if len(bad) else len(R)          # bins [0, n) are tabled
    cum = np.cumsum(per_bin[:n])
    fit = PchipInterpolator(np.log(e[1:n + 1]), cum, extrapolate=False)
    return {"fit": fit, "r0": float(e[1]), "c0": float(cum[0]), "r_end": float(e[n]),
            "tail_total": float(per_bin[n:].sum()), "local": albedo / (8.0 * eta ** 2),
            "photons": int(t["photons"])}


def _bd_tail_integral(m: Medium, c: int, r_end_mm: float) -> float:
    r = np.geomspace(r_end_mm, r_end_mm * 1e4, 4000)
    b = BetterDipole().radial(r, m)[:, c]
    return float(np.trapezoid(2.0 * np.pi * b * r * r, np.log(r)))


class Exact(Profile):
    name = "exact"
    title = "exact half-space (Monte Carlo)"
    source = ("this harness: a Dr.Jit random walk in the isotropic half-space with the exact Fresnel "
              "boundary at eta (harness/physics/profiles/halfspace_mc.py), checked against adding-doubling")
    valid_when = "exact for a flat half-space lit and viewed along its normal, at any albedo and eta"

    def _tables(self, m: Medium) -> list[dict]:
        return [_channel(float(a), float(m.eta)) for a in m.albedo_prime]

    def radial(self, r_mm, m):
        r = np.asarray(r_mm, float)
        out = np.zeros((len(r), 3))
        for c, tab in enumerate(self._tables(m)):
            st = float(m.sigma_t_prime[c])
            x = r * st                                          # in mfp
            v = np.full(len(r), tab["c0"] / (np.pi * tab["r0"] ** 2))      # inside the first bin
            mid = (x >= tab["r0"]) & (x <= tab["r_end"])
            v[mid] = tab["fit"].derivative()(np.log(x[mid])) / (2.0 * np.pi * x[mid] ** 2)
            far = x > tab["r_end"]
            if far.any():
                w = _bd_tail_integral(m, c, tab["r_end"] / st)
                b = BetterDipole().radial(r[far], m)[:, c]
                v[far] = tab["tail_total"] * b / w / (st * st) if w > 0 else 0.0
            out[:, c] = v * st * st
        return out

    def outside_validity(self, m):
        hi = [f"{c}: {a:.6f}" for c, a in zip("RGB", m.albedo_prime) if a >= LONG_WALK_ALBEDO]
        return ([f"reduced albedo {', '.join(hi)}: without absorption the walk ends by a heavy-tailed roulette, "
                 "and its normal view read 1.5% below adding-doubling (albedo 1, eta 1.3)"] if hi else [])

    def local(self, m):
        return np.array([tab["local"] for tab in self._tables(m)])

    def describe(self, m: Medium) -> dict:
        tabs = self._tables(m)
        return {"photons_per_channel": [t["photons"] for t in tabs],
                "tail_from_mm": [float(t["r_end"] / s) for t, s in zip(tabs, m.sigma_t_prime)],
                "tail": f"better dipole's shape past the first bin beyond 1 mfp with over {TAIL_STDERR:.0%} "
                        "standard error, holding the walk's remaining total"}
