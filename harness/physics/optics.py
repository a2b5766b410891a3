"""Diffusion-theory optics in the forms the renderers use (the formulas are written out below, each
with its source: Jensen et al. 2001, the TSM paper, Schlick).

All functions are vectorised over numpy arrays and broadcast; lengths in mm, coefficients in
1/mm. They are finite at the extremes of the material range: sigma_a = 0 (Spectralon), eta = 1
(index matched: F_dr = 0, A = 1), very large or small sigma_s', r = 0 and grazing angles.
"""
from __future__ import annotations

import functools

import numpy as np

FOUR_PI = 4.0 * np.pi


def sigma_t_prime(sigma_s_prime, sigma_a):
    """Reduced extinction sigma_t' = sigma_s' + sigma_a, 1/mm."""
    return np.asarray(sigma_s_prime, float) + np.asarray(sigma_a, float)


def albedo_prime(sigma_s_prime, sigma_a):
    """Reduced albedo sigma_s'/sigma_t', in [0, 1]."""
    ss = np.asarray(sigma_s_prime, float)
    return ss / sigma_t_prime(ss, sigma_a)


def sigma_tr(sigma_s_prime, sigma_a):
    """Effective transport coefficient sqrt(3 sigma_a sigma_t'), 1/mm (0 when sigma_a = 0)."""
    sa = np.asarray(sigma_a, float)
    return np.sqrt(3.0 * sa * sigma_t_prime(sigma_s_prime, sa))


def mean_free_path_mm(sigma_s_prime, sigma_a):
    """Reduced mean free path 1/sigma_t', mm."""
    return 1.0 / sigma_t_prime(sigma_s_prime, sigma_a)


def F_dr(eta):
    """Diffuse Fresnel reflectance (Egan-Hilgeman fit as used by Jensen 2001).

    The polynomial fit gives 0.0016 at eta = 1, not 0; eta = 1 is special-cased to the exact
    value 0 (no interface), so that A(1) = 1 exactly.
    """
    eta = np.asarray(eta, float)
    fit = -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta
    return np.where(eta == 1.0, 0.0, fit)


def A_of_eta(eta):
    """Internal-reflection parameter A = (1 + F_dr)/(1 - F_dr); 1 at eta = 1."""
    f = F_dr(eta)
    return (1.0 + f) / (1.0 - f)


def z_r_mm(sigma_s_prime, sigma_a):
    """Depth of the real source below the surface, 1/sigma_t', mm."""
    return mean_free_path_mm(sigma_s_prime, sigma_a)


def z_v_mm(sigma_s_prime, sigma_a, eta):
    """Height of the virtual source above the surface, z_r (1 + 4A/3), mm."""
    return z_r_mm(sigma_s_prime, sigma_a) * (1.0 + 4.0 * A_of_eta(eta) / 3.0)


def _dipole_terms(d_r, d_v, z_r, z_v, s_tr, albedo):
    d_r = np.asarray(d_r, float)
    d_v = np.asarray(d_v, float)
    real = z_r * (s_tr * d_r + 1.0) * np.exp(-s_tr * d_r) / d_r**3
    virt = z_v * (s_tr * d_v + 1.0) * np.exp(-s_tr * d_v) / d_v**3
    return albedo / FOUR_PI * (real + virt)


def rd_radial(r_mm, sigma_s_prime, sigma_a, eta):
    """Dipole diffuse reflectance Rd(r) of a half-space, 1/mm^2.

    r_mm: distance between entry and exit points. Coefficients broadcast against r_mm
    (pass shape (3,) coefficients and r of shape (..., 1) for RGB). Finite at r = 0.
    """
    r = np.asarray(r_mm, float)
    zr = z_r_mm(sigma_s_prime, sigma_a)
    zv = z_v_mm(sigma_s_prime, sigma_a, eta)
    d_r = np.sqrt(r * r + zr * zr)
    d_v = np.sqrt(r * r + zv * zv)
    return _dipole_terms(d_r, d_v, zr, zv, sigma_tr(sigma_s_prime, sigma_a),
                         albedo_prime(sigma_s_prime, sigma_a))


def rd_oriented(x_in, n_in, x_out, sigma_s_prime, sigma_a, eta):
    """The TSM paper's Rd(x_in, x_out): sources placed along the normal N at x_in.

    x_in, n_in, x_out: arrays (..., 3) in mm (n_in unit length, pointing out of the object).
    Returns (..., C) where C is the broadcast colour dimension of the coefficients.
    d_r = |x_out - (x_in - z_r N)|, d_v = |x_out - (x_in + z_v N)|.
    """
    x_in = np.asarray(x_in, float)[..., None, :]
    n_in = np.asarray(n_in, float)[..., None, :]
    x_out = np.asarray(x_out, float)[..., None, :]
    zr = np.asarray(z_r_mm(sigma_s_prime, sigma_a))[..., None]
    zv = np.asarray(z_v_mm(sigma_s_prime, sigma_a, eta))[..., None]
    # Where x_out lies below x_in's tangent plane (curved or concave geometry, or quantised
    # normals) d_r could fall below z_r and Rd would grow without bound; distances are clamped
    # to their r = 0 values (d_r >= z_r, d_v >= z_v), the same in every renderer.
    d_r = np.maximum(np.linalg.norm(x_out - (x_in - zr * n_in), axis=-1), zr[..., 0])
    d_v = np.maximum(np.linalg.norm(x_out - (x_in + zv * n_in), axis=-1), zv[..., 0])
    return _dipole_terms(d_r, d_v, zr[..., 0], zv[..., 0], sigma_tr(sigma_s_prime, sigma_a),
                         albedo_prime(sigma_s_prime, sigma_a))


