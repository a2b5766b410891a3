"""The slab closed-form table, one row per profile: a half-space viewed along its normal, lit at
SLAB_ANGLES_DEG, each profile's value against adding-doubling (harness/physics/oracle.py).

A profile P gives Ft(theta) cos(theta) Ft(0) total_P / pi there with Schlick Ft (what the
integrator with P, and for the dipole the TSM, compute on a laterally uniform slab); the ratio is
the profile's own error on the plane. The rows extend `oracle.slab_closed_forms` (the dipole at
normal incidence) with `profiles`: [{profile, angles_deg, ratio_by_angle: per angle, per channel}].
"""
from __future__ import annotations

import math

import numpy as np

from harness.physics import materials, optics, oracle
from harness.physics.profiles import NAMES, Medium, get

SLAB_ANGLES_DEG = (0.0, 30.0, 60.0)


def slab_closed_forms(material_names, regimes=("index_matched", "smooth_dielectric"), profile_names=None) -> list[dict]:
    rows = oracle.slab_closed_forms(material_names, regimes)
    for row in rows:
        m = materials.preset(row["material"])
        eta = row["eta"]
        ss, sa = np.asarray(m.sigma_s_prime_per_mm, float), np.asarray(m.sigma_a_per_mm, float)
        alb = ss / (ss + sa)
        med = Medium(ss, sa, eta, m.name)
        ft0 = float(optics.schlick_transmittance(eta, 1.0))
        exact = {t: np.array([oracle.radiance_normal_view(float(a), eta, t) for a in alb]) for t in SLAB_ANGLES_DEG}
        row["profiles"] = []
        for p in profile_names or NAMES:
            tot = get(p).total(med)
            ratios = []
            for t, ex in exact.items():
                c = math.cos(math.radians(t))
                ratios.append((float(optics.schlick_transmittance(eta, c)) * c * ft0 * tot / math.pi / ex).tolist())
            row["profiles"].append({"profile": p, "ratio_by_angle": ratios, "angles_deg": list(SLAB_ANGLES_DEG)})
    return rows
