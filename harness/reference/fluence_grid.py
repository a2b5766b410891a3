"""A diffusion estimate of the light's total fluence inside the object, on a voxel grid: what the
camera walk's control variates (`refracted_nee/control_variates.py`) subtract against.

The camera walk's expected future from a collision at y, per unit of the path's weight f / p, is
phi(y) = Phi(y) / (4 pi), Phi the total (uncollided + collided) fluence of the light at y: the
walk adds f / p x Phi_unc(y) / (4 pi) at y (the tabled beams are the uncollided fluence), and the
isotropic scattering that follows gathers the collided part. The control variates are exact for
*any* field (each term has zero mean whatever phi is), so this grid only decides how much variance
they remove, never the image's expectation. It is built once per scene and kept on disk.

The estimate, per RGB channel, in float64 on the host:
- voxels: cubic, CELLS_ALONG_LONGEST_AXIS of them along the box's longest axis, one voxel of
  padding; `inside` (the voxel centre in the object) and Phi_unc at the centres come from the
  integrator (its Mitsuba scene and its tabled beams);
- Phi_coll solves the diffusion equation  -div(D grad Phi) + sigma_a Phi = sigma_s Phi_unc  on the
  inside voxels (finite volumes; D = 1 / (3 sigma_t)), with the extrapolated boundary condition
  Phi = 0 at z_b = 2 A D beyond the surface (A from the diffuse Fresnel reflectance of eta);
  conjugate gradients with a Jacobi preconditioner, its sums numpy's pairwise ones (the same bits
  whatever BLAS or thread count the machine has);
- phi = (Phi_unc + Phi_coll) / (4 pi), and its gradient by central differences; the gradient is
  set to 0 where a voxel lies closer than MIN_DEPTH_MFP mean free paths (per channel) to the
  outside: diffusion is wrong within a few mean free paths of the boundary, where a wrong
  gradient adds variance instead of removing it (measured; BENCHMARKS.md), and in the voxels with
  a face neighbour outside (whose central difference would read the outside's 0).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.physics import optics

CELLS_ALONG_LONGEST_AXIS = 64
MIN_DEPTH_MFP = 0.66          # the gradient is used this many mean free paths from the outside, or deeper
CG_RTOL = 1e-7                # relative residual of the diffusion solve
CG_MAX_ITERATIONS = 20_000
BUILD_VERSION = 2             # part of the disk key: bump when what `build` returns changes


@dataclass(frozen=True)
class FluenceGrid:
    """phi = Phi_total / (4 pi) per voxel and channel, and its masked gradient (1/mm). Voxel
    (ix, iy, iz) at flat index (ix dims[1] + iy) dims[2] + iz covers origin + [i, i + 1) x cell."""

    origin: np.ndarray   # (3,) mm
    cell: float          # mm
    dims: np.ndarray     # (3,) int
    phi: np.ndarray      # (cells, 3)
    grad: np.ndarray     # (cells, 3 channels, 3 axes)

    def to_bytes(self) -> bytes:
        import io

        buf = io.BytesIO()
        np.savez(buf, origin=self.origin, cell=np.float64(self.cell), dims=self.dims, phi=self.phi, grad=self.grad)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> "FluenceGrid":
        import io

        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return cls(z["origin"], float(z["cell"]), z["dims"], z["phi"], z["grad"])


def voxels(vertices, cells_along_longest: int = CELLS_ALONG_LONGEST_AXIS):
    """(origin, cell, dims, centres (cells, 3)) of the cubic voxel grid over the mesh's box, padded
    by one voxel on each side."""
    from harness.reference.clearance import padded_cubic_grid

    origin, h, dims = padded_cubic_grid(vertices, cells_along_longest)
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in dims], indexing="ij"), -1).reshape(-1, 3)
    return origin, h, dims, origin + (idx + 0.5) * h


def diffusion_operator(inside, dims, h: float, sigma_t: float, sigma_a: float, eta: float):
    """The finite-volume matrix of -div(D grad) + sigma_a on the inside voxels (symmetric positive
    definite), a face towards an outside voxel carrying D Phi / (h / 2 + z_b) per unit area."""
    import scipy.sparse as sp

    dims = np.asarray(dims, np.int64)
    inside = np.asarray(inside, bool).reshape(tuple(dims))
    ids = -np.ones(tuple(dims), np.int64)
    ids[inside] = np.arange(int(inside.sum()))
    ii = np.argwhere(inside)
    d = 1.0 / (3.0 * sigma_t)
    z_b = 2.0 * float(optics.A_of_eta(eta)) * d
    diag = np.full(len(ii), sigma_a * h ** 3)
    rows, cols = [], []
    for axis in range(3):
        for step in (-1, 1):
            nb = ii.copy()
            nb[:, axis] += step
            ok = (nb[:, axis] >= 0) & (nb[:, axis] < dims[axis])
            nid = np.full(len(ii), -1, np.int64)
            nid[ok] = ids[nb[ok, 0], nb[ok, 1], nb[ok, 2]]
            inner = nid >= 0
            diag[inner] += d * h
            diag[~inner] += d * h * h / (0.5 * h + z_b)
            rows.append(np.nonzero(inner)[0])
            cols.append(nid[inner])
    r, c = np.concatenate(rows), np.concatenate(cols)
    n = len(ii)
    return sp.csr_matrix((np.concatenate([np.full(len(r), -d * h), diag]),
                          (np.concatenate([r, np.arange(n)]), np.concatenate([c, np.arange(n)]))), shape=(n, n))


def conjugate_gradient(matrix, b, rtol: float = CG_RTOL, max_iterations: int = CG_MAX_ITERATIONS):
    """x with |M x - b| <= rtol |b|: Jacobi-preconditioned conjugate gradients, every sum a numpy
    pairwise sum of an elementwise product (reproducible bit for bit on any machine)."""
    def dot(a, c):
        return float(np.add.reduce(a * c))

    inv_diag = 1.0 / matrix.diagonal()
    x = np.zeros_like(b)
    r = b.copy()
    z = r * inv_diag
    p = z.copy()
    rz = dot(r, z)
    stop = (rtol * np.sqrt(dot(b, b))) ** 2
    for _ in range(int(max_iterations)):
        if dot(r, r) <= stop:
            break
        q = matrix @ p
        alpha = rz / dot(p, q)
        x += alpha * p
        r -= alpha * q
        z = r * inv_diag
        rz_next = dot(r, z)
        p = z + (rz_next / rz) * p
        rz = rz_next
    return x


def build(origin, h: float, dims, inside, phi_unc, sigma_s, sigma_a, eta: float) -> FluenceGrid:
    """The grid from the voxels' inside flags (cells,) and uncollided fluence (cells, 3): the
    diffusion solve per channel, phi = Phi_total / (4 pi), its gradient masked near the boundary."""
    from scipy import ndimage

    dims = np.asarray(dims, np.int64)
    inside = np.asarray(inside, bool).ravel()
    phi_unc = np.where(inside[:, None], np.asarray(phi_unc, float), 0.0)
    depth_voxels = ndimage.distance_transform_edt(inside.reshape(tuple(dims))).ravel()
    depth_mm = depth_voxels * h
    rim = depth_voxels <= 1.0   # a face neighbour outside: its central difference would read the outside's 0
    phi = np.zeros((len(inside), 3))
    grad = np.zeros((len(inside), 3, 3))
    for c in range(3):
        s_s, s_a = float(sigma_s[c]), float(sigma_a[c])
        s_t = s_s + s_a
        total = phi_unc[:, c].copy()
        if inside.any() and s_s > 0:
            m = diffusion_operator(inside, dims, h, s_t, s_a, eta)
            total[inside] += conjugate_gradient(m, s_s * phi_unc[inside, c] * h ** 3)
        phi[:, c] = total / (4.0 * np.pi)
        g = np.stack(np.gradient(phi[:, c].reshape(tuple(dims)), h), -1).reshape(-1, 3)
        g[~inside | rim | (depth_mm < MIN_DEPTH_MFP / s_t)] = 0.0
        grad[:, c] = g
    return FluenceGrid(np.asarray(origin, float), float(h), dims, phi, grad)
