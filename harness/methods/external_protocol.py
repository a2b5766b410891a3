"""The external-renderer protocol's documents as typed models: `scene.json` (what the harness
writes) and `out.json` (the renderer's optional sidecar). `harness.methods.external` builds every
scene.json through `SceneDocument`, so the schema that `tsmh external schema` prints (and that
harness/schemas/scene_document.schema.json holds, checked against this module by a test) is the
code's own, not a description of it.
"""
from __future__ import annotations

from typing import Literal, Optional

from pydantic import BaseModel, ConfigDict, Field

Vec3 = tuple[float, float, float]
Mat4 = tuple[tuple[float, float, float, float], tuple[float, float, float, float],
             tuple[float, float, float, float], tuple[float, float, float, float]]
RGB = tuple[float, float, float]


class _Doc(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Units(_Doc):
    length: str = Field(description="lengths: millimetres")
    coefficients: str = Field(description="scattering and absorption coefficients: 1/mm")
    radiance: str = Field(description="the harness's radiance unit")


class SceneId(_Doc):
    name: str = Field(description="the scene's name (records, file names)")
    hash: str = Field(description="sha256 of the resolved scene: what the records call scene_hash")
    source: str = Field(description="the spec file it was loaded from")


class GeometryDoc(_Doc):
    ply: str = Field(description="path of mesh.ply in the work folder: world space, mm, binary PLY with per-vertex "
                                 "normals; vertices split along sharp edges so flat faces stay flat")
    vertex_count: int
    face_count: int
    bounds_mm: tuple[Vec3, Vec3] = Field(description="axis-aligned bounds, (min, max), world mm")
    source: str = Field(description="the mesh file or primitive the object came from")
    winding: str = Field(description="face winding and normals convention")


class CameraDoc(_Doc):
    origin_mm: Vec3
    target_mm: Vec3
    up: Vec3
    fov_deg: float = Field(description="vertical field of view, degrees")
    fov_axis: Literal["vertical"]
    resolution: tuple[int, int] = Field(description="(width, height) in pixels: the image {out_exr} must have")
    view_matrix: Mat4 = Field(description="world to camera, row-major, column vectors (OpenGL)")
    projection_matrix: Mat4 = Field(description="camera to clip, OpenGL convention, with near_mm and far_mm")
    near_mm: float
    far_mm: float
    conventions: str


class LightDoc(_Doc):
    type: Literal["directional"]
    direction: Vec3 = Field(description="unit vector: the direction the light travels")
    direction_means: str
    irradiance: RGB = Field(description="irradiance on a surface facing the light, per channel")


class DerivedOptics(_Doc):
    sigma_t_prime_per_mm: RGB
    albedo_prime: RGB
    sigma_tr_per_mm: RGB
    mean_free_path_mm: RGB
    z_r_mm: RGB
    z_v_mm: RGB
    F_dr: float
    A: float
    rd_total: RGB
    schlick_F0: float
    notes: str


class MaterialDoc(_Doc):
    name: str
    sigma_s_prime_per_mm: RGB = Field(description="reduced scattering coefficient per channel, 1/mm")
    sigma_a_per_mm: RGB = Field(description="absorption coefficient per channel, 1/mm")
    eta: float = Field(description="the material's refractive index")
    eta_effective: float = Field(description="the index the comparison uses: 1 for an index-matched boundary")
    derived: DerivedOptics = Field(description="what a diffusion method needs, computed as the harness does")


class BoundaryDoc(_Doc):
    kind: Literal["index_matched", "smooth_dielectric", "rough_dielectric"]
    roughness: Optional[float] = Field(None, description="GGX alpha (rough_dielectric only)")


class SceneDocument(_Doc):
    """scene.json: the resolved scene the harness hands an external renderer (protocol
    tsmh-external/1). The renderer writes {out_exr}: an OpenEXR file of linear radiance, the
    camera's resolution, row 0 at the top, channels R, G, B and optionally A (coverage 0..1),
    finite, >= 0, at most 1000 x the irradiance; and optionally {out_json} (OutSidecar)."""

    protocol: Literal["tsmh-external/1"]
    units: Units
    scene: SceneId
    geometry: GeometryDoc
    camera: CameraDoc
    light: LightDoc
    material: MaterialDoc
    boundary: BoundaryDoc


class OutSidecar(BaseModel):
    """{out_json}, optional: what the renderer says about its own run. Other keys are kept."""

    model_config = ConfigDict(extra="allow")

    frame_ms: Optional[float] = Field(None, gt=0, le=86_400_000, description="the method's own frame time, ms "
                                                                             "(without it: the process's wall time)")
    pass_ms: Optional[dict[str, float]] = Field(None, description="{pass name: ms}, each 0 to 1 day")
    device: Optional[str] = Field(None, description="what it ran on")
    settings: Optional[dict] = Field(None, description="its own settings, for the record")


def schemas() -> dict:
    """The JSON Schemas of both documents."""
    return {"scene.json": SceneDocument.model_json_schema(), "out.json": OutSidecar.model_json_schema()}
