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
    global_scale: int = 1                          # global response at 1/scale camera resolution (1, 2, 4), joint-bilateral upsampled
    # performance switches (results equal within float tolerance): a deferred camera pass shades
    # each pixel once; a forward pass shades every rasterised fragment (sub-pixel triangles cost)
    camera_pass: Literal["deferred", "forward"] = "deferred"
    cull_back_faces: bool = True
    # beyond the paper (its section 6 future work): K light-space depth layers by depth peeling;
    # 1 = the paper's single first-surface TSM
    peel_layers: int = 1

    def __post_init__(self):
        """Refuse impossible settings at construction, naming the variant and the field."""
        import math

        def bad(field, why):
            raise HarnessError(f"variant {self.name}: {field} {getattr(self, field)!r}: {why}")

        n = self.tsm_resolution
        if n < 16 or n & (n - 1):
            bad("tsm_resolution", "must be a power of two >= 16 (the mip chain halves it)")
        if self.local_size < 1 or self.local_size % 2 == 0:
            bad("local_size", "must be odd (a window centred on x_out)")
        if self.samples < 5 or (self.samples - 1) % 4:
            bad("samples", "must be 1 + 4k with k >= 1 (5, 9, 13, ..., 21)")
        S, T, R = self.lut_shape
        if math.isqrt(S) ** 2 != S or T < 2 or R < self.samples:
            bad("lut_shape", f"needs S a square number, T >= 2 and R >= samples ({self.samples})")
        if not 1 <= self.peel_layers <= 4:
            bad("peel_layers", "must be 1..4")
        if not self.proximity_mfp > 0:
            bad("proximity_mfp", "must be > 0")
        if self.global_scale not in (1, 2, 4):
            bad("global_scale", "must be 1, 2 or 4")
        if self.global_scale > 1 and (self.global_per != "fragment" or self.camera_pass != "deferred"
                                      or self.filter != "hierarchical"):
            bad("global_scale", "needs the deferred camera pass, per-fragment global response, hierarchical filter")

    def settings(self) -> dict:
        return asdict(self)

    def differences(self) -> dict:
        """The settings in which this variant differs from `paper`."""
        base = asdict(Variant())
        return {k: v for k, v in asdict(self).items() if k != "name" and base[k] != v}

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
    # speed for accuracy: cheaper settings a user might ship (BENCHMARKS.md "Pareto")
    replace(_PAPER, name="local_5", local_size=5),
    replace(_PAPER, name="local_3", local_size=3),
    replace(_PAPER, name="samples_13", samples=13),
    replace(_PAPER, name="samples_9", samples=9),
    replace(_PAPER, name="tsm_128", tsm_resolution=128),
    replace(_PAPER, name="lut_small", lut_shape=(25, 32, 21)),
    replace(_PAPER, name="global_half", global_scale=2),
    replace(_PAPER, name="global_quarter", global_scale=4),
    replace(_PAPER, name="fast", tsm_resolution=256, samples=13, local_size=5),
    replace(_PAPER, name="fast_half", tsm_resolution=256, global_scale=2),
    replace(_PAPER, name="tsm_128_half", tsm_resolution=128, global_scale=2),
    replace(_PAPER, name="tsm_128_quarter", tsm_resolution=128, global_scale=4),
    replace(_PAPER, name="fastest", tsm_resolution=128, samples=9, local_size=3),
]}

# What each variant trades (shown by `tsmh variants`).
TRADES = {
    "paper": "the paper's method and numbers",
    "fp32": "float32 irradiance target: storage precision",
    "analytic_rd": "Rd at the sample point in the shader instead of the LUT's cell integral",
    "lut_point": "LUT of point values: isolates the LUT's quantisation from its quadrature",
    "lut_s64": "the paper's 8 x 8 normal bins (none on the light axis)",
    "tsm_256": "TSM of 256^2: less memory and TSM/mip time, coarser light-space sampling",
    "tsm_1024": "TSM of 1024^2: finer light-space sampling, 4x the TSM cost",
    "per_vertex": "global response per vertex, interpolated (the paper's option)",
    "exhaustive": "every texel, analytic Rd: the TSM's own integral (offline, seconds)",
    "depth_peel_2": "2 light-space layers: global light through air attenuated (beyond the paper)",
    "depth_peel_3": "3 layers", "depth_peel_4": "4 layers",
    "paper_forward": "forward camera pass (same image; speed only)",
    "paper_forward_nocull": "forward pass without TSM back-face culling (same image; speed only)",
    "local_5": "5 x 5 local window (the ring cells grow to tile the rest: energy kept)",
    "local_3": "3 x 3 local window",
    "samples_13": "13-sample global pattern (rings 4, 8)",
    "samples_9": "9-sample global pattern (rings 4, 4)",
    "tsm_128": "TSM of 128^2",
    "lut_small": "LUT 25 normal bins x 32 depth nodes",
    "fast": "TSM 256, 13 samples, 5 x 5 window",
    "global_half": "global response at 1/2 camera resolution, joint-bilateral (depth + normal) upsampled",
    "global_quarter": "global response at 1/4 camera resolution, joint-bilateral upsampled",
    "fast_half": "TSM 256 and the global response at 1/2 resolution",
    "tsm_128_half": "TSM 128 and the global response at 1/2 resolution",
    "tsm_128_quarter": "TSM 128 and the global response at 1/4 resolution (BENCHMARKS.md: 2.0-2.4x, FLIP within paper's)",
    "fastest": "TSM 128, 9 samples, 3 x 3 window",
}


def get_variant(name: str) -> Variant:
    if name not in VARIANTS:
        raise HarnessError(f"unknown TSM variant {name!r}; known: {', '.join(VARIANTS)} (`tsmh variants`)")
    return VARIANTS[name]
