"""The typed sidecar every reference carries (path tracer and straight-path integral alike):
what was rendered, at what cost and noise, by which versions. Records read a reference's spp,
noise and seconds from it; a reference whose sidecar lacks one of these is refused, naming the
field, instead of turning into a record with a silent gap. Renderer-specific fields (Mitsuba's
settings and seeds, the integral's strategy and profile) are kept as extra fields."""
from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from harness.core.errors import HarnessError


class Sidecar(BaseModel):
    model_config = ConfigDict(extra="allow")

    renderer: str = Field(..., description="mitsuba (the path tracer) or dipole (the straight-path integral)")
    scene: str = Field(..., description="the scene's name")
    scene_hash: str = Field(..., description="content hash of the resolved scene and its mesh's bytes")
    material: str = Field(..., description="the medium's name")
    spp: int = Field(..., ge=0, description="samples per pixel (the integral: samples and probes per pixel)")
    seconds: float = Field(..., ge=0, description="wall-clock seconds spent rendering it")
    relative_noise: float = Field(..., description="RMS standard error over object pixels / their mean (inf: no signal)")
    versions: dict = Field(..., description="versions of the renderer and its libraries")

    @field_validator("relative_noise")
    @classmethod
    def _not_nan(cls, v):
        if math.isnan(v):
            raise ValueError("is NaN")
        return v


def checked(sidecar: dict) -> dict:
    """The sidecar, validated against `Sidecar` (the dict is returned as it is)."""
    try:
        Sidecar.model_validate(sidecar)
    except ValidationError as e:
        where = f"{sidecar.get('renderer', '?')} reference of {sidecar.get('scene', '?')}/{sidecar.get('material', '?')}"
        problems = "; ".join(f"{'.'.join(map(str, err['loc']))}: {err['msg']}" for err in e.errors())
        raise HarnessError(f"{where}: its sidecar is incomplete ({problems}); render it again "
                           f"(delete the cache entry or run `tsmh references build`)") from None
    return sidecar
