"""TSM variants: named, typed sets of settings; `paper` is the default (the paper's numbers).

Each field is one approximation the method makes, switchable so that the comparison CLI can
measure what it costs. `tsmh variants` lists them.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Literal

from harness.errors import HarnessError


@dataclass(frozen=True)
class Variant:
    name: str = "paper"
    tsm_resolution: int = 512                      # TSM edge in texels (paper: 512)
    precision: Literal["float16", "float32"] = "float16"   # TSM irradiance target (paper's hardware: half); depth is always float32
    rd: Literal["lut", "analytic"] = "lut"         # LUT 3D texture vs Rd evaluated in the shader
    lut_weights: Literal["cell", "point"] = "cell"  # LUT entry: Rd averaged over the sample's cell, or at its point
    lut_shape: tuple[int, int, int] = (81, 64, 32)  # S (normal bins, 9 x 9: one on the axis), T (depth diff, node at 0), R (sample index)
    filter: Literal["hierarchical", "exhaustive"] = "hierarchical"
    exhaustive_tsm_max: int = 128                  # exhaustive filter runs over the mip level <= this
    samples: int = 21                              # hierarchical pattern size (paper: 21)
    local_size: int = 7                            # local response window (paper: 7 x 7)
    proximity_mfp: float = 0.25                    # local depth window, in each channel's mean free paths
    global_per: Literal["fragment", "vertex"] = "fragment"
    # performance switches (results equal within float tolerance): a deferred camera pass shades
    # each pixel once; a forward pass shades every rasterised fragment (sub-pixel triangles cost)
    camera_pass: Literal["deferred", "forward"] = "deferred"
    cull_back_faces: bool = True
    # beyond the paper (its section 6 future work): K light-space depth layers by depth peeling;
    # 1 = the paper's single first-surface TSM
    peel_layers: int = 1

    def settings(self) -> dict:
        return asdict(self)

    @property
    def exhaustive_lod(self) -> int:
        lod, n = 0, self.tsm_resolution
        while n > self.exhaustive_tsm_max:
            n //= 2
            lod += 1
        return lod


_PAPER = Variant()
VARIANTS: dict[str, Variant] = {v.name: v for v in [
    _PAPER,
    replace(_PAPER, name="fp32", precision="float32"),
    replace(_PAPER, name="analytic_rd", rd="analytic", precision="float32"),
    replace(_PAPER, name="lut_point", lut_weights="point", precision="float32"),
    replace(_PAPER, name="lut_s64", lut_shape=(64, 64, 32)),  # the paper's 8 x 8 normal bins: none on the axis
    replace(_PAPER, name="tsm_256", tsm_resolution=256),
    replace(_PAPER, name="tsm_1024", tsm_resolution=1024),
    replace(_PAPER, name="per_vertex", global_per="vertex"),
    replace(_PAPER, name="exhaustive", filter="exhaustive", rd="analytic", precision="float32"),
    replace(_PAPER, name="depth_peel_2", peel_layers=2),
    replace(_PAPER, name="depth_peel_3", peel_layers=3),
    replace(_PAPER, name="depth_peel_4", peel_layers=4),
    replace(_PAPER, name="paper_forward", camera_pass="forward"),
    replace(_PAPER, name="paper_forward_nocull", camera_pass="forward", cull_back_faces=False),
]}


def get_variant(name: str) -> Variant:
    if name not in VARIANTS:
        raise HarnessError(f"unknown TSM variant {name!r}; known: {', '.join(VARIANTS)} (`tsmh variants`)")
    return VARIANTS[name]
