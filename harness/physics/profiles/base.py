"""What a diffusion profile is, here: a map from a medium (sigma_s', sigma_a per channel, 1/mm)
and a relative index eta to R(r), the reflectance per unit area at distance r (mm) from where
a normally incident beam of unit power enters a flat half-space. It takes the role Rd plays in
the TSM paper's Equation 2: L(x_out) = Ft(w_out)/pi * integral of R(|x_out - x_in|) Ft(w_in)
E(x_in) dA. Each profile states its total (the 2 pi integral of R r dr, in closed form where it
has one), the published source, and where that source says it holds.

Some profiles also carry a `local` part: a delta at r = 0 (its area integral per channel) that
the integrator adds as E(x_out) times it. Only `exact` has one (the beam's own single
scattering seen along the normal).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# radii at which profiles are tabulated for plots and JSON: from a thousandth of the shortest
# mean free path to 20 diffusion lengths of the longest channel (and at least 40 mfp)
N_RADII = 160


@dataclass(frozen=True)
class Medium:
    """The three numbers a profile needs, per channel (arrays of 3)."""

    sigma_s_prime_per_mm: np.ndarray
    sigma_a_per_mm: np.ndarray
    eta: float
    name: str = "custom"

    @classmethod
    def of(cls, medium, eta: float) -> "Medium":
        return cls(np.asarray(medium.sigma_s_prime_per_mm, float), np.asarray(medium.sigma_a_per_mm, float),
                   float(eta), getattr(medium, "name", "custom"))

    @property
    def sigma_t_prime(self) -> np.ndarray:
        return self.sigma_s_prime_per_mm + self.sigma_a_per_mm

    @property
    def albedo_prime(self) -> np.ndarray:
        return self.sigma_s_prime_per_mm / self.sigma_t_prime

    def key(self) -> tuple:
        return (tuple(np.round(self.sigma_s_prime_per_mm, 12)), tuple(np.round(self.sigma_a_per_mm, 12)),
                round(self.eta, 12))


class Profile:
    """One diffusion profile (module docstring). Subclasses set the class attributes and
    implement `radial`; `total` integrates numerically unless overridden by a closed form."""

    name = ""
    title = ""
    source = ""
    valid_when = ""
    total_is_closed_form = False
    # R(r) r does not vanish as r -> 0 (single scattering, a 1/r fit): area-uniform samples
    # rarely land where it peaks, so the integrator adds probes around each pixel
    singular_near_field = False

    def radial(self, r_mm, m: Medium) -> np.ndarray:
        """R(r) per channel, shape (len(r), 3), 1/mm^2, for r > 0."""
        raise NotImplementedError

    def local(self, m: Medium) -> np.ndarray:
        """The delta at r = 0, per channel (dimensionless: its area integral)."""
        return np.zeros(3)

    def total(self, m: Medium) -> np.ndarray:
        """2 pi integral of R(r) r dr (plus the local part), per channel."""
        return numeric_total(self, m)

    def outside_validity(self, m: Medium) -> list[str]:
        """Where this medium lies outside what the profile's source claims (empty: inside)."""
        return []


def radii_mm(m: Medium, n: int = N_RADII) -> np.ndarray:
    """A log-spaced radius grid covering every channel's profile (see N_RADII)."""
    st = m.sigma_t_prime
    s_tr = np.sqrt(3.0 * m.sigma_a_per_mm * st)
    lo = 1e-3 / float(st.max())
    far = np.where(s_tr > 0, 20.0 / np.maximum(s_tr, 1e-300), np.inf)
    hi = float(np.max(np.minimum(np.maximum(far, 40.0 / st), 1e4 / st)))
    return np.geomspace(lo, hi, n)


def numeric_total(p: Profile, m: Medium, n: int = 2000) -> np.ndarray:
    """2 pi integral of R r dr on a log grid (trapezoid in log r, from 1e-6 mfp to the grid's
    end, with the tail past it estimated as zero), plus the local part."""
    st = m.sigma_t_prime
    r = np.geomspace(1e-6 / float(st.max()), float(radii_mm(m)[-1]) * 5.0, n)
    R = p.radial(r, m)
    integrand = 2.0 * np.pi * R * (r * r)[:, None]          # d(log r) measure: r dr = r^2 dlog r
    return np.trapezoid(integrand, np.log(r), axis=0) + p.local(m)
