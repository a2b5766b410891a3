"""A mesh as the path tracer needs it, checked and repaired: closed, consistently wound and
outward-facing (`check` reports each property, its bodies and cavities: an inward shell inside a
body is a cavity, one inside no body is refused), and `repair` fixes what it can (merging,
winding, holes filled by fans, and a reconstruction where asked). The CSG helpers (manifold3d)
serve the procedural solids too."""
from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import trimesh

# Meshes above this many faces say what is taking the time (stderr) while they load and check.
SLOW_FACES = 200_000


def _notice(text: str) -> None:
    """A line on stderr about slow mesh work (the CLI's stdout stays the results)."""
    import sys

    print(text, file=sys.stderr, flush=True)


def _manifold(m: trimesh.Trimesh):
    import manifold3d

    return manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(m.vertices, np.float32),
                                               tri_verts=np.asarray(m.faces, np.uint32)))


def _from_manifold(mf) -> trimesh.Trimesh:
    out = mf.to_mesh()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=True)


@dataclass(frozen=True)
class MeshReport:
    path: str
    triangles: int
    watertight: bool
    winding_consistent: bool
    volume: float
    outward: bool
    open_edges: int
    bodies: int
    overlapping: bool = False
    nonmanifold_edges: int = 0      # edges shared by more than two faces
    degenerate_faces: int = 0       # faces of zero area (harmless in a closed mesh: no ray hits them; reported)
    cavities: int = 0               # inward shells inside a body: voids of a hollow solid
    stray_inward: int = 0           # inward shells inside no body: wound the wrong way

    CAVITY_NOTE = ("the path tracer renders the voids (light leaves the medium at their walls and re-enters "
                   "across them); the TSM and the straight-path integrator see the outer surface only, so the "
                   "voids are part of the model error they are measured on")

    @property
    def closed_volume(self) -> bool:
        return (self.watertight and self.winding_consistent and self.outward and not self.overlapping
                and self.nonmanifold_edges == 0 and self.stray_inward == 0)

    def problems(self) -> list[str]:
        out = []
        if self.open_edges:
            out.append(f"not closed: {self.open_edges} open (boundary) edges")
        if self.nonmanifold_edges:
            out.append(f"non-manifold: {self.nonmanifold_edges} edges are shared by more than two faces (inside and "
                       "outside are ambiguous there)")
        if not self.watertight and not self.open_edges and not self.nonmanifold_edges:
            out.append("not closed")
        if not self.winding_consistent:
            out.append("winding is inconsistent between neighbouring triangles")
        if self.watertight and self.winding_consistent and not self.outward:
            out.append("faces point inward (negative volume); `tsmh mesh repair` flips them")
        if self.stray_inward:
            out.append(f"{self.stray_inward} inward-facing shell(s) lie inside no body (neither a solid nor a "
                       "cavity); flip them so that they face outward (`tsmh mesh repair` fixes a single shell)")
        if self.overlapping:
            out.append(f"its {self.bodies} closed bodies overlap, so the medium would count twice where they do; "
                       "merge them into one solid (a boolean union)")
        return out


def check(mesh: trimesh.Trimesh, path: str = "<mesh>") -> MeshReport:
    """What keeps `mesh` from bounding a medium. This one check serves every renderer
    (scene_geometry refuses a mesh that fails it for the TSM, the dipole and the path tracer)."""
    if len(mesh.faces) > SLOW_FACES:
        _notice(f"checking {path} ({len(mesh.faces):,} faces) ...")
    edges = mesh.edges_sorted
    _, counts = np.unique(edges, axis=0, return_counts=True)
    open_edges = int(np.sum(counts == 1))
    nonmanifold = int(np.sum(counts > 2))
    degenerate = int(np.sum(mesh.area_faces <= 1e-12 * max(float(mesh.area), 1e-300)))
    vol = float(mesh.volume) if mesh.is_watertight else float("nan")
    parts = mesh.split(only_watertight=False) if len(mesh.faces) < 300000 else None
    bodies = _bodies(parts) if parts is not None and mesh.is_watertight else Bodies()
    return MeshReport(path, int(len(mesh.faces)), bool(mesh.is_watertight),
                      bool(mesh.is_winding_consistent), vol,
                      bool(mesh.is_watertight and vol > 0), open_edges,
                      int(len(parts)) if parts is not None else -1,
                      bodies.overlapping, nonmanifold, degenerate, bodies.cavities, bodies.stray_inward)


@dataclass(frozen=True)
class Bodies:
    """How a closed mesh's shells relate: `overlapping` (outward bodies whose volumes intersect),
    `cavities` (inward-facing shells, each inside an outward body: a hollow solid's voids),
    `stray_inward` (inward-facing shells inside no body: wound the wrong way)."""

    overlapping: bool = False
    cavities: int = 0
    stray_inward: int = 0


