"""The Lambertian yardstick (`lambert`, a built-in method): the object as a diffuse surface with
the medium's total diffuse reflectance, no transport below the surface at all,

    L(x, w_o) = E cos(theta_i) Ft(theta_i) Rd_total Ft(theta_o) / pi     where x sees the light,

with Rd_total the half-space total diffuse reflectance of the reduced medium (Jensen et al.
2001, `optics.rd_total` at the boundary's eta: the integral of the dipole's R_d over the plane)
and Ft Schlick's transmittance in and out, as the TSM and the straight-path integral use them;
plus, on a rough boundary, the same surface lobe as theirs. On a flat half-space it equals the
dipole's straight-path integral exactly (uniform irradiance, R_d integrated), so what it misses
elsewhere is everything that makes subsurface scattering look like subsurface scattering: light
reaching shadowed and back-lit parts, the softened terminator, thin parts glowing. A real-time
method that does not beat it on a case is worse, there, than no subsurface model at all.
"""
from __future__ import annotations

import time

import numpy as np

from harness.physics import optics
from harness.reference.straight_path import surface_term
from harness.scene.camera import camera_hits

NAME = "lambert"
VERSION = 1


class LambertRenderer:
    """In-process, like a plugin: render(scene, geom) -> (rgb, coverage or None, sidecar)."""

    name = NAME

    def settings(self) -> dict:
        return {"yardstick": NAME, "version": VERSION}

    def render(self, scene, geom):
        t0 = time.perf_counter()
        mask, x, n, dirs = camera_hits(scene, geom)
        eta = scene.eta_effective
        med = scene.medium
        albedo = optics.albedo_prime(np.asarray(med.sigma_s_prime_per_mm, float), np.asarray(med.sigma_a_per_mm, float))
        rd = optics.rd_total(albedo, optics.A_of_eta(eta))                        # (3,)
        wl = -np.asarray(scene.light.direction, float)
        cos_i = np.einsum("ij,j->i", n, wl)
        eps = 1e-4 * float(geom.mesh.scale)
        lit = (cos_i > 0)
        if lit.any():
            lit[lit] = ~geom.mesh.ray.intersects_any(x[lit] + n[lit] * eps + wl * eps,
                                                      np.broadcast_to(wl, x[lit].shape))
        cos_o = np.abs(np.einsum("ij,ij->i", n, dirs))
        ft = optics.schlick_transmittance(eta, np.clip(cos_i, 0.0, 1.0)) * optics.schlick_transmittance(eta, cos_o)
        E = np.asarray(scene.light.irradiance, float)
        rgb_obj = (np.where(lit, np.clip(cos_i, 0.0, 1.0) * ft, 0.0)[:, None] * rd[None, :] * E[None, :] / np.pi)
        surface = surface_term(scene, geom, x, n, dirs)
        if surface is not None:
            rgb_obj = rgb_obj + surface
        H, W = mask.shape
        img = np.zeros((H * W, 3), np.float32)
        img[mask.ravel()] = rgb_obj.astype(np.float32)
        ms = (time.perf_counter() - t0) * 1e3
        sidecar = {"frame_ms": ms, "frame_ms_source": "CPU wall time of the shading (a yardstick, not a real-time "
                                                       "implementation)",
                   "device": "cpu", "rd_total": rd.tolist(), "eta": eta,
                   "model": "E cos_i Ft(cos_i) Rd_total Ft(cos_o) / pi where lit (Schlick Ft; Jensen 2001 Rd_total)"}
        return img.reshape(H, W, 3), None, sidecar


YARDSTICKS = {NAME: LambertRenderer()}
