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

from harness.scene.camera import light_basis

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
    notes = [note] if note else []
    notes += _grazing(scene, mesh) + _thin_features(scene, mesh)
    return {"mean_chord_mm": chord, "transport_mfp_mm": [float(x) for x in mfp], "optical_thickness": tau,
            "diffusion": band, "note": note, "notes": notes}


# The lit area beyond this angle of incidence, above this fraction of all the lit area, is named
# the TSM's constant local weights and the dipole's normal-incidence source depth assume light
# near the normal (the paper variant read 4-24% high on the slab at 75 degrees, measured).
GRAZING_DEG = 75.0
GRAZING_FRACTION = 0.5   # a sphere has 26% of its lit area beyond 75 degrees: curvature alone is not grazing light
# The TSM texel of the paper's 512^2 map; a feature thinner than two of them is not resolved.
TSM_TEXELS = 512


def _grazing(scene, mesh) -> list[str]:
    light = -np.asarray(scene.light.direction, float)
    cos = mesh.face_normals @ light
    lit = cos > 0
    if not lit.any():
        return ["no face of the object faces the light"]
    area = mesh.area_faces
    frac = float(area[lit & (cos < np.cos(np.radians(GRAZING_DEG)))].sum() / area[lit].sum())
    if frac > GRAZING_FRACTION:
        return [f"grazing light: {frac:.0%} of the lit area sees the light at more than {GRAZING_DEG:g} degrees "
                "(the TSM's local weights and the dipole's source depth assume light near the normal)"]
    return []


def _thin_features(scene, mesh) -> list[str]:
    x, y, _ = light_basis(scene.light.direction)
    pts = np.asarray(mesh.vertices, float)
    extent = max(float(np.ptp(pts @ x)), float(np.ptp(pts @ y)))
    texel = extent / TSM_TEXELS
    thinnest = float(np.min(mesh.extents))
    if thinnest < 2.0 * texel:
        return [f"a feature thinner than the TSM's texel: the object is {thinnest:.3g} mm thin, the texel of a "
                f"{TSM_TEXELS}^2 map {texel:.3g} mm"]
    return []
