"""What the integrator benches share: the scene and its Mitsuba scene set up for the
smooth-dielectric integrator, a render timed, the configuration switched, the pilot's choices,
and the statistics of independent passes (mean and standard error per channel, noise per pass by the references'
definition)."""
from __future__ import annotations

import time

import numpy as np

from harness.core.errors import HarnessError
from harness.reference import mitsuba, refracted_nee
from harness.scene import spec as spec_mod


def _setup(scene_path, material: str, resolution: int | None):
    sc = spec_mod.load(scene_path).with_material(material)
    if resolution:
        sc = sc.with_resolution(resolution)
    st = mitsuba.choose_settings(sc)
    if st.integrator != refracted_nee.NAME:
        raise HarnessError(f"{scene_path}: boundary kind {sc.boundary.kind!r} is rendered by stock Mitsuba "
                           f"({st.integrator}); `tsmh bench --integrator` measures the smooth-dielectric integrator "
                           "(set [boundary] kind = \"smooth_dielectric\")")
    mi = mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    return sc, mi, mitsuba.scene_dict(sc, st)


def _with_config(d: dict, **updates):
    """The Mitsuba scene of dict `d` with its integrator's config updated (production fields or
    diagnostics, `refracted_nee.config_with`: a part switched off)."""
    return mitsuba._instantiate(dict(d, integrator=dict(d["integrator"], config=refracted_nee.config_with(
        d["integrator"]["config"], **updates))))


def _timed(mi, scene, spp: int, seed: int):
    """One pass of the estimator (`refracted_nee.render_image`: the integrator prepared and its
    pass settings scoped first; a bare `mi.render` would build the tables inside the kernel's
    recording and fail), with its seconds."""
    t0 = time.perf_counter()
    img = np.asarray(refracted_nee.render_image(scene, spp, seed), np.float64)
    return img, time.perf_counter() - t0


def _z(row, base) -> list:
    """z of the difference of two rows' mean per channel (their standard errors combined)."""
    return ((np.array(row["mean_rgb"]) - base["mean_rgb"])
            / np.sqrt(np.square(row["stderr_rgb"]) + np.square(base["stderr_rgb"]) + 1e-300)).tolist()


def _common_mask(*image_lists) -> np.ndarray:
    """The object pixels of configurations compared with each other: every pixel that any of them
    lit. Each configuration's own mask would drop a different few dim edge pixels (a pixel whose
    rare paths all missed), and the means over different pixels differ by more than their noise."""
    return np.logical_or.reduce([np.stack(imgs).mean(0).max(-1) > 0 for imgs in image_lists])


def _pass_stats(imgs, ts, mask=None) -> dict:
    """Mean per channel with its standard error over independent passes, the relative noise of
    one pass (RMS per-pixel std. dev. / mean, object pixels: the references' definition) and the
    median seconds per pass. mask: the object pixels (default: those these passes lit; give the
    same mask to configurations that are compared, `_common_mask`)."""
    stack = np.stack(imgs)
    m = stack.mean(0)
    mask = m.max(-1) > 0 if mask is None else mask
    means = stack[:, mask].mean(1)
    noise = float(np.sqrt(stack.var(0, ddof=1)[mask].mean()) / m[mask].mean())
    return {"mean_rgb": means.mean(0).tolist(), "stderr_rgb": (means.std(0, ddof=1) / np.sqrt(len(imgs))).tolist(),
            "noise_per_pass": noise, "seconds_per_pass": float(np.median(ts)),
            "noise2_seconds": noise ** 2 * float(np.median(ts))}


def _pilot_choice(sc, scene, spp: int, pilot: int) -> tuple:
    """(channel probabilities, light paths per camera sample): what a reference's job chooses from
    its pilot passes (`mitsuba._Job`: uniform q, one light path per camera sample)."""
    parts = [refracted_nee.render_parts(scene, spp, 900 + i) for i in range(pilot)]
    cam, light = (np.stack([p[k] for p in parts]) for k in ("camera", "light"))
    mask = (cam + light).mean(0).max(-1) > 0
    q = (refracted_nee.UNIFORM_CHANNELS if mitsuba.is_grey(sc.medium)
         else refracted_nee.channel_pdf_from((cam + light).var(0, ddof=1)[mask].mean(0)))
    r, _ = refracted_nee.light_fraction_of(cam, light, [p["work"] for p in parts])
    return q, r
