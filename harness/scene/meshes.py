"""Meshes: load from a search path, build procedural solids, place them, check and repair them.

Search path for a spec's `object.mesh` (first hit wins): the spec file's directory,
`scenes/meshes` of this project, then each entry of `TSMH_MESH_PATH` (os.pathsep-separated).

The path tracer fills the mesh with a medium, so a scene mesh must be a closed, consistently
wound, outward-facing volume; `check` reports those properties and `repair` fixes what it can.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from harness.core import settings
from harness.core.errors import MeshError, SpecError
from harness.core.settings import PROJECT_ROOT  # noqa: E402  (re-exported: older imports use meshes.PROJECT_ROOT)

# Bump when primitive tessellation or shading-normal construction changes: it is part of every
# scene's content hash, so cached references of the old geometry are not reused.
GEOMETRY_VERSION = 1


def search_path(spec_dir: Path | None = None) -> list[Path]:
    dirs = []
    if spec_dir is not None:
        dirs.append(Path(spec_dir))
    dirs.append(PROJECT_ROOT / "scenes" / "meshes")

    dirs.extend(settings.mesh_path())
    return dirs


def find_mesh(name: str, spec_dir: Path | None = None) -> Path:
    """Resolve a mesh name; FileNotFoundError says where it looked and how to fix it."""
    if not str(name).strip():
        raise FileNotFoundError("the mesh name is empty; name a mesh file (OBJ/PLY/STL), or use object.primitive")
    p = Path(name).expanduser()
    if p.is_absolute():
        if p.is_file():
            return p
        _refuse_non_file(p, str(p))
        raise FileNotFoundError(f"mesh file {p} does not exist")
    tried = search_path(spec_dir)
    for d in tried:
        if (d / p).is_file():
            return (d / p).resolve()
    for d in tried:
        _refuse_non_file(d / p, repr(name))
    raise FileNotFoundError(
        f"mesh {name!r} not found in {', '.join(str(d) for d in tried)}; put it beside the spec "
        "or add its folder to TSMH_MESH_PATH")


def _refuse_non_file(p: Path, shown: str) -> None:
    """FileNotFoundError naming what `p` is when it exists but is not a regular file: a folder,
    a device (/dev/zero) or a pipe (reading either would never end or never start)."""
    import stat

    try:
        mode = p.stat().st_mode
    except OSError:
        return
    if stat.S_ISDIR(mode):
        raise FileNotFoundError(f"mesh {shown} is a directory ({p}); name a mesh file (OBJ/PLY/STL) in it")
    if not stat.S_ISREG(mode):
        kind = "a pipe" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "a socket"
        where = "" if shown == str(p) else f" ({p})"
        raise FileNotFoundError(f"mesh {shown}{where} is not a regular file ({kind}); name a mesh file (OBJ/PLY/STL)")


# The largest mesh the harness takes: the checks, the TSM's rasterisation and the path tracer's
# per-face tables grow with it (a 2,003,984-face OBJ took 48 s to check and 198 s for a 16 x 16 TSM
# render, silently). Decimate larger scans first (e.g. Blender's Decimate modifier, or
# trimesh's simplify_quadric_decimation).
MAX_FACES = 1_000_000
# Meshes above this many faces say what is taking the time (stderr) while they load and check.
SLOW_FACES = 200_000


def face_count_hint(path: Path) -> int | None:
    """The face count a mesh file declares, read cheaply before loading it: a PLY header's
    `element face N`, a binary STL's triangle count, or the `f ` lines of an OBJ. None when the
    format does not say."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
            suffix = path.suffix.lower()
            if head.startswith(b"ply"):
                for line in head.split(b"\n"):
                    parts = line.split()
                    if len(parts) == 3 and parts[:2] == [b"element", b"face"]:
                        return int(parts[2])
                    if line.strip() == b"end_header":
                        break
                return None
            if suffix == ".stl" and not head.lstrip().lower().startswith(b"solid") and len(head) >= 84:
                return int(np.frombuffer(head[80:84], "<u4")[0])
            if suffix == ".obj":
                f.seek(0)
                n = 0
                for chunk in iter(lambda: f.read(1 << 24), b""):
                    n += chunk.count(b"\nf ")
                return n + int(head.startswith(b"f "))
    except (OSError, ValueError):
        return None
    return None


def _notice(text: str) -> None:
    """A line on stderr about slow mesh work (the CLI's stdout stays the results)."""
    import sys

    print(text, file=sys.stderr, flush=True)


