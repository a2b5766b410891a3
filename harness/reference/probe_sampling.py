"""Importance sampling of entry points around each exit point, for the straight-path integrator.

For every exit point x_out the integral B(x_out) = integral over the lit surface of
E(x_in) R(x_in, x_out) dA is estimated with probe rays, as production renderers sample a
BSSRDF (Christensen & Burley 2015; pbrt-v3 section 15.4), but with all three axes per probe
(the normal at x_out and both tangents): on each axis a point on the plane through x_out
perpendicular to it, at a radius rho drawn from the profile's own radial distribution
(`RadialDensity`), and *every* intersection of the line through that point along the axis with
the mesh. Summing all intersections, each weighted by 1 / (sum over the three axes of
p(rho_a) |n_g . a|) (multi-sample MIS, balance heuristic), is an unbiased estimate of the
surface integral on any closed mesh: every surface point is reachable by at least one axis, and
no intersection is dropped. On a flat surface the normal axis alone samples R r dr almost
exactly, so a probe's weight hardly varies.
"""
from __future__ import annotations

import numpy as np

from harness.physics import optics
from harness.scene import camera

DEFENSIVE = 0.1          # share of the exponential mixture that keeps the density positive everywhere
NEAR_WEIGHT = 0.3        # within it, the near-field component's share
RAYS_PER_CALL = 1 << 18
BINS = 256


def tangent_frames(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents per unit normal (Duff et al. 2017's branchless basis)."""
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t1 = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], -1)
    t2 = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], -1)
    return t1, t2


class RadialDensity:
    """The area density on each probe plane: (1 - DEFENSIVE) x the profile's own radial
    distribution (the mean over channels of R_c(rho) / total_c, piecewise constant in area on
    log-spaced rings, the first ring a disk) + DEFENSIVE x an exponential mixture over channels,
    s^2 / 2 pi exp(-s rho) with s = sigma_t' and s = max(sigma_tr, 2 / object diameter), which is
    positive at every radius. Sampled exactly as `pdf` says."""

    def __init__(self, medium, radial, r_mm: np.ndarray, diameter_mm: float):
        ss, sa = np.asarray(medium.sigma_s_prime_per_mm, float), np.asarray(medium.sigma_a_per_mm, float)
        st = ss + sa
        far = np.maximum(optics.sigma_tr(ss, sa), 2.0 / diameter_mm)
        self.rates = np.concatenate([st, far])
        self.weights = np.concatenate([np.full(3, NEAR_WEIGHT / 3), np.full(3, (1.0 - NEAR_WEIGHT) / 3)])
        lo, hi = float(r_mm[0]), float(r_mm[-1])
        self.edges = np.concatenate([[0.0], np.geomspace(lo, hi, BINS)])
        area = np.pi * np.diff(self.edges ** 2)
        mid = np.concatenate([[0.5 * lo], np.sqrt(self.edges[1:-1] * self.edges[2:])])
        R = np.maximum(np.asarray(radial(mid), float), 0.0)                     # (BINS, 3)
        mass = R * area[:, None]
        mass = mass / np.maximum(mass.sum(0, keepdims=True), 1e-300)
        self.mass = mass.mean(1)
        self.mass /= self.mass.sum()
        self.density = self.mass / area
        self.log_lo, self.dlog = float(np.log(lo)), float(np.log(self.edges[2] / self.edges[1]))

    def tabled_pdf(self, rho):
        rho = np.asarray(rho, float)
        j = np.where(rho < self.edges[1], 0,
                     np.floor((np.log(np.maximum(rho, 1e-300)) - self.log_lo) / self.dlog).astype(np.int64) + 1)
        inside = rho < self.edges[-1]
        return np.where(inside, self.density[np.clip(j, 0, BINS - 1)], 0.0)

    def pdf(self, rho):
        rho = np.asarray(rho, float)
        expo = (self.weights * self.rates ** 2 / (2.0 * np.pi) * np.exp(-self.rates * rho[..., None])).sum(-1)
        return (1.0 - DEFENSIVE) * self.tabled_pdf(rho) + DEFENSIVE * expo

    def sample(self, n: int, rng) -> np.ndarray:
        out = np.empty(n)
        expo = rng.random(n) < DEFENSIVE
        k = rng.choice(len(self.rates), size=int(expo.sum()), p=self.weights / self.weights.sum())
        u = rng.random((int(expo.sum()), 2))
        out[expo] = -np.log(np.maximum(u[:, 0] * u[:, 1], 1e-300)) / self.rates[k]   # Gamma(2, 1/s)
        m = int((~expo).sum())
        j = rng.choice(BINS, size=m, p=self.mass)
        a0, a1 = self.edges[j] ** 2, self.edges[j + 1] ** 2
        out[~expo] = np.sqrt(a0 + rng.random(m) * (a1 - a0))                           # uniform in area
        return out

    def kernel_args(self):
        """What the Dr.Jit pair kernel needs to evaluate `pdf`."""
        return (self.density, self.log_lo, self.dlog, float(self.edges[1]), float(self.edges[-1]),
                list(map(float, self.rates)), list(map(float, self.weights)))


