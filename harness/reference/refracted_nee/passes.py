"""One pass of the refracted-NEE estimator: the camera part (Mitsuba's render loop over the
integrator) and the light-traced part, rendered under one `PassSettings`. Needs the variant set
(the scene object is an instantiated Mitsuba scene).
"""
from __future__ import annotations

import time

import numpy as np

from harness.reference.refracted_nee.choices import light_paths_for
from harness.reference.refracted_nee.config import UNIFORM_CHANNELS, PassSettings


def render_parts(scene_obj, spp: int, seed: int, channel_pdf=UNIFORM_CHANNELS, light_fraction: float = 1.0,
                 nee_tau: float | None = None) -> dict:
    """One pass of the estimator, its two parts apart: the camera walk (Mitsuba's render loop over
    this integrator) and the light-traced part (light_paths_for(spp, pixels, light_fraction)
    light paths, their mean), each (H, W, 3) float64 with its seconds. Their sum is the pass.
    channel_pdf: the free-flight channel probabilities (any with every q_c > 0 is unbiased).
    nee_tau: the beam roulette's threshold relative to the brightest entry (None: the config's;
    any value > 0 is unbiased). With the config's path_classes, also "camera_classes" and
    "light_classes": each part by light-path class, (4, H, W, 3) float64 in PATH_CLASSES order
    (they add up to the part, to float rounding). Also "work": the pass's counted work
    (`work.WORK_COUNTERS`, camera_samples and light_paths; the same on any machine for the same
    seed) and "splat": how the light-traced part was summed ("fixed": deterministic)."""
    import mitsuba as mi

    PassSettings(channel_pdf, nee_tau)   # checks both before any work
    if not (0.0 < float(light_fraction) <= 1.0):
        raise ValueError(f"light_fraction must be in (0, 1], got {light_fraction}")
    integ = scene_obj.integrator()
    integ.prepare(scene_obj)
    n_light = 0
    if integ.light_traced:
        w, h = integ.data.cam["res"]
        n_light = light_paths_for(spp, w * h, light_fraction)
    # both halves of the pass weigh their shared paths alike; a camera pass rendered alone (outside
    # this block) keeps those paths whole
    settings = PassSettings(channel_pdf, nee_tau, float(n_light) / float(spp) if n_light > 0 else 0.0)
    classes = integ.config.path_classes
    out = {}
    integ.reset_work()
    integ.last_splat = None
    with integ.pass_settings(settings):
        t0 = time.perf_counter()
        film = np.asarray(mi.render(scene_obj, spp=int(spp), seed=int(seed)), np.float64)
        cam = film[..., :3]
        t1 = time.perf_counter()
        light = np.zeros_like(cam)
        if classes:
            h, w = cam.shape[:2]
            out["camera_classes"] = film[..., 3:15].reshape(h, w, 4, 3).transpose(2, 0, 1, 3)
            out["light_classes"] = np.zeros((4, h, w, 3))
        if n_light and classes:
            light, out["light_classes"] = integ.light_trace(scene_obj, n_light, int(seed), by_class=True)
        elif n_light:
            light = integ.light_trace(scene_obj, n_light, int(seed))
    t2 = time.perf_counter()
    w, h = integ.data.cam["res"]
    work = dict(integ.work_counts(), camera_samples=int(spp) * w * h, light_paths=int(n_light))
    return dict(out, camera=cam, light=light, seconds_camera=t1 - t0, seconds_light=t2 - t1, work=work,
                splat=integ.last_splat or "none")


def render_image(scene_obj, spp: int, seed: int, channel_pdf=UNIFORM_CHANNELS, light_fraction: float = 1.0,
                 nee_tau: float | None = None) -> np.ndarray:
    """One pass of the estimator (render_parts, summed): (H, W, 3) float32."""
    p = render_parts(scene_obj, spp, seed, channel_pdf, light_fraction, nee_tau)
    return (p["camera"] + p["light"]).astype(np.float32)
