"""Measurements behind BENCHMARKS.md's fidelity tables (`tsmh bench --fidelity WHAT`):

- `oracle`: the refracted-NEE path tracer on half-space slabs against adding-doubling;
- `slab`: the TSM (`paper`, `exhaustive`) on half-space slabs against the closed form;
- `scenes`: the TSM against the dipole reference on the default scenes (ratio, FLIP, frame ms);
- `frames`: the `paper` variant's frame and pass times on the default scenes.
Each returns rows (dicts) and logs one line per row."""
from __future__ import annotations

import time

import numpy as np

from harness.evaluate import metrics
from harness.physics import oracle as ad
from harness.reference import mitsuba
from harness.reference.store import DEFAULT as store
from harness.scene import spec
from harness.scene.meshes import PROJECT_ROOT
from harness.scene.slabs import centre_B_rgb, half_space_slab, oracle_slab as slab_scene

SCENES = ["sphere_matched", "u_block_matched", "sphere", "u_block"]
MATERIALS = ["Marble", "Skin1", "Ketchup"]


def oracle(log=print) -> list[dict]:
    rows = []
    for eta in (1.3, 1.5):
        for albedo in (0.9, 0.99, 0.999):
            for theta in (0.0, 40.0, 75.0):
                sc, tau = slab_scene(albedo, eta, theta)
                spp = 1024 if albedo < 0.999 else 512
                t0 = time.perf_counter()
                r = mitsuba.render(sc, mitsuba.Budget(spp=spp, spp_per_pass=spp // 4), cache="off", progress=False)
                v = r.mean[..., 0]
                m, s = float(v.mean()), float(np.sqrt(r.variance[..., 0].mean() / v.size))
                want = ad.radiance_normal_view(albedo, eta, theta, tau)
                rows.append({"eta": eta, "albedo": albedo, "theta": theta, "mc": m, "sigma": s, "oracle": want,
                             "seconds": time.perf_counter() - t0})
                log(f"| {eta} | {albedo} | {theta:.0f} | {m:.5f} +- {s:.5f} | {want:.5f} | {100 * (m / want - 1):+.2f}% "
                    f"| {(m - want) / s:+.1f} | {rows[-1]['seconds']:.0f} |")
    return rows


def slab(materials=("Marble", "Skin1", "Ketchup", "Wholemilk", "Apple"), angles=(0, 30, 60, 75),
         variants=("paper", "exhaustive"), log=print) -> list[dict]:
    import tsm_gl.renderer as tsm

    rows = []
    for mat in materials:
        for deg in angles:
            sc, expected, ratio = half_space_slab(mat, deg)
            for v in variants:
                b = centre_B_rgb(tsm.render(sc, v, frames=1, warmup=0).image)
                r = (b / expected).tolist()
                rows.append({"material": mat, "deg": deg, "variant": v, "ratio": r, "texel_over_mfp": ratio})
                log(f"{mat:10s} {deg:4.0f} {v:12s} ratio RGB {np.round(r, 4)}")
    return rows


def scenes(variants=("paper", "exhaustive"), log=print) -> list[dict]:
    import tsm_gl.renderer as tsm

    rows = []
    for name in SCENES:
        base = spec.load(PROJECT_ROOT / "scenes" / f"{name}.toml")
        for mat in MATERIALS:
            sc = base.with_material(mat)
            dip = store.dipole(sc, 8000, progress=False)
            for v in variants:
                r = tsm.render(sc, v, frames=5, warmup=1)
                m = (r.image.max(-1) > 0) & (dip.mean.max(-1) > 0)
                ratio = (r.image[m].mean(0) / dip.mean[m].mean(0)).tolist()
                c = metrics.compare(r.image, dip.mean, names=("tsm", "dipole"))
                rows.append({"scene": name, "material": mat, "variant": v, "ratio": ratio, "flip": c.flip,
                             "frame_ms": float(r.sidecar["frame_ms"])})
                log(f"{name} {mat} {v} ratio {np.round(ratio, 3)} flip {c.flip:.4f} ms {rows[-1]['frame_ms']:.1f}")
    return rows


def frames(log=print) -> list[dict]:
    import tsm_gl.renderer as tsm

    rows = []
    for name in SCENES:
        for mat in MATERIALS:
            sc = spec.load(PROJECT_ROOT / "scenes" / f"{name}.toml").with_material(mat)
            r = tsm.render(sc, "paper", frames=15, warmup=2)
            rows.append({"scene": name, "material": mat, "frame_ms": r.sidecar["frame_ms"], "pass_ms": r.sidecar["pass_ms"]})
            log(f"{name} {mat} {r.sidecar['frame_ms']:.1f} ms " + ", ".join(f"{k} {v:.1f}" for k, v in r.sidecar["pass_ms"].items()))
    return rows


WHAT = {"oracle": oracle, "slab": slab, "scenes": scenes, "frames": frames}
