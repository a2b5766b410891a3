"""Guided camera walks against classical ones (`tsmh bench --integrator SCENE --measure guiding`):
the same scene with the config's `guiding` off and on, passes interleaved in one process after a
warm-up. Per configuration: seconds and relative noise per pass (the references' definition),
their product's ratio (the speed-up to equal noise), the share of the variance held by the top
1% of object pixels (a speed-up that trades mean noise for fireflies is not one), the camera
vertices per camera sample (counted work), and the z of the difference of the means per channel
and image quadrant (guiding changes the variance, never the expectation: |z| < 3)."""
from __future__ import annotations

import time

import numpy as np

from harness.pipeline.bench.measure import _common_mask, _pass_stats, _setup, _with_config
from harness.reference import refracted_nee


def tail_share(imgs, mask, top: float = 0.01) -> float:
    """The share of the summed per-pixel variance held by the `top` fraction of object pixels."""
    v = np.stack(imgs).var(0, ddof=1).sum(-1)[mask]
    k = max(1, int(round(top * v.size)))
    return float(np.sort(v)[-k:].sum() / max(v.sum(), 1e-300))


def quadrant_z(a_imgs, b_imgs) -> list:
    """z of the difference of the two configurations' means, per image quadrant and channel."""
    A, B = np.stack(a_imgs), np.stack(b_imgs)
    n_a, n_b = len(A), len(B)
    H, W = A.shape[1:3]
    out = []
    for qy in (0, 1):
        for qx in (0, 1):
            sl = (slice(None), slice(qy * H // 2, (qy + 1) * H // 2), slice(qx * W // 2, (qx + 1) * W // 2))
            sa, sb = A[sl].mean((1, 2)), B[sl].mean((1, 2))
            se = np.sqrt(sa.var(0, ddof=1) / n_a + sb.var(0, ddof=1) / n_b)
            out.append(((sb.mean(0) - sa.mean(0)) / np.maximum(se, 1e-300)).tolist())
    return out


def guiding(scene_path, material: str, spp: int = 64, resolution: int = 32, passes: int = 24,
            light_fraction: float = 0.125, log=print) -> list[dict]:
    sc, mi, d = _setup(scene_path, material, resolution)
    scenes = {on: _with_config(d, guiding=on) for on in (False, True)}
    for s in scenes.values():
        refracted_nee.render_parts(s, spp, 1, light_fraction=light_fraction)   # tables and kernels
    imgs, secs, work = {False: [], True: []}, {False: [], True: []}, {}
    for i in range(passes):
        for on, s in scenes.items():
            t0 = time.perf_counter()
            p = refracted_nee.render_parts(s, spp, 7000 + i, light_fraction=light_fraction)
            secs[on].append(time.perf_counter() - t0)
            imgs[on].append(p["camera"] + p["light"])
            work[on] = p["work"]
    mask = _common_mask(imgs[False], imgs[True])
    rows = []
    for on in (False, True):
        r = {"scene": sc.name, "material": material, "guiding": on, **_pass_stats(imgs[on], secs[on], mask),
             "tail_share_top1": tail_share(imgs[on], mask),
             "vertices_per_sample": work[on]["camera_vertices"] / max(work[on]["camera_samples"], 1)}
        rows.append(r)
    off, on = rows
    on["speedup"] = off["noise2_seconds"] / on["noise2_seconds"]
    on["z_quadrants"] = quadrant_z(imgs[False], imgs[True])
    on["max_abs_z"] = float(np.abs(on["z_quadrants"]).max())
    log(f"{sc.name}/{material} guiding: {on['speedup']:.2f}x to equal noise (noise/pass {off['noise_per_pass']:.3f} -> "
        f"{on['noise_per_pass']:.3f}, {off['seconds_per_pass']:.3f} -> {on['seconds_per_pass']:.3f} s), top-1% tail share "
        f"{off['tail_share_top1']:.3f} -> {on['tail_share_top1']:.3f}, camera vertices per sample "
        f"{off['vertices_per_sample']:.1f} -> {on['vertices_per_sample']:.1f}, max |z| {on['max_abs_z']:.2f} "
        f"(per quadrant and channel, {passes} passes)")
    return rows