def probe_hits(geom, x_out, n_out, per_pixel: int, density: RadialDensity, rng):
    """Cast `per_pixel` probes per exit point, each three lines (the normal at x_out and both
    tangents, each at its own sampled radius) and return every intersection: (pixel index (H,),
    hit points (H, 3), face index (H,), pdf (H,) = sum over the three axes of p(rho_a) |n_g . a|,
    the density with which one probe puts a hit there)."""
    mesh = geom.shading_mesh
    M = len(x_out)
    centre = np.asarray(mesh.bounding_sphere.primitive.center, float)
    radius = float(mesh.bounding_sphere.primitive.radius) * 1.001 + 1e-6
    t1, t2 = tangent_frames(n_out)
    frames = np.stack([n_out, t1, t2], 1)                       # (M, 3 axes, 3)
    pix_all, loc_all, tri_all = [], [], []
    n_total = M * per_pixel * 3
    for start in range(0, n_total, RAYS_PER_CALL):
        idx = np.arange(start, min(n_total, start + RAYS_PER_CALL))
        pix = idx // (3 * per_pixel)
        axis_k = idx % 3
        axis = frames[pix, axis_k]
        u_ax = frames[pix, (axis_k + 1) % 3]
        v_ax = frames[pix, (axis_k + 2) % 3]
        rho = density.sample(len(idx), rng)
        phi = 2.0 * np.pi * rng.random(len(idx))
        p = x_out[pix] + rho[:, None] * (np.cos(phi)[:, None] * u_ax + np.sin(phi)[:, None] * v_ax)
        # start the line before it enters the bounding sphere, so every intersection lies ahead
        t0 = np.einsum("ij,ij->i", centre - p, axis) - radius
        origins = p + t0[:, None] * axis
        loc, ray, tri = mesh.ray.intersects_location(origins, axis, multiple_hits=True)
        pix_all.append(pix[ray])
        loc_all.append(loc)
        tri_all.append(tri)
    pix = np.concatenate(pix_all) if pix_all else np.zeros(0, int)
    loc = np.concatenate(loc_all) if loc_all else np.zeros((0, 3))
    tri = np.concatenate(tri_all) if tri_all else np.zeros(0, int)
    return pix, loc, tri, probe_pdf(loc - x_out[pix], mesh.face_normals[tri], frames[pix], density)


def probe_pdf(d, n_g, frames, density: RadialDensity) -> np.ndarray:
    """Density (per area) of one probe's hits at offset d = x_in - x_out with face normal n_g."""
    pdf = np.zeros(len(d))
    dd = np.einsum("ij,ij->i", d, d)
    for k in range(3):
        a = frames[:, k]
        along = np.einsum("ij,ij->i", d, a)
        rho_a = np.sqrt(np.maximum(dd - along ** 2, 0.0))
        pdf += density.pdf(rho_a) * np.abs(np.einsum("ij,ij->i", n_g, a))
    return pdf


def irradiance_at(scene, geom, pts, tri) -> tuple[np.ndarray, np.ndarray]:
    """(E (H, 3), shading normals (H, 3)) at surface points: Ft(eta, cos) cos I where the
    parallel light reaches them (shadow rays), else 0; the same E as the TSM's."""
    nrm = camera.interp_normals(geom, pts, tri)
    wl = -np.asarray(scene.light.direction, float)
    cos = nrm @ wl
    E = np.zeros((len(pts), 3))
    front = np.flatnonzero(cos > 0)
    if len(front):
        eps = 1e-4 * float(geom.mesh.scale)
        o = pts[front] + wl * eps + nrm[front] * eps
        blocked = geom.mesh.ray.intersects_any(o, np.broadcast_to(wl, o.shape))
        lit = front[~blocked]
        c = cos[lit]
        E[lit] = (optics.schlick_transmittance(scene.eta_effective, c) * c)[:, None] * \
            np.asarray(scene.light.irradiance, float)[None]
    return E, nrm


def segments_inside(geom, a, na, b, nb) -> np.ndarray:
    """(H,) bool: does the straight segment from a to b (each pulled just inside along its
    normal) stay inside the mesh?"""
    eps = 1e-4 * float(geom.mesh.scale)
    o, e = a - na * eps, b - nb * eps
    seg = e - o
    length = np.linalg.norm(seg, axis=1)
    d = seg / np.maximum(length, 1e-12)[:, None]
    out = np.ones(len(o), bool)
    if len(o) == 0:
        return out
    loc, ridx, _ = geom.shading_mesh.ray.intersects_location(o, d, multiple_hits=False)
    if len(ridx):
        t = np.einsum("ij,ij->i", loc - o[ridx], d[ridx])
        out[ridx[t < length[ridx] - eps]] = False
    return out


def object_diameter_mm(geom) -> float:
    return 2.0 * float(geom.shading_mesh.bounding_sphere.primitive.radius)

