"""The reference's speed levers against the estimator without them (`tsmh bench --integrator SCENE
--measure levers`): the same scene rendered under each configuration of LEVERS, passes interleaved
in one process after a warm-up, every configuration at the channel probabilities and light paths
per camera sample that a reference's job chooses from its pilot passes (the production choices,
the same for all: the levers change the cost or the variance, never the expectation).

`baseline` is the estimator as it was before the levers: every free flight ray-cast, every pair
of the beam grid listed, the beams looked up at collisions, the segment connection without its
line partner, no control variates, classical (unguided) walks. It draws the samples of commit 29d83f8's
estimator (the package split kept the camera part bit-identical; the offset fixes since moved the
mean by at most 0.06% per channel and changed no cost), so the speed-ups are against that commit.

Per configuration: seconds and relative noise per pass (the references' definition), seconds to
2% and 1% noise projected from them (t = seconds x (noise / target)^2), the speed-up to equal noise
over the baseline (the noise ratio squared times the median of the pass-by-pass time ratios, with
their interquartile range: on a shared machine a ratio of medians drifted by 20% between two
configurations that render the same image), the top-1% tail share (a speed-up that trades mean noise for fireflies is not
one) and the top 1%'s own variance against the baseline's (a share rises when only the bulk's
falls), camera vertices per camera sample and the share of them whose ray cast was skipped (counted
work), and the z of the difference of the means from the baseline's per channel and image
quadrant (|z| < 3: the answer did not move).
"""
from __future__ import annotations

import time

import numpy as np

from harness.core import settings
from harness.pipeline.bench.guiding import quadrant_z, tail_share
from harness.pipeline.bench.measure import _common_mask, _pass_stats, _pilot_choice, _setup, _with_config
from harness.reference import refracted_nee

_NONE = {"skip_inner_casts": False, "prune_pairs": False, "guiding": False, "forced_nee": False,
         "segment_partner": False, "control_variates": False}
LEVERS = {
    "baseline": _NONE,
    # the control: the baseline again, as a second scene object. Two objects that render the same
    # image read up to 1.3x apart on the shared 2-core machine (their arrays' placement), pass for
    # pass; a lever's speed-up means something only beyond this row's
    "baseline (control)": _NONE,
    "skipped casts": dict(_NONE, skip_inner_casts=True),
    "+ pruned pairs": dict(_NONE, skip_inner_casts=True, prune_pairs=True),
    "+ forced lookups": dict(_NONE, skip_inner_casts=True, prune_pairs=True, forced_nee=True),
    "+ segment partner (default)": dict(_NONE, skip_inner_casts=True, prune_pairs=True, forced_nee=True,
                                        segment_partner=True),
    "+ control variates": dict(_NONE, skip_inner_casts=True, prune_pairs=True, forced_nee=True, segment_partner=True,
                               control_variates=True),
    "+ guiding": dict(_NONE, skip_inner_casts=True, prune_pairs=True, guiding=True),
}
TARGETS = (0.02, 0.01)


def levers(scene_path, material: str, resolution: int = 32, passes: int = 16, spp: int | None = None,
           configs: dict | None = None, log=print) -> list[dict]:
    configs = configs or LEVERS
    sc, mi, d = _setup(scene_path, material, resolution)
    w, h = sc.camera.resolution
    n = spp or settings.spp_per_pass_for(w * h)
    scenes = {k: _with_config(d, **c) for k, c in configs.items()}
    q, r_light = _pilot_choice(sc, scenes["baseline"], n, 4)
    for s in scenes.values():
        refracted_nee.render_parts(s, 1, 1, q, r_light)   # tables and kernels
    imgs = {k: [] for k in configs}
    secs = {k: [] for k in configs}
    work = {k: {} for k in configs}
    for i in range(passes):
        order = list(scenes.items()) if i % 2 == 0 else list(scenes.items())[::-1]   # no configuration always first
        for k, s in order:
            t0 = time.perf_counter()
            p = refracted_nee.render_parts(s, n, 7100 + i, q, r_light)
            secs[k].append(time.perf_counter() - t0)
            imgs[k].append(p["camera"] + p["light"])
            for c, v in p["work"].items():
                work[k][c] = work[k].get(c, 0) + v
    mask = _common_mask(*imgs.values())
    rows = [_row(sc, material, k, imgs[k], secs[k], work[k], mask, (q, r_light, n)) for k in configs]
    base = rows[0]
    for r, k in zip(rows[1:], list(configs)[1:]):
        # the seconds as paired ratios, pass by pass (the shared machine's load drifts; a pair shares it)
        ratio = np.asarray(secs["baseline"]) / np.asarray(secs[k])
        r["time_ratio_median"] = float(np.median(ratio))
        r["time_ratio_iqr"] = [float(np.percentile(ratio, 25)), float(np.percentile(ratio, 75))]
        r["speedup"] = (base["noise_per_pass"] / r["noise_per_pass"]) ** 2 * r["time_ratio_median"]
        r["tail_growth"] = r["tail_share_top1"] / max(base["tail_share_top1"], 1e-300)
        # the top 1%'s own variance against the baseline's: a share rises when the bulk falls alone
        r["tail_variance_ratio"] = r["tail_growth"] * (r["noise_per_pass"] / base["noise_per_pass"]) ** 2
        r["z_quadrants"] = quadrant_z(imgs["baseline"], imgs[k])
        r["max_abs_z"] = float(np.abs(r["z_quadrants"]).max())
    for r in rows:
        log(f"{sc.name}/{material} {r['configuration']:26s} {r['seconds_per_pass']:.3f} s, noise {r['noise_per_pass']:.3f} "
            f"per pass of {n} spp; to 2%: {r['seconds_to_0.02']:.0f} s; tail {r['tail_share_top1']:.3f}; "
            f"{r['vertices_per_sample']:.1f} vertices per sample, {r['skipped_share']:.0%} casts skipped"
            + (f"; {r['speedup']:.2f}x (time {r['time_ratio_median']:.2f}x, IQR {r['time_ratio_iqr'][0]:.2f}-"
               f"{r['time_ratio_iqr'][1]:.2f}), top-1% variance {r['tail_variance_ratio']:.2f}x, "
               f"max |z| {r['max_abs_z']:.2f}" if "speedup" in r else ""))
    return rows


def _row(sc, material, label, imgs, secs, work, mask, choice) -> dict:
    q, r_light, n = choice
    r = {"scene": sc.name, "material": material, "configuration": label, "resolution": list(sc.camera.resolution),
         "spp_per_pass": n, "passes": len(imgs), "channel_pdf": list(q), "light_fraction": r_light,
         **_pass_stats(imgs, secs, mask), "tail_share_top1": tail_share(imgs, mask),
         "vertices_per_sample": work["camera_vertices"] / max(work["camera_samples"], 1),
         "skipped_share": work.get("camera_casts_skipped", 0) / max(work["camera_vertices"], 1)}
    for t in TARGETS:
        r[f"seconds_to_{t:g}"] = r["seconds_per_pass"] * (r["noise_per_pass"] / t) ** 2
    return r
