"""Meshes: load from a search path, build procedural solids and place them (checking and
repairing them is harness.scene.mesh_repair's).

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

from harness.core.errors import MeshError, SpecError
from harness.core.settings import PROJECT_ROOT  # noqa: E402  (re-exported: older imports use meshes.PROJECT_ROOT)
from harness.scene.mesh_search import GEOMETRY_VERSION, find_mesh, search_path  # noqa: F401
from harness.scene.mesh_repair import (SLOW_FACES, Bodies, MeshReport, _from_manifold, _manifold,  # noqa: F401
                                       _notice, check, fill_holes_fan, repair)

# The largest mesh the harness takes: the checks, the TSM's rasterisation and the path tracer's
# per-face tables grow with it (a 2,003,984-face OBJ took 48 s to check and 198 s for a 16 x 16 TSM
# render, silently). Decimate larger scans first (e.g. Blender's Decimate modifier, or
# trimesh's simplify_quadric_decimation).
MAX_FACES = 1_000_000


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
    from harness.core import fileio

    check_export_path(path)
    fileio.write_atomic(path, lambda tmp: m.export(str(tmp), file_type=Path(path).suffix.lower().lstrip(".")))


# ---------------------------------------------------------------- procedural solids (unit size)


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


def build_geometry(scene, require_closed: bool = True) -> Geometry:
    """Build the scene's object in world space, every time (harness.scene.case.scene_geometry
    keeps the last few per process). With require_closed, refuse (MeshError) a mesh that cannot
    bound a medium, naming the problem and the fix."""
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
