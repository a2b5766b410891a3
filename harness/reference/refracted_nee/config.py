"""The refracted-NEE integrator's parameters, typed and checked at the edge (no Mitsuba here).

Mitsuba plugin properties are scalars, so the scene dict carries the parameters as one JSON
string (`config`); `IntegratorConfig.from_json` parses it once, in the integrator's constructor,
and refuses an unknown or ill-typed key by name. Three objects, each with one owner:

- `IntegratorConfig`: what a reference is rendered with (the scene's medium, light and camera, the
  roulette depth, and the production switches: roulette thresholds and path regeneration);
- `Diagnostics`: switches for tests and `tsmh bench --integrator` only (strategies turned off or
  restricted to a path class). Their defaults are the production estimator; a non-default value
  renders a *different* (incomplete or split) image, so no reference is ever made with one;
- `PassSettings`: what a reference's job chooses per pass after its pilot passes (channel
  probabilities, roulette threshold, light paths per camera sample). Every choice with all
  channel probabilities > 0, tau > 0 and r > 0 has the same expectation.

`Strategies` is what a pass computes on one mesh: the config and diagnostics resolved against the
mesh's convexity (`Strategies.of`).

| IntegratorConfig field | type, unit | meaning |
|---|---|---|
| sigma_s, sigma_a | 3 floats, 1/mm | reduced scattering and absorption coefficients (isotropic phase) |
| eta | float | the medium's index of refraction (outside: 1) |
| light_dir, irradiance | 3 floats | the parallel light's direction of travel and its RGB irradiance |
| rr_depth | int | Russian roulette from this camera-path depth on |
| max_depth | int | camera path depth cap; -1: none (the MIS pairs need none) |
| camera | Camera or None | the pinhole, for the light-traced part; None: no light tracing |
| nee_tau | float >= 0 or None | beam-lookup roulette threshold relative to the brightest entry; None: NEE_TAU (convex) or NEE_TAU_NONCONVEX; 0: no roulette |
| term_roulette | bool or None | roulette the ray casts of faint beam terms; None: on for non-convex objects |
| regenerate | bool | path regeneration (PATHS_PER_LANE paths per SIMD lane); off: Mitsuba's loop |
| paths_per_lane | int >= 1 | paths per lane under regeneration |
| guiding | bool | guided camera walks (`guiding.py`: Dwivedi sampling toward the entry point and the light, MIS with the classical sampling); same expectation, other variance |
| path_classes | bool | also tally the image by light-path class (PATH_CLASSES; AOVs of the camera part, class images of the light-traced part): the same paths and random numbers, so the image is unchanged |
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from typing import Literal

# A beam lookup is rouletted where its cell's bound is below NEE_TAU x the brightest entry's
# irradiance (measured: 1.0-1.6x to equal noise on the default scenes). The best threshold grows
# with what a lookup costs (efficiency-optimal roulette: tau ~ sqrt(cost of the rouletted work)):
# on a non-convex object each term needs ray casts, and tau 0.3 beat 0.1 by 1.12-1.24x on the
# u_block for Marble, Skin1 and Ketchup, while the convex sphere lost 0-6% at 0.3.
NEE_TAU = 0.1
NEE_TAU_NONCONVEX = 0.3
PATHS_PER_LANE = 32
UNIFORM_CHANNELS = (1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0)

# Disjoint light-path classes that add up to the image (the path's surface events on both the light
# and the camera side, and its medium vertices): `single` one scattering event, entered and left by
# refraction, no other surface event; `multiple` two or more, no internal reflection, no re-entry;
# `internal_reflection` at least one internal reflection at the boundary, no re-entry; `reentry` at
# least one exit into the air and re-entry, or a reflection off the outside.
PATH_CLASSES = ("single", "multiple", "internal_reflection", "reentry")

# The camera part's terms by strategy (the diagnostic `tally`): the tabled beams; the light walk's
# segment connection at a vertex reached straight from a medium vertex (MIS pair 1), at the first
# vertex behind the entry refraction (pair 2), at any other vertex (after a surface event: the
# segment connection alone); and the closing vertex's connection.
TALLIES = ("beams", "segment_medium", "segment_first", "segment_other", "vertex")


def _triple(name: str, value) -> tuple:
    try:
        out = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        out = ()
    if len(out) != 3:
        raise ValueError(f"refracted_nee config: {name} must be three numbers, got {value!r}")
    return out


@dataclass(frozen=True)
class Camera:
    """The pinhole of the light-traced part, in the Mitsuba scene's (re-centred) millimetres."""

    origin: tuple
    target: tuple
    up: tuple
    fov_deg: float                 # vertical field of view
    resolution: tuple              # (width, height) in pixels

    @classmethod
    def of(cls, d: dict) -> "Camera":
        _known("camera", d, {f.name for f in fields(cls)})
        return cls(_triple("camera.origin", d["origin"]), _triple("camera.target", d["target"]),
                   _triple("camera.up", d["up"]), float(d["fov_deg"]),
                   (int(d["resolution"][0]), int(d["resolution"][1])))


