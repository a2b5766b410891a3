"""Path regeneration (a mixin of the integrator; the config's `regenerate`, off by default).

Mitsuba's loop runs one path per lane until the longest path of a SIMD packet ends (lane use
13-19% measured on the u_block: background rays end at once, deep paths run hundreds of
vertices). Here each lane renders `paths_per_lane` paths in turn, of pixels far apart (path g is
pixel g x stride mod P, stride coprime to P), so a packet waits only for the longest SUM of mixed
path lengths. The light walk's segments are traced first, one per path, in their own loop. Each
path's radiance is written to its own slot and the pixels are summed on the host: the same task
gives the same image, bit for bit. Same estimator, same expectation; other random numbers than
Mitsuba's loop. Measured on the LLVM backend (2 cores): lane use rose from 0.13 to 0.56-0.66 but
a pass got only 1.03x faster, hence off by default (`tsmh bench --integrator ... --measure lanes`
measures it, e.g. on a GPU).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from harness.reference.refracted_nee.light_walk import Segment


def pixel_stride(P: int) -> int:
    """An odd stride near P / golden ratio, coprime to P: consecutive paths, far-apart pixels."""
    s = max(1, int(P * 0.6180339887)) | 1
    while np.gcd(s, P) != 1:
        s += 2
    return s % P if P > 1 else 0


class Regeneration:
    pixel_stride = staticmethod(pixel_stride)

    def render(self, scene, sensor=None, seed=0, spp=0, develop=True, evaluate=True):
        if not self.config.regenerate:
            return mi.SamplingIntegrator.render(self, scene, sensor if sensor is not None else 0,
                                                seed, spp, develop, evaluate)
        self.prepare(scene)
        img, _ = self.render_regenerating(scene, sensor, int(seed), int(spp))
        return img

    def render_regenerating(self, scene, sensor, seed: int, spp: int):
        """(the image as an (H, W, 3) tensor, numpy array of loop iterations per lane)."""
        if sensor is None or isinstance(sensor, int):
            sensor = scene.sensors()[int(sensor or 0)]
        spp = spp or sensor.sampler().sample_count()
        W, H = (int(c) for c in sensor.film().crop_size())
        P = W * H
        T = P * spp                                           # paths of the pass
        k = max(1, min(int(self.config.paths_per_lane), spp))
        n = -(-T // k)                                        # lanes
        g0 = dr.arange(mi.UInt32, n) * k
        n_paths = dr.minimum(T - g0, k)
        segs = Segment.none()
        if self.strategies.light_walk:
            ls = mi.load_dict({"type": "independent"})
            ls.seed(dr.opaque(mi.UInt32, (seed + 0x1A7E) & 0xFFFFFFFF), T)
            segs = self.light_walk(scene, ls, dr.full(mi.Bool, True, T))
            dr.eval(segs.parts())
        sampler = sensor.sampler().clone()
        sampler.seed(dr.opaque(mi.UInt32, seed & 0xFFFFFFFF), n)
        out = dr.zeros(mi.Float, T * 3)
        steps = self._regenerating_loop(scene, (sensor, sampler), (g0, n_paths), (P, W, H, pixel_stride(P)), segs, out)
        self._count("camera_vertices", steps, True)
        per_path = np.asarray(out, np.float64).reshape(T, 3)
        pix = (np.arange(T, dtype=np.int64) * pixel_stride(P)) % P
        image = np.stack([np.bincount(pix, per_path[:, c], minlength=P) for c in range(3)], -1) / spp
        return mi.TensorXf(image.astype(np.float32).reshape(H, W, 3)), np.asarray(steps)

    @staticmethod
    def _camera_ray(sensor, sampler, g, dims, active):
        """Path g's camera ray: pixel g x stride mod P, uniform within the pixel (box filter)."""
        P, W, H, stride = dims
        pix = (g * stride) % P
        px = mi.Float(pix % W)
        py = mi.Float(pix // W)
        pos = (mi.Point2f(px, py) + sampler.next_2d(active)) / mi.ScalarPoint2f(W, H)
        ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5), active)
        return mi.Ray3f(ray)

    def _segment(self, segs: Segment, k, active) -> Segment:
        """The light walk's segment and closing vertex of path number k (none where the walk is off)."""
        if not self.strategies.light_walk:
            return Segment.none()
        return segs.gathered(k, active)

    # kernel loop: one symbolic loop over every path of a lane (regeneration at each path's end)
    @dr.syntax
    def _regenerating_loop(self, scene, camera, lanes, dims, segs: Segment, out):
        """Each lane's paths g0 .. g0 + n_paths - 1 in turn (camera = (sensor, sampler), lanes =
        (g0, n_paths)); each ended path's radiance scattered to `out` at slot g. Returns the loop
        iterations per lane."""
        sensor, sampler = camera
        g0, n_paths = lanes
        qch = self._channel_pdf()
        live = n_paths > 0
        done = mi.UInt32(0)
        steps = mi.UInt32(0)
        ray = self._camera_ray(sensor, sampler, g0, dims, live)
        active = mi.Bool(live)
        path = self._path_start(sampler, active, qch)
        seg = self._segment(segs, g0, active)
        while live:
            ray, active = self._path_step(scene, sampler, ray, active, path, seg, qch)
            steps += 1
            ended = live & ~active
            g = g0 + done
            dr.scatter(out, path.L.x, g * 3, ended)
            dr.scatter(out, path.L.y, g * 3 + 1, ended)
            dr.scatter(out, path.L.z, g * 3 + 2, ended)
            done += dr.select(ended, 1, 0)
            live &= done < n_paths
            again = ended & live
            g = g0 + done
            ray = dr.select(again, self._camera_ray(sensor, sampler, g, dims, again), ray)
            path = dr.select(again, self._path_start(sampler, again, qch), path)
            seg = dr.select(again, self._segment(segs, g, again), seg)
            active = again | active
        return steps