TEXT_FORMATS = (".obj", ".off")
UTF8_BOM = b"\xef\xbb\xbf"
# Coordinates are taken in [EXTENT_MIN, EXTENT_MAX] file units (float64 holds them exactly after a
# power-of-two rescale), and a mesh whose distance from its origin exceeds OFFSET_RATIO_MAX times
# its size is refused: float64 resolves its vertices to less than 2**-52 of that distance.
EXTENT_MIN, EXTENT_MAX = 1e-290, 1e290
OFFSET_RATIO_MAX = 1e9


def _mesh_bytes(path: Path) -> bytes:
    """The file's bytes as trimesh should read them: a UTF-8 byte-order mark dropped (it would
    hide the first line), and a text format (OBJ, OFF, ASCII STL) that is not UTF-8 (a Latin-1
    comment from an exporter) decoded as Latin-1, where every byte is a character."""
    data = Path(path).read_bytes()
    if data.startswith(UTF8_BOM):
        data = data[len(UTF8_BOM):]
    text = path.suffix.lower() in TEXT_FORMATS or (path.suffix.lower() == ".stl" and data[:5].lower() == b"solid")
    if text:
        try:
            data.decode("utf-8")
        except UnicodeDecodeError:
            data = data.decode("latin-1").encode("utf-8")
    return data


