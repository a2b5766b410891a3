"""Measurements behind the reference-selection rules (`tsmh bench --references`).

For one scene and material, renders the same budget with each candidate boundary/integrator
configuration and reports mean radiance over object pixels (the bias between configurations),
relative noise, seconds, and seconds extrapolated to 5% and 1% noise (noise ~ 1/sqrt(time)).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from harness.reference import mitsuba
from harness.reference.store import seconds_to_noise
from harness.scene import spec as spec_mod

CONFIGS = [
    ("index_matched", None, "volpathmis", True),
    ("index_matched", None, "volpath", True),
    ("rough_dielectric", 0.1, "volpathmis", False),
    ("rough_dielectric", 0.3, "volpathmis", False),
    ("rough_dielectric", 0.3, "volpathmis", True),
    ("rough_dielectric", 0.5, "volpathmis", False),
]


def run(scene_path: str, material: str, spp: int = 256, resolution: int = 48, log=print) -> list[dict]:
    base = spec_mod.load(scene_path).with_material(material)
    cam = base.camera.model_copy(update={"resolution": (resolution, resolution)})
    rows = []
    for kind, rough, integ, nee in CONFIGS:
        b = spec_mod.BoundarySpec(kind=kind, roughness=rough)
        sc = base.model_copy(update={"boundary": b, "camera": cam})
        st = replace(mitsuba.choose_settings(sc), integrator=integ, sample_emitters=nee)
        r = mitsuba.render(sc, mitsuba.Budget(spp=spp, spp_per_pass=max(spp // 8, 1)), cache="off",
                           progress=False, settings=st)
        m = r.mean.max(-1) > 0
        n, t = r.sidecar["relative_noise"], r.sidecar["seconds"]
        row = {"boundary": kind, "roughness": rough, "integrator": integ, "sample_emitters": nee,
               "eta": sc.eta_effective, "mean_radiance": r.mean[m].mean(axis=0).tolist(), "spp": r.sidecar["spp"],
               "relative_noise": n, "seconds": t, "s_to_5pct": seconds_to_noise(r, 0.05),
               "s_to_1pct": seconds_to_noise(r, 0.01)}
        rows.append(row)
        log(f"{kind:17s} alpha={rough!s:4s} {integ:10s} nee={nee!s:5s} mean={np.round(row['mean_radiance'], 4)} "
            f"noise={n:.2%} {t:.1f}s -> 5%: {row['s_to_5pct']:.3g}s, 1%: {row['s_to_1pct']:.3g}s")
    return rows
