"""Where the diffusion models hold: the object's thickness in transport mean free paths.

The dipole (and the TSM built on it) assumes a semi-infinite medium in which light has scattered
many times before it leaves: a point source one transport mean free path below the surface, a
flux that has become diffuse. An object only a few transport mean free paths thick breaks that:
light crosses it ballistically or after a few scatterings, the exact transport (the path tracer)
leaves most of it unscattered, and the diffusion models' answer is no longer the object's (an
audit's 10 x 0.001 x 10 mm box: path tracer 1600x below the TSM and the dipole, without a
warning). So every comparison says how thick its object is, optically.

Thickness is the mean chord length 4 V / A (Cauchy: the mean length of a random line through a
convex body; 2 t for a wide slab of thickness t, 2/3 of the diameter for a sphere), in transport
mean free paths 1 / (sigma_s' + sigma_a) of the most
translucent channel. Bands: at least `VALID_MFP` is inside the models' validity; `MARGINAL_MFP`
to it is marginal; below, outside.
"""
from __future__ import annotations

import numpy as np

VALID_MFP = 8.0
MARGINAL_MFP = 2.0


def diffusion_validity(scene, geom) -> dict:
    """{mean_chord_mm, transport_mfp_mm (RGB), optical_thickness (min over RGB), diffusion:
    "valid" | "marginal" | "outside", note} for the scene's object and medium."""
    mesh = geom.mesh
    area = float(mesh.area)
    volume = abs(float(mesh.volume)) if mesh.is_watertight else float("nan")
    chord = 4.0 * volume / area if area > 0 and np.isfinite(volume) else float("nan")
    m = scene.medium
    sigma_t = np.asarray(m.sigma_s_prime_per_mm, float) + np.asarray(m.sigma_a_per_mm, float)
    mfp = np.where(sigma_t > 0, 1.0 / np.maximum(sigma_t, 1e-300), np.inf)
    tau = float(np.min(chord / mfp)) if np.isfinite(chord) else float("nan")
    if not np.isfinite(tau):
        band, note = "unknown", "the object's volume is undefined (not a closed mesh)"
    elif tau >= VALID_MFP:
        band, note = "valid", None
    elif tau >= MARGINAL_MFP:
        band, note = "marginal", (f"the object is {tau:.2g} transport mean free paths thick (mean chord "
                                  f"{chord:.3g} mm): diffusion (dipole, TSM) is marginal below {VALID_MFP:g}")
    else:
        band, note = "outside", (f"the object is only {tau:.2g} transport mean free paths thick (mean chord "
                                 f"{chord:.3g} mm): optically thin, outside the diffusion models' validity "
                                 f"(dipole, TSM need >= {VALID_MFP:g}); their error here is the model's, not a bug")
    return {"mean_chord_mm": chord, "transport_mfp_mm": [float(x) for x in mfp], "optical_thickness": tau,
            "diffusion": band, "note": note}
