"""The measured materials of Jensen et al. 2001 (Figure 5), coefficients in 1/mm, RGB.

The table ships inside the package (`harness/physics/data/jensen2001_materials.csv`), copied from the
project's shared data, so that a clone needs nothing outside itself.
"""
from __future__ import annotations

import csv
import functools
from dataclasses import dataclass
from importlib import resources

import numpy as np

from harness.physics import optics


@dataclass(frozen=True)
class Material:
    """A homogeneous, isotropic (reduced) scattering medium.

    sigma_s_prime_per_mm, sigma_a_per_mm: shape (3,) float64, R, G, B, in 1/mm.
    eta: relative index of refraction of the material (used only where the boundary is a
    dielectric; an index-matched boundary has eta = 1 on both sides of the comparison).
    """

    name: str
    sigma_s_prime_per_mm: tuple[float, float, float]
    sigma_a_per_mm: tuple[float, float, float]
    eta: float

    def scaled(self, density: float) -> "Material":
        """The same medium with both coefficients multiplied by `density` (paper Figs. 8, 9)."""
        if density == 1.0:
            return self
        return Material(
            f"{self.name}x{density:g}",
            tuple(float(v) * density for v in self.sigma_s_prime_per_mm),
            tuple(float(v) * density for v in self.sigma_a_per_mm),
            self.eta,
        )

    def derived(self, eta: float | None = None) -> dict:
        """Derived optical quantities (each colour quantity a list of three floats)."""
        e = self.eta if eta is None else eta
        ss = np.asarray(self.sigma_s_prime_per_mm, float)
        sa = np.asarray(self.sigma_a_per_mm, float)
        alb = optics.albedo_prime(ss, sa)
        return {
            "name": self.name,
            "sigma_s_prime_per_mm": ss.tolist(),
            "sigma_a_per_mm": sa.tolist(),
            "eta": float(e),
            "albedo_prime": alb.tolist(),
            "sigma_tr_per_mm": optics.sigma_tr(ss, sa).tolist(),
            "mfp_mm": optics.mean_free_path_mm(ss, sa).tolist(),
            "rd_total": optics.rd_total(alb, optics.A_of_eta(e)).tolist(),
        }


@functools.cache
def jensen2001() -> dict[str, Material]:
    """All twelve measured materials, keyed by name, in table order."""
    text = resources.files("harness.physics").joinpath("data/jensen2001_materials.csv").read_text()
    rows = [line for line in text.splitlines() if line and not line.startswith("#")]
    out: dict[str, Material] = {}
    for row in csv.DictReader(rows):
        out[row["name"]] = Material(
            row["name"],
            tuple(float(row[f"sigma_s_prime_{c}"]) for c in "rgb"),
            tuple(float(row[f"sigma_a_{c}"]) for c in "rgb"),
            float(row["eta"]),
        )
    return out


def check_name(name: str) -> str:
    """`name` if it is a Jensen preset, else ValueError listing the valid names (for validators)."""
    try:
        preset(name)
    except KeyError as e:
        raise ValueError(str(e.args[0])) from None
    return name


def preset(name: str) -> Material:
    """Look up a material by name, case-insensitively; KeyError lists the valid names."""
    table = jensen2001()
    for key, mat in table.items():
        if key.lower() == name.lower():
            return mat
    raise KeyError(f"unknown material {name!r}; known: {', '.join(table)}")
