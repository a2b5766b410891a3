"""The uncollided light inside a smooth-dielectric object lit by one parallel light, as tables.

Each lit face P of a flat-faced mesh refracts the parallel light into a parallel beam inside the
object:
    direction  w_P = refract(d, n_P)                          (unit, into the object)
    irradiance E_P = E (1 - F(cos_i)) cos_i / cos_t           (normal to the beam, RGB)
A point x is lit by P's beam when the ray from x along -w_P first meets the surface on P (P's
refracted prism contains x, nothing in between) and P's entry point sees the light. The
refracted-NEE integrator (`refracted_nee/`) adds every such beam at every medium vertex.

What these tables hold, all in the (re-centred) coordinates of the Mitsuba scene, float64:
- *entries*: one direct beam per lit triangle (origin, dual barycentric basis, normal, w, E_P),
  then one entry per triangle of the last plane of every tabled chain (`chains.py`: light that
  reflects and refracts at the boundary before its first collision, found by tracing the
  uncollided light with Fresnel splitting), with the chain's *legs*: the planes that tracing
  back from x along the chain's directions must meet, in order, each checked by a ray;
- a uniform grid over the object listing, per cell, every entry whose refracted prism may
  overlap the cell (conservative: a cell is dropped only when it lies wholly outside the prism),
  less the pairs whose term is 0 at every point of the cell (`beam_pruning.py`: a leg that
  misses its plane, or a cast that a wall blocks, from the whole cell);
- `tabled_keys`: the chains the entries hold (64-bit keys), so that the light walk of the
  integrator carries exactly the others;
- `chains`: the source each kind of chain holds, tabled or not (`omitted`: the untabled part,
  whose single scattering the estimator leaves out).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harness.physics import optics
from harness.reference import beam_pruning
from harness.reference import chains as chains_mod

PRUNE = 1e-5               # beam terms below this fraction of the incident irradiance are dropped
PLANAR_MAX_PLANES = 24       # up to this many planes: one-reflection beams are exact (ray-cast)
# The candidate grids have 4 ceil(c F^(1/3) / 4) cells per axis, F the entries (faces), within
# [MIN_GRID, MAX_GRID]. The beam tables' c: 4 (the sphere's 20,480 faces: 88^3, 13-20 candidates per
# cell) renders 1.2x faster than 2 (44^3, 33-50) and builds in 15-28 s once (cached); BENCHMARKS.md.
BEAM_GRID_CELLS_PER_ROOT = 4.0
CAMERA_GRID_CELLS_PER_ROOT = 2.0   # a finer camera grid did not speed the light tracer (BENCHMARKS.md)
MIN_GRID = 32                # cells per axis at least (measured on the u_block: 22-60 entries, one cell listing them
                             # all -> 2.7-13 candidates per cell, renders 1.5-1.9x faster, the same images)
MAX_GRID = 96


fresnel_internal = optics.fresnel_internal   # light inside meeting the boundary (1 beyond the critical angle)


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
    convex: bool = True
    omitted: dict = field(default_factory=dict)
    n_direct: int = 0
    first_normal: np.ndarray | None = None
    legs: dict = field(default_factory=dict)
    tabled_keys: np.ndarray | None = None
    key_base: int = 0
    key_events: int = 0
    chains: dict = field(default_factory=dict)
    entry_chains: list = field(default_factory=list)   # per entry: (plane ids, events)
    prism: np.ndarray | None = None   # (F, 3, 4): s, alpha, beta as affine functions of x


    def to_bytes(self) -> bytes:
        """The tables as one .npz (arrays; the rest as JSON), for the on-disk cache."""
        import dataclasses
        import io
        import json

        arrays, meta = {}, {}
        for f in dataclasses.fields(self):
            val = getattr(self, f.name)
            if isinstance(val, np.ndarray):
                arrays[f.name] = val
            elif f.name == "legs":
                arrays.update({"legs." + k: np.asarray(x) for k, x in val.items()})
            else:
                meta[f.name] = val
        meta["entry_chains"] = [[list(p), e] for p, e in self.entry_chains]
        arrays["meta.json"] = np.frombuffer(json.dumps(meta, default=float).encode(), np.uint8)
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> "BeamTables":
        import io
        import json

        with np.load(io.BytesIO(data)) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(bytes(arrays.pop("meta.json")).decode())
        meta["entry_chains"] = [(tuple(p), e) for p, e in meta["entry_chains"]]
        legs = {k[5:]: arrays.pop(k) for k in list(arrays) if k.startswith("legs.")}
        return cls(**arrays, **meta, legs=legs)

    def summary(self) -> dict:
        counts = np.diff(self.cell_start)
        return {"lit_faces": int(self.n_direct), "planes": self.n_planes, "planar": self.planar,
                "convex": self.convex, "chain_entries": int(len(self.v0) - self.n_direct),
                "tabled_chains": int(len(self.tabled_keys)) if self.tabled_keys is not None else 0,
                "chains": self.chains,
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


def _overlaps(centres, half, S, Al, Be, s_max, AB=None):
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
    ab_lo, _ = rng(AB if AB is not None else np.concatenate([Al[:, :3] + Be[:, :3], (Al[:, 3] + Be[:, 3])[:, None]],
                                                             axis=1))
    return (s_hi > 0) & (s_lo < s_max[None, :]) & (a_hi >= 0) & (b_hi >= 0) & (ab_lo <= 1)


def _grid(prisms, s_max, lo, hi, grid_dims=None, cells_per_root=CAMERA_GRID_CELLS_PER_ROOT):
    """Conservative candidate lists (CSR) over a uniform grid: cell c lists face f unless the
    cell lies wholly outside f's refracted prism (or wholly beyond s_max along its beam). Built in
    two levels (coarse cells, then 4^3 sub-cells of each) to keep the pair tests few. Without
    grid_dims: 4 ceil(cells_per_root F^(1/3) / 4) cells per axis, within [MIN_GRID, MAX_GRID].
    prisms: (S, Al, Be, AB) plane coefficients per face (`prism_coefficients`; AB None: Al + Be)."""
    S, Al, Be, AB = prisms
    F = len(S)
    ext = np.maximum(hi - lo, 1e-9)
    if grid_dims is None:
        k = int(np.clip(np.ceil(cells_per_root * F ** (1.0 / 3.0) / 4.0), 1, MAX_GRID // 4))  # coarse cells per axis
        grid_dims = np.full(3, max(4 * k, MIN_GRID))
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
                       s_max[s:s + 512], None if AB is None else AB[s:s + 512])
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
        ab_lo, _ = rng1(AB if AB is not None else np.concatenate([Al[:, :3] + Be[:, :3], (Al[:, 3] + Be[:, 3])[:, None]],
                                                                 axis=1))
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


def camera_grid(vertices, faces, cam_origin, eta, *, grid_dims=None):
    """Candidate faces for connecting a medium point y to the pinhole through one refraction:
    per grid cell, every camera-facing triangle F whose refracted camera frustum may reach the
    cell. The frustum {c + t w(c): c in F}, w(c) = refract(c - o), is bounded by the prism of F
    along the centroid's refracted direction w_c whose triangle grows with the depth s along
    w_c by the largest lateral drift of the corner and edge-midpoint directions (x 1.5): an
    affine bound, so the same conservative grid as the light's beams. Returns (origin, cell,
    dims, CSR start, face ids)."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    o = np.asarray(cam_origin, float)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    n = n / np.maximum(area2, 1e-300)[:, None]
    cen = tri.mean(axis=1)
    facing = np.nonzero((area2 > 1e-300) & (np.einsum("ij,ij->i", n, o[None] - cen) > 0))[0]
    tri, n, cen = tri[facing], n[facing], cen[facing]

    def w_at(pts):
        dd = pts - o[None]
        dd /= np.linalg.norm(dd, axis=1, keepdims=True)
        w, _, _ = _refract_dirs(dd, n, eta)
        return w
    wc = w_at(cen)
    drift = np.zeros(len(facing))
    for pts in (tri[:, 0], tri[:, 1], tri[:, 2], 0.5 * (tri[:, 0] + tri[:, 1]), 0.5 * (tri[:, 1] + tri[:, 2]),
                0.5 * (tri[:, 2] + tri[:, 0])):
        w = w_at(pts)
        ratio = np.einsum("ij,ij->i", wc, n) / np.minimum(np.einsum("ij,ij->i", w, n), -1e-12)
        drift = np.maximum(drift, np.linalg.norm(w * ratio[:, None] - wc, axis=1))
    drift = 1.5 * drift + 1e-6
    a, b = _dual_basis(tri)
    S, Al, Be = prism_coefficients(tri[:, 0], a, b, n, wc)
    ma = (drift * np.linalg.norm(a, axis=1))[:, None]
    mb = (drift * np.linalg.norm(b, axis=1))[:, None]
    mg = (drift * np.linalg.norm(a + b, axis=1))[:, None]
    Al2, Be2 = Al + ma * S, Be + mb * S
    AB = np.concatenate([Al[:, :3] + Be[:, :3], (Al[:, 3] + Be[:, 3])[:, None]], axis=1) - mg * S
    lo, hi = v.min(axis=0), v.max(axis=0)
    pad = 1e-4 * float(np.ptp(v, axis=0).max())
    s_max = np.full(len(facing), np.inf)
    go, gc, gd, start, cf = _grid((S, Al2, Be2, AB), s_max, lo - pad, hi + pad, grid_dims)
    return go, gc, gd, start, facing[cf].astype(np.uint32)


