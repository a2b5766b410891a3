"""Light chains: the uncollided light's paths through the smooth boundary, found and tabled.

A *chain* is the sequence of surface events that parallel light undergoes before its first
collision in the medium: T refraction in, R internal reflection, O refraction out, X reflection
off the outside, each at a plane of the mesh (coplanar triangles form one plane). On a flat-faced
mesh every chain is again a parallel beam, so a medium vertex x receives it along a fixed
direction with a fixed irradiance (normal to the beam) times exp(-sigma_t x inside length), when
tracing back from x along the chain's directions meets its planes in order and the first plane
sees the light.

This module
- traces the uncollided light from every lit face with Fresnel *splitting* (both branches at
  every event) up to `max_events` events, and returns the chains found with the first-collision
  source each deposits (`discover`);
- computes a chain's direction and irradiance from its planes exactly (`chain_beam`);
- encodes a chain as a 64-bit key (plane ids and events), so the integrator's light walk can tell
  a tabled chain from one it must carry itself (`key_of`).

Which chains are tabled (`select`): every chain found with at most `max_events` events whose
source reaches `min_source` of the incident power. A chain not found or not tabled is not lost:
the light walk carries it for every path with a straight medium link; only its single-scattered
part (and paths whose every medium link is specular) is left out, and `discover` says how much
source such chains hold.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.physics import optics

EVENTS = "TROX"          # event index 0..3 in keys (T=0, R=1, O=2, X=3)
EVENT_T, EVENT_R, EVENT_O, EVENT_X = range(4)
INSIDE_AFTER = {"T": True, "R": True, "O": False, "X": False}
KEY_OFFSET = 1           # added to a finished key, so that no key is 0


# The chain key is defined here once and used by the discovery (numpy), `key_of` (Python ints) and
# the integrator's light walk (Dr.Jit integers) alike: `key_digit` and `key_push` are plain
# arithmetic on whatever integer type they are given.
def key_digit(plane, event):
    """One event's digit: plane id x 4 + the event's index in EVENTS."""
    return plane * 4 + event


def key_push(key, digit, base):
    """The key so far with one more event's digit appended (the first event most significant)."""
    return key * base + digit


def key_base(n_planes: int) -> int:
    return 4 * int(n_planes)


def key_of(planes, events, n_planes: int) -> int:
    """A chain's key: digits (plane * 4 + event) in base 4 n_planes, first event most significant,
    plus KEY_OFFSET so that no key is 0. Fits 64 bits for up to `max_key_events(n_planes)` events."""
    base = key_base(n_planes)
    k = 0
    for p, e in zip(planes, events):
        k = key_push(k, key_digit(int(p), EVENTS.index(e)), base)
    return k + KEY_OFFSET


def max_key_events(n_planes: int) -> int:
    base = key_base(n_planes)
    n = 0
    while base ** (n + 1) + 1 < 2 ** 63:
        n += 1
    return n


def _refract(dirs, n, eta_ratio):
    """Refract unit `dirs` through surfaces with unit normals `n` facing against them, with
    eta_ratio = n_from / n_to. Returns (out dirs, cos_i, cos_t, tir mask)."""
    cos_i = -np.einsum("ij,ij->i", dirs, n)
    eta_ratio = np.broadcast_to(np.asarray(eta_ratio, float), cos_i.shape)
    s2 = eta_ratio * eta_ratio * (1.0 - cos_i * cos_i)
    tir = s2 >= 1.0
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - s2))
    out = eta_ratio[:, None] * dirs + (eta_ratio * cos_i - cos_t)[:, None] * n
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)
    return out, cos_i, cos_t, tir


def _fresnel(eta, cos_i, inside):
    """Unpolarised Fresnel reflectance at cos_i (>= 0) from outside or from inside."""
    return np.where(inside, optics.fresnel_internal(eta, cos_i), optics.fresnel_dielectric(eta, np.clip(cos_i, 0, 1)))


@dataclass(frozen=True)
class BeamChain:
    """One tabled chain of surface events from the light into the medium: the planes it meets,
    its events there (T: refraction in, R: internal reflection, X: external reflection, O:
    refraction out), the beam direction after each event and its irradiance factor (per unit
    incident irradiance, normal to the final beam). Its `legs` are what the integrator walks
    back from a vertex in the final beam to the light: one straight leg per earlier event."""

    planes: tuple
    events: str
    dirs: tuple
    factor: float

    @classmethod
    def of(cls, d, normals, planes, events, eta) -> "BeamChain":
        dirs, factor = chain_beam(d, normals, planes, events, eta)
        return cls(tuple(planes), events, tuple(dirs), factor)

    def legs(self, normals):
        """(direction, offset normal, plane to reach, inside) per leg, walked backwards: from
        event k's plane back along the beam before it to plane k-1 (k = K-1 .. 1)."""
        for k in range(len(self.planes) - 1, 0, -1):
            side_inside = self.events[k] in "RO"      # the segment before event k lies inside
            yield (self.dirs[k], normals[self.planes[k]] * (-1.0 if side_inside else 1.0),
                   self.planes[k - 1], 1.0 if side_inside else 0.0)


