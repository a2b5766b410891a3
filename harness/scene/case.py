"""A Case: one scene x material as every stage of a comparison sees it, built once.

Frozen: the validated scene, its resolved geometry (world-space mesh, shading normals, ray
queries), its content hash (resolved spec + the mesh file's bytes) and the object's pixel
coverage (every EXR's alpha, every metric's mask). `compare.plan` builds one per scene x
material; the references, the methods and the records take it instead of recomputing these.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from harness.scene import camera, spec as spec_mod
from harness.scene.meshes import Geometry, scene_geometry


@dataclass(frozen=True)
class Case:
    scene: object
    geometry: Geometry
    scene_hash: str

    @classmethod
    def of(cls, scene) -> "Case":
        geom = scene_geometry(scene)     # the one mesh check: a closed volume, the camera outside
        return cls(scene, geom, spec_mod.content_hash(scene))

    @functools.cached_property
    def coverage(self) -> np.ndarray:
        """Traced on first use (16 rays a pixel: minutes at 8192 x 8192), so that a dry run,
        which never needs it, never pays for it."""
        return camera.pixel_coverage(self.scene.camera, self.geometry.mesh, notice=True)

    @property
    def tag(self) -> str:
        return f"{self.scene.name}-{self.scene.medium.name}"