def _finite_and_in_range(path: Path, v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre, scale) of the vertices the faces use, or MeshError naming what they are: NaN or
    inf coordinates, all vertices at one point, or a size or an offset float64 cannot hold."""
    used = v[np.unique(f)] if len(f) else v
    bad = ~np.isfinite(used).all(axis=1)
    if bad.any():
        first = used[bad][0]
        raise MeshError(f"{path}: {int(bad.sum())} of its {len(used)} vertices have non-finite coordinates "
                        f"(NaN or inf; e.g. {tuple(float(x) for x in first)}); fix or remove them in the "
                        "modelling tool and export again")
    lo, hi = used.min(axis=0), used.max(axis=0)
    extent = float((hi - lo).max())
    if extent == 0.0:
        raise MeshError(f"{path}: all its vertices lie at one point; it has no size")
    if not EXTENT_MIN < extent < EXTENT_MAX:
        raise MeshError(f"{path}: its coordinates span {extent:.3g} units, beyond what float64 holds "
                        f"({EXTENT_MIN:g} to {EXTENT_MAX:g}); rescale it (object.size_mm sets its size in the scene)")
    offset = float(np.abs(used).max())
    if offset > OFFSET_RATIO_MAX * extent:
        raise MeshError(f"{path}: it lies {offset:.3g} units from its origin but spans only {extent:.3g}; float64 "
                        f"resolves its vertices to {offset * 2.0 ** -52:.3g} units there. Move it near the origin "
                        "(object.position_mm places it in the scene)")
    return (lo + hi) / 2.0, 2.0 ** round(math.log2(extent))


def load_file(path: Path) -> trimesh.Trimesh:
    """Load a mesh file as one Trimesh (merging vertices, no repair). MeshError above MAX_FACES,
    checked from the file's declared count before the (slow) load where the format says it.

    The mesh comes back centred on its bounding box and scaled by a power of two to a size near 1
    (exact in floating point), so that vertex merging and every check work alike at any file
    scale (1e-30 or 1e30 units); the scene places it by its bounds anyway.
    `metadata["file_units"]` = {"centre", "scale"} maps it back (`in_file_units`)."""
    path = Path(path)
    hint = face_count_hint(path)
    if hint is not None and hint > MAX_FACES:
        raise MeshError(f"{path}: {hint:,} faces; the harness takes at most {MAX_FACES:,} (checks, TSM and path "
                        "tracer grow with it). Decimate it first (Blender's Decimate modifier, or trimesh's "
                        "simplify_quadric_decimation) and point object.mesh at the result")
    if hint is not None and hint > SLOW_FACES:
        _notice(f"loading {path} ({hint:,} faces) ...")
    try:
        raw = trimesh.load(trimesh.util.wrap_as_stream(_mesh_bytes(path)), file_type=path.suffix.lower().lstrip("."),
                           force="mesh", process=False)
        v, f = np.asarray(raw.vertices, float), np.asarray(raw.faces)
    except Exception as e:  # trimesh raises many types for unreadable files
        raise MeshError(f"{path}: cannot read mesh ({e})") from None
    if len(f) == 0:
        raise MeshError(f"{path}: no triangles found")
    centre, scale = _finite_and_in_range(path, v, f)
    # geometry only: texture seams must not split the surface into open pieces
    m = trimesh.Trimesh((v - centre) / scale, f, process=True)
    m.metadata["file_units"] = {"centre": centre.tolist(), "scale": scale}
    if len(m.faces) > MAX_FACES:
        raise MeshError(f"{path}: {len(m.faces):,} faces; the harness takes at most {MAX_FACES:,}. Decimate it "
                        "first (Blender's Decimate modifier, or trimesh's simplify_quadric_decimation)")
    return m


def in_file_units(m: trimesh.Trimesh, like: trimesh.Trimesh) -> trimesh.Trimesh:
    """`m` (derived from load_file's `like`) back in the file's own units and place."""
    units = like.metadata.get("file_units")
    out = m.copy()
    if units:
        out.apply_scale(units["scale"])
        out.apply_translation(units["centre"])
    return out


EXPORT_FORMATS = (".ply", ".obj", ".stl")


def check_export_path(path: Path) -> None:
    """MeshError unless `path` names a format the harness writes meshes in (before any work)."""
    if Path(path).suffix.lower() not in EXPORT_FORMATS:
        raise MeshError(f"-o {path}: name the mesh file {', '.join(EXPORT_FORMATS)} (the extension picks the format)")


def export(m: trimesh.Trimesh, path: Path) -> None:
    """Write `m` to `path` (format from its extension) atomically."""
    from harness.core import images

    check_export_path(path)
    images.write_atomic(path, lambda tmp: m.export(str(tmp), file_type=Path(path).suffix.lower().lstrip(".")))


# ---------------------------------------------------------------- procedural solids (unit size)

def _manifold(m: trimesh.Trimesh):
    import manifold3d

    return manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(m.vertices, np.float32),
                                               tri_verts=np.asarray(m.faces, np.uint32)))


def _from_manifold(mf) -> trimesh.Trimesh:
    out = mf.to_mesh()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=True)


def primitive(name: str, tube_ratio: float = 0.3) -> trimesh.Trimesh:
    """A closed, outward-facing solid whose largest extent is 1 (centred at the origin).

    u_block: a block with a slot cut from its top (+y) face, through z: concave.
    bowl: a hemispherical shell opening towards +y: concave and thin.
    """
    if name == "sphere":
        m = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    elif name == "box":
        m = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    elif name == "torus":
        minor = tube_ratio
        m = trimesh.creation.torus(major_radius=0.5 - minor, minor_radius=minor,
                                   major_sections=96, minor_sections=48)
    elif name == "u_block":
        block = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
        slot = trimesh.creation.box(extents=(1.0 / 3.0, 0.7, 1.2))
        slot.apply_translation((0.0, 0.5 - 0.35 + 0.01, 0.0))
        m = _from_manifold(_manifold(block) - _manifold(slot))
    elif name == "bowl":
        outer = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
        inner = trimesh.creation.icosphere(subdivisions=5, radius=0.38)
        cut = trimesh.creation.box(extents=(1.2, 0.6, 1.2))
        cut.apply_translation((0.0, 0.3 + 0.05, 0.0))
        m = _from_manifold(_manifold(outer) - _manifold(inner) - _manifold(cut))
        m.apply_translation(-m.bounds.mean(axis=0))
        m.apply_scale(1.0 / m.extents.max())
    else:
        raise MeshError(f"unknown primitive {name!r}")
    return m


# ---------------------------------------------------------------- checks and repair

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


# ---------------------------------------------------------------- scene geometry

@dataclass(frozen=True)
class Geometry:
    """A scene object in world space, ready for every renderer.

    vertices_mm: (V, 3) float64; faces: (F, 3) int64, outward winding; normals: (V, 3) unit
    shading normals (vertices are split along sharp edges, so box faces stay flat).
    mesh: the closed trimesh in world space (for ray queries); source: file path or primitive.
    """

    vertices_mm: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    mesh: trimesh.Trimesh
    source: str
    report: MeshReport

    @functools.cached_property
    def shading_mesh(self) -> trimesh.Trimesh:
        """The split-vertex mesh whose triangle indices match `faces` (for ray queries that
        need the shading normals); `mesh` stays the closed one."""
        return trimesh.Trimesh(self.vertices_mm, self.faces, process=False)


def _rotation(deg) -> np.ndarray:
    rx, ry, rz = (math.radians(a) for a in deg)
    R = trimesh.transformations.euler_matrix(rx, ry, rz, "sxyz")
    return R


def object_transform(obj, unit_mesh: trimesh.Trimesh) -> np.ndarray:
    """4x4 matrix from the unit/original mesh to world mm: centre, scale, rotate, translate."""
    T0 = trimesh.transformations.translation_matrix(-unit_mesh.bounds.mean(axis=0))
    ext = unit_mesh.extents
    if isinstance(obj.size_mm, tuple):
        s = np.asarray(obj.size_mm, float) / np.maximum(ext, 1e-12)
    else:
        s = np.full(3, float(obj.size_mm) / ext.max())
    S = np.diag([*s, 1.0])
    return trimesh.transformations.translation_matrix(obj.position_mm) @ _rotation(obj.rotation_deg) @ S @ T0


def _split_smooth(m: trimesh.Trimesh, angle_deg: float = 40.0):
    sm = m.smooth_shaded if angle_deg is None else trimesh.graph.smooth_shade(m, angle=math.radians(angle_deg))
    n = np.array(sm.vertex_normals, float)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return np.asarray(sm.vertices, float), np.asarray(sm.faces, np.int64), n


_GEOMETRIES: dict = {}     # hash of object + camera, require_closed -> Geometry (the last few, in this process)
_GEOMETRIES_KEPT = 8


def scene_geometry(scene, *, require_closed: bool = True) -> Geometry:
    """Build the scene's object in world space. With require_closed, refuse (MeshError) a mesh
    that cannot bound a medium, naming the problem and the fix. The same object (by content hash:
    its resolved spec and its mesh file's bytes) gets the same Geometry back within a process,
    with its ray-query structures, so that a run reads and builds each mesh once (every material
    of a scene shares it: the key is the object, the camera and the mesh file). Callers must not
    modify it."""
    from harness.scene import spec as spec_mod  # local import: spec depends on meshes

    key = (spec_mod.content_hash(scene, ("object", "camera")), require_closed)
    hit = _GEOMETRIES.pop(key, None)
    if hit is None:
        hit = _build_geometry(scene, require_closed)
    _GEOMETRIES[key] = hit
    while len(_GEOMETRIES) > _GEOMETRIES_KEPT:
        _GEOMETRIES.pop(next(iter(_GEOMETRIES)))
    return hit


def _build_geometry(scene, require_closed: bool) -> Geometry:
    obj = scene.object
    if obj.primitive:
        base = primitive(obj.primitive, obj.tube_ratio)
        source = f"primitive:{obj.primitive}"
    else:
        try:
            path = find_mesh(obj.mesh, scene.source_dir)
        except FileNotFoundError as e:
            raise MeshError(_named_by_key(scene, str(e))) from None
        try:
            base = load_file(path)
        except MeshError as e:
            raise MeshError(_named_by_key(scene, str(e))) from None
        source = str(path)
    rep = check(base, source)
    if require_closed and not rep.closed_volume:
        raise MeshError(_named_by_key(scene,
            f"{source}: cannot bound a medium: {'; '.join(rep.problems())}. Run `tsmh mesh repair "
            f"{source} -o fixed.ply` and point object.mesh at the result"))
    world = base.copy()
    world.apply_transform(object_transform(obj, base))
    if world.is_watertight and world.volume < 0:  # mirrored by a negative scale
        world.invert()
    if not np.isfinite(world.vertices).all():
        raise MeshError(f"{source}: the object's pose (object.position_mm, rotation_deg, size_mm) gives "
                        "non-finite vertices")
    if world.extents.min() <= 0:
        raise MeshError(f"{source}: the object is flat (zero extent along an axis); it has no volume to fill")
    _refuse_camera_inside(scene, world, source)
    v, f, n = _split_smooth(world)
    return Geometry(v, f, n, world, source, rep)


def _named_by_key(scene, message: str) -> str:
    """A mesh error prefixed with the spec file and the key that named the mesh."""
    where = f"{scene.source_file}: " if getattr(scene, "source_file", None) else ""
    return f"{where}object.mesh = {scene.object.mesh!r}: {message}"


CAMERA_SURFACE_TOL = 1e-4   # of the object's largest extent: closer counts as on the surface


def _refuse_camera_inside(scene, world: trimesh.Trimesh, source: str) -> None:
    """A camera inside the medium sees no surface: the renderers model light leaving through the
    boundary towards an outside camera, so such a scene is refused (SpecError, camera.origin_mm).
    A camera on the surface (within CAMERA_SURFACE_TOL of the object's size) is refused alike: its
    rays start on the boundary, and which side they start on is float rounding."""
    o = np.asarray(scene.camera.origin_mm, float)
    lo, hi = world.bounds
    tol = CAMERA_SURFACE_TOL * float(world.extents.max())
    where = None
    if np.all(o > lo - tol) and np.all(o < hi + tol):
        closest = trimesh.triangles.closest_point(world.triangles, np.broadcast_to(o, (len(world.faces), 3)))
        if float(np.linalg.norm(closest - o, axis=1).min()) <= tol:
            where = "on the object's surface"
        elif world.is_watertight and bool(world.contains(o[None])[0]):
            where = "inside the object"
    if where:
        raise SpecError(scene.source_file, [(
            "camera.origin_mm", f"{list(scene.camera.origin_mm)} is {where} ({source}); move the "
                                "camera outside it (the renderers model light leaving the object towards an "
                                "outside camera)")])