def chain_beam(d, normals, planes, events, eta):
    """The chain's beam direction after each event (K + 1 directions, the first the light's)
    and its irradiance normal to the final beam per unit incident irradiance (0 when the chain is
    impossible: a refraction beyond the critical angle, a plane met from the wrong side)."""
    b = np.asarray(d, float) / np.linalg.norm(d)
    dirs = [b]
    factor = 1.0
    inside = False
    for p, e in zip(planes, events):
        n = normals[p]
        c = float(b @ n)
        if (inside and c <= 0) or (not inside and c >= 0):
            return dirs, 0.0
        if e in "RX":
            r = float(_fresnel(eta, np.array([abs(c)]), inside)[0])
            factor *= r
            b = b - 2.0 * c * n
        else:
            nn = -n if inside else n
            out, ci, ct, tir = _refract(b[None], nn[None], eta if inside else 1.0 / eta)
            if tir[0]:
                return dirs, 0.0
            r = float(_fresnel(eta, np.array([ci[0]]), inside)[0])
            factor *= (1.0 - r) * ci[0] / max(ct[0], 1e-12)
            b = out[0]
            inside = not inside
        if (e in "TR") != inside:
            return dirs, 0.0
        dirs.append(b / np.linalg.norm(b))
    return dirs, factor


@dataclass
class Discovery:
    chains: dict          # key -> {"planes": tuple, "events": str, "source": (3,) per unit irradiance}
    total_source: np.ndarray   # (3,) first-collision source of all light traced (up to max_events)
    beyond: np.ndarray    # (3,) uncollided power still inside after max_events events (upper bound)
    incident: float       # power entering the object's lit faces per unit irradiance (grey)
    rays: int


def discover(v, f, planes, d, medium, *, max_events: int = 3, per_face: int = 7) -> Discovery:
    """Trace the uncollided light from `per_face` points of every lit triangle (its centroid and
    points pulled towards each vertex and edge midpoint) with Fresnel splitting, up to
    `max_events` events; a start point the light cannot see is dropped. The source of a segment
    is its power x (1 - exp(-sigma_t length)) per channel. planes: (plane id per face, number of
    planes); d: the light's travel direction; medium: (eta, sigma_t RGB 1/mm); rays by
    trimesh/embree on this mesh."""
    pid, n_planes = planes
    eta, sigma_t = medium
    v = np.asarray(v, float)
    f = np.asarray(f, np.int64)
    d = np.asarray(d, float) / np.linalg.norm(d)
    st = np.asarray(sigma_t, float)
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(nrm, axis=1)
    nrm = nrm / np.maximum(2 * area, 1e-300)[:, None]
    cast = _embree_caster(v, f)
    eps = 1e-6 * float(np.ptp(v, axis=0).max())
    p, fi, w, incident = _start_points(tri, nrm, area, d, per_face, cast, eps)
    n0 = len(p)
    paths = _Paths(p, np.broadcast_to(d, p.shape).copy(), np.zeros(n0, bool), np.ones((n0, 3)),
                   np.full((n0, max_events), -1, np.int64), np.full((n0, max_events), -1, np.int64), w, fi.copy())
    chains: dict = {}
    total = np.zeros(3)
    beyond = np.zeros(3)
    for k in range(max_events):
        if len(paths.p) == 0:
            break
        # the event at face `face` (p lies on it): split into reflection and refraction
        n = nrm[paths.face]
        c = np.einsum("ij,ij->i", paths.dirs, n)
        ok = np.where(paths.inside, c > 0, c < 0)
        paths, n, c = paths.take(ok), n[ok], c[ok]
        b = _split(paths, n, c, pid[paths.face], k, eta)
        off = np.where(b.inside[:, None], -1.0, 1.0) * b.face_normal * eps
        t, hit = cast(b.p + off, b.dirs)
        fin = np.isfinite(t) & (hit >= 0)
        t = np.where(fin, t, 0.0)
        # source of inside segments, per chain
        src = (b.w[:, None] * b.atten * (1.0 - np.exp(-st[None, :] * t[:, None]))) * b.inside[:, None]
        total += src.sum(0)
        if np.any(b.inside):
            _add_sources(chains, np.nonzero(b.inside)[0], b.planes, b.events, src, k, n_planes)
        b.atten = b.atten * np.where(b.inside[:, None], np.exp(-st[None, :] * t[:, None]), 1.0)
        alive = fin & (b.w * b.atten.max(axis=1) > 1e-12)
        if k == max_events - 1:
            beyond += (b.w[:, None] * b.atten)[alive & b.inside].sum(0)
        b.p, b.face = b.p + off + b.dirs * t[:, None], hit
        paths = b.take(alive)
    return Discovery(chains, total, beyond, incident, int(n0))


