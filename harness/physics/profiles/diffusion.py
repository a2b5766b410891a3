"""The diffusion profiles with closed-form point sources: the classical dipole (Jensen et al.
2001), the better dipole (d'Eon 2012) and photon beam diffusion (Habel, Christensen & Jarosz
2013, in the form of pbrt-v3 section 15.5: better-dipole sources along the refracted beam plus
exact single scattering). Lengths in mm, coefficients in 1/mm, per channel; every function is
finite for sigma_a = 0 and eta = 1.
"""
from __future__ import annotations

import math

import numpy as np

from harness.physics import optics
from harness.physics.profiles.base import Medium, Profile

# quadrature along the beam for photon beam diffusion: Gauss-Legendre in the exponential's
# CDF variable, so that depth t = -log(1 - u) / sigma_t' carries the attenuation exactly
PBD_NODES = 96


def _albedo_note(m: Medium, lo: float, what: str) -> list[str]:
    a = m.albedo_prime
    bad = [f"{c}: {x:.3f}" for c, x in zip("RGB", a) if x < lo]
    return [f"reduced albedo below {lo} ({', '.join(bad)}): {what}"] if bad else []


class Dipole(Profile):
    name = "dipole"
    title = "classical dipole"
    source = ("Jensen, Marschner, Levoy & Hanrahan 2001, eq. 4-5: real source at 1/sigma_t', virtual "
              "source 4AD/3 above, A from the Egan-Hilgeman fit of F_dr; the TSM paper's Rd")
    valid_when = "diffusion: sigma_a << sigma_s' (reduced albedo near 1), far from the source and from edges"
    total_is_closed_form = True

    def radial(self, r_mm, m):
        r = np.asarray(r_mm, float)[:, None]
        return optics.rd_radial(r, m.sigma_s_prime_per_mm, m.sigma_a_per_mm, m.eta)

    def total(self, m):
        return optics.rd_total(m.albedo_prime, optics.A_of_eta(m.eta))

    def outside_validity(self, m):
        return _albedo_note(m, 0.9, "diffusion assumes sigma_a << sigma_s'")


def _better_dipole_constants(m: Medium) -> dict:
    ss, sa, eta = m.sigma_s_prime_per_mm, m.sigma_a_per_mm, m.eta
    st = ss + sa
    D = (2.0 * sa + ss) / (3.0 * st * st)
    c1, c2 = optics.fresnel_moment(eta, 1), optics.fresnel_moment(eta, 2)
    A = (1.0 + 3.0 * c2) / (1.0 - 2.0 * c1)
    return {"D": D, "sigma_tr": np.sqrt(sa / D), "z_b": 2.0 * A * D, "c_phi": 0.25 * (1.0 - 2.0 * c1),
            "c_e": 0.5 * (1.0 - 3.0 * c2), "sigma_t": st, "albedo": ss / st}


def _point_source(r, depth, k) -> np.ndarray:
    """d'Eon's reflectance c_phi phi + c_E E_n at radius r of a unit point source at `depth`
    below the surface, with its image at depth + 2 z_b above the extrapolated boundary.
    r, depth broadcast against the per-channel constants in k."""
    z_r = depth
    z_v = depth + 2.0 * k["z_b"]
    d_r = np.sqrt(r * r + z_r * z_r)
    d_v = np.sqrt(r * r + z_v * z_v)
    s = k["sigma_tr"]
    e_r, e_v = np.exp(-s * d_r), np.exp(-s * d_v)
    phi = (e_r / d_r - e_v / d_v) / (4.0 * np.pi * k["D"])
    flux = (z_r * (1.0 + s * d_r) * e_r / d_r ** 3 + z_v * (1.0 + s * d_v) * e_v / d_v ** 3) / (4.0 * np.pi)
    return k["c_phi"] * phi + k["c_e"] * flux


