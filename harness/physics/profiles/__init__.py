"""Diffusion profiles as one concept (harness/physics/profiles/base.py): a ladder from the classical dipole
to the exact half-space, each with its total, its source and where it holds.

    dipole         Jensen et al. 2001, the TSM paper's Rd (the default everywhere)
    better_dipole  d'Eon 2012
    pbd            photon beam diffusion, Habel et al. 2013 (multiple + exact single scattering)
    cb15           Christensen & Burley 2015, searchlight fit
    exact          the half-space by Monte Carlo, normalised to adding-doubling's normal view
"""
from __future__ import annotations

import numpy as np

from harness.physics import optics
from harness.physics.profiles.base import Medium, Profile, radii_mm
from harness.physics.profiles.diffusion import BetterDipole, Dipole, PhotonBeamDiffusion
from harness.physics.profiles.empirical import ChristensenBurley
from harness.physics.profiles.exact import Exact

PROFILES: dict[str, Profile] = {p.name: p for p in (Dipole(), BetterDipole(), PhotonBeamDiffusion(),
                                                     ChristensenBurley(), Exact())}
NAMES = tuple(PROFILES)
DEFAULT = "dipole"


def get(name: str) -> Profile:
    if name not in PROFILES:
        raise KeyError(f"unknown profile {name!r}; the profiles are {', '.join(NAMES)}")
    return PROFILES[name]


def describe(name: str, m: Medium, r_mm: np.ndarray | None = None) -> dict:
    """One profile's record for `tsmh profiles --json`: radii (mm), R(r) per channel, the total
    per channel, its local part, source, validity and the notes where the medium is outside it."""
    p = get(name)
    r = radii_mm(m) if r_mm is None else np.asarray(r_mm, float)
    R = p.radial(r, m)
    out = {"name": p.name, "title": p.title, "source": p.source, "valid_when": p.valid_when,
           "radii_mm": r.tolist(), "R_per_mm2": {c: R[:, i].tolist() for i, c in enumerate("RGB")},
           "total": p.total(m).tolist(), "total_is_closed_form": p.total_is_closed_form,
           "local": p.local(m).tolist(), "outside_validity": p.outside_validity(m)}
    if hasattr(p, "describe"):
        out["details"] = p.describe(m)
    return out


__all__ = ["Medium", "Profile", "PROFILES", "NAMES", "DEFAULT", "get", "describe", "radii_mm", "radial_function",
           "radial_table", "parse_models", "document"]


TABLE_GRID = 1024


def radial_table(name: str, m: Medium, grid: int = TABLE_GRID) -> tuple[np.ndarray, np.ndarray]:
    """(r (grid,), log R (grid, 3)): one profile on `grid` log-spaced radii (uniform in log r)
    from 1e-6 mean free paths to five times the plotting grid's end; what `radial_function` and
    the integrator's Dr.Jit kernel interpolate (0 beyond the end, constant below the start)."""
    st = m.sigma_t_prime
    rr = np.geomspace(1e-6 / float(st.max()), float(radii_mm(m)[-1]) * 5.0, grid)
    return rr, np.log(np.maximum(get(name).radial(rr, m), 1e-300))


def radial_function(name: str, m: Medium, grid: int = TABLE_GRID):
    """R(r) of one profile as a fast callable, r in mm (any shape) -> (..., 3): the closed form
    for the dipole, else log-log interpolation of `radial_table`."""
    if name == "dipole":
        return lambda r: optics.rd_radial(np.asarray(r, float)[..., None], m.sigma_s_prime_per_mm,
                                          m.sigma_a_per_mm, m.eta)
    rr, logR = radial_table(name, m, grid)
    lr = np.log(rr)

    def f(r):
        r = np.asarray(r, float)
        x = np.log(np.clip(r, rr[0], None)).ravel()
        out = np.stack([np.interp(x, lr, logR[:, c]) for c in range(3)], -1)
        return np.where((r.ravel() > rr[-1])[:, None], 0.0, np.exp(out)).reshape(*r.shape, 3)

    return f


def parse_models(text: str | None) -> list[str]:
    """'a,b' -> ['a', 'b'] (every profile when empty); ValueError naming an unknown one."""
    names = [n.strip() for n in (text or "").split(",") if n.strip()] or list(NAMES)
    bad = [n for n in names if n not in PROFILES]
    if bad:
        raise ValueError(f"unknown profile(s) {', '.join(bad)}; the profiles are {', '.join(NAMES)}")
    return names


def document(m: Medium, names=NAMES) -> dict:
    """Every named profile of one medium on one radius grid (what `tsmh profiles --json` writes)."""
    r = radii_mm(m)
    return {"medium": {"name": m.name, "sigma_s_prime_per_mm": m.sigma_s_prime_per_mm.tolist(),
                       "sigma_a_per_mm": m.sigma_a_per_mm.tolist(), "eta": m.eta,
                       "albedo_prime": m.albedo_prime.tolist()},
            "definition": "R(r): reflectance per unit area (1/mm^2) at distance r from a normally incident beam "
                          "of unit power entering a flat half-space; total = 2 pi integral of R r dr (+ local, "
                          "a delta at r = 0)",
            "profiles": [describe(n, m, r) for n in names]}
