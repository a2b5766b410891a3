"""A Case: one scene x material as every stage of a comparison sees it, built once; and the
two things it is built from, the scene's content hash and its geometry (kept per process).

Frozen: the validated scene, its resolved geometry (world-space mesh, shading normals, ray
queries), its content hash (resolved spec + the mesh file's bytes) and the object's pixel
coverage (every EXR's alpha, every metric's mask). `compare.plan` builds one per scene x
material; the references, the methods and the records take it instead of recomputing these.
"""
from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.scene import camera
from harness.scene.mesh_search import GEOMETRY_VERSION, find_mesh
from harness.scene.meshes import Geometry, build_geometry


@functools.lru_cache(maxsize=64)
def _file_sha256(path: str, size: int, mtime_ns: int) -> str:
    """sha256 of a mesh file, read once per (path, size, modification time) in a process: a run
    hashes each mesh once however many times its scene's hash is asked for."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def content_hash(scene, parts: tuple[str, ...] | None = None) -> str:
    """sha256 over the resolved scene (canonical JSON, sorted keys) and the mesh file's bytes.
    `parts`: only these top-level tables (e.g. ("object", "camera"): what decides the geometry)."""
    payload = scene.resolved_dict()
    if parts is not None:
        payload = {k: v for k, v in payload.items() if k in parts}
    payload["geometry_version"] = GEOMETRY_VERSION  # tessellation of primitives, normals
    if scene.object.mesh and "object" in payload:
        path = find_mesh(scene.object.mesh, scene.source_dir)
        st = path.stat()
        payload["object"]["mesh"] = _file_sha256(str(path.resolve()), st.st_size, st.st_mtime_ns)
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


_GEOMETRIES: dict = {}     # hash of object + camera, require_closed -> Geometry (the last few, in this process)
_GEOMETRIES_KEPT = 8


def scene_geometry(scene, *, require_closed: bool = True) -> Geometry:
    """Build the scene's object in world space. With require_closed, refuse (MeshError) a mesh
    that cannot bound a medium, naming the problem and the fix. The same object (by content hash:
    its resolved spec and its mesh file's bytes) gets the same Geometry back within a process,
    with its ray-query structures, so that a run reads and builds each mesh once (every material
    of a scene shares it: the key is the object, the camera and the mesh file). Callers must not
    modify it."""
    shape = content_hash(scene, ("object", "camera"))
    key = (shape, require_closed)
    hit = _GEOMETRIES.pop(key, None)
    if hit is None and not require_closed and (shape, True) in _GEOMETRIES:
        return _GEOMETRIES[(shape, True)]     # a checked closed volume serves the unchecked ask too
    if hit is None:
        hit = build_geometry(scene, require_closed)
    _GEOMETRIES[key] = hit
    while len(_GEOMETRIES) > _GEOMETRIES_KEPT:
        _GEOMETRIES.pop(next(iter(_GEOMETRIES)))
    return hit


@dataclass(frozen=True)
class Case:
    scene: object
    geometry: Geometry
    scene_hash: str

    @classmethod
    def of(cls, scene) -> "Case":
        geom = scene_geometry(scene)     # the one mesh check: a closed volume, the camera outside
        return cls(scene, geom, content_hash(scene))

    @functools.cached_property
    def coverage(self) -> np.ndarray:
        """Traced on first use (16 rays a pixel: minutes at 8192 x 8192), so that a dry run,
        which never needs it, never pays for it."""
        return camera.pixel_coverage(self.scene.camera, self.geometry.mesh, notice=True)

    @property
    def tag(self) -> str:
        return f"{self.scene.name}-{self.scene.medium.name}"