def _refract_dirs(d, n, eta):
    """Refract unit travel directions d (N, 3) into faces with outward normals n (N, 3) from
    outside into a medium of relative index eta."""
    e = float(eta)
    cos_i = -np.einsum("ij,ij->i", d, n)
    inv = 1.0 / e
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - inv * inv * (1.0 - cos_i * cos_i)))
    w = inv * d + (inv * cos_i - cos_t)[:, None] * n
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    return w, cos_i, cos_t


BUILD_VERSION = 8          # bump when build() changes what it returns: part of the on-disk key
# 3: at least 32^3 cells (small and planar meshes had one cell listing every entry; same images)
# 4: a finer grid for tessellated meshes (BEAM_GRID_CELLS_PER_ROOT 4, was 2; same expectation)
CHAIN_MIN_SOURCE = 1e-5     # a found chain is tabled when its source reaches this x the incident power
PLANAR_MAX_EVENTS = 4       # chains of up to this many surface events are tabled on planar objects
MESH_MAX_EVENTS = 2         # ... and on tessellated meshes
DISCOVERY_POINTS = 40000    # start points of the chain discovery (at least 7 per lit face)


def build(vertices, faces, light_dir, irradiance, eta, sigma_t, *, grid_dims=None, prune=True) -> BeamTables:
    """Beam tables for a closed, outward-facing triangle mesh (vertices (V, 3), faces (F, 3)).

    light_dir: unit travel direction; irradiance: RGB normal to the beam; sigma_t: RGB 1/mm.
    The entries are the direct beams (one per lit triangle) and the tabled chains (`chains.py`:
    found by tracing the uncollided light with Fresnel splitting; one entry per triangle of the
    chain's last plane), all listed in one candidate grid (grid_dims forces it; (1, 1, 1): the
    brute-force loop), less the grid pairs that add nothing (`beam_pruning.py`) unless prune is
    off. Chains of up to PLANAR_MAX_EVENTS (planar objects) or MESH_MAX_EVENTS events are found
    (trimesh/embree rays on this mesh) and tabled where their source reaches CHAIN_MIN_SOURCE."""
    v, f = np.asarray(vertices, float), np.asarray(faces, np.int64)
    d, E = np.asarray(light_dir, float) / np.linalg.norm(light_dir), np.asarray(irradiance, float)
    tri, nrm, keep, scale = _triangles(v, f)
    pid, n_planes = plane_ids(nrm, np.einsum("ij,ij->i", nrm, tri[:, 0]), scale)
    planar = n_planes <= PLANAR_MAX_PLANES
    convex = is_convex(v, f)
    lit = keep & ((nrm @ d) < -1e-12)
    li = np.nonzero(lit)[0]
    w, cos_i, cos_t = refract_in(d, nrm[li], eta)
    T = 1.0 - optics.fresnel_dielectric(eta, cos_i)
    irr = E[None, :] * (T * cos_i / np.maximum(cos_t, 1e-12))[:, None]
    # ---- the chains: found, tabled, one entry per triangle of the chain's last plane
    K = PLANAR_MAX_EVENTS if planar else MESH_MAX_EVENTS
    K = min(K, chains_mod.max_key_events(n_planes))
    per_face = int(np.clip(np.ceil(DISCOVERY_POINTS / max(len(li), 1)), 7, 4000))
    disc = chains_mod.discover(v, f, (pid, n_planes), d, (eta, sigma_t), max_events=K, per_face=per_face)
    plane_normal, plane_point = _plane_table(tri, nrm, pid, n_planes)
    tri_of_plane = [np.nonzero((pid == k) & keep)[0] for k in range(n_planes)]
    ent = _chain_entries(disc, chains_mod.select(disc, CHAIN_MIN_SOURCE), d, E, eta, plane_normal, tri_of_plane)
    tabled = ent["tabled"]
    n_direct = len(li)
    faces_all = np.concatenate([li, np.asarray(ent["face"], np.int64)])
    w_all = np.concatenate([w, np.asarray(ent["w"], float).reshape(-1, 3)])
    irr_all = np.concatenate([irr, np.asarray(ent["irr"], float).reshape(-1, 3)])
    n_all = nrm[faces_all]
    first_n = np.concatenate([nrm[li], np.asarray(ent["first_n"], float).reshape(-1, 3)])
    a, b = _dual_basis(tri[faces_all])
    lo, hi = v.min(axis=0), v.max(axis=0)
    pad = 1e-4 * scale
    S, Al, Be = prism_coefficients(tri[faces_all, 0], a, b, n_all, w_all)
    go, gc, gd, start, cf = _grid((S, Al, Be, None), _reach_mm(irr_all, E, sigma_t), lo - pad, hi + pad, grid_dims,
                                  cells_per_root=BEAM_GRID_CELLS_PER_ROOT)
    legs = _legs_table(ent, n_direct)
    if prune:
        start, cf, _ = beam_pruning.prune_pairs((go, gc, gd, start, cf), (n_direct, S, w_all, pid[faces_all], d,
                                                                               convex), legs, (
            plane_normal, plane_point, [tri[(pid == k) & keep] for k in range(n_planes)]), scale)
    tables = BeamTables(tri[faces_all, 0], a, b, n_all, w_all, irr_all, go, gc, gd, start, cf, pid, n_planes, planar,
                        convex=convex, prism=np.stack([S, Al, Be], axis=1))
    tables.n_direct = n_direct
    tables.entry_chains = [((int(pid[fi_]),), "T") for fi_ in li] + ent["chain"]
    tables.first_normal = first_n
    tables.legs = legs
    direct_keys = [chains_mod.key_of([int(p)], "T", n_planes) for p in np.unique(pid[li])]
    tables.tabled_keys = np.unique(np.asarray(direct_keys + tabled, np.uint64))
    tables.key_base = chains_mod.key_base(n_planes)
    tables.key_events = K
    tables.chains = _chain_summary(disc, set(tabled), K)
    tables.omitted = tables.chains["untabled"]
    return tables