class BetterDipole(Profile):
    name = "better_dipole"
    title = "better dipole"
    source = ("d'Eon 2012, 'A better dipole': D = (2 sigma_a + sigma_s')/(3 sigma_t'^2), extrapolation "
              "distance 2AD with A = (1 + 3C2)/(1 - 2C1) from the exact Fresnel moments, "
              "R = c_phi phi + c_E E")
    valid_when = "diffusion: reduced albedo near 1; better than the dipole near the source and at low albedo"
    total_is_closed_form = True

    def radial(self, r_mm, m):
        k = _better_dipole_constants(m)
        r = np.asarray(r_mm, float)[:, None]
        return k["albedo"] * _point_source(r, 1.0 / k["sigma_t"], k)

    def total(self, m):
        """Closed form: the plane integrals of phi and E_n of a point source at depth z are
        exp(-s z) / (2 D s) and exp(-s z) / 2; at s = 0 the phi difference tends to z_b / D."""
        k = _better_dipole_constants(m)
        z_r = 1.0 / k["sigma_t"]
        z_v = z_r + 2.0 * k["z_b"]
        s = k["sigma_tr"]
        e_r, e_v = np.exp(-s * z_r), np.exp(-s * z_v)
        with np.errstate(invalid="ignore", divide="ignore"):
            # (e_r - e_v) / s, written with expm1 so that it stays exact as s -> 0
            diff = np.where(s > 0, -e_r * np.expm1(-s * (z_v - z_r)) / np.where(s > 0, s, 1.0), z_v - z_r)
        phi = diff / (2.0 * k["D"])
        flux = 0.5 * (e_r + e_v)
        return k["albedo"] * (k["c_phi"] * phi + k["c_e"] * flux)

    def outside_validity(self, m):
        return _albedo_note(m, 0.5, "diffusion is unreliable at low reduced albedo")


def _cdf_nodes(n: int = PBD_NODES):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w       # u in (0, 1), weights summing to 1


def single_scattering(r_mm, m: Medium) -> np.ndarray:
    """Exact single scattering of a normally incident beam in the isotropic reduced medium: a
    scattering at depth t sends exp(-sigma_t' d) / 4 pi of its light to the surface point at
    distance d = sqrt(r^2 + t^2), which leaves with 1 - F_internal at cosine t/d, per unit area
    cos/d^2. Depths above t_c = r sqrt(eta^2 - 1) meet the surface beyond the critical angle.
    Integrated over t = t_c + s, s drawn from the beam's own attenuation."""
    r = np.asarray(r_mm, float)[:, None, None]
    st = m.sigma_t_prime[None, None, :]
    a = m.albedo_prime[None, None, :]
    u, w = _cdf_nodes()
    t_c = r * math.sqrt(max(m.eta * m.eta - 1.0, 0.0))
    t = t_c - np.log1p(-u[None, :, None]) / st
    d = np.sqrt(r * r + t * t)
    cos = t / d
    trans = 1.0 - optics.fresnel_internal(m.eta, cos)
    f = np.exp(-st * d) / (4.0 * np.pi) * trans * cos / (d * d)
    return (a * np.exp(-st * t_c))[:, 0, :] * (w[None, :, None] * f).sum(axis=1)


class PhotonBeamDiffusion(Profile):
    name = "pbd"
    title = "photon beam diffusion"
    source = ("Habel, Christensen & Jarosz 2013; as in pbrt-v3 section 15.5: better-dipole point sources "
              "of density sigma_t' exp(-sigma_t' t) along the refracted beam, weight albedo'^2 and the "
              "near-source correction 1 - exp(-2 sigma_t' (d_r + t)), plus exact single scattering")
    valid_when = "multiple scattering by diffusion (reduced albedo near 1); single scattering exact"
    singular_near_field = True

    def radial(self, r_mm, m):
        k = _better_dipole_constants(m)
        r = np.asarray(r_mm, float)[:, None, None]
        st = k["sigma_t"][None, None, :]
        u, w = _cdf_nodes()
        t = -np.log1p(-u)[None, :, None] / st
        kk = {n: np.asarray(v)[None, None, :] if np.ndim(v) else v for n, v in k.items()}
        e = _point_source(r, t, kk)
        d_r = np.sqrt(r * r + t * t)
        kappa = -np.expm1(-2.0 * st * (d_r + t))
        ms = (w[None, :, None] * kappa * e).sum(axis=1) * (k["albedo"] ** 2)[None, :]
        return ms + single_scattering(r_mm, m)

    def outside_validity(self, m):
        return _albedo_note(m, 0.3, "the multiple-scattering part is diffusion")
