"""How far every point of a mesh's box is from its surface, at least: a grid of lower bounds on the
distance to the surface (the *clearance*), so that the random walks need no ray cast for a free
flight shorter than it (the flight cannot reach the surface, so the cast would only confirm the
collision).

Deep inside a high-albedo medium (Marble: hundreds of collisions per path) the walks' ray casts
are most of their time; a flight that starts at a point with clearance r and is shorter than r
scatters whatever the cast would say. Skipping the cast there leaves every decision, and so
every sample, as it was: the images are bit-identical with and without it.

The bound is conservative by construction, in float64 on the host:
- the surface is sampled on each triangle's barycentric grid, fine enough that every surface
  point lies within `spacing` of a sample (a triangle split into n^2 similar ones of edge at most
  `spacing`: every point of one is within its longest edge of each of its corners);
- the cells holding a sample are marked, and each cell's centre is measured to the nearest marked
  cell's centre (scipy's exact Euclidean distance transform, linear in the cells; a k-d tree to
  the samples themselves took minutes, its queries far from a surface being slow);
- clearance = that distance - the cell's diagonal (the point anywhere in its cell, the sample
  anywhere in its own) - `spacing` (a surface point between samples) - a float32 margin,
  floored at 0.

Unsigned: the bound holds inside and outside the object alike, so a lane that believes itself
inside where it is not (a ray that slipped through a crack) is still measured truly.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CELLS_ALONG_LONGEST_AXIS = 128  # cubic cells; on the 10 mm sphere: cells of 0.08 mm, the bound 0.18 mm short
SAMPLE_SPACING_CELLS = 0.5      # surface samples at most half a cell apart
MAX_SAMPLES = 20_000_000        # beyond this the spacing grows (the bound stays conservative, only looser)
FLOAT32_MARGIN = 1e-5           # x the object's size, taken off every bound (float32 lookups and flights)


@dataclass(frozen=True)
class ClearanceGrid:
    """Lower bounds on the distance to the surface (mm, float64), per cell of a uniform grid: cell
    (ix, iy, iz) at flat index (ix dims[1] + iy) dims[2] + iz covers origin + [i, i + 1) x cell."""

    origin: np.ndarray   # (3,)
    cell: np.ndarray     # (3,)
    dims: np.ndarray     # (3,) int
    bound: np.ndarray    # (prod(dims),)

    def at(self, points) -> np.ndarray:
        """The bound of the cell holding each point (N, 3); 0 outside the grid."""
        p = np.atleast_2d(np.asarray(points, float))
        idx = np.floor((p - self.origin) / self.cell).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < self.dims), axis=1)
        idx = np.clip(idx, 0, self.dims - 1)
        flat = (idx[:, 0] * self.dims[1] + idx[:, 1]) * self.dims[2] + idx[:, 2]
        return np.where(inside, self.bound[flat], 0.0)


def surface_samples(vertices, faces, spacing: float) -> np.ndarray:
    """Points on every triangle such that each point of the surface lies within `spacing` of one:
    triangle (a, b, c) split n ways per edge, n = ceil(longest edge / spacing), and the corners of
    the n^2 small triangles taken."""
    v = np.asarray(vertices, float)
    tri = v[np.asarray(faces, np.int64)]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    longest = np.max(np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                               np.linalg.norm(a - c, axis=1)]), axis=0)
    n_of = np.maximum(1, np.ceil(longest / spacing)).astype(np.int64)
    out = [v]
    for n in np.unique(n_of):
        sel = n_of == n
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (i + j) <= n
        u, w = (i[keep] / n)[None, :, None], (j[keep] / n)[None, :, None]
        aa, bb, cc = a[sel][:, None], b[sel][:, None], c[sel][:, None]
        out.append((aa + u * (bb - aa) + w * (cc - aa)).reshape(-1, 3))
    return np.concatenate(out)


def sample_count(vertices, faces, spacing: float) -> int:
    """How many points `surface_samples` makes at this spacing (without making them)."""
    tri = np.asarray(vertices, float)[np.asarray(faces, np.int64)]
    longest = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    n = np.maximum(1, np.ceil(longest / spacing))
    return int(((n + 1) * (n + 2) / 2).sum() + len(np.asarray(vertices)))


def padded_cubic_grid(vertices, cells_along_longest: int):
    """(origin, cell edge h, dims) of cubic cells over the points' box, cells_along_longest of them
    along its longest axis, one cell of padding on each side."""
    v = np.asarray(vertices, float)
    lo, hi = v.min(axis=0), v.max(axis=0)
    size = float(np.max(hi - lo))
    h = size / float(cells_along_longest) if size > 0 else 1.0
    return lo - h, h, np.ceil((hi - lo) / h).astype(np.int64) + 2


def build(vertices, faces, cells_along_longest: int = CELLS_ALONG_LONGEST_AXIS) -> ClearanceGrid:
    """The clearance grid of a closed (or open) triangle mesh: cubic cells, cells_along_longest of
    them along the box's longest axis, one cell of padding on each side."""
    from scipy import ndimage

    v = np.asarray(vertices, float)
    size = float(np.max(v.max(axis=0) - v.min(axis=0)))
    origin, h, dims = padded_cubic_grid(v, cells_along_longest)
    cell = np.full(3, h)
    spacing = SAMPLE_SPACING_CELLS * h
    while sample_count(v, faces, spacing) > MAX_SAMPLES:
        spacing *= 1.5
    idx = np.floor((surface_samples(v, faces, spacing) - origin) / h).astype(np.int64)
    idx = np.clip(idx, 0, dims - 1)   # samples sit at least one cell inside the padded grid
    free = np.ones(tuple(dims), bool)
    free[idx[:, 0], idx[:, 1], idx[:, 2]] = False
    dist = ndimage.distance_transform_edt(free, sampling=h)
    margin = np.sqrt(3.0) * h + spacing + FLOAT32_MARGIN * (size + np.abs(v).max() + 1.0)
    return ClearanceGrid(origin, cell, dims, np.maximum(dist.ravel() - margin, 0.0))
