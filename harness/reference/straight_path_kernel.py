"""The straight-path integrator's pair sum, as a Dr.Jit LLVM kernel: one lane per exit point, a
loop over the area-uniform entry samples.

Each pair adds E_i R(x_i, x_out) n_u p_u / ((n_u p_u)^2 + (n_p p_probe(x_i | x_out))^2): Veach's
multi-sample MIS with the power heuristic between the n_u area-uniform samples of density
p_u = 1/A and the n_p probes per pixel of harness/reference/probe_sampling.py, so that
the uniform samples carry what the probes reach badly (far, broad light on a small object) and
the probes what uniform samples reach badly (the near field on a large one). R is either the
normal-oriented dipole in closed form or a profile's log-log table on a uniform log-r grid.
"""
from __future__ import annotations

import drjit as dr
import numpy as np
from drjit.llvm import Array3f, Bool, Float, UInt32

from harness.reference.probe_sampling import DEFENSIVE


def _probe_pdf(v, ng, frame, dens):
    """p_probe(x_in | x_out) with v = x_in - x_out: probe_sampling.probe_pdf, term for term."""
    table, log_lo, dlog, r1, r_max, rates, weights = dens
    nb = dr.width(table)
    vv = dr.dot(v, v)
    total = Float(0.0)
    for k in range(3):
        a = frame[k]
        along = dr.dot(v, a)
        rho = dr.safe_sqrt(vv - along * along)
        j = dr.select(rho < r1, 0.0, dr.floor((dr.log(dr.maximum(rho, 1e-30)) - log_lo) / dlog) + 1.0)
        j = UInt32(dr.clip(j, 0.0, float(nb - 1)))
        tabled = dr.select(rho < r_max, dr.gather(Float, table, j), 0.0)
        expo = Float(0.0)
        for s, w in zip(rates, weights):
            expo += w * s * s / (2.0 * np.pi) * dr.exp(-s * rho)
        total += ((1.0 - DEFENSIVE) * tabled + DEFENSIVE * expo) * dr.abs(dr.dot(ng, a))
    return total


def _dipole(v, n, zr, zv, st, alb):
    out = []
    for c in range(3):
        # the clamp of harness.physics.optics.rd_oriented: d_r >= z_r, d_v >= z_v
        d_r = dr.maximum(dr.norm(v + zr[c] * n), zr[c])
        d_v = dr.maximum(dr.norm(v - zv[c] * n), zv[c])
        out.append(alb[c] / (4.0 * np.pi) * (zr[c] * (st[c] * d_r + 1.0) * dr.exp(-st[c] * d_r) / (d_r * d_r * d_r)
                                             + zv[c] * (st[c] * d_v + 1.0) * dr.exp(-st[c] * d_v) / (d_v * d_v * d_v)))
    return out


def _tabled(v, table, log_r0, dlog, nt):
    d = dr.norm(v)
    x = (dr.log(dr.maximum(d, 1e-30)) - log_r0) / dlog
    x = dr.clip(x, 0.0, float(nt - 1) - 1e-4)
    j = UInt32(dr.floor(x))
    f = x - Float(j)
    out = []
    for c in range(3):
        a = dr.gather(Float, table, UInt32(c * nt) + j)
        b = dr.gather(Float, table, UInt32(c * nt) + j + 1)
        out.append(dr.select(d > np.exp(log_r0 + dlog * (nt - 1)), 0.0, dr.exp(a + (b - a) * f)))
    return out


@dr.syntax
def _sum(xo, frame, entries, counts, visible, mis, profile):
    """The pair loop: for each exit lane, the sum over the k entry samples. entries: (points,
    shading normals, geometric normals, E) as columns of Float; counts: (k, m); mis: (uniform
    density, probes, probe density's kernel arguments); profile: (dipole coefficients, table),
    one of them None."""
    (px, py, pz), (nx, ny, nz), (gx, gy, gz), (er, eg, eb) = entries
    k, m = counts
    uniform_density, n_probe, dens = mis
    dip, tab = profile
    B = Array3f(0.0)
    lane = dr.arange(UInt32, dr.width(xo))
    use_dipole = dip is not None
    i = UInt32(0)
    while i < k:
        x = Array3f(dr.gather(Float, px, i), dr.gather(Float, py, i), dr.gather(Float, pz, i))
        n = Array3f(dr.gather(Float, nx, i), dr.gather(Float, ny, i), dr.gather(Float, nz, i))
        g = Array3f(dr.gather(Float, gx, i), dr.gather(Float, gy, i), dr.gather(Float, gz, i))
        e = Array3f(dr.gather(Float, er, i), dr.gather(Float, eg, i), dr.gather(Float, eb, i))
        ok = dr.gather(Bool, visible, i * m + lane)
        v = x - xo
        pp = n_probe * _probe_pdf(v, g, frame, dens)
        # the power heuristic (beta 2) between the strategies: f n_u p_u / ((n_u p_u)^2 + (n_p p_p)^2)
        weight = uniform_density / (uniform_density * uniform_density + pp * pp)
        R = _dipole(xo - x, n, *dip) if use_dipole else _tabled(v, *tab)
        for c in range(3):
            B[c] += dr.select(ok, e[c] * R[c] * weight, 0.0)
        i += 1
    return B


def pair_sum(x_out, frames, samples, visible, strategies, kernel) -> np.ndarray:
    """(M, 3) float64: per exit point, sum over the entry samples of E R / (MIS denominator).

    samples: (points, shading normals, geometric normals, E), arrays of K rows; visible: (K, M)
    bool or None (every pair); frames: (normal, tangent 1, tangent 2) per exit point;
    strategies: (the uniform samples' density per unit area, probes per pixel, the probes'
    probe_sampling.RadialDensity); kernel: the profile (harness.reference.straight_path.Kernel: its
    dipole_coefficients() (z_r, z_v, sigma_tr, albedo') where it has no `table`, else its table
    (log R (3, NT), log r0, dlog))."""
    uniform_density, n_probe, density = strategies
    table = kernel.table
    dipole_coefficients = kernel.dipole_coefficients() if table is None else None
    pts, nrm, ng, E = samples
    m, k = len(x_out), len(pts)
    if m == 0 or k == 0:
        return np.zeros((m, 3))
    c = lambda a: Float(np.ascontiguousarray(a, np.float32))  # noqa: E731
    v3 = lambda a: Array3f(c(a[:, 0]), c(a[:, 1]), c(a[:, 2]))  # noqa: E731
    vis = np.ones(k * m, bool) if visible is None else np.ascontiguousarray(visible, bool).ravel()
    d_tab, *d_rest = density.kernel_args()
    dens = (c(d_tab), *d_rest)
    tab = None
    if table is not None:
        logR, log_r0, dlog = table
        tab = (c(np.asarray(logR, float).ravel()), float(log_r0), float(dlog), int(logR.shape[1]))
    dip = None if dipole_coefficients is None else [list(map(float, a)) for a in dipole_coefficients]
    cols = lambda a: tuple(c(a[:, j]) for j in range(3))  # noqa: E731
    B = _sum(v3(x_out), (v3(frames[0]), v3(frames[1]), v3(frames[2])), (cols(pts), cols(nrm), cols(ng), cols(E)),
             (UInt32(k), UInt32(m)), Bool(vis), (Float(uniform_density), Float(float(n_probe)), dens), (dip, tab))
    return np.stack([np.asarray(B[i], np.float64) for i in range(3)], -1)