def _triangles(v, f):
    """Per face: its corners (F, 3, 3), unit outward normal, whether it has an area, and the
    object's size (its bounding box's largest side)."""
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(nrm, axis=1)
    keep = area2 > 1e-300
    nrm = nrm / np.maximum(area2, 1e-300)[:, None]
    return tri, nrm, keep, float(np.ptp(v, axis=0).max())


def _reach_mm(irr_all, E, sigma_t):
    """Per entry, s_max: beyond it along its beam the entry's light is below PRUNE of the incident
    irradiance in every channel; the source left out that way is at most PRUNE of the beam's
    (exactly: integral of exp(-sigma s) beyond s_max / integral from 0)."""
    st_min = max(float(np.min(sigma_t)), 1e-12)
    ratio = np.maximum(irr_all.max(axis=1) / max(float(E.max()), 1e-300), 1e-300)
    return np.maximum(np.log(ratio / PRUNE), 0.0) / st_min


def _legs_table(ent: dict, n_direct: int) -> dict:
    """The back-trace legs of every entry, flat: entry i's are start[i]..start[i + 1] (the
    direct beams have none)."""
    legs_per_entry = np.concatenate([np.zeros(n_direct, np.int64), np.diff(ent["leg_start"])])
    ls = np.concatenate([[0], np.cumsum(legs_per_entry)]).astype(np.uint32)
    return {"start": ls, "dir": np.asarray(ent["leg_dir"], float).reshape(-1, 3),
            "off": np.asarray(ent["leg_off"], float).reshape(-1, 3), "plane": np.asarray(ent["leg_plane"], np.uint32),
            "inside": np.asarray(ent["leg_inside"], float)}