@dataclass
class _Paths:
    """The discovery's paths at one event: points, directions, inside flags, attenuations (RGB),
    the plane and the event code of each event so far, power weights, and the face each point
    lies on (after a split: the face it leaves, whose normal is `face_normal`)."""

    p: np.ndarray
    dirs: np.ndarray
    inside: np.ndarray
    atten: np.ndarray
    planes: np.ndarray
    events: np.ndarray
    w: np.ndarray
    face: np.ndarray
    face_normal: np.ndarray | None = None

    def take(self, sel) -> "_Paths":
        return _Paths(*(None if a is None else a[sel] for a in (self.p, self.dirs, self.inside, self.atten, self.planes,
                                                                self.events, self.w, self.face, self.face_normal)))


def _split(paths: _Paths, n, c, plane_k, k: int, eta) -> _Paths:
    """Fresnel splitting at event k: every path becomes its reflection (weight R) and its
    refraction (weight 1 - R, none beyond the critical angle), recorded as plane `plane_k` and
    the event's code; branches of weight 0 are dropped. n, c: the face normals and the cosines
    of the directions with them. The branches carry the face normal they split at."""
    inside = paths.inside
    R = _fresnel(eta, np.abs(c), inside)
    refl_dir = paths.dirs - 2.0 * c[:, None] * n
    nn = np.where(inside[:, None], -n, n)
    refr_dir, _, _, tir = _refract(paths.dirs, nn, np.where(inside, eta, 1.0 / eta))
    two = lambda a: np.concatenate([a, a])   # noqa: E731  (reflection first, then refraction)
    b = _Paths(two(paths.p), np.concatenate([refl_dir, refr_dir]), np.concatenate([inside, ~inside]), two(paths.atten),
               two(paths.planes), two(paths.events), np.concatenate([paths.w * R, paths.w * np.where(tir, 0.0, 1.0 - R)]),
               two(paths.face), two(n))
    b.planes[:, k] = two(plane_k)
    b.events[:, k] = np.concatenate([np.where(inside, EVENT_R, EVENT_X), np.where(inside, EVENT_O, EVENT_T)])
    return b.take(b.w > 0)


def _start_points(tri, nrm, area, d, per_face, cast, eps):
    """The discovery's start points on the lit triangles (barycentric patterns: the centroid,
    towards the vertices, towards the edge midpoints) that see the light, their triangles, their
    power weights, and the incident power."""
    cos_l = -(nrm @ d)
    lit = np.nonzero((cos_l > 1e-12) & (area > 0))[0]
    pats = [(1 / 3, 1 / 3, 1 / 3), (0.8, 0.1, 0.1), (0.1, 0.8, 0.1), (0.1, 0.1, 0.8),
            (0.45, 0.45, 0.1), (0.1, 0.45, 0.45), (0.45, 0.1, 0.45)][:max(1, per_face)]
    bary = np.asarray(pats)
    fi = np.repeat(lit, len(bary))
    bw = np.tile(bary, (len(lit), 1))
    p = np.einsum("ij,ijk->ik", bw, tri[fi])
    w = (area[fi] * cos_l[fi]) / len(bary)
    incident = float((area[lit] * cos_l[lit]).sum())
    t_sh, _ = cast(p + nrm[fi] * eps, -np.broadcast_to(d, p.shape).copy())
    seen = ~np.isfinite(t_sh)
    return p[seen], fi[seen], w[seen], incident


def _add_sources(chains: dict, idx, b_pl, b_evs, src, k: int, n_planes: int) -> None:
    """Add the inside segments `idx`'s sources to their chains (keyed by their first k + 1
    planes and events), creating the chains met for the first time."""
    digits = key_digit(b_pl[idx, :k + 1], b_evs[idx, :k + 1])
    keys = np.zeros(len(idx), np.int64)
    for j in range(k + 1):
        keys = key_push(keys, digits[:, j], key_base(n_planes))
    keys += KEY_OFFSET
    uk, first, inv = np.unique(keys, return_index=True, return_inverse=True)
    sums = np.zeros((len(uk), 3))
    np.add.at(sums, inv.ravel(), src[idx])
    for j, kk in enumerate(uk.tolist()):
        ent = chains.get(kk)
        if ent is None:
            i = idx[first[j]]
            chains[kk] = {"planes": tuple(int(x) for x in b_pl[i, :k + 1]),
                          "events": "".join(EVENTS[e] for e in b_evs[i, :k + 1]), "source": sums[j]}
        else:
            ent["source"] = ent["source"] + sums[j]


def select(disc: Discovery, min_source: float, skip_events=("T",)) -> list:
    """Keys of the chains to table: found, source >= min_source x incident power in some channel,
    and not a kind the tables hold otherwise (`skip_events`: the direct beams live in the grid)."""
    out = []
    for k, c in disc.chains.items():
        if c["events"] in skip_events:
            continue
        if float(np.max(c["source"])) >= min_source * disc.incident:
            out.append(k)
    return sorted(out)


def _embree_caster(v, f):
    """The discovery's default ray caster on this mesh: (origins, dirs) -> (t, face; inf, -1 on a miss)."""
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


