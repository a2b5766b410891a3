"""Adding-doubling oracle (Prahl's method, `iadpython`) for a flat slab under parallel light.

The exact radiative-transfer answer for a plane-parallel, isotropically scattering slab with a
smooth dielectric boundary (eta) on both faces: the closed form the refracted-NEE reference and
the dipole are checked against. `iadpython` 0.5.3 computes only normal incidence reliably, so an
oblique light with a normal view is obtained by reciprocity:

    L/E (light at theta, view along the normal) = cos(theta) BRDF(theta) = cos(theta) BRDF(0 -> theta)

Caveats measured with 0.5.3: its quadrature weights break at quad_pts >= 64 (eta 1.3) and >= 32
(eta = 1), so quad_pts <= 40 for eta > 1 and <= 16 for eta = 1; the matrix column of normal
incidence also holds the specular reflection in its last row, which is excluded here.
"""
from __future__ import annotations

import math

import numpy as np

from harness.physics import materials, optics


def _quad_pts(eta: float) -> int:
    return 16 if eta == 1.0 else 32


def slab(albedo: float, optical_thickness: float, eta: float):
    """iadpython Sample for an isotropic slab with air above and below (b = inf: half-space)."""
    import iadpython

    if not (0.0 <= albedo <= 1.0):
        raise ValueError(f"albedo {albedo} outside [0, 1]")
    return iadpython.Sample(a=float(albedo), b=float(optical_thickness), g=0.0, n=float(eta),
                            n_above=1.0, n_below=1.0, quad_pts=_quad_pts(eta))


def reflectance_total(albedo: float, eta: float, optical_thickness: float = math.inf) -> dict:
    """Total reflectance for normal collimated light: `total` (UR1, the specular part included),
    `specular` ((eta-1)/(eta+1))^2 and `diffuse` = total - specular."""
    s = slab(albedo, optical_thickness, eta)
    ur1 = float(s.rt()[0])
    spec = ((eta - 1.0) / (eta + 1.0)) ** 2
    return {"total": ur1, "specular": spec, "diffuse": ur1 - spec}


def pi_brdf(albedo: float, eta: float, exit_cos: np.ndarray, optical_thickness: float = math.inf) -> np.ndarray:
    """pi x BRDF (light along the normal, exit at external cosines `exit_cos`), from the
    quadrature nodes by a cubic spline in the external exit cosine."""
    s = slab(albedo, optical_thickness, eta)
    R = s.rt_matrices()[0]
    nu = np.asarray(s.nu, float)
    col = R[:-1, -1] / eta ** 2          # drop the last row: the specular spike at nu = 1
    arg = 1.0 - eta ** 2 * (1.0 - nu[:-1] ** 2)
    ok = arg > 0.0                       # internal directions that can leave (no TIR)
    mu_e = np.sqrt(arg[ok])
    vals = col[ok]
    # a smooth function of the exit cosine: a cubic spline through the nodes (its last piece
    # extrapolates the short way from the last node, mu_e ~ 0.99, to the normal)
    from scipy.interpolate import CubicSpline

    order = np.argsort(mu_e)
    return CubicSpline(mu_e[order], vals[order], extrapolate=True)(np.asarray(exit_cos, float))


def radiance_normal_view(albedo: float, eta: float, light_theta_deg: float,
                         optical_thickness: float = math.inf) -> float:
    """L/E seen along the normal of a slab lit by a parallel light at `light_theta_deg`
    (E the irradiance normal to the beam); by reciprocity from the normal-incidence BRDF."""
    c = math.cos(math.radians(light_theta_deg))
    return float(c * pi_brdf(albedo, eta, np.array([c]), optical_thickness)[0] / math.pi)


def single_scattering(albedo, eta: float, light_theta_deg: float, view_theta_deg: float,
                      optical_thickness: float = math.inf):
    """Single scattering from a homogeneous slab behind a smooth boundary under a parallel light
    (Hanrahan and Krueger 1993; the single-scattering term of Jensen et al. 2001), isotropic
    phase function: L1 / E = albedo / (4 pi) cos(theta_i) T(theta_i) T(theta_o) (1 - exp(-tau
    (1/c_i + 1/c_o))) / (eta^2 (c_i + c_o)), with c_i, c_o the cosines of the refracted light and
    view directions, T the unpolarised Fresnel transmittances, E the irradiance normal to the
    beam, tau the optical thickness (inf: a half-space). albedo: a number or an array (per
    channel). Derivation: the refracted beam's irradiance normal to itself is E cos T_i / c_i;
    along the refracted view ray, depth z at path length z / c_o, it scatters sigma_s / (4 pi) of
    it, attenuated by exp(-sigma_t z (1/c_i + 1/c_o)); radiance leaves x T_o / eta^2."""
    ci_out, co_out = (math.cos(math.radians(t)) for t in (light_theta_deg, view_theta_deg))
    c_i, c_o = (math.sqrt(max(0.0, 1.0 - (1.0 - c * c) / (eta * eta))) for c in (ci_out, co_out))
    t_i, t_o = (1.0 - float(optics.fresnel_dielectric(eta, c)) for c in (ci_out, co_out))
    depth = 1.0 if math.isinf(optical_thickness) else -math.expm1(-optical_thickness * (1.0 / c_i + 1.0 / c_o))
    return np.asarray(albedo, float) / (4.0 * math.pi) * ci_out * t_i * t_o * depth / (eta * eta * (c_i + c_o))


def slab_closed_forms(material_names, regimes=("index_matched", "smooth_dielectric")) -> list[dict]:
    """The slab's exact centre value beside the dipole's, per material and boundary regime: a
    half-space lit and viewed along its normal, L/E per RGB channel. Exact: adding-doubling.
    Dipole: Ft(in) Ft(out) Rd_total(albedo', A) / pi with Schlick Ft (what the TSM and the dipole
    reference compute there). Their ratio is the dipole model's own error at the slab (every
    profile's, at several angles: harness/physics/profiles/slab_table.py)."""
    rows = []
    for name in material_names:
        m = materials.preset(name)
        ss, sa = np.asarray(m.sigma_s_prime_per_mm), np.asarray(m.sigma_a_per_mm)
        alb = ss / (ss + sa)
        for regime in regimes:
            eta = 1.0 if regime == "index_matched" else float(m.eta)
            exact = np.array([radiance_normal_view(float(a), eta, 0.0) for a in alb])
            ft = float(optics.schlick_transmittance(eta, 1.0))
            dip = ft * ft * optics.rd_total(alb, optics.A_of_eta(eta)) / math.pi
            rows.append({"material": m.name, "regime": regime, "eta": eta, "exact_L_over_E": exact.tolist(),
                         "dipole_L_over_E": dip.tolist(), "dipole_over_exact": (dip / exact).tolist()})
    return rows