def _chain_entries(disc, selected, d, E, eta, plane_normal, tri_of_plane) -> dict:
    """The selected chains as grid entries: each chain (a `chains.BeamChain`) that light can
    follow gives one entry per triangle of its last plane, with its back-trace legs."""
    out = {k: [] for k in ("face", "w", "irr", "first_n", "chain", "tabled", "leg_dir", "leg_off", "leg_plane",
                           "leg_inside")}
    out["leg_start"] = [0]
    for key in selected:
        c = disc.chains[key]
        chain = chains_mod.BeamChain.of(d, plane_normal, c["planes"], c["events"], eta)
        if chain.factor <= 0.0:
            continue
        out["tabled"].append(key)
        for t_ in tri_of_plane[chain.planes[-1]]:
            out["chain"].append((c["planes"], c["events"]))
            out["face"].append(t_)
            out["w"].append(chain.dirs[-1])
            out["irr"].append(E * chain.factor)
            out["first_n"].append(plane_normal[chain.planes[0]])
            for leg_dir, leg_off, leg_plane, inside in chain.legs(plane_normal):
                out["leg_dir"].append(leg_dir)
                out["leg_off"].append(leg_off)
                out["leg_plane"].append(leg_plane)
                out["leg_inside"].append(inside)
            out["leg_start"].append(len(out["leg_dir"]))
    return out


