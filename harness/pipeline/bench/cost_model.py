"""The counted-work cost model's calibration (`tsmh bench --cost-model --on SCENE ...`).

A reference's job chooses its light paths per camera sample from the pilot passes' variances
and their *counted* work (`refracted_nee.work`), never their seconds, so that every machine
makes the same choice. This measures how well the counts predict the seconds on this machine:
for each scene x material it renders `passes` passes, records each part's seconds and counts,
fits the coefficients of each part by non-negative least squares (seconds = sum of
coefficient x count, scipy.optimize.nnls) and reports, per case, the modelled against the
measured cost of each part and the light fraction each would choose. The committed
coefficients (work.COST_PER_UNIT_S) are such a fit; a refit that moves the choices is a reason
to change them (and work.COST_MODEL's name with them).
"""
from __future__ import annotations

import numpy as np

from harness.reference import mitsuba, refracted_nee
from harness.reference.refracted_nee import work
from harness.scene import spec as spec_mod

CASE_RESOLUTION = 48


def _case_rows(scene_path, material: str, spp: int, passes: int) -> list[dict]:
    """One row per pass after a warm-up: each part's seconds and the pass's counts."""
    sc = spec_mod.load(scene_path).with_material(material).with_resolution(CASE_RESOLUTION)
    st = mitsuba.choose_settings(sc)
    if st.integrator != refracted_nee.NAME:
        return []
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    scene = mitsuba._instantiate(mitsuba.scene_dict(sc, st))
    refracted_nee.render_parts(scene, spp, 1)   # tables and kernels
    rows = []
    for i in range(passes):
        p = refracted_nee.render_parts(scene, spp, 100 + i)
        rows.append({"scene": str(scene_path), "material": material, "seconds_camera": p["seconds_camera"],
                     "seconds_light": p["seconds_light"], "work": p["work"], "camera": p["camera"], "light": p["light"]})
    return rows


def _fit(rows: list[dict], units: tuple, seconds_key: str) -> dict:
    from scipy.optimize import nnls

    A = np.array([[float(r["work"].get(u, 0)) for u in units] for r in rows])
    b = np.array([r[seconds_key] for r in rows])
    scale = np.maximum(A.max(0), 1.0)
    x, _ = nnls(A / scale, b)
    return dict(zip(units, (float(v) for v in x / scale)))


def run(scene_paths, materials, spp: int = 32, passes: int = 4, log=print) -> list[dict]:
    """Fit the cost model on scene_paths x materials; one row per case (modelled and measured
    seconds per part, the light fractions they choose) and one with the fitted coefficients."""
    rows = []
    for path in scene_paths:
        for m in materials:
            log(f"cost model: {path} x {m} ({passes} passes of {spp} spp at {CASE_RESOLUTION}^2)")
            rows += _case_rows(path, m, spp, passes)
    if not rows:
        return []
    fitted = {**_fit(rows, work.CAMERA_UNITS, "seconds_camera"), **_fit(rows, work.LIGHT_UNITS, "seconds_light")}
    out = []
    for key in dict.fromkeys((r["scene"], r["material"]) for r in rows):
        case = [r for r in rows if (r["scene"], r["material"]) == key]
        cam, light = np.stack([r["camera"] for r in case]), np.stack([r["light"] for r in case])
        r_model, inputs = refracted_nee.light_fraction_of(cam, light, [r["work"] for r in case])
        sec_c, sec_l = (float(np.median([r[k] for r in case])) for k in ("seconds_camera", "seconds_light"))
        r_clock = refracted_nee.light_fraction_from(inputs.get("var_camera", 0), inputs.get("var_light", 0), sec_c, sec_l)
        row = {"scene": key[0], "material": key[1], "seconds_camera": sec_c, "seconds_light": sec_l,
               "model_camera_s": inputs.get("cost_camera_s"), "model_light_s": inputs.get("cost_light_s"),
               "light_fraction_model": r_model, "light_fraction_clock": r_clock}
        log(f"  {key[0]} x {key[1]}: camera {sec_c:.3f} s (model {row['model_camera_s']:.3f}), light {sec_l:.4f} s "
            f"(model {row['model_light_s']:.4f}); light fraction {r_model:g} from counts, {r_clock:g} from seconds")
        out.append(row)
    log("fitted seconds per unit on this machine: " + ", ".join(f"{k} {v:.3g}" for k, v in fitted.items()))
    log("committed (work.COST_PER_UNIT_S, " + work.COST_MODEL + "): " +
        ", ".join(f"{k} {v:.3g}" for k, v in work.COST_PER_UNIT_S.items()))
    out.append({"fitted_seconds_per_unit": fitted, "committed": dict(work.COST_PER_UNIT_S), "cost_model": work.COST_MODEL})
    return out
