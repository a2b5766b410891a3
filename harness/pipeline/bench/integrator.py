"""Where the smooth-dielectric integrator's time goes, and what a change to its lookups or its
sampler does (`tsmh bench --integrator SCENE`), measured on the scene at a small resolution:

- `grids`: the candidate grid the tables choose against one cell listing every entry (the
  brute-force loop) and against a finer grid: mean candidates per cell, seconds per render,
  and whether the images are identical (they must be: the grid changes the work only);
- `parts`: seconds per render with the light walk off and with the tabled beams off (neither
  is the full estimator; the differences say what each part costs);
- `samplers`: the mean per channel under Mitsuba's independent and stratified samplers, from
  independent passes, with the z-score of their difference (a sampler is only a speed-up if
  |z| < 3 and its noise per second is lower);
- `variance`: which strategy carries the noise (mean, noise, firefly share with parts switched off);
- `strategies`: the camera part split by strategy (tabled beams, the light walk's segment
  connections by the kind of camera vertex, its closing vertex) and the light-traced part, from
  the same passes: each one's share of the mean and of the variance;
- `channels`: uniform free-flight channel probabilities against those chosen from pilot passes;
- `speed`: time to 2% and 1% noise, the old integrator (grid and channels before the speed work)
  against today's, at the scene's own resolution;
- `lanes`: lane use and seconds per pass, Mitsuba's loop against path regeneration;
- `guiding`: guided camera walks (the config's `guiding`) against classical ones: speed-up to
  equal noise, the top-1% tail share, vertices per sample, z per quadrant and channel;
- `levers`: every speed lever against the estimator without them (skipped ray casts, guiding),
  at the production choices: time to 2% and 1%, tail share, vertices and skipped casts, z.

Every row is measured in one process, alternating the configurations, after a warm-up render
that builds the tables and compiles the kernel."""
from __future__ import annotations

import time

import numpy as np

from harness.core import settings
from harness.reference import mitsuba, refracted_nee
from harness.pipeline.bench import guiding as bench_guiding
from harness.pipeline.bench import levers as bench_levers
from harness.pipeline.bench.measure import _common_mask, _pass_stats, _pilot_choice, _setup, _timed, _with_config, _z

BRUTE_FORCE_MAX_ENTRIES = 1000   # beyond this the one-cell loop takes minutes per render (the sphere's 10,238: 144 s)


def grids(scene_path, material: str, spp: int = 64, resolution: int = 32, finer: int = 132, rounds: int = 5,
          log=print) -> list[dict]:
    sc, mi, d = _setup(scene_path, material, resolution)
    configs = {"default": "", "one cell (brute force)": "1,1,1", f"{finer}^3": f"{finer},{finer},{finer}"}
    scenes, imgs, rows = {}, {}, []
    for label, grid in configs.items():
        scenes[label] = mitsuba._instantiate(dict(d, integrator=dict(d["integrator"], grid=grid)) if grid else d)
        refracted_nee.render_image(scenes[label], 1, 1)
    if len(scenes["default"].integrator().tables.v0) > BRUTE_FORCE_MAX_ENTRIES:   # minutes per render
        log(f"{sc.name}/{material}: one cell (brute force) left out: more than {BRUTE_FORCE_MAX_ENTRIES} entries")
        del configs["one cell (brute force)"], scenes["one cell (brute force)"]
    times = {k: [] for k in configs}
    for r in range(rounds):
        for label in configs:
            imgs[label], t = _timed(mi, scenes[label], spp, 5)
            times[label].append(t)
    for label in configs:
        tab = scenes[label].integrator().tables
        per_cell = np.diff(tab.cell_start.astype(np.int64))
        rows.append({"scene": sc.name, "material": material, "grid": label, "dims": tab.grid_dims.tolist(),
                     "entries": int(len(tab.v0)), "candidates_per_cell": float(per_cell[per_cell > 0].mean()),
                     "seconds": float(np.median(times[label])), "spp": spp, "resolution": resolution,
                     "same_image_as_default": bool(np.array_equal(imgs[label], imgs["default"]))})
        log(f"{sc.name}/{material} grid {label:24s} dims {rows[-1]['dims']}: {rows[-1]['candidates_per_cell']:.1f} "
            f"candidates per cell, {rows[-1]['seconds']:.2f} s, same image: {rows[-1]['same_image_as_default']}")
    return rows


