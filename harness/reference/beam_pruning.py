"""Candidate pairs of the beam grid that can never add anything, found and dropped: a (cell, entry)
pair whose term the kernel would find 0 at every point of the cell.

A term at x is verified by ray casts (on a non-convex object, or for a chain with legs): back from
x along the beam to the entry's face, then (a tabled chain, `chains.py`) leg by leg to the plane
before, each leg a cast that must land on that plane's faces first, and from the first face to the
light. Over a grid cell every one of those rays is an affine function of x (a projection along a
fixed direction onto a fixed plane), so the cell's rays form a bundle whose crossings of any plane
are the affine image of the cell's box. A pair is dropped when, for one of its casts,
- the landing zonogon misses every triangle of the plane the leg must reach (2D separating axes),
  or
- the bundle crosses one convex piece of another plane wholly inside it, strictly between its
  start and its end (all eight corners' images inside, the crossing distance's range over the
  box inside the ray's): every such ray meets that piece first.
Either way no point of the cell can complete the term. (The occlusion proof runs on meshes of at
most OCCLUSION_MAX_PLANES planes; a tessellated mesh, a plane per triangle, gets the landing test.) Measured on the u_block in Ketchup: 434,517
pairs became 150,295, most of the chain pairs that had failed only after their ray casts.

Conservative by construction: float64, the box contains the cell's part of the prism, and a
margin of TOUCH x the object's size (float32 rays, the integrator's offsets) keeps every tie. So
the tabled beams' sum at any point is unchanged (bit for bit: a dropped term added +0.0) and the
image's expectation with it; the lists are shorter, and the lookups' roulette bounds
(`scene_data.cell_bounds`) tighter.
"""
from __future__ import annotations

import numpy as np

OCCLUSION_MAX_PLANES = 64   # the occlusion proof tests every other plane: on a tessellated mesh (a plane per
                            # triangle) it would test thousands per pair, so there only the landing test runs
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


