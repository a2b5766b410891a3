"""The refracted-NEE integrator class: the strategies' mixins on Mitsuba's SamplingIntegrator.

The class is made once the Mitsuba variant is set (`make_class`; `refracted_nee.register` does
it). Its parameters are parsed once, in the constructor (`config.IntegratorConfig`); the scene's
kernel inputs are built once per scene object (`prepare`: `scene_data.SceneData` and the
resolved `config.Strategies`); a pass's choices come in through `pass_settings`, a context
manager that restores the defaults (uniform channels, the config's tau, no light-traced MIS)
when the pass ends.

| mixin | module | strategy |
|---|---|---|
| CameraWalk | camera_walk.py | camera paths, the vertex step, `sample` |
| BeamTerms | beam_terms.py | 1: the tabled beams at a medium vertex |
| LightWalk | light_walk.py | 2 and 3: the light subpath, its segment and closing vertex |
| Connections | connections.py | 2: camera vertex to the walk's segment and closing vertex |
| LightTracer | light_tracer.py | 3: light-traced vertices splatted to the pinhole |
| Regeneration | regeneration.py | path regeneration (off by default) |
| ControlVariates | control_variates.py | 1: zero-mean terms against the camera walk's expected future |
| PassState | integrator.py | a pass's choices, as opaque kernel values |
| WorkCounter | work.py | the work a pass did, counted (not timed) |
"""
from __future__ import annotations

from contextlib import contextmanager

import drjit as dr
import mitsuba as mi

from harness.reference.refracted_nee.beam_terms import BeamTerms
from harness.reference.refracted_nee.camera_walk import CameraWalk
from harness.reference.refracted_nee.config import PATH_CLASSES, IntegratorConfig, PassSettings, Strategies
from harness.reference.refracted_nee.connections import Connections
from harness.reference.refracted_nee.control_variates import ControlVariates
from harness.reference.refracted_nee.light_tracer import LightTracer
from harness.reference.refracted_nee.light_walk import LightWalk
from harness.reference.refracted_nee.regeneration import Regeneration
from harness.reference.refracted_nee.scene_data import SceneData
from harness.reference.refracted_nee.work import WorkCounter


class PassState:
    """The integrator's per-scene accessors and one pass's choices (`pass_settings`), as the
    kernels read them: opaque values, so that passes with other choices share compiled kernels."""

    @property
    def tables(self):
        return self.data.tables if self.data is not None else None

    @property
    def light_traced(self) -> bool:
        """Whether a pass has a light-traced part (a camera and strategy 3 on)."""
        return self.strategies.light_trace

    def summary(self) -> dict:
        return self.tables.summary() if self.tables is not None else {}

    # ------------------------------------------------------------------ one pass's choices
    @contextmanager
    def pass_settings(self, settings: PassSettings):
        """Render the passes inside the `with` block with `settings`; the defaults after it."""
        before = self._pass
        self._pass = settings
        try:
            yield self
        finally:
            self._pass = before

    @property
    def current_pass(self) -> PassSettings:
        return self._pass

    def _channel_pdf(self):
        """q as opaque kernel parameters (one compiled kernel whatever q a pass uses)."""
        return [dr.opaque(mi.Float, float(c)) for c in self._pass.channel_pdf]

    def _tau(self) -> float:
        """The beam roulette's threshold: relative tau x the brightest entry's irradiance."""
        rel = self._pass.nee_tau if self._pass.nee_tau is not None else self.strategies.nee_tau
        return float(rel) * self.data.irr_max

    def _inv_tau(self):
        """1 / tau as an opaque value (passes at different tau share one kernel); None at tau 0."""
        tau = self._tau()
        return dr.opaque(mi.Float, 1.0 / tau) if tau > 0 else None

    def _light_ratio(self):
        return dr.opaque(mi.Float, float(self._pass.light_paths_per_sample))

    def _light_mis_on(self) -> bool:
        return self.strategies.light_mis_allowed and self._pass.light_paths_per_sample > 0


MIXINS = (CameraWalk, BeamTerms, LightWalk, Connections, LightTracer, Regeneration, ControlVariates, PassState,
          WorkCounter)


def _members(mixins) -> dict:
    """The mixins' methods, properties and constants by name (each name defined once)."""
    out = {}
    for m in mixins:
        for k, v in vars(m).items():
            if k.startswith("__") and k.endswith("__"):
                continue
            if k in out:
                raise TypeError(f"refracted_nee: {k!r} is defined by two mixins")
            out[k] = v
    return out


def make_class():
    """The integrator class for the current Mitsuba variant. nanobind types take one base, so the
    mixins' members are set on the class rather than inherited."""

    class RefractedNEE(mi.SamplingIntegrator):
        """Plugin properties: `config` (the JSON of config.IntegratorConfig) and `grid` (optional
        beam-grid dims "nx,ny,nz", for `tsmh bench --integrator --measure grids`)."""

        def __init__(self, props):
            super().__init__(props)
            self.config = IntegratorConfig.from_json(props.get("config", "{}"))
            grid = props.get("grid", "")
            self.grid_dims = [int(x) for x in grid.split(",")] if grid else None
            self.data: SceneData | None = None
            self.strategies: Strategies | None = None
            self._key = None
            self._pass = PassSettings()
            self._work = None
            self._splat_unit, self._splat_overflow, self.last_splat = None, None, None

        def prepare(self, scene):
            """Build the scene's kernel inputs from its (only) mesh; once per scene object."""
            if self._key == id(scene):
                return
            self.data = SceneData.of(scene, self.config, self.grid_dims)
            self.strategies = Strategies.of(self.config, self.data.convex)
            self.prepare_controls(scene)
            self._key = id(scene)

        def aov_names(self):
            """With path classes, the camera part by class: `<class>.R`, `.G`, `.B` (PATH_CLASSES)."""
            if not self.config.path_classes:
                return []
            return [f"{c}.{ch}" for c in PATH_CLASSES for ch in "RGB"]

        def to_string(self):
            return f"RefractedNEE[{self.config}]"

    for k, v in _members(MIXINS).items():
        if k in vars(RefractedNEE):
            raise TypeError(f"refracted_nee: {k!r} is defined by a mixin and by the class")
        setattr(RefractedNEE, k, v)
    return RefractedNEE
