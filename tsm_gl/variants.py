"""TSM variants: named, typed sets of settings; `paper` is the default (the paper's numbers).

Each field is one approximation the method makes, switchable so that the comparison CLI can
measure what it costs. `tsmh variants` lists them.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Literal

from harness.core.errors import HarnessError
from harness.physics import profiles

# The range of every switch, checked when a variant is made (a variant file is refused before any
# work). What bounds each:
# - tsm_resolution: 4096^2 float32 targets with mip chains and depth-peel layers are about 1.4 GB;
# - samples, lut R: 101 samples build their LUT in about 3 s (2001 gave no result in 120 s);
# - local_size: a 31 x 31 window is 961 uniform vectors (GL 4.1 contexts guarantee 256, the common
#   ones 1024-4096; the renderer checks the context's own number);
# - lut_shape: 33 x 33 normal bins, 256 depth nodes, and 2^22 entries in all (about 30 s of numpy);
#   an even bin count of at least 8 (no bin on the light axis: the slab reads +3 to +6% at 8 x 8);
# - exhaustive filter: Mesa llvmpipe silently stops any shader loop after 65,535 iterations per
#   invocation, summed over its entries (measured: a 256 x 256 level read the slab at 0.72, a
#   512 x 512 at 0.003 of its closed form), so the far field has at most 128 x 128 cells; the near
#   field's 5 x 5 coarse cells of 16 sub-texel evaluations per texel bound the level at lod 4, so
#   that a pixel costs at most 2^17 dipole evaluations.
LIMITS = {
    "tsm_resolution_min": 16, "tsm_resolution_max": 4096,
    "samples_min": 5, "samples_max": 101,
    "local_size_max": 31,
    "lut_normal_bins_max": 33, "lut_even_normal_bins_min": 8, "lut_even_normal_bins_samples_min": 9, "lut_depth_nodes_max": 256, "lut_entries_max": 1 << 22,
    "proximity_mfp_max": 10.0,
    "exhaustive_cells_max": 128, "exhaustive_lod_max": 4, "exhaustive_evaluations_max": 1 << 17,
}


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
    # the diffusion profile in Rd's role in the LUT and the local window (harness/physics/profiles);
    # `dipole` is the paper's. Others need rd = "lut" (the shader's analytic Rd is the dipole)
    profile: str = "dipole"
    # beyond the paper, which keeps multiple scattering only: Jensen 2001's single-scattering term
    # along the refracted view ray, the light's path inside read from the TSM (shaders/single.glsl)
    single_scattering: bool = False

    def __post_init__(self):
        """Refuse impossible settings at construction, naming the variant and the field. Every
        switch has a bounded range (LIMITS), so a valid variant renders in bounded time and
        memory; what a particular GL context allows on top (uniform space, texture sizes) the
        renderer checks before it builds anything (`tsm_gl.renderer.check_context_limits`)."""
        self._check_map_and_pattern()
        self._check_lut()
        self._check_profile_and_passes()
        self._check_exhaustive()

    def _bad(self, field, why):
        raise HarnessError(f"variant {self.name}: {field} {getattr(self, field)!r}: {why}")

    def _check_map_and_pattern(self):
        bad, L = self._bad, LIMITS
        for field in ("tsm_resolution", "exhaustive_tsm_max", "samples", "local_size", "peel_layers", "global_scale"):
            if isinstance(getattr(self, field), bool) or not isinstance(getattr(self, field), int):
                bad(field, "must be an integer")
        n = self.tsm_resolution
        if not L["tsm_resolution_min"] <= n <= L["tsm_resolution_max"] or n & (n - 1):
            bad("tsm_resolution", f"must be a power of two from {L['tsm_resolution_min']} to "
                f"{L['tsm_resolution_max']} (the mip chain halves it; the paper's is 512)")
        if not 1 <= self.local_size <= L["local_size_max"] or self.local_size % 2 == 0:
            bad("local_size", f"must be odd, 1 to {L['local_size_max']} (a window centred on x_out; the paper's is 7)")
        if not L["samples_min"] <= self.samples <= L["samples_max"] or (self.samples - 1) % 4:
            bad("samples", f"must be 1 + 4k from {L['samples_min']} to {L['samples_max']} (5, 9, 13, ..., "
                "21 is the paper's)")

    def _check_lut(self):
        import math

        bad, L = self._bad, LIMITS
        if len(self.lut_shape) != 3 or not all(isinstance(x, int) and not isinstance(x, bool) for x in self.lut_shape):
            bad("lut_shape", "must be three integers [S, T, R]")
        S, T, R = self.lut_shape
        nb = math.isqrt(max(S, 0))
        if nb * nb != S or not 1 <= nb <= L["lut_normal_bins_max"]:
            bad("lut_shape", f"S (normal bins) must be a square number k * k with k from 1 to "
                f"{L['lut_normal_bins_max']} (81 = 9 x 9 is the default)")
        if nb % 2 == 0 and nb < L["lut_even_normal_bins_min"]:
            bad("lut_shape", f"S = {nb} x {nb}: an even number of normal bins has none on the light axis, so a "
                f"surface facing the light reads as tilted by {math.degrees(math.asin(1.0 / nb)):.0f} degrees "
                f"(the slab's energy +10 to +41% at 4 x 4 and 2 x 2, measured); use an odd k, or k >= "
                f"{L['lut_even_normal_bins_min']} (the paper's 8 x 8: +3 to +6%)")
        if nb % 2 == 0 and self.samples < L["lut_even_normal_bins_samples_min"]:
            bad("lut_shape", f"S = {nb} x {nb} with {self.samples} samples: an even lattice's off-axis tilt over the "
                f"coarse pattern's large cells reads the slab +17 to +24% bright (8 x 8 and 10 x 10 at 5 samples, "
                f"measured; +2 to +6% from 9 samples on); use an odd k, or samples >= "
                f"{L['lut_even_normal_bins_samples_min']}")
        if not 2 <= T <= L["lut_depth_nodes_max"]:
            bad("lut_shape", f"T (depth nodes) must be 2 to {L['lut_depth_nodes_max']} (64 is the default)")
        if not self.samples <= R <= L["samples_max"]:
            bad("lut_shape", f"R (sample index) must be from samples ({self.samples}) to {L['samples_max']}")
        if S * T * R > L["lut_entries_max"]:
            bad("lut_shape", f"S x T x R = {S * T * R:,} entries; at most {L['lut_entries_max']:,} "
                "(about 30 s to build and 50 MB)")

    def _check_profile_and_passes(self):
        bad, L = self._bad, LIMITS

        if self.profile not in profiles.NAMES:
            bad("profile", f"must be one of {', '.join(profiles.NAMES)} (`tsmh profiles`)")
        if self.profile != "dipole" and (self.rd != "lut" or self.filter != "hierarchical"):
            bad("profile", "needs rd = \"lut\" and the hierarchical filter: the analytic Rd and the exhaustive "
                "filter evaluate the dipole in the shader")
        if not 1 <= self.peel_layers <= 4:
            bad("peel_layers", "must be 1..4")
        if not 0 < self.proximity_mfp <= L["proximity_mfp_max"]:
            bad("proximity_mfp", f"must be > 0 and at most {L['proximity_mfp_max']} mean free paths (the paper's "
                "window is a fraction of one; 0.25 is the default)")
        if self.single_scattering and (self.camera_pass != "deferred" or self.global_per != "fragment"):
            bad("single_scattering", "needs the deferred camera pass with the per-fragment global response (the "
                "term is evaluated in the shading pass)")
        if self.global_scale not in (1, 2, 4):
            bad("global_scale", "must be 1, 2 or 4")
        if self.global_scale > 1 and (self.global_per != "fragment" or self.camera_pass != "deferred"
                                      or self.filter != "hierarchical"):
            bad("global_scale", "needs the deferred camera pass, per-fragment global response, hierarchical filter")
        if self.exhaustive_tsm_max < 1:
            bad("exhaustive_tsm_max", "must be >= 1 (the edge, in texels, of the mip level the exhaustive filter "
                "sums over)")

    def _check_exhaustive(self):
        bad, L, n = self._bad, LIMITS, self.tsm_resolution
        if self.filter == "exhaustive":
            lod, cells = self.exhaustive_lod, n >> self.exhaustive_lod
            near = 16 * (5 << lod) ** 2
            if cells > L["exhaustive_cells_max"] or cells * cells + near > L["exhaustive_evaluations_max"]:
                lo = max(n >> L["exhaustive_lod_max"], 1)
                hi = min(n, L["exhaustive_cells_max"])
                fix = (f"use {lo} to {hi} for tsm_resolution {n}" if lo <= hi else
                       f"the exhaustive filter needs tsm_resolution <= {L['exhaustive_cells_max'] << L['exhaustive_lod_max']}")
                bad("exhaustive_tsm_max", f"selects a {cells} x {cells} level (lod {lod}): {cells * cells:,} far "
                    f"cells and {near:,} near-field evaluations per pixel, over the bound of "
                    f"{L['exhaustive_cells_max']}^2 cells and {L['exhaustive_evaluations_max']:,} evaluations "
                    f"(GL loop limits, LIMITS in tsm_gl/variants.py); {fix}")

    def settings(self) -> dict:
        d = asdict(self)
        if d["profile"] == "dipole":   # the default: left out, so every existing method keeps its hash
            d.pop("profile")
        if not d["single_scattering"]:   # likewise
            d.pop("single_scattering")
        return d

    def differences(self) -> dict:
        """The settings in which this variant differs from `paper`."""
        base = asdict(Variant())
        return {k: v for k, v in asdict(self).items() if k != "name" and base[k] != v}

    @property
    def exhaustive_lod(self) -> int:
        """The first mip level whose edge is at most exhaustive_tsm_max texels (0 when the map's
        own edge is)."""
        n, m = self.tsm_resolution, max(int(self.exhaustive_tsm_max), 1)
        return 0 if n <= m else (n // m - 1).bit_length() if n % m == 0 else (n // m).bit_length()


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
    # the profile ladder in the real-time method (harness/physics/profiles)
    replace(_PAPER, name="paper_better_dipole", profile="better_dipole"),
    replace(_PAPER, name="paper_pbd", profile="pbd"),
    replace(_PAPER, name="paper_cb15", profile="cb15"),
    replace(_PAPER, name="paper_exact", profile="exact"),
    # the term the paper leaves out (harness: `tsmh requires` says where it is not small)
    replace(_PAPER, name="paper_single", single_scattering=True),
]}

# What each variant trades (shown by `tsmh variants`).
TRADES = {
    "paper": "the paper's method and numbers",
    "fp32": "float32 irradiance target: storage precision",
    "analytic_rd": "Rd at the sample point in the shader, normalised to its cell's flat-surface integral, instead of the LUT's cell integral",
    "lut_point": "LUT of those point values: isolates the LUT's quantisation from its quadrature",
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
    "paper_better_dipole": "the paper's method with d'Eon's better dipole in the LUT (radial in |x_out - x_in|)",
    "paper_pbd": "photon beam diffusion in the LUT (pbrt's profile)",
    "paper_cb15": "Christensen-Burley 2015 in the LUT (RenderMan's and the game engines' profile)",
    "paper_exact": "the exact half-space profile (Monte Carlo) in the LUT: what a perfect profile buys the TSM",
    "paper_single": "the paper's method plus single scattering along the refracted view ray (Jensen 2001's term, "
                    "the light's path from the TSM depth): the term the paper leaves out",
}


def get_variant(name: str) -> Variant:
    if name not in VARIANTS:
        raise HarnessError(f"unknown TSM variant {name!r}; known: {', '.join(VARIANTS)} (`tsmh variants`)")
    return VARIANTS[name]
