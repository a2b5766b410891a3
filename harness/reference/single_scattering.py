"""Single scattering under the TSM's own model, integrated exactly: the term that `paper_single`
adds in its shader (tsm_gl/shaders/single.glsl), without the TSM's discretisation.

Jensen et al. 2001's single-scattering term along the refracted view ray, isotropic phase
function: at a point q on the view ray inside, the light comes from the first lit surface point
x_in above q along the light (the TSM's depth: through anything, as its straight-path
assumption), its path inside taken as s' = s cos_i / cos_t (s = |q - x_in|; exact for a flat
surface), with the refracted beam's irradiance E_in = Ft(eta, w_in) cos_i I / cos_t. Per pixel
centre on the object (primary rays, like the rasteriser):

    L1 = Ft(eta, w_out) / eta^2 * sigma_s / (4 pi) * integral E_in(q(t)) exp(-sigma_t (s'(t) + t)) dt,

t by an exponential midpoint rule of NODES nodes in each channel's own optical depth (-0.1% on a
flat slab against the closed form, harness.physics.oracle.single_scattering with Schlick
transmittances). Deterministic: no noise. Schlick Fresnel as the TSM.
"""
from __future__ import annotations

import numpy as np

from harness.physics import optics
from harness.scene.camera import camera_hits
from harness.scene.case import scene_geometry

NODES = 16


def _refract_in(d, n, eta: float):
    """Refract camera directions d (unit, towards the surface) into the medium through outward
    normals n, relative index eta: (directions inside, cos of the exit angle |n.d|)."""
    cos_o = np.abs(np.einsum("ij,ij->i", n, d))
    nn = np.where((np.einsum("ij,ij->i", n, d) > 0)[:, None], -n, n)   # against d
    inv = 1.0 / eta
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - inv * inv * (1.0 - cos_o ** 2)))
    wt = inv * d + (inv * cos_o - cos_t)[:, None] * nn
    return wt / np.maximum(np.linalg.norm(wt, axis=1, keepdims=True), 1e-300), cos_o


def _lit_entry(geom, q, light, eps):
    """For points q (K, 3): the first surface point along the light above them (a ray from
    beyond the object towards q), its distance s to q and the cosine of incidence there;
    s = nan where no surface lies above q on the light's side of it."""
    mesh = geom.mesh
    far = 2.0 * float(mesh.scale) + 1.0
    o = q - light * far
    loc, ridx, tri = mesh.ray.intersects_location(o, np.broadcast_to(light, q.shape), multiple_hits=False)
    s = np.full(len(q), np.nan)
    cos_i = np.zeros(len(q))
    t = np.einsum("ij,j->i", loc - o[ridx], light)
    above = t < far - eps                       # the hit lies between the light and q
    idx = ridx[above]
    s[idx] = far - t[above]
    cos_i[idx] = np.maximum(-(mesh.face_normals[tri[above]] @ light), 0.0)
    return s, cos_i


def render(scene, geom=None) -> np.ndarray:
    """The single-scattering image (H, W, 3) float32 (radiance; 0 off the object)."""
    geom = geom or scene_geometry(scene)
    mask, x_out, n_out, dirs = camera_hits(scene, geom)
    out = np.zeros((*mask.shape, 3), np.float32)
    if not mask.any():
        return out
    eta = float(scene.eta_effective)
    m = scene.medium
    ss, st = np.asarray(m.sigma_s_prime_per_mm, float), np.asarray(m.sigma_s_prime_per_mm, float) + np.asarray(
        m.sigma_a_per_mm, float)
    light = np.asarray(scene.light.direction, float)
    light = light / np.linalg.norm(light)
    irr = np.asarray(scene.light.irradiance, float)
    wt, cos_o = _refract_in(dirs, n_out, eta)
    eps = 1e-6 * float(geom.mesh.scale)
    L = np.zeros((len(x_out), 3))
    for c in range(3):
        if st[c] <= 0 or ss[c] <= 0:
            continue
        acc = np.zeros(len(x_out))
        for k in range(NODES):
            t = -np.log(1.0 - (k + 0.5) / NODES) / st[c]
            s, cos_i = _lit_entry(geom, x_out + wt * t, light, eps)
            ok = np.isfinite(s) & (cos_i > 0)
            cos_t = np.sqrt(np.maximum(1.0 - (1.0 - cos_i ** 2) / eta ** 2, 1e-12))
            e_in = optics.schlick_transmittance(eta, cos_i) * cos_i * irr[c] / cos_t
            acc += np.where(ok, e_in * np.exp(-st[c] * np.where(ok, s, 0.0) * cos_i / cos_t), 0.0)
        L[:, c] = ss[c] / (4.0 * np.pi) * acc / (st[c] * NODES)
    L *= (optics.schlick_transmittance(eta, cos_o) / eta ** 2)[:, None]
    out[mask] = L.astype(np.float32)
    return out
