"""Half-space slab scenes with closed-form answers, shared by the tests and the fidelity bench.

- `oracle_slab`: a smooth-dielectric slab wide enough to be laterally infinite (8 diffusion
  lengths each way), 20 mean free paths thick, viewed along its normal at its centre; the exact
  answer is adding-doubling at its optical thickness (harness.physics.oracle).
- `single_scattering_slab`: a smooth-dielectric slab 20 mean free paths thick lit at one angle and
  seen at another; its single scattering is Hanrahan-Krueger's closed form
  (harness.physics.oracle.single_scattering).
- `half_space_slab`: an index-matched slab 6 diffusion lengths thick and 3x as wide for a Jensen
  material; at its centre B = cos(theta) I Rd_total(albedo') per channel (the dipole's closed
  form), which the TSM must reproduce.
"""
from __future__ import annotations

import math

import numpy as np

from harness.physics import materials, optics
from harness.scene import spec


def oracle_slab(albedo: float, eta: float, theta_deg: float, res: int = 12, sigma_t: float = 1.0):
    """(scene, optical thickness) of the adding-doubling check."""
    s_tr = math.sqrt(3.0 * (1.0 - albedo)) * sigma_t
    W = max(60.0, 2.0 * 8.0 / max(s_tr, 1e-6) + 20.0)
    H = 20.0 / sigma_t
    th = math.radians(theta_deg)
    return spec.parse({
        "object": {"primitive": "box", "size_mm": [W, H, W]},
        "material": {"sigma_s_prime_per_mm": [albedo * sigma_t] * 3,
                     "sigma_a_per_mm": [(1 - albedo) * sigma_t] * 3, "eta": eta},
        "boundary": {"kind": "smooth_dielectric"},
        "light": {"direction": [math.sin(th), -math.cos(th), 0.0]},
        "camera": {"origin_mm": [0.0, H, 0.001], "target_mm": [0.0, H / 2, 0.0], "up": [0.0, 0.0, -1.0],
                   "fov_deg": 2.0, "resolution": [res, res]}}), H * sigma_t


def single_scattering_slab(albedo: float, eta: float, light_deg: float, view_deg: float, res: int = 6,
                           sigma_t: float = 1.0):
    """A slab 20 mean free paths thick and 60 mm wide, lit at light_deg and seen at view_deg from
    its normal (in perpendicular planes: the isotropic phase function has no azimuth), 0.5 degrees
    of field at the top face's centre."""
    H, W, D = 20.0 / sigma_t, 60.0, 40.0
    th, tv = math.radians(light_deg), math.radians(view_deg)
    return spec.parse({
        "object": {"primitive": "box", "size_mm": [W, H, W]},
        "material": {"sigma_s_prime_per_mm": [albedo * sigma_t] * 3, "sigma_a_per_mm": [(1 - albedo) * sigma_t] * 3,
                     "eta": eta},
        "boundary": {"kind": "smooth_dielectric"},
        "light": {"direction": [math.sin(th), -math.cos(th), 0.0]},
        "camera": {"origin_mm": [0.0, H / 2 + D * math.cos(tv), D * math.sin(tv)], "target_mm": [0.0, H / 2, 0.0],
                   "up": [1.0, 0.0, 0.0], "fov_deg": 0.5, "resolution": [res, res]}})


def half_space_slab(material: str, deg: float, res: int = 8, tsm_resolution: int = 512):
    """(scene, expected B per channel, TSM texel / smallest mean free path)."""
    m = materials.preset(material)
    ss, sa = np.array(m.sigma_s_prime_per_mm), np.array(m.sigma_a_per_mm)
    L = max(20.0, 6.0 / float(optics.sigma_tr(ss, sa).min()))
    W = max(60.0, 3.0 * L)
    t = math.radians(deg)
    sc = spec.parse({"object": {"primitive": "box", "size_mm": [W, L, W]},
                     "material": {"sigma_s_prime_per_mm": list(ss), "sigma_a_per_mm": list(sa), "eta": 1.0},
                     "light": {"direction": [math.sin(t), -math.cos(t), 0.0]},
                     "camera": {"origin_mm": [0, 1.5 * L, 0.001], "target_mm": [0, L / 2, 0], "up": [0, 0, -1],
                                "fov_deg": 2.0, "resolution": [res, res]}})
    expected = math.cos(t) * optics.rd_total(optics.albedo_prime(ss, sa), 1.0)
    extent = W * math.cos(t) + L * math.sin(t)
    return sc, expected, extent / tsm_resolution * float((ss + sa).max())


def centre_B_rgb(img: np.ndarray) -> np.ndarray:
    """B = pi L at the 2 x 2 centre pixels (eta = 1: Ft(out) = 1), per channel."""
    H, W = img.shape[:2]
    return math.pi * img[H // 2 - 1:H // 2 + 1, W // 2 - 1:W // 2 + 1].reshape(-1, 3).mean(0)