def rd_total(albedo, A):
    """Total diffuse reflectance of a half-space (Jensen 2001, eq. for R_d integrated)."""
    a = np.clip(np.asarray(albedo, float), 0.0, 1.0)  # albedo is in [0,1] by construction
    s = np.sqrt(3.0 * (1.0 - a))
    return 0.5 * a * (1.0 + np.exp(-(4.0 / 3.0) * np.asarray(A, float) * s)) * np.exp(-s)


def schlick_F0(eta):
    eta = np.asarray(eta, float)
    return ((eta - 1.0) / (eta + 1.0)) ** 2


def schlick_reflectance(eta, cos_theta):
    """Schlick's approximation F = F0 + (1-F0)(1-cos)^5; cos is clipped to [0, 1]."""
    c = np.clip(np.abs(np.asarray(cos_theta, float)), 0.0, 1.0)
    f0 = schlick_F0(eta)
    return f0 + (1.0 - f0) * (1.0 - c) ** 5


def schlick_transmittance(eta, cos_theta):
    """Ft = 1 - F (Schlick); exactly 1 for eta = 1 at every angle."""
    eta = np.asarray(eta, float)
    return np.where(eta == 1.0, 1.0, 1.0 - schlick_reflectance(eta, cos_theta))


def fresnel_dielectric(eta, cos_theta_i):
    """Exact unpolarised Fresnel reflectance for light arriving from outside (n=1) onto a
    medium of relative index eta >= 1; cos_theta_i in [0, 1]. 0 at eta = 1, 1 at grazing."""
    eta = np.asarray(eta, float)
    ci = np.clip(np.abs(np.asarray(cos_theta_i, float)), 0.0, 1.0)
    si2 = 1.0 - ci * ci
    st2 = si2 / (eta * eta)
    ct = np.sqrt(np.maximum(0.0, 1.0 - st2))
    with np.errstate(invalid="ignore", divide="ignore"):
        rs = (ci - eta * ct) / (ci + eta * ct)
        rp = (eta * ci - ct) / (eta * ci + ct)
    r = 0.5 * (rs * rs + rp * rp)
    r = np.where((ci == 0.0), 1.0, r)
    return np.where(eta == 1.0, 0.0, r)


def ggx_reflection(n, wi, wo, alpha: float, eta):
    """Radiance per unit irradiance (normal to the beam) of a GGX-rough dielectric's surface
    reflection, F D G1(wi) G1(wo) / (4 |n.wo|), with Schlick F at the half vector: the lobe the
    TSM's compose.glsl adds for a rough boundary, in the same form. n, wi (towards the light),
    wo (towards the camera): (..., 3) unit vectors. 0 where the light is behind the surface."""
    n, wi, wo = (np.asarray(a, float) for a in (n, wi, wo))
    ci = np.sum(n * wi, axis=-1)
    co = np.abs(np.sum(n * wo, axis=-1))
    h = wi + wo
    h = h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-12)
    a2 = alpha * alpha
    nh = np.maximum(np.sum(n * h, axis=-1), 0.0)
    dd = nh * nh * (a2 - 1.0) + 1.0
    D = a2 / (np.pi * dd * dd)
    cip = np.maximum(ci, 0.0)
    gi = 2.0 * cip / np.maximum(cip + np.sqrt(a2 + (1.0 - a2) * cip * cip), 1e-12)
    go = 2.0 * co / np.maximum(co + np.sqrt(a2 + (1.0 - a2) * co * co), 1e-12)
    F = schlick_reflectance(eta, np.maximum(np.sum(wi * h, axis=-1), 0.0))
    return np.where((ci > 0) & (co > 0), F * D * gi * go / np.maximum(4.0 * co, 1e-12), 0.0)


def fresnel_internal(eta, cos_inside):
    """Exact unpolarised Fresnel reflectance for light inside a medium of relative index eta >= 1
    meeting the boundary to air at internal cosine `cos_inside`: 1 beyond the critical angle
    (total internal reflection), 0 everywhere at eta = 1."""
    eta = np.asarray(eta, float)
    ci = np.clip(np.abs(np.asarray(cos_inside, float)), 0.0, 1.0)
    st2 = eta * eta * (1.0 - ci * ci)
    ct = np.sqrt(np.maximum(0.0, 1.0 - st2))
    with np.errstate(invalid="ignore", divide="ignore"):
        rs = (eta * ci - ct) / (eta * ci + ct)
        rp = (ci - eta * ct) / (ci + eta * ct)
    r = np.where(st2 >= 1.0, 1.0, 0.5 * (rs * rs + rp * rp))
    return np.where(eta == 1.0, 0.0, r)


@functools.lru_cache(maxsize=256)
def fresnel_moment(eta: float, n: int, nodes: int = 512) -> float:
    """C_n = integral over mu in [0, 1] of F_internal(eta, mu) mu^n (d'Eon 2012's moments; 2 C_1
    is the internal diffuse reflectance). Integrated numerically on the exact Fresnel term,
    split at the critical cosine where it has a kink; 0 at eta = 1."""
    if eta == 1.0:
        return 0.0
    mu_c = float(np.sqrt(max(0.0, 1.0 - 1.0 / (eta * eta))))
    x, w = np.polynomial.legendre.leggauss(nodes // 2)
    out = (mu_c ** (n + 1)) / (n + 1)            # F = 1 below the critical cosine
    mu = 0.5 * (x + 1.0) * (1.0 - mu_c) + mu_c
    out += float(np.sum(0.5 * (1.0 - mu_c) * w * fresnel_internal(eta, mu) * mu ** n))
    return out