@dataclass(frozen=True)
class Diagnostics:
    """Test and bench switches; the defaults are the production estimator.

    tabled: "all" chains in the beam tables, "direct" beams only, or "none" (the light walk and the
      light tracer then carry the rest, so the image's expectation is unchanged);
    light_walk, light_trace: strategies 2 and 3 on or off (off: the paths they carry are missing);
    walk_mis, light_mis: the closing vertex as a second strategy against the segment connection
      (camera side, light-traced side); off: the segment connection alone (same expectation);
    walk_mis_half: "both" halves of the MIS pair, or only the "segment" or the "vertex" half;
    convex_link_tests: shadow rays on every light-walk link even inside a convex object (the old
      integrator's way, for `tsmh bench --integrator --measure speed`);
    min_vertices: keep only paths with at least this many medium vertices;
    single_scattering_only: camera NEE at the first vertex and light tracing at the first collision;
    camera_single_refraction: camera paths whose only surface event is the entry refraction;
    straight_links_only: no surface event after the camera path's first scattering, and a light
      walk that ends at its first collision (the straight-link paths alone);
    tally: the camera part's strategies to keep (names in TALLIES); None: all. The paths and their
      random numbers do not depend on it, so at one seed the tallies of a pass add up to it;
    fixed_point_splats: the light tracer's splats summed in fixed point (deterministic); off:
      float32 atomic adds, whose sum depends on the threads' order (about 1e-7 relative);
    skip_inner_casts: no ray cast for a free flight shorter than its origin's clearance (the
      distance to the surface, at least: `harness.reference.clearance`); it scatters whatever the
      cast says, so on or off renders the same image, bit for bit (off: for tests and benches);
    prune_pairs: the beam grid without the pairs whose term is 0 at every point of the cell
      (`harness.reference.beam_pruning`: a leg that misses its plane, a cast a wall blocks); the
      same expectation, shorter candidate lists (off: the benches' baseline);
    forced_nee: the beams of a ray-cast inside flight looked up at a point drawn on it before the
      surface (its free-flight density truncated there: `camera_walk._forced_point`) instead of at
      its collision, so that a flight that leaves still gathers; the same expectation (off: the
      collision estimator, and skip_inner_casts renders the same image on or off);
    segment_partner: a camera flight that starts at a surface event draws a second point on itself
      (density proportional to 1 / its distance to the light walk's segment) for the segment
      connection, weighted against the collision's by the balance heuristic (`mis.py`, the third
      pair): the collision's connection alone has an unweighted 1 / h singularity there, whose
      variance diverges (off: that estimator);
    control_variates: zero-mean terms subtracted from a classical camera walk's estimate against a
      diffusion estimate of its expected future (`control_variates.py`: the flight out of a
      scattering vertex, the Fresnel choice inside), in the channels whose albedo is at least
      control_variates.MIN_ALBEDO; the same expectation. Off by default: measured 1.10-1.13x on
      the Marble and Apple spheres, 0.66-0.93x on Potato, Skimmilk and Cream (BENCHMARKS.md)."""

    tabled: Literal["all", "direct", "none"] = "all"
    light_walk: bool = True
    light_trace: bool = True
    walk_mis: bool = True
    light_mis: bool = True
    walk_mis_half: Literal["both", "segment", "vertex"] = "both"
    convex_link_tests: bool = False
    min_vertices: int = 1
    single_scattering_only: bool = False
    camera_single_refraction: bool = False
    straight_links_only: bool = False
    tally: tuple | None = None
    fixed_point_splats: bool = True
    skip_inner_casts: bool = True
    prune_pairs: bool = True
    forced_nee: bool = True
    segment_partner: bool = True
    control_variates: bool = False

    def __post_init__(self):
        for name, allowed in (("tabled", ("all", "direct", "none")), ("walk_mis_half", ("both", "segment", "vertex"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"refracted_nee diagnostics: {name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.tally is not None and not set(self.tally) <= set(TALLIES):
            raise ValueError(f"tally must name strategies among {TALLIES}, got {sorted(self.tally)}")
        if int(self.min_vertices) < 1:
            raise ValueError(f"refracted_nee diagnostics: min_vertices must be >= 1, got {self.min_vertices}")

    @classmethod
    def of(cls, d: dict) -> "Diagnostics":
        _known("diagnostics", d, {f.name for f in fields(cls)})
        d = dict(d)
        if d.get("tally") is not None:
            d["tally"] = tuple(str(t) for t in d["tally"])
        return cls(**d)


@dataclass(frozen=True)
class IntegratorConfig:
    """The integrator's parameters (see the module's table)."""

    sigma_s: tuple
    sigma_a: tuple
    eta: float
    light_dir: tuple
    irradiance: tuple
    rr_depth: int
    max_depth: int = -1
    camera: Camera | None = None
    nee_tau: float | None = None
    term_roulette: bool | None = None
    regenerate: bool = False
    paths_per_lane: int = PATHS_PER_LANE
    path_classes: bool = False
    guiding: bool = False
    diagnostics: Diagnostics = field(default_factory=Diagnostics)

    def __post_init__(self):
        if self.nee_tau is not None and not float(self.nee_tau) >= 0:
            raise ValueError(f"refracted_nee config: nee_tau must be >= 0, got {self.nee_tau}")
        if int(self.paths_per_lane) < 1:
            raise ValueError(f"refracted_nee config: paths_per_lane must be >= 1, got {self.paths_per_lane}")
        if self.path_classes and self.regenerate:
            raise ValueError("refracted_nee config: path_classes needs Mitsuba's loop (regenerate: false)")

    @classmethod
    def from_json(cls, text: str) -> "IntegratorConfig":
        d = json.loads(text or "{}")
        _known("config", d, {f.name for f in fields(cls)})
        missing = [k for k in ("sigma_s", "sigma_a", "eta", "light_dir", "irradiance", "rr_depth") if k not in d]
        if missing:
            raise ValueError(f"refracted_nee config lacks {missing} (make it with refracted_nee.config(scene, ...))")
        d = dict(d)
        for k in ("sigma_s", "sigma_a", "light_dir", "irradiance"):
            d[k] = _triple(k, d[k])
        d["eta"], d["rr_depth"], d["max_depth"] = float(d["eta"]), int(d["rr_depth"]), int(d.get("max_depth", -1))
        d["camera"] = Camera.of(d["camera"]) if d.get("camera") else None
        d["diagnostics"] = Diagnostics.of(d.get("diagnostics") or {})
        return cls(**d)

    @property
    def sigma_t(self) -> list:
        return [a + b for a, b in zip(self.sigma_s, self.sigma_a)]

    def beam_inputs(self) -> dict:
        """What the beam tables depend on (beam_cache.tables_for's keys), as plain lists."""
        return {"sigma_s": list(self.sigma_s), "sigma_a": list(self.sigma_a), "eta": self.eta,
                "light_dir": list(self.light_dir), "irradiance": list(self.irradiance),
                "prune_pairs": self.diagnostics.prune_pairs}


def _known(where: str, d, names: set) -> None:
    if not isinstance(d, dict):
        raise ValueError(f"refracted_nee {where} must be a JSON object, got {type(d).__name__}")
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"refracted_nee {where}: unknown key(s) {unknown}; known: {sorted(names)}")


def config_with(config_json: str, **changes) -> str:
    """The config JSON string with fields changed: IntegratorConfig's at the top level,
    Diagnostics' under "diagnostics". The result is parsed here, so an unknown name or a bad value
    is refused before any render."""
    d = json.loads(config_json)
    diag_names = {f.name for f in fields(Diagnostics)}
    diag = dict(d.get("diagnostics") or {}, **{k: v for k, v in changes.items() if k in diag_names})
    out = dict(d, **{k: v for k, v in changes.items() if k not in diag_names})
    if diag:
        out["diagnostics"] = diag
    text = json.dumps(out)
    IntegratorConfig.from_json(text)
    return text


@dataclass(frozen=True)
class PassSettings:
    """One pass's choices (a reference's job makes them after its pilot passes).

    channel_pdf: the free-flight channel probabilities q (three, each > 0, summing to 1);
    nee_tau: the beam roulette threshold relative to the brightest entry (None: the config's);
    light_paths_per_sample: light-traced paths per camera sample of one pixel (n_light / spp), for
      the MIS weights between the light-traced closing vertex and the first camera vertex's
      segment connection; 0: no light tracing in this pass (the camera walk keeps those paths
      whole). The camera pass and the light-traced pass must use the same value."""

    channel_pdf: tuple = UNIFORM_CHANNELS
    nee_tau: float | None = None
    light_paths_per_sample: float = 0.0

    def __post_init__(self):
        q = tuple(float(c) for c in self.channel_pdf)
        if len(q) != 3 or min(q) <= 0 or abs(sum(q) - 1.0) > 1e-6:
            raise ValueError(f"channel_pdf must be three positive probabilities summing to 1, got {self.channel_pdf}")
        if self.nee_tau is not None and not float(self.nee_tau) > 0:
            raise ValueError(f"nee_tau must be > 0, got {self.nee_tau}")
        object.__setattr__(self, "channel_pdf", q)


@dataclass(frozen=True)
class Strategies:
    """What a pass computes on one mesh: the config and diagnostics resolved against its convexity."""

    light_walk: bool          # strategy 2 (the light walk's segment and closing vertex)
    walk_mis: bool            # the closing vertex as a second strategy (camera side)
    light_mis_allowed: bool   # ... and light-traced (on in a pass that light-traces)
    mis_half: str             # "both", or one half of the MIS pair (diagnostics)
    link_tests: bool          # shadow rays on the light walk's links (always, off a convex object)
    term_roulette: bool       # roulette of faint beam terms' ray casts
    nee_tau: float            # the config's beam roulette threshold, relative
    light_trace: bool         # strategy 3
    diagnostics: Diagnostics

    @classmethod
    def of(cls, cfg: IntegratorConfig, convex: bool) -> "Strategies":
        dg = cfg.diagnostics
        # the test modes cut the walk's continuation, so its closing vertex has no partner there,
        # and a depth cap would cut the two strategies' paths at different lengths
        mis = (dg.light_walk and dg.walk_mis and not (dg.straight_links_only or dg.single_scattering_only)
               and cfg.max_depth <= 0)
        return cls(light_walk=dg.light_walk, walk_mis=mis,
                   light_mis_allowed=(mis and dg.light_mis and cfg.camera is not None and dg.light_trace
                                      and dg.min_vertices <= 2),
                   mis_half=dg.walk_mis_half if mis else "both",
                   link_tests=(not convex) or dg.convex_link_tests,
                   term_roulette=(not convex) if cfg.term_roulette is None else bool(cfg.term_roulette),
                   nee_tau=float(cfg.nee_tau if cfg.nee_tau is not None else (NEE_TAU if convex else NEE_TAU_NONCONVEX)),
                   light_trace=dg.light_trace and cfg.camera is not None, diagnostics=dg)

    def keep(self, tally: str) -> float:
        """1 where the diagnostic tally keeps strategy `tally`'s terms (every strategy by default), else 0."""
        t = self.diagnostics.tally
        return 1.0 if t is None or tally in t else 0.0


__all__ = ["Camera", "Diagnostics", "IntegratorConfig", "PassSettings", "Strategies", "config_with",
           "NEE_TAU", "NEE_TAU_NONCONVEX", "PATH_CLASSES", "PATHS_PER_LANE", "TALLIES", "UNIFORM_CHANNELS"]