def _chain_summary(disc, tabled: set, K: int) -> dict:
    """What the chain discovery found: source per event signature, tabled or not, per unit
    incident power; `untabled` is what the tables leave to the light walk (which carries it for
    every path with a straight medium link) plus what lies beyond K events."""
    inc = max(disc.incident, 1e-300)
    by = {}
    untabled = np.asarray(disc.beyond, float).copy()
    for k, c in disc.chains.items():
        e = c["events"]
        row = by.setdefault(e, {"chains": 0, "tabled": 0, "source": np.zeros(3), "tabled_source": np.zeros(3)})
        row["chains"] += 1
        row["source"] = row["source"] + c["source"] / inc
        if k in tabled or e == "T":
            row["tabled"] += 1
            row["tabled_source"] = row["tabled_source"] + c["source"] / inc
        else:
            untabled += c["source"]
    total = np.asarray(disc.total_source, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(total > 0, untabled / total, 0.0)
    return {"by_events": {e: {"chains": r["chains"], "tabled": r["tabled"], "source": r["source"].tolist(),
                              "tabled_source": r["tabled_source"].tolist()} for e, r in sorted(by.items())},
            "max_events": K, "start_points": disc.rays,
            "untabled": {"fraction": frac.tolist(), "source": (untabled / inc).tolist(),
                         "definition": "first-collision source in chains the tables do not hold (found but below "
                                       "the threshold, or beyond max_events) / all first-collision source found, "
                                       "per RGB channel. The light walk carries it for every path with a straight "
                                       "medium link; its single scattering is left out"}}


def _plane_table(tri, nrm, pid, n_planes):
    normals = np.zeros((n_planes, 3))
    points = np.zeros((n_planes, 3))
    for k in range(n_planes):
        j = np.nonzero(pid == k)[0][0]
        normals[k], points[k] = nrm[j], tri[j, 0]
    return normals, points