def convex_pieces(tris, n) -> list:
    """A plane's triangles (T, 3, 3) as convex polygons in its 2D frame (normal n): their convex
    hull where it has the triangles' total area (a rectangle, a convex face), else each triangle.
    Returns [(frame (u, v), point q, vertices (K, 2) counter-clockwise)]."""
    from scipy.spatial import ConvexHull

    u, v = _plane_frame(n)
    q = tris[0, 0]
    t2 = np.stack([(tris - q) @ u, (tris - q) @ v], -1)
    e1, e2 = t2[:, 1] - t2[:, 0], t2[:, 2] - t2[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    pts = t2.reshape(-1, 2)
    try:
        hull = ConvexHull(pts)
        if abs(hull.volume - area) <= 1e-9 * max(area, 1e-300):
            return [((u, v), q, pts[hull.vertices])]
    except Exception:   # a degenerate (collinear) plane: fall back to its triangles
        pass
    out = []
    for t in t2:
        a, b = t[1] - t[0], t[2] - t[0]
        t = t if a[0] * b[1] - a[1] * b[0] > 0 else t[::-1]
        out.append(((u, v), q, t))
    return out


def _affine_range(g, c0, ctr, half):
    """min and max over the boxes (centres ctr (P, 3), half-extents half (3,)) of x.g + c0."""
    mid, r = ctr @ g + c0, np.abs(g) @ half
    return mid - r, mid + r


def _blocked(step, pieces, ctr, half, tol) -> np.ndarray:
    """(P,) booleans: every ray p(x) + t vdir, x in the cell's box, 0 < t < t_far(x), crosses the
    inside of one convex piece of another plane (so the kernel's cast would find it first).
    step = (A, b, vdir, far): p(x) = A x + b; far = (normal, point) of the plane where the ray
    ends, or None (a ray to the light)."""
    A, b, vdir, far = step
    hit = np.zeros(len(ctr), bool)
    if far is not None:
        nf, qf = far
        dnf = float(nf @ vdir)
        if abs(dnf) < 1e-12:
            return hit
        g_far, c_far = -(A.T @ nf) / dnf, -(nf @ b - nf @ qf) / dnf     # t_far(x) = x.g_far + c_far
    for (n, q, polys) in pieces:
        dn = float(n @ vdir)
        if abs(dn) < 1e-12:
            continue
        g_t, c_t = -(A.T @ n) / dn, -(n @ b - n @ q) / dn                # t(x) where the ray meets the plane
        ok = _affine_range(g_t, c_t, ctr, half)[0] > tol
        if far is not None:
            ok &= _affine_range(g_t - g_far, c_t - c_far, ctr, half)[1] < -tol
        if not ok.any():
            continue
        C = A + np.outer(vdir, g_t)                                        # the crossing point, affine in x
        cvec = b + c_t * vdir
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        corners = (ctr[:, None, :] + signs[None] * half) @ C.T + cvec      # (P, 8, 3)
        for (u, v), q0, poly in polys:
            c2 = np.stack([(corners - q0) @ u, (corners - q0) @ v], -1)   # (P, 8, 2)
            inside = ok.copy()
            for k in range(len(poly)):
                a, bb = poly[k], poly[(k + 1) % len(poly)]
                e = bb - a
                nin = np.array([-e[1], e[0]]) / max(np.linalg.norm(e), 1e-300)   # inward (counter-clockwise)
                inside &= ((c2 - a) @ nin).min(-1) > tol
            hit |= inside
    return hit


def _entry_steps(e, S, w, legs, pn, pp, entry_plane, light_dir):
    """The casts the kernel makes for entry e, as (A, b, ray direction, far plane, plane id the ray
    ends on, its landing map (A', b') where the landing must be tested, else None), p(x) = A x + b:
    back from x to the entry's face, each leg back to the plane before, and from the first face to
    the light. Stops at a leg parallel to its plane (nothing is proven for it or beyond)."""
    ls = np.asarray(legs["start"], np.int64)
    k = int(entry_plane[e])
    yield np.eye(3), np.zeros(3), -w[e], (pn[k], pp[k]), k, None
    A = np.eye(3) - np.outer(w[e], S[e, :3])                 # x -> x - s(x) w: onto the entry's face
    b = S[e, 3] * w[e]
    for j in range(ls[e], ls[e + 1]):
        ld, k = np.asarray(legs["dir"][j], float), int(legs["plane"][j])
        dn = float(pn[k] @ ld)
        if abs(dn) < 1e-9:
            return
        L = np.eye(3) - np.outer(ld, pn[k]) / dn             # back along the leg onto plane k
        landed = (L @ A, L @ b + (pn[k] @ pp[k]) / dn * ld)
        yield A, b, -ld, (pn[k], pp[k]), k, landed
        A, b = landed
    yield A, b, -np.asarray(light_dir, float), None, k, None


def prune_pairs(grid, entries, legs, planes, scale: float):
    """The grid's CSR lists without the pairs that can never add anything (module docstring).

    grid = (origin, cell, dims, start, faces) as `beams._grid` returns them; entries = (n_direct,
    S, w, entry plane ids, light direction, convex): every entry's prism s-coefficients (E, 4),
    beam direction (E, 3) and plane; legs = the tables' legs (`beams._legs_table`); planes =
    (normal (P, 3), point (P, 3), triangles of each plane as a list of (T, 3, 3) arrays). The
    direct beams of a convex object make no casts and are kept. Returns (start, faces, dropped)."""
    origin, cell, dims, start, faces = grid
    n_direct, S, w, entry_plane, light_dir, convex = entries
    pn, pp, ptris = planes
    dims = np.asarray(dims, np.int64)
    cell = np.asarray(cell, float)
    tol = TOUCH * scale
    pair_cell = np.repeat(np.arange(int(dims.prod())), np.diff(start.astype(np.int64)))
    pair_entry = faces.astype(np.int64)
    keep = np.ones(len(pair_entry), bool)
    half, half_m = 0.5 * cell, np.diag(0.5 * cell)
    occlusion = len(ptris) <= OCCLUSION_MAX_PLANES
    pieces = [(pn[k], pp[k], convex_pieces(t, pn[k])) if len(t) and occlusion else None for k, t in enumerate(ptris)]
    ls = np.asarray(legs["start"], np.int64)
    for e in np.unique(pair_entry[pair_entry >= (n_direct if convex or not occlusion else 0)]):
        if convex and ls[e + 1] <= ls[e]:
            continue   # no casts are made for it
        idx = np.nonzero(pair_entry == e)[0]
        c = pair_cell[idx]
        ctr = np.asarray(origin, float) + (np.stack([c // (dims[1] * dims[2]), (c // dims[2]) % dims[1],
                                                     c % dims[2]], -1) + 0.5) * cell
        for A, b, vdir, far, k, landed in _entry_steps(e, S, w, legs, pn, pp, entry_plane, light_dir):
            dead = np.zeros(len(idx), bool)
            if landed is not None:
                A1, b1 = landed
                dead |= _misses_all(ctr @ A1.T + b1, np.broadcast_to((A1 @ half_m).T, (len(idx), 3, 3)),
                                    ptris[k], far[0], tol)
            others = [pc for j, pc in enumerate(pieces) if pc is not None and j != k]
            if others:
                dead |= _blocked((A, b, vdir, far), others, ctr, half, tol)
            keep[idx[dead]] = False
            idx, ctr = idx[~dead], ctr[~dead]
            if not len(idx):
                break
    counts = np.bincount(pair_cell[keep], minlength=int(dims.prod()))
    new_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.uint32)
    return new_start, faces[keep], int((~keep).sum())
