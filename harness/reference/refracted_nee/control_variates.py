"""Control variates for the camera walk (a mixin of the integrator; the diagnostics'
`control_variates`, off by default): zero-mean terms subtracted from a path's estimate where the
walk's own randomness decides how much it will gather, against a field phi of its expected future
(`harness.reference.fluence_grid`: the light's total fluence / (4 pi), from a diffusion solve).

A camera path of weight w = f / p (per channel) at a collision y expects to gather w phi(y) from
there on. Two of its random choices move that expectation, and each is paired with a term whose
conditional mean is 0 given the path so far, so the estimate's expectation is unchanged for *any*
phi (a wrong field costs variance, never bias):

- **the flight out of a scattering vertex x**: the direction omega is isotropic and the distance t
  is drawn from the channel's exponential, independently, so E[t omega] = 0. The path subtracts
  w alpha grad phi(x) . (t omega), t the drawn distance before any surface cuts it (alpha = the
  albedo per channel: the next collision's weight is w alpha). To first order this is the change of
  the expected future along the flight: the diffusive lottery of where the walk goes is cancelled
  step by step;
- **the Fresnel choice where a flight meets the surface from inside**: the path reflects with
  probability R (drawn from a uniform u < R), so E[1{reflect}] = R. The path subtracts
  w alpha phi(y_r) (1{reflect} - R), y_r one mean free path (of the drawn channel) along the
  reflected direction: the exit that ends the path's future is weighed against the reflection
  that keeps it.

Where the field is poor the terms add variance: diffusion is wrong within a few mean free paths
of the boundary (the gradient is 0 there, `fluence_grid.MIN_DEPTH_MFP`) and in media of low albedo
(measured: Marble's 0.998-0.999 gains 1.2-1.35x in variance on the default scenes, Skin1's 0.68-0.96
and Ketchup's 0.75-0.99 lose at full weight and gain nothing at their best weight). So a channel
uses the terms only where its albedo is at least MIN_ALBEDO, and a medium with no such channel
builds no grid and runs no term. Even so the terms pay only where the object is many mean free
paths deep and its walks are long but not too long: 1.10-1.13x to equal noise on the Marble and
Apple spheres, about 1x on the Marble u_block, 0.66-0.93x on the Potato, Skimmilk and Cream spheres
(3.4-3.5 mean free paths deep, or walks so long that the terms' reads cost more than they remove),
so they are off by default. Only classical walks (not guided: their directions are not
isotropic). A term's conditional mean is 0 whatever it is added to, so the diagnostics' tallies
count the terms with the beams' and path classes with the class of the path as it stands
(`camera_walk._subtract_control`): the tallies and the classes still add up to the image.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from harness.reference import fluence_grid
from harness.reference.refracted_nee.primitives import cell_of, color3, floats, in_grid, mirror, mixed

MIN_ALBEDO = 0.99


def channel_weights(sigma_s, sigma_t) -> list:
    """Per channel, 1 where the terms are used (albedo >= MIN_ALBEDO), else 0."""
    return [1.0 if t > 0 and s / t >= MIN_ALBEDO else 0.0 for s, t in zip(sigma_s, sigma_t)]


class ControlVariates:
    def _controls_on(self, path) -> bool:
        """Whether this pass's camera walk subtracts the control variates (see the module)."""
        dg = self.strategies.diagnostics
        return dg.control_variates and self.data.cv is not None and path.guide is None

    def prepare_controls(self, scene):
        """The fluence grid on the device (`data.cv`), built once per scene and kept on disk; None
        where no channel uses the terms. Called by `prepare`, outside any kernel's recording."""
        D = self.data
        D.cv = None
        weights = channel_weights(D.ss, D.st)
        if not self.config.diagnostics.control_variates or max(weights) == 0.0:
            return
        from harness.reference.beam_cache import fluence_grid_for

        grid = fluence_grid_for(D.vertices, D.faces, self.config.beam_inputs(), lambda: self._fluence_grid(scene))
        D.cv = {"origin": [float(c) for c in grid.origin], "cell": float(grid.cell),
                "dims": [int(k) for k in grid.dims], "weights": weights}
        # one voxel's gradients (3 channels x 3 axes) and phi side by side: one cache line per lookup
        D.dev["cv_field"] = floats(np.concatenate([grid.grad.reshape(-1, 9), grid.phi.reshape(-1, 3)], axis=1))

    def _fluence_grid(self, scene) -> fluence_grid.FluenceGrid:
        """The grid from this scene: voxel centres inside the object (the parity of three rays'
        crossings, the majority of three directions), the tabled beams at them (no roulette)."""
        D = self.data
        origin, h, dims, centres = fluence_grid.voxels(D.vertices)
        p = mi.Point3f(*(mi.Float(np.ascontiguousarray(centres[:, i], np.float32)) for i in range(3)))
        votes = np.zeros(len(centres), np.int64)
        for d in ((1.0, 0.0, 0.0), (0.0, 1.0, 1e-3), (1e-3, 2e-3, 1.0)):
            votes += self._odd_crossings(scene, p, mi.Vector3f(*(float(c) for c in np.asarray(d) / np.linalg.norm(d))))
        inside = votes >= 2
        b = self.beams_at(scene, p, mi.Bool(True))
        phi_unc = np.stack([np.asarray(b.x), np.asarray(b.y), np.asarray(b.z)], -1).astype(np.float64)
        sigma_a = [t - s for s, t in zip(D.ss, D.st)]
        return fluence_grid.build(origin, h, dims, inside, phi_unc, D.ss, sigma_a, D.eta)

    def _odd_crossings(self, scene, p, d, max_crossings: int = 64) -> np.ndarray:
        """1 where the ray from p along d crosses the surface an odd number of times, else 0."""
        count = np.zeros(dr.width(p), np.int64)
        o, live = mi.Point3f(p), mi.Bool(True)
        for _ in range(max_crossings):
            si = scene.ray_intersect(mi.Ray3f(o, d), live)
            hit = np.asarray(si.is_valid() & live)
            if not hit.any():
                break
            count += hit
            o = dr.select(si.is_valid(), si.p + d * self.data.eps, o)
            live = si.is_valid()
        return count % 2

    def _cell(self, y, lanes):
        """The fluence grid's voxel of points y and the lanes where y lies in the grid."""
        g = self.data.cv
        cell = [g["cell"]] * 3
        return cell_of(y, g["origin"], cell, g["dims"]), lanes & in_grid(y, g["origin"], cell, g["dims"])

    def _weight(self, path, qch):
        """w alpha per channel: the path's weight f / p times the albedo, times the channel's use."""
        D = self.data
        use = color3([a * s / t for a, s, t in zip(D.cv["weights"], D.ss, D.st)])
        return path.f / dr.maximum(mixed(qch, path.p), 1e-30) * use

    def flight_control(self, ray, t_free, path, lanes, qch):
        """The flight term w alpha grad phi(x) . (t omega) on `lanes` (rays leaving a scattering
        vertex x = ray.o inside, t the drawn distance), to subtract from the path's estimate."""
        cid, ok = self._cell(ray.o, lanes)
        step = ray.d * t_free
        g = self.data.dev["cv_field"]
        comp = [dr.dot(dr.gather(mi.Vector3f, g, cid * 4 + c, ok), step) for c in range(3)]
        return dr.select(ok, self._weight(path, qch) * mi.Color3f(*comp), 0.0)

    def fresnel_control(self, si, ray, path, refl, r, lanes, qch):
        """The Fresnel term w alpha phi(y_r) (1{reflect} - R) on `lanes` (flights meeting the
        surface from inside), y_r a mean free path along the reflected direction."""
        cid, ok = self._cell(si.p + mirror(ray.d, si.n) / path.sig_c, lanes)
        phi = dr.gather(mi.Color3f, self.data.dev["cv_field"], cid * 4 + 3, ok)
        return dr.select(ok, self._weight(path, qch) * phi * (dr.select(refl, 1.0, 0.0) - r), 0.0)
