"""The uncollided light inside a smooth-dielectric object lit by one parallel light, as tables.

Each lit face P of a flat-faced mesh refracts the parallel light into a parallel beam inside the
object (DESIGN.md, "An exact reference for a smooth dielectric boundary"):
    direction  w_P = refract(d, n_P)                          (unit, into the object)
    irradiance E_P = E (1 - F(cos_i)) cos_i / cos_t           (normal to the beam, RGB)
A point x is lit by P's beam when the ray from x along -w_P first meets the surface on P (P's
refracted prism contains x, nothing in between) and P's entry point sees the light. The
refracted-NEE integrator (`refracted_nee.py`) adds every such beam at every medium vertex.

What these tables hold, all in the (re-centred) coordinates of the Mitsuba scene, float64:
- `direct`: one beam per lit triangle (origin, dual barycentric basis, normal, w, E_P);
- a uniform grid over the object listing, per cell, every lit triangle whose refracted prism may
  overlap the cell (conservative: a tube around the prism axis, so no face is ever missed);
- `reflected`: for objects with few planes (box, slab, u_block), the beam of every lit plane P
  after one internal reflection (Fresnel or total) off every plane Q it reaches;
- `omitted`: what the tables leave out, estimated per scene by tracing the uncollided beams
  (higher internal reflections, light that leaves and re-enters a concave object, and for
  tessellated meshes the first internal reflection), as a fraction of the first-collision source.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harness import optics

# light chains by their surface events (each a base-5 digit, first event most significant):
# T refraction in, R internal reflection, O refraction out, X reflection off the outside
EVENT_CODE = {"T": 1, "R": 2, "O": 3, "X": 4}


def signature(events: str) -> int:
    """The code of a chain of surface events, e.g. "TR" (enter, reflect inside once)."""
    s = 0
    for e in events:
        s = s * 5 + EVENT_CODE[e]
    return s


SIG_DIRECT = signature("T")


def _chain_name(code: int) -> str:
    inv = {v: k for k, v in EVENT_CODE.items()}
    out = ""
    while code:
        code, digit = divmod(code, 5)
        out = inv[digit] + out
    return out
PLANAR_SIGNATURES = tuple(signature(e) for e in ("T", "TR", "TOT", "XT"))
PRUNE = 1e-5               # beam terms below this fraction of the incident irradiance are dropped
PLANAR_MAX_PLANES = 24       # up to this many planes: one-reflection beams are exact (ray-cast)
GRID_TARGET_CANDIDATES = 24  # aim for about this many candidate faces per grid cell
BRUTE_FORCE_MAX_FACES = 48   # up to this many lit faces, one cell lists them all


def fresnel_internal(eta, cos_i):
    """Unpolarised Fresnel reflectance for light inside a medium of relative index eta >= 1
    meeting its boundary at cos_i (to the normal), 1 beyond the critical angle."""
    eta = float(eta)
    ci = np.clip(np.abs(np.asarray(cos_i, float)), 0.0, 1.0)
    st2 = eta * eta * (1.0 - ci * ci)
    tir = st2 >= 1.0
    ct = np.sqrt(np.maximum(0.0, 1.0 - st2))
    with np.errstate(invalid="ignore", divide="ignore"):
        rs = (eta * ci - ct) / (eta * ci + ct)
        rp = (ci - eta * ct) / (ci + eta * ct)
    r = np.where(tir, 1.0, 0.5 * (rs * rs + rp * rp))
    return np.where(eta == 1.0, 0.0, r)


def refract_in(d, n, eta):
    """Directions of a parallel light `d` (unit, travel direction) refracted into faces with
    outward normals `n` (F, 3); returns (w (F, 3), cos_i (F,), cos_t (F,)). Faces must be lit."""
    cos_i = -(n @ d)
    inv = 1.0 / eta
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - inv * inv * (1.0 - cos_i * cos_i)))
    w = inv * d[None, :] + (inv * cos_i - cos_t)[:, None] * n
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    return w, cos_i, cos_t


def plane_ids(normals: np.ndarray, offsets: np.ndarray, scale: float) -> tuple[np.ndarray, int]:
    """Group triangles into planes (same normal within 1e-5, same offset within 1e-6 of the
    object's size). Returns (plane id per triangle, number of planes)."""
    key = np.concatenate([np.round(normals / 1e-5), np.round(offsets / (1e-6 * scale))[:, None]], axis=1)
    _, ids = np.unique(key.astype(np.int64), axis=0, return_inverse=True)
    ids = ids.ravel()
    return ids.astype(np.uint32), int(ids.max()) + 1


def is_convex(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True when the closed mesh's volume equals its convex hull's (within 1e-6 relative)."""
    import trimesh

    m = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces), process=False)
    hull = m.convex_hull.volume
    return bool(abs(hull - abs(m.volume)) <= 1e-6 * hull)


@dataclass
class BeamTables:
    # direct beams, one per lit triangle: (F, 3) arrays and (F, 3) RGB irradiance
    v0: np.ndarray
    bary_a: np.ndarray
    bary_b: np.ndarray
    normal: np.ndarray
    w: np.ndarray
    irradiance: np.ndarray
    # grid: origin (3,), cell size (3,), dims (3,), CSR lists of direct-beam indices
    grid_origin: np.ndarray
    grid_cell: np.ndarray
    grid_dims: np.ndarray
    cell_start: np.ndarray
    cell_faces: np.ndarray
    # planes of the mesh and the one-reflection beams (empty unless planar)
    face_plane: np.ndarray
    n_planes: int
    planar: bool
    reflected: dict = field(default_factory=dict)
    transmitted: dict = field(default_factory=dict)
    convex: bool = True
    omitted: dict = field(default_factory=dict)
    outer: dict = field(default_factory=dict)
    covered_signatures: tuple = (SIG_DIRECT,)
    prism: np.ndarray | None = None   # (F, 3, 4): s, alpha, beta as affine functions of x


    def summary(self) -> dict:
        counts = np.diff(self.cell_start)
        return {"lit_faces": int(len(self.v0)), "planes": self.n_planes, "planar": self.planar,
                "convex": self.convex, "reflected_beams": int(len(self.reflected.get("P", []))),
                "reentry_beams": int(len(self.transmitted.get("P", []))),
                "outer_reflected_beams": int(len(self.outer.get("P", []))),
                "tabled_chains": [_chain_name(c) for c in self.covered_signatures],
                "grid_dims": [int(x) for x in self.grid_dims],
                "candidates_per_cell_mean": float(counts.mean()) if len(counts) else 0.0,
                "candidates_per_cell_max": int(counts.max()) if len(counts) else 0,
                "omitted": self.omitted, "pruned_source_fraction_max": PRUNE,
                "pruned_definition": "beam terms below PRUNE x the incident irradiance are not added; "
                                     "the source so dropped is at most PRUNE of each beam's"}


def _dual_basis(tri: np.ndarray):
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d11, d22, d12 = (np.einsum("ij,ij->i", a, b) for a, b in ((e1, e1), (e2, e2), (e1, e2)))
    det = d11 * d22 - d12 * d12
    a = (e1 * d22[:, None] - e2 * d12[:, None]) / det[:, None]
    b = (e2 * d11[:, None] - e1 * d12[:, None]) / det[:, None]
    return a, b


def prism_coefficients(v0, a, b, n, w):
    """The prism test as three affine functions of x: s(x) = x.n' - s0 (distance back along the
    beam to the face plane), alpha(x) = x.A' - a0 and beta(x) = x.B' - b0 (barycentrics of that
    point on the face). x is in face f's prism when s > 0, alpha >= 0, beta >= 0, alpha+beta <= 1.
    Returns (F, 4) arrays (vector, offset) for s, alpha and beta."""
    wn = np.einsum("ij,ij->i", w, n)[:, None]
    n_ = n / wn
    s0 = np.einsum("ij,ij->i", v0, n_)
    out = []
    for basis in (a, b):
        wb = np.einsum("ij,ij->i", w, basis)[:, None]
        vec = basis - wb * n_
        off = np.einsum("ij,ij->i", v0, basis) - wb[:, 0] * s0
        out.append(np.concatenate([vec, off[:, None]], axis=1))
    return np.concatenate([n_, s0[:, None]], axis=1), out[0], out[1]


def _overlaps(centres, half, S, Al, Be, s_max):
    """(cells, faces) booleans: may the box (centre, half-extents) meet face f's prism, up to
    s_max along the beam? Each affine function's range over a box is centre value +- |vec|.half,
    so a box is dropped only when it lies wholly outside one of the prism's half-spaces."""
    def rng(P):
        c = centres @ P[:, :3].T - P[:, 3][None, :]
        r = (np.abs(P[:, :3]) @ half)[None, :]
        return c - r, c + r
    s_lo, s_hi = rng(S)
    a_lo, a_hi = rng(Al)
    b_lo, b_hi = rng(Be)
    ab_lo, _ = rng(np.concatenate([Al[:, :3] + Be[:, :3], (Al[:, 3] + Be[:, 3])[:, None]], axis=1))
    return (s_hi > 0) & (s_lo < s_max[None, :]) & (a_hi >= 0) & (b_hi >= 0) & (ab_lo <= 1)


def _grid(S, Al, Be, s_max, lo, hi, grid_dims=None):
    """Conservative candidate lists (CSR) over a uniform grid: cell c lists face f unless the
    cell lies wholly outside f's refracted prism (or wholly beyond s_max along its beam). Built in
    two levels (coarse cells, then 4^3 sub-cells of each) to keep the pair tests few."""
    F = len(S)
    ext = np.maximum(hi - lo, 1e-9)
    if grid_dims is None:
        if F <= BRUTE_FORCE_MAX_FACES:
            grid_dims = np.array([1, 1, 1])
        else:
            k = int(np.clip(np.ceil(2.0 * F ** (1.0 / 3.0) / 4.0), 1, 24))  # coarse cells per axis
            grid_dims = np.full(3, 4 * k)
    grid_dims = np.asarray(grid_dims, int)
    cell = ext / grid_dims
    if grid_dims.prod() == 1:
        return lo, cell, grid_dims, np.array([0, F], np.uint32), np.arange(F, dtype=np.uint32)
    sub = 4 if np.all(grid_dims % 4 == 0) else 1
    coarse_dims = grid_dims // sub
    cc = np.stack(np.meshgrid(*[np.arange(k) for k in coarse_dims], indexing="ij"), -1).reshape(-1, 3)
    coarse_half = 0.5 * cell * sub
    pairs_c, pairs_f = [], []
    for s in range(0, F, 512):
        ok = _overlaps(lo + (cc + 0.5) * cell * sub, coarse_half, S[s:s + 512], Al[s:s + 512], Be[s:s + 512],
                       s_max[s:s + 512])
        ci, fi = np.nonzero(ok)
        pairs_c.append(ci)
        pairs_f.append(fi + s)
    pc, pf = np.concatenate(pairs_c), np.concatenate(pairs_f)
    offs = np.stack(np.meshgrid(*[np.arange(sub)] * 3, indexing="ij"), -1).reshape(-1, 3)
    fine_c, fine_f = [], []
    for s in range(0, len(pc), 200000 // max(len(offs), 1) + 1):
        c3 = cc[pc[s:s + 200000 // len(offs) + 1]]
        f_ = pf[s:s + 200000 // len(offs) + 1]
        idx = (c3[:, None, :] * sub + offs[None, :, :]).reshape(-1, 3)
        ff = np.repeat(f_, len(offs))
        centres = lo + (idx + 0.5) * cell
        half = 0.5 * cell
        def rng1(P):
            c = np.einsum("ij,ij->i", centres, P[ff, :3]) - P[ff, 3]
            r = np.abs(P[ff, :3]) @ half
            return c - r, c + r
        s_lo, s_hi = rng1(S)
        a_lo, a_hi = rng1(Al)
        b_lo, b_hi = rng1(Be)
        AB = np.concatenate([Al[:, :3] + Be[:, :3], (Al[:, 3] + Be[:, 3])[:, None]], axis=1)
        ab_lo, _ = rng1(AB)
        ok = (s_hi > 0) & (s_lo < s_max[ff]) & (a_hi >= 0) & (b_hi >= 0) & (ab_lo <= 1)
        lin = (idx[:, 0] * grid_dims[1] + idx[:, 1]) * grid_dims[2] + idx[:, 2]
        fine_c.append(lin[ok])
        fine_f.append(ff[ok])
    fc, ffc = np.concatenate(fine_c), np.concatenate(fine_f)
    order = np.lexsort((ffc, fc))
    fc, ffc = fc[order], ffc[order]
    counts = np.bincount(fc, minlength=int(grid_dims.prod()))
    start = np.concatenate([[0], np.cumsum(counts)]).astype(np.uint32)
    return lo, cell, grid_dims, start, ffc.astype(np.uint32)


def build(vertices, faces, light_dir, irradiance, eta, sigma_t, *, grid_dims=None, trace_rays=None) -> BeamTables:
    """Beam tables for a closed, outward-facing triangle mesh (vertices (V, 3), faces (F, 3)).

    light_dir: unit travel direction; irradiance: RGB normal to the beam; sigma_t: RGB 1/mm
    (only used for the omitted-light estimate). grid_dims forces the candidate grid (a (1, 1, 1)
    grid is the brute-force loop over every lit face). trace_rays(origins, dirs) -> (t, face) is
    the ray caster used for the omitted-light estimate (None: trimesh/embree on this mesh)."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    d = np.asarray(light_dir, float) / np.linalg.norm(light_dir)
    E = np.asarray(irradiance, float)
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(nrm, axis=1)
    keep = area2 > 1e-300
    nrm = nrm / np.maximum(area2, 1e-300)[:, None]
    scale = float(np.ptp(v, axis=0).max())
    pid, n_planes = plane_ids(nrm, np.einsum("ij,ij->i", nrm, tri[:, 0]), scale)
    lit = keep & ((nrm @ d) < -1e-12)
    li = np.nonzero(lit)[0]
    w, cos_i, cos_t = refract_in(d, nrm[li], eta)
    T = 1.0 - optics.fresnel_dielectric(eta, cos_i)
    irr = E[None, :] * (T * cos_i / np.maximum(cos_t, 1e-12))[:, None]
    a, b = _dual_basis(tri[li])
    lo, hi = v.min(axis=0), v.max(axis=0)
    pad = 1e-4 * scale
    S, Al, Be = prism_coefficients(tri[li, 0], a, b, nrm[li], w)
    # beyond s_max along its beam a face's light is below PRUNE of the incident irradiance in
    # every channel; the source left out that way is at most PRUNE of the beam's (exactly:
    # integral of exp(-sigma s) beyond s_max / integral from 0)
    st_min = max(float(np.min(sigma_t)), 1e-12)
    ratio = np.maximum(irr.max(axis=1) / max(float(E.max()), 1e-300), 1e-300)
    s_max = np.maximum(np.log(ratio / PRUNE), 0.0) / st_min
    go, gc, gd, start, cf = _grid(S, Al, Be, s_max, lo - pad, hi + pad, grid_dims)
    convex = is_convex(v, f)
    planar = n_planes <= PLANAR_MAX_PLANES
    tables = BeamTables(tri[li, 0], a, b, nrm[li], w, irr, go, gc, gd, start, cf, pid, n_planes, planar,
                        convex=convex, prism=np.stack([S, Al, Be], axis=1))
    if planar:
        tables.reflected = _reflected_beams(tri, nrm, pid, n_planes, lit, d, E, eta)
        if not convex:
            tables.transmitted = _transmitted_chains(v, f, tri, nrm, pid, n_planes, lit, d, E, eta)
            tables.outer = _outer_chains(v, f, tri, nrm, pid, n_planes, lit, d, E, eta)
        tables.covered_signatures = PLANAR_SIGNATURES
    tables.omitted = omitted_light(v, f, d, E, eta, sigma_t, planar, trace_rays=trace_rays)
    return tables


def _reflected_beams(tri, nrm, pid, n_planes, lit, d, E, eta) -> dict:
    """One-reflection beams (P lit plane, Q plane the refracted beam of P reaches)."""
    normals = np.zeros((n_planes, 3))
    points = np.zeros((n_planes, 3))
    for k in range(n_planes):
        j = np.nonzero(pid == k)[0][0]
        normals[k], points[k] = nrm[j], tri[j, 0]
    lit_planes = sorted({int(pid[j]) for j in np.nonzero(lit)[0]})
    out = {k: [] for k in ("P", "Q", "wP", "wPQ", "irr", "nP", "pP", "nQ", "pQ")}
    for P in lit_planes:
        wP, ci, ct = refract_in(d, normals[P:P + 1], eta)
        irrP = E * float((1.0 - optics.fresnel_dielectric(eta, ci[0])) * ci[0] / max(ct[0], 1e-12))
        for Q in range(n_planes):
            c = float(wP[0] @ normals[Q])
            if Q == P or c <= 1e-9:
                continue
            R = float(fresnel_internal(eta, c))
            if R <= 0.0:
                continue
            wPQ = wP[0] - 2.0 * c * normals[Q]
            for k, val in (("P", P), ("Q", Q), ("wP", wP[0]), ("wPQ", wPQ), ("irr", irrP * R),
                           ("nP", normals[P]), ("pP", points[P]), ("nQ", normals[Q]), ("pQ", points[Q])):
                out[k].append(val)
    return {k: np.asarray(x) for k, x in out.items()} if out["P"] else {}


def _plane_table(tri, nrm, pid, n_planes):
    normals = np.zeros((n_planes, 3))
    points = np.zeros((n_planes, 3))
    for k in range(n_planes):
        j = np.nonzero(pid == k)[0][0]
        normals[k], points[k] = nrm[j], tri[j, 0]
    return normals, points


def _transmitted_chains(v, f, tri, nrm, pid, n_planes, lit, d, E, eta) -> dict:
    """Re-entry beams of a concave planar object: lit plane P refracts the light in; the beam
    leaves through plane Q1 (where not totally reflected), crosses air, and enters plane Q2.
    Irradiance normal to the final beam: E_P T1 (cos_i1 / cos_o1) T2 (cos_i2 / cos_t2). Only
    pairs where some vertex of Q2 lies ahead of Q1 are kept; the integrator checks each leg with
    a ray."""
    normals, points = _plane_table(tri, nrm, pid, n_planes)
    lit_planes = sorted({int(pid[j]) for j in np.nonzero(lit)[0]})
    plane_vertices = [v[np.unique(f[pid == k])] for k in range(n_planes)]
    out = {k: [] for k in ("P", "Q1", "Q2", "wP", "d1", "w2", "irr", "nP", "pP", "nQ1", "pQ1", "nQ2", "pQ2")}
    for P in lit_planes:
        wP, ci, ct = refract_in(d, normals[P:P + 1], eta)
        irrP = E * float((1.0 - optics.fresnel_dielectric(eta, ci[0])) * ci[0] / max(ct[0], 1e-12))
        for Q1 in range(n_planes):
            c1 = float(wP[0] @ normals[Q1])
            if Q1 == P or c1 <= 1e-9 or eta * eta * (1.0 - c1 * c1) >= 1.0:
                continue
            T1 = 1.0 - float(fresnel_internal(eta, c1))
            d1 = _refract_out(wP, normals[Q1:Q1 + 1], eta)[0]
            co1 = float(d1 @ normals[Q1])
            for Q2 in range(n_planes):
                c2 = -float(d1 @ normals[Q2])
                if Q2 == Q1 or c2 <= 1e-9:
                    continue
                if not np.any((plane_vertices[Q2] - points[Q1]) @ normals[Q1] > 1e-9):
                    continue   # Q2 lies wholly behind Q1: the air leg cannot reach it
                w2, ci2, ct2 = refract_in(d1, normals[Q2:Q2 + 1], eta)
                T2 = 1.0 - float(optics.fresnel_dielectric(eta, ci2[0]))
                irr = irrP * T1 * (c1 / max(co1, 1e-12)) * T2 * (ci2[0] / max(ct2[0], 1e-12))
                for k, val in (("P", P), ("Q1", Q1), ("Q2", Q2), ("wP", wP[0]), ("d1", d1), ("w2", w2[0]),
                               ("irr", irr), ("nP", normals[P]), ("pP", points[P]), ("nQ1", normals[Q1]),
                               ("pQ1", points[Q1]), ("nQ2", normals[Q2]), ("pQ2", points[Q2])):
                    out[k].append(val)
    return {k: np.asarray(x) for k, x in out.items()} if out["P"] else {}


def _outer_chains(v, f, tri, nrm, pid, n_planes, lit, d, E, eta) -> dict:
    """Beams of light reflected off the outside of lit plane P that then enter plane Q (concave
    planar objects): direction in the air r = d - 2 (d.n_P) n_P, irradiance normal to it E R_P;
    inside w = refract(r, n_Q), irradiance E R_P T_Q cos_iQ / cos_tQ. Only pairs where some
    vertex of Q lies in front of P are kept; the integrator checks each leg with a ray."""
    normals, points = _plane_table(tri, nrm, pid, n_planes)
    lit_planes = sorted({int(pid[j]) for j in np.nonzero(lit)[0]})
    plane_vertices = [v[np.unique(f[pid == k])] for k in range(n_planes)]
    out = {k: [] for k in ("P", "Q", "r", "w", "irr", "nP", "pP", "nQ", "pQ")}
    for P in lit_planes:
        ci = -float(d @ normals[P])
        RP = float(optics.fresnel_dielectric(eta, ci))
        if RP <= 0.0:
            continue
        r = d - 2.0 * float(d @ normals[P]) * normals[P]
        r /= np.linalg.norm(r)
        for Q in range(n_planes):
            c = -float(r @ normals[Q])
            if Q == P or c <= 1e-9:
                continue
            if not np.any((plane_vertices[Q] - points[P]) @ normals[P] > 1e-9):
                continue   # Q lies wholly behind P: the reflected light cannot reach it
            w, ci2, ct2 = refract_in(r, normals[Q:Q + 1], eta)
            TQ = 1.0 - float(optics.fresnel_dielectric(eta, ci2[0]))
            irr = E * RP * TQ * (ci2[0] / max(ct2[0], 1e-12))
            for k, val in (("P", P), ("Q", Q), ("r", r), ("w", w[0]), ("irr", irr), ("nP", normals[P]),
                           ("pP", points[P]), ("nQ", normals[Q]), ("pQ", points[Q])):
                out[k].append(val)
    return {k: np.asarray(x) for k, x in out.items()} if out["P"] else {}


def _embree_caster(v, f):
    import trimesh

    mesh = trimesh.Trimesh(v, f, process=False)
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector
        ray = RayMeshIntersector(mesh)
    except Exception:  # embree missing: trimesh's own (slower) caster
        ray = mesh.ray

    def cast(o, dirs):
        t = np.full(len(o), np.inf)
        fi = np.full(len(o), -1, np.int64)
        if len(o) == 0:
            return t, fi
        loc, ir, it = ray.intersects_location(o, dirs, multiple_hits=False)
        if len(ir):
            t[ir] = np.einsum("ij,ij->i", loc - o[ir], dirs[ir])
            fi[ir] = it
        return t, fi

    return cast


def omitted_light(v, f, d, E, eta, sigma_t, planar, *, n_rays=20000, seed=7, trace_rays=None) -> dict:
    """Fraction of the first-collision source that the tables leave out, per RGB channel.

    Traces `n_rays` entry points (chosen in proportion to the refracted power) along their
    uncollided beams. At the k-th surface meeting, a fraction R stays inside (reflected) and 1-R
    leaves; leaving light that hits the object again (concave shapes) is also left out. The
    source each beam segment deposits is its power times (1 - exp(-sigma_t L)). Returns
    included/omitted source per channel and their ratio (the relative error in the scattered
    source, an estimate of the image's relative bias of this origin)."""
    rng = np.random.default_rng(seed)
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(nrm, axis=1)
    nrm = nrm / np.maximum(2 * area, 1e-300)[:, None]
    cos_i = -(nrm @ d)
    lit = cos_i > 1e-12
    power = np.where(lit, area * np.maximum(cos_i, 0) * (1.0 - optics.fresnel_dielectric(eta, np.clip(cos_i, 0, 1))), 0.0)
    st = np.asarray(sigma_t, float)
    if power.sum() <= 0:
        return {"included": [0.0] * 3, "omitted": [0.0] * 3, "fraction": [0.0] * 3, "rays": 0}
    cast = trace_rays or _embree_caster(v, f)
    fi = rng.choice(len(f), size=n_rays, p=power / power.sum())
    u, w2 = rng.random(n_rays), rng.random(n_rays)
    s = np.sqrt(u)
    p = (1 - s)[:, None] * tri[fi, 0] + (s * (1 - w2))[:, None] * tri[fi, 1] + (s * w2)[:, None] * tri[fi, 2]
    dirs, _, _ = refract_in(d, nrm[fi], eta)
    scale = float(np.ptp(v, axis=0).max())
    eps = 1e-6 * scale
    weight = np.ones(n_rays)                   # uncollided power fraction (grey part, Fresnel products)
    atten = np.ones((n_rays, 3))               # exp(-sigma_t L) so far, per channel
    included = np.zeros(3)
    omitted = np.zeros(3)
    alive = np.ones(n_rays, bool)
    for bounce in range(8):
        idx = np.nonzero(alive)[0]
        if len(idx) == 0:
            break
        t, hit = cast(p[idx] + eps * dirs[idx], dirs[idx])
        t = np.where(np.isfinite(t), t + eps, 0.0)
        seg = atten[idx] * (1.0 - np.exp(-st[None, :] * t[:, None])) * weight[idx, None]
        # segment 0 is the direct beam (always included); segment 1 (one reflection) is included
        # only for planar objects
        if bounce == 0 or (bounce == 1 and planar):
            included += seg.sum(0)
        else:
            omitted += seg.sum(0)
        ok = hit >= 0
        atten[idx] *= np.exp(-st[None, :] * t[:, None])
        hp = p[idx] + dirs[idx] * t[:, None]
        n_hit = nrm[np.maximum(hit, 0)]
        c = np.einsum("ij,ij->i", dirs[idx], n_hit)
        R = fresnel_internal(eta, c)
        # the part that leaves: does it meet the object again?
        out_dir = _refract_out(dirs[idx], n_hit, eta)
        t2, hit2 = cast(hp + eps * n_hit, out_dir)
        reenter = ok & (hit2 >= 0) & (R < 1.0)
        if not (planar and bounce == 0):   # planar objects: the direct beam's re-entry is a chain beam
            omitted += (atten[idx] * (weight[idx] * (1.0 - R) * reenter)[:, None]).sum(0)
        weight[idx] *= np.where(ok, R, 0.0)
        dirs[idx] = dirs[idx] - 2.0 * c[:, None] * n_hit
        p[idx] = hp
        alive[idx] = ok & (weight[idx] * atten[idx].max(axis=1) > 1e-9)
    # what is still alive after the last bounce would deposit at most its remaining power
    omitted += (atten * weight[:, None])[alive].sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(included > 0, omitted / included, 0.0)
    return {"included": (included / n_rays).tolist(), "omitted": (omitted / n_rays).tolist(),
            "fraction": frac.tolist(), "rays": int(n_rays),
            "definition": "left-out first-collision source / included first-collision source, per RGB "
                          "channel; the re-entering part is counted at full (upper bound)"}


def _refract_out(dirs, n, eta):
    """Directions leaving through outward normals n (where not totally reflected; else reflect)."""
    c = np.einsum("ij,ij->i", dirs, n)  # > 0 inside -> out
    st2 = eta * eta * (1.0 - c * c)
    ct = np.sqrt(np.maximum(0.0, 1.0 - st2))
    out = eta * dirs + (ct - eta * c)[:, None] * n
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)
    return out