def _bodies(parts) -> Bodies:
    """Sort a closed mesh's shells (at most 64; more are not decided here) by their signed
    volume: outward bodies must not overlap (their union's volume would fall short of their
    sum); an inward shell is a cavity when its solid lies inside one outward body and apart from
    the other cavities."""
    if len(parts) < 2 or len(parts) > 64:
        return Bodies()
    try:
        vols = [float(p.volume) for p in parts]
        outward = [_manifold(p) for p, v in zip(parts, vols) if v > 0]
        voids = [_manifold(_inverted(p)) for p, v in zip(parts, vols) if v < 0]
        overlapping = _volumes_overlap(outward)
        cavities = stray = 0
        for void in voids:
            if any(abs(float((void - body).volume())) <= 1e-6 * abs(float(void.volume())) for body in outward):
                cavities += 1
            else:
                stray += 1
        if cavities > 1 and _volumes_overlap(voids):
            overlapping = True
    except Exception:   # a body manifold3d cannot read: not decidable here, not refused here
        return Bodies()
    return Bodies(overlapping, cavities, stray)


def _inverted(m: trimesh.Trimesh) -> trimesh.Trimesh:
    out = m.copy()
    out.invert()
    return out


def _volumes_overlap(solids) -> bool:
    if len(solids) < 2:
        return False
    total = sum(abs(float(s.volume())) for s in solids)
    union = solids[0]
    for s in solids[1:]:
        union = union + s
    return abs(float(union.volume())) < total * (1.0 - 1e-6)


def _boundary_loops(m: trimesh.Trimesh) -> list[list[int]]:
    """Closed loops of directed boundary edges (each edge used by one face only)."""
    e = m.edges  # directed, per face
    key = np.sort(e, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = e[counts[inv.ravel()] == 1]
    nxt = {}
    for a, b in boundary:
        nxt.setdefault(int(b), []).append(int(a))  # reversed: the fill must wind the other way
    loops, seen = [], set()
    for start in list(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v][0]
        if len(loop) >= 3 and v == start:
            loops.append(loop)
    return loops


def fill_holes_fan(m: trimesh.Trimesh) -> int:
    """Close every simple boundary loop with a fan around its centroid; returns loops filled."""
    loops = _boundary_loops(m)
    if not loops:
        return 0
    verts = [np.asarray(m.vertices)]
    faces = [np.asarray(m.faces)]
    n = len(m.vertices)
    for loop in loops:
        c = np.asarray(m.vertices)[loop].mean(axis=0)
        verts.append(c[None])
        idx = np.asarray(loop)
        faces.append(np.stack([idx, np.roll(idx, -1), np.full(len(idx), n)], axis=1))
        n += 1
    filled = trimesh.Trimesh(np.vstack(verts), np.vstack(faces), process=True)
    m.vertices, m.faces = filled.vertices, filled.faces
    return len(loops)


def repair(mesh: trimesh.Trimesh, *, allow_reconstruction: bool = True,
           voxels_per_extent: int = 128) -> tuple[trimesh.Trimesh, list[str]]:
    """Fix winding and orientation, fill holes; fall back to a watertight voxel
    reconstruction when hole filling is not enough. Returns (mesh, log of what was done)."""
    m = mesh.copy()
    log = []
    m.merge_vertices()
    m.update_faces(m.nondegenerate_faces())
    m.remove_unreferenced_vertices()
    if not m.is_winding_consistent:
        trimesh.repair.fix_winding(m)
        log.append("made winding consistent")
    if not m.is_watertight:
        before = check(m).open_edges
        trimesh.repair.fill_holes(m)
        if not m.is_watertight:
            fill_holes_fan(m)
        after = check(m).open_edges
        if after < before:
            log.append(f"filled holes: open edges {before} -> {after}")
    if m.is_watertight and len(m.split(only_watertight=False)) > 1:
        log.append("closed, but made of several separate shells (they may intersect)")
        m_ok = False
    else:
        m_ok = m.is_watertight
    if m_ok:
        if m.volume < 0:
            m.invert()
            log.append("flipped all faces to face outward")
    elif allow_reconstruction:
        pitch = float(m.extents.max()) / voxels_per_extent
        vox = m.voxelized(pitch).fill()
        rec = vox.marching_cubes
        rec.apply_transform(vox.transform)
        trimesh.smoothing.filter_taubin(rec, iterations=10)
        if rec.is_watertight and rec.volume < 0:
            rec.invert()
        log.append(f"watertight voxel reconstruction at pitch {pitch:.4g} (hole filling was not "
                   "enough); surface detail below one voxel is lost")
        m = rec
    else:
        log.append("could not close the surface")
    return m, log