def parts(scene_path, material: str, spp: int = 32, resolution: int = 32, rounds: int = 5, log=print) -> list[dict]:
    sc, mi, d = _setup(scene_path, material, resolution)
    configs = {"full": {}, "no light walk": {"light_walk": False}, "no tabled beams": {"tabled": "none"},
               "neither": {"light_walk": False, "tabled": "none"}}
    scenes = {k: _with_config(d, **p) for k, p in configs.items()}
    times = {k: [] for k in configs}
    for s in scenes.values():
        refracted_nee.render_image(s, 1, 1)
    for r in range(rounds):
        for k, s in scenes.items():
            times[k].append(_timed(mi, s, spp, 5 + r)[1])
    rows = [{"scene": sc.name, "material": material, "configuration": k, "seconds": float(np.median(t)),
             "fraction_of_full": float(np.median(t) / np.median(times["full"]))} for k, t in times.items()]
    for row in rows:
        log(f"{sc.name}/{material} {row['configuration']:16s} {row['seconds']:.2f} s ({row['fraction_of_full']:.2f} of full)")
    return rows


def variance(scene_path, material: str, spp: int = 16, resolution: int = 32, passes: int = 8,
             log=print) -> list[dict]:
    """Which strategy carries the noise: the full estimator (camera walk, light walk, light
    tracing: `refracted_nee.render_image`) against it with parts switched off (each such row is
    missing paths), from independent passes: seconds, mean, noise per pass, the share of the
    variance in the top 1% of pixels and the brightest sample over the mean (fireflies)."""
    sc, mi, d = _setup(scene_path, material, resolution)
    configs = {"full": {}, "no light tracing": {"light_trace": False}, "no light walk": {"light_walk": False},
               "direct beams only": {"tabled": "direct", "light_walk": False, "light_trace": False}}
    rows = []
    for k, p in configs.items():
        scene = _with_config(d, **p)
        refracted_nee.render_image(scene, 1, 1)
        imgs, ts = [], []
        for i in range(passes):
            t0 = time.perf_counter()
            imgs.append(refracted_nee.render_image(scene, spp, 50 + i).astype(np.float64))
            ts.append(time.perf_counter() - t0)
        stack = np.stack(imgs)
        m = stack.mean(0)
        mask = m.max(-1) > 0
        var_px = np.sort(stack.var(0, ddof=1)[mask].sum(-1))[::-1]
        row = dict(scene=sc.name, material=material, configuration=k, **_pass_stats(imgs, ts),
                   top_1pct_variance_share=float(var_px[:max(1, len(var_px) // 100)].sum() / max(var_px.sum(), 1e-300)),
                   brightest_over_mean=float(stack[:, mask].max() / m[mask].mean()))
        rows.append(row)
        log(f"{sc.name}/{material} {k:18s} {row['seconds_per_pass']:.2f} s, mean {np.round(row['mean_rgb'], 5).tolist()}, "
            f"noise/pass {row['noise_per_pass']:.3f}, top 1% of pixels hold {row['top_1pct_variance_share']:.0%} of the "
            f"variance, brightest/mean {row['brightest_over_mean']:.0f}")
    return rows


def strategies(scene_path, material: str, spp: int = 32, resolution: int = 32, passes: int = 12,
               log=print) -> list[dict]:
    """Which strategy of the estimator carries the mean and the noise, from one set of passes: the
    camera part rendered once per strategy with the others' terms left out (the config's `tally`;
    the paths and their random numbers do not change, so at one seed the strategies add up to the
    camera part exactly) and the light-traced part, at the pilot's channel probabilities and light
    fraction. Per strategy: its share of the mean, its share of the variance including its
    covariance with the rest (the shares add up to 1), and the share of its own variance in its
    10 noisiest pixels (near 1: fireflies)."""
    from harness.reference.refracted_nee import TALLIES

    sc, mi, d = _setup(scene_path, material, resolution)
    scenes = {k: _with_config(d, tally=[k]) for k in TALLIES}
    q, lf = _pilot_choice(sc, _with_config(d), spp, 4)
    for scene in scenes.values():
        refracted_nee.render_parts(scene, 1, 1, q, lf)
    parts = {k: [] for k in (*TALLIES, "light tracing")}
    seconds = []
    for i in range(passes):
        t0 = time.perf_counter()
        for k, scene in scenes.items():
            p = refracted_nee.render_parts(scene, spp, 900 + i, q, lf)
            parts[k].append(p["camera"])
            if k == TALLIES[0]:
                parts["light tracing"].append(p["light"])
        seconds.append(time.perf_counter() - t0)
    stacks = {k: np.stack(v) for k, v in parts.items()}
    total = sum(stacks.values())
    mask = total.mean(0).max(-1) > 0
    tot = total[:, mask]
    dev_tot = tot - tot.mean(0)
    var_tot = float(dev_tot.var(0, ddof=1).sum()) if passes > 1 else float("nan")
    rows = []
    for k, st in stacks.items():
        a = st[:, mask]
        dev = a - a.mean(0)
        own = dev.var(0, ddof=1).sum(-1) if passes > 1 else np.zeros(len(a[0]))
        cov = float((dev * dev_tot).sum() / max(passes - 1, 1))
        row = dict(scene=sc.name, material=material, strategy=k, passes=passes, spp_per_pass=spp,
                   channel_pdf=list(q), light_fraction=lf,
                   mean_share_rgb=(a.mean(0).sum(0) / np.maximum(tot.mean(0).sum(0), 1e-300)).tolist(),
                   variance_share=cov / var_tot if var_tot > 0 else float("nan"),
                   top10_pixels_own_variance_share=float(np.sort(own)[::-1][:10].sum() / max(own.sum(), 1e-300)))
        rows.append(row)
        log(f"{sc.name}/{material} {k:15s} mean share {np.round(row['mean_share_rgb'], 4).tolist()}, variance share "
            f"{row['variance_share']:.3f}, its 10 noisiest pixels hold {row['top10_pixels_own_variance_share']:.0%} of its own")
    log(f"{sc.name}/{material} {passes} passes of {spp} spp, {np.median(seconds):.1f} s per pass for all strategies")
    return rows


def samplers(scene_path, material: str, spp: int = 16, resolution: int = 32, passes: int = 40,
             names=("independent", "stratified", "multijitter", "ldsampler"), log=print) -> list[dict]:
    sc, mi, d = _setup(scene_path, material, resolution)
    from harness.reference.refracted_nee import sampler_check  # needs the variant set

    out = {}
    for name in names:
        dd = dict(d, sensor=dict(d["sensor"], sampler={"type": name, "sample_count": spp}))
        scene = mitsuba._instantiate(dd)
        refracted_nee.render_image(scene, spp, 99)
        imgs, ts = [], []
        for s in range(passes):
            img, t = _timed(mi, scene, spp, 5000 + s)
            imgs.append(img[..., :3])
            ts.append(t)
        out[name] = {"scene": sc.name, "material": material, "sampler": name, "_imgs": imgs, "_ts": ts,
                     "loop_draw_correlation": sampler_check.loop_draw_correlation(name, spp)}
    mask = _common_mask(*(r["_imgs"] for r in out.values()))  # one pixel set for every sampler compared
    for r in out.values():
        r.update(_pass_stats(r.pop("_imgs"), r.pop("_ts"), mask))
    ref = out[names[0]]
    for name in names:
        r = out[name]
        r["z_vs_" + names[0]] = _z(r, ref)
        log(f"{sc.name}/{material} sampler {name:12s} mean {np.round(r['mean_rgb'], 5).tolist()} noise/pass "
            f"{r['noise_per_pass']:.3f} ({r['seconds_per_pass']:.2f} s) z vs {names[0]} "
            f"{np.round(r['z_vs_' + names[0]], 1).tolist()}; draws in consecutive loop iterations correlate "
            f"{r['loop_draw_correlation']['corr']:+.3f} +- {r['loop_draw_correlation']['stderr']:.3f}")
    return list(out.values())


def channels(scene_path, material: str, spp: int = 16, resolution: int = 32, passes: int = 30, pilot: int = 4,
             log=print) -> list[dict]:
    """Uniform free-flight channel probabilities against the ones a job chooses from its pilot
    passes (`refracted_nee.channel_pdf_from`), alternating pass by pass: means (z of the
    difference), noise per pass, and noise^2 x seconds (lower is faster to a given noise)."""
    sc, mi, d = _setup(scene_path, material, resolution)
    scene = mitsuba._instantiate(d)
    refracted_nee.render_image(scene, 1, 1)
    configs = {"uniform": refracted_nee.UNIFORM_CHANNELS, "chosen": _pilot_choice(sc, scene, spp, pilot)[0]}
    imgs, ts = {k: [] for k in configs}, {k: [] for k in configs}
    for s in range(passes):
        for k, qk in configs.items():
            t0 = time.perf_counter()
            imgs[k].append(refracted_nee.render_image(scene, spp, 7000 + 2 * s + (k == "chosen"), qk).astype(np.float64))
            ts[k].append(time.perf_counter() - t0)
    mask = _common_mask(*imgs.values())
    out = {k: dict(scene=sc.name, material=material, channel_pdf=list(configs[k]), spp=spp, resolution=resolution,
                   passes=passes, **_pass_stats(imgs[k], ts[k], mask)) for k in configs}
    u, c = out["uniform"], out["chosen"]
    c["z_vs_uniform"] = _z(c, u)
    c["speedup_to_equal_noise"] = u["noise2_seconds"] / c["noise2_seconds"]
    for k, r in out.items():
        log(f"{sc.name}/{material} channels {k:8s} q {np.round(r['channel_pdf'], 3).tolist()} noise/pass "
            f"{r['noise_per_pass']:.4f} ({r['seconds_per_pass']:.2f} s)"
            + (f" z vs uniform {np.round(r['z_vs_uniform'], 2).tolist()}, {r['speedup_to_equal_noise']:.2f}x to equal "
               "noise" if k == "chosen" else ""))
    return list(out.values())


def old_grid_dims(entries: int) -> list[int]:
    """The candidate grid before this integrator's speed work (BUILD_VERSION 2): one cell listing
    every entry up to 48 entries, else 4k cells per axis, k = ceil(2 entries^(1/3) / 4) in [1, 24]."""
    if entries <= 48:
        return [1, 1, 1]
    k = int(np.clip(np.ceil(2.0 * entries ** (1.0 / 3.0) / 4.0), 1, 24))
    return [4 * k] * 3


SPEED_TARGETS = (0.02, 0.01)   # the relative noises `speed` projects the time to


def speed(scene_path, material: str, spp: int = 64, resolution: int | None = None, passes: int = 10,
          pilot: int = 4, new_spp: int | None = None, log=print) -> list[dict]:
    """Time to 2% and 1% noise, old integrator against new, passes interleaved in one process at
    the same resolution: old = the grid of BUILD_VERSION 2, uniform channel probabilities, every
    beam lookup and every link's shadow ray, one light path per camera sample, the light walk's
    segment connection alone (no closing vertex), every free flight ray-cast, every grid pair
    listed, and passes of `spp`;
    new = today's grid, rouletted beam lookups and ray casts of faint terms, no shadow rays for links
    inside a convex object, skipped casts and pruned grid pairs, the channel probabilities and light paths per sample a job chooses from
    its pilot passes, and passes of the size a job chooses for the image (settings.spp_per_pass_for). The time to a
    target is projected from the measured noise and seconds of a pass, t = seconds x (noise /
    target)^2 (a reference's noise falls as 1 / sqrt(passes)); the means' z says the speed-up
    left the answer alone."""
    sc, mi, d = _setup(scene_path, material, resolution)
    new = mitsuba._instantiate(d)
    refracted_nee.render_image(new, 1, 1)
    tab_new = new.integrator().tables
    dims_old = old_grid_dims(len(tab_new.v0))
    old_cfg = refracted_nee.config_with(d["integrator"]["config"], nee_tau=0.0, convex_link_tests=True,
                                        walk_mis=False, light_mis=False, skip_inner_casts=False,
                                        prune_pairs=False)
    old = mitsuba._instantiate(dict(d, integrator=dict(d["integrator"], grid=",".join(map(str, dims_old)),
                                                       config=old_cfg)))
    refracted_nee.render_image(old, 1, 1)
    w, h = sc.camera.resolution
    spp_new = new_spp or settings.spp_per_pass_for(w * h)
    q, r_light = _pilot_choice(sc, new, spp_new, pilot)
    configs = {"old": (old, refracted_nee.UNIFORM_CHANNELS, spp, 1.0), "new": (new, q, spp_new, r_light)}
    imgs, ts = {k: [] for k in configs}, {k: [] for k in configs}
    for i in range(passes):
        for c, (k, (scene, qk, n, rk)) in enumerate(configs.items()):
            t0 = time.perf_counter()
            imgs[k].append(refracted_nee.render_image(scene, n, 7000 + 2 * i + c, qk, rk).astype(np.float64))
            ts[k].append(time.perf_counter() - t0)
    out = {}
    mask = _common_mask(*imgs.values())
    for k, (scene, qk, n, rk) in configs.items():
        tab = scene.integrator().tables
        per_cell = np.diff(tab.cell_start.astype(np.int64))
        r = dict(scene=sc.name, material=material, integrator=k, grid=tab.grid_dims.tolist(),
                 candidates_per_cell=float(per_cell[per_cell > 0].mean()), channel_pdf=list(qk), spp_per_pass=n,
                 light_fraction=rk,
                 resolution=list(sc.camera.resolution), passes=passes, **_pass_stats(imgs[k], ts[k], mask))
        for tgt in SPEED_TARGETS:
            r[f"seconds_to_{tgt:g}"] = r["seconds_per_pass"] * (r["noise_per_pass"] / tgt) ** 2
        out[k] = r
    o = out["old"]
    for k in list(configs)[1:]:
        out[k]["z_vs_old"] = _z(out[k], o)
        out[k]["speedup"] = o["noise2_seconds"] / out[k]["noise2_seconds"]
    for k, r in out.items():
        log(f"{sc.name}/{material} {k}: grid {r['grid']} ({r['candidates_per_cell']:.1f} candidates per cell), q "
            f"{np.round(r['channel_pdf'], 3).tolist()}, light paths per sample {r['light_fraction']:g}: {r['seconds_per_pass']:.2f} s and noise {r['noise_per_pass']:.3f} "
            f"per pass of {r['spp_per_pass']} spp; to 2%: {r['seconds_to_0.02']:.0f} s, to 1%: {r['seconds_to_0.01']:.0f} s"
            + (f"; {r['speedup']:.2f}x, z {np.round(r['z_vs_old'], 2).tolist()}" if k != "old" else ""))
    return list(out.values())


def lanes(scene_path, material: str, spp: int = 64, resolution: int | None = None, rounds: int = 6,
          paths_per_lane=(1, 8, 32, 64), packet: int = 16, log=print) -> list[dict]:
    """Lane use and seconds per pass: Mitsuba's loop (one path per lane) against path
    regeneration (`regenerate: true`, k paths per lane), alternating round by round. Lane use is
    estimated from each lane's loop iterations: mean / mean over packets of `packet` consecutive
    lanes of their maximum (a packet runs until its longest lane ends; 16 is AVX-512's width)."""
    sc, mi, d = _setup(scene_path, material, resolution)
    configs = ["mitsuba loop"] + [f"k={k}" for k in paths_per_lane]
    scenes = {c: _with_config(d, regenerate=c != "mitsuba loop",
                              paths_per_lane=int(c[2:]) if c != "mitsuba loop" else 32) for c in configs}
    for scene in scenes.values():
        refracted_nee.render_image(scene, 1, 1)
    times, use = {c: [] for c in configs}, {}
    for r in range(rounds):
        for c in configs:
            t0 = time.perf_counter()
            if c == "mitsuba loop":
                refracted_nee.render_image(scenes[c], spp, 11 + r)
            else:
                _, steps = scenes[c].integrator().render_regenerating(scenes[c], None, 11 + r, spp)
                pk = steps[: len(steps) // packet * packet].reshape(-1, packet)
                use[c] = float(pk.mean() / pk.max(1).mean())
            times[c].append(time.perf_counter() - t0)
    base = float(np.median(times["mitsuba loop"][1:]))
    rows = []
    for c in configs:
        t = float(np.median(times[c][1:]))
        rows.append({"scene": sc.name, "material": material, "loop": c, "spp": spp,
                     "resolution": list(sc.camera.resolution), "seconds_per_pass": t, "speedup": base / t,
                     "lane_use": use.get(c)})
        log(f"{sc.name}/{material} {c:12s} {t:.2f} s per pass ({base / t:.2f}x)"
            + (f", lane use {use[c]:.2f}" if c in use else ""))
    return rows


def levers(scene_path, material: str, **kw) -> list[dict]:
    """The speed levers against the estimator without them (harness/pipeline/bench/levers.py)."""
    return bench_levers.levers(scene_path, material, **kw)


def guiding(scene_path, material: str, **kw) -> list[dict]:
    """Guided camera walks against classical ones (harness/pipeline/bench/guiding.py)."""
    return bench_guiding.guiding(scene_path, material, **kw)


WHAT = {"grids": grids, "parts": parts, "variance": variance, "strategies": strategies, "samplers": samplers,
        "channels": channels, "speed": speed, "lanes": lanes, "guiding": guiding,
        "levers": levers}
