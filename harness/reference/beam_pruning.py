"""Candidate pairs of the beam grid that can never add anything, found and dropped: a tabled chain
(light reflected or refracted at the boundary before its first collision, `chains.py`) whose
back-traced legs miss the faces of a plane they must reach, for every point of the cell.

A chain's term at x is verified by walking back from x along the chain's directions: to the
entry's face (the prism test), then leg by leg to the plane before, each leg a ray cast that must
land on that plane's faces. Over a grid cell each step is an affine map of x (a projection along a
fixed direction onto a fixed plane), so the landing points of the whole cell form a zonogon, the
image of the cell's box. Where that zonogon misses every triangle of the leg's plane (2D
separating axes, by more than a float32 margin), no point of the cell can complete the chain, and
the pair is dropped from the cell's list. Its term was 0 everywhere in the cell; what it cost was
its prism test and, on the u_block, most of the pass: Ketchup's 50 chain entries were tested 1.46
million times per 64 spp at 32 x 32, and 95% of those failed only after their ray casts.

Conservative by construction (the box contains the cell's part of the prism; a tie keeps the
pair), so the image's expectation is unchanged; the lists are shorter, and the lookups' roulette
bounds (`scene_data.cell_bounds`) tighter.
"""
from __future__ import annotations

import numpy as np

TOUCH = 1e-5   # x the object's size: a separation thinner than this keeps the pair (float32 rays, leg offsets)


def _plane_frame(n):
    """Two unit vectors spanning the plane normal to n."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def _misses_all(centre, gens, tris, n, tol) -> np.ndarray:
    """(P,) booleans: the zonogons (centres (P, 3), generators (P, 3, 3), all in the plane normal to
    n) miss every triangle of `tris` (T, 3, 3) in that plane by more than tol."""
    u, v = _plane_frame(n)
    c2 = np.stack([centre @ u, centre @ v], -1)                       # (P, 2)
    g2 = np.stack([gens @ u, gens @ v], -1)                           # (P, 3, 2)
    t2 = np.stack([tris @ u, tris @ v], -1)                           # (T, 3, 2)
    hit_any = np.zeros(len(centre), bool)
    for t in t2:
        edge_axes = [np.array([-(t[(k + 1) % 3] - t[k])[1], (t[(k + 1) % 3] - t[k])[0]]) for k in range(3)]
        sep = np.zeros(len(centre), bool)
        for a in edge_axes:                                           # the triangle's edge normals
            a = a / max(np.linalg.norm(a), 1e-300)
            c, r = c2 @ a, np.abs(g2 @ a).sum(-1)
            pt = t @ a
            sep |= (pt.min() > c + r + tol) | (pt.max() < c - r - tol)
        for i in range(3):                                            # the zonogon's edge normals
            a = np.stack([-g2[:, i, 1], g2[:, i, 0]], -1)
            norm = np.linalg.norm(a, axis=-1)
            good = norm > 1e-12
            a = a / np.where(good, norm, 1.0)[:, None]
            c, r = (c2 * a).sum(-1), np.abs(np.einsum("pgc,pc->pg", g2, a)).sum(-1)
            pt = np.einsum("kc,pc->pk", t, a)
            sep |= good & ((pt.min(-1) > c + r + tol) | (pt.max(-1) < c - r - tol))
        hit_any |= ~sep
    return ~hit_any


def prune_chain_pairs(grid, entries, legs, planes, scale: float):
    """The grid's CSR lists without the chain pairs that can never add anything (module docstring).

    grid = (origin, cell, dims, start, faces) as `beams._grid` returns them; entries = (n_direct,
    S, w): the direct beams' count and every entry's prism s-coefficients (E, 4) and beam direction
    (E, 3); legs = the tables' legs (`beams._legs_table`); planes = (normal (P, 3), point (P, 3),
    triangles of each plane as a list of (T, 3, 3) arrays). Returns (start, faces, dropped)."""
    origin, cell, dims, start, faces = grid
    n_direct, S, w = entries
    pn, pp, ptris = planes
    dims = np.asarray(dims, np.int64)
    cell = np.asarray(cell, float)
    tol = TOUCH * scale
    pair_cell = np.repeat(np.arange(int(dims.prod())), np.diff(start.astype(np.int64)))
    pair_entry = faces.astype(np.int64)
    keep = np.ones(len(pair_entry), bool)
    ls = np.asarray(legs["start"], np.int64)
    half = np.diag(0.5 * cell)
    for e in np.unique(pair_entry[pair_entry >= n_direct]):
        idx = np.nonzero(pair_entry == e)[0]
        if ls[e + 1] <= ls[e]:
            continue
        c = pair_cell[idx]
        ijk = np.stack([c // (dims[1] * dims[2]), (c // dims[2]) % dims[1], c % dims[2]], -1)
        ctr = np.asarray(origin, float) + (ijk + 0.5) * cell
        # x -> x - s(x) w: onto the entry's face plane
        A = np.eye(3) - np.outer(w[e], S[e, :3])
        b = S[e, 3] * w[e]
        for j in range(ls[e], ls[e + 1]):
            ld, k = np.asarray(legs["dir"][j], float), int(legs["plane"][j])
            n, q = pn[k], pp[k]
            dn = float(n @ ld)
            if abs(dn) < 1e-9:
                break
            # p -> p - ((n.p - n.q) / (n.ld)) ld: back along the leg onto plane k
            L = np.eye(3) - np.outer(ld, n) / dn
            A, b = L @ A, L @ b + (n @ q) / dn * ld
            centre = ctr @ A.T + b
            gens = np.broadcast_to((A @ half).T, (len(idx), 3, 3))
            miss = _misses_all(centre, gens, ptris[k], n, tol)
            keep[idx[miss]] = False
            idx, ctr = idx[~miss], ctr[~miss]
            if not len(idx):
                break
    counts = np.bincount(pair_cell[keep], minlength=int(dims.prod()))
    new_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.uint32)
    return new_start, faces[keep], int((~keep).sum())
