"""Where the diffusion models hold: the object's thickness in transport mean free paths, its size in
diffusion lengths, and the share of single scattering that diffusion leaves out.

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

Thickness in mean free paths alone misses the failure that matters most on small objects: a
half-space profile assumes the diffused light dies out before it meets another face. Its decay
length is the diffusion length 1 / sigma_tr (sigma_tr = sqrt(3 sigma_a sigma_t')): Marble's is
8.5 mm in red, so a 10 mm Marble sphere is 14.6 mean free paths thick yet under one diffusion
length across, and light reaches its far side (its geometry part, the exact profile's integral
against the path tracer, is about -21%). So the band also needs the mean chord to be at least
`VALID_DIFFUSION_LENGTHS` diffusion lengths in every channel (`MARGINAL_DIFFUSION_LENGTHS` for
marginal). Beside it: the single-scattering share of a half-space of the medium at normal light
and view (Hanrahan-Krueger over adding-doubling, harness.physics.oracle), which a multiple-
scattering-only method (the TSM paper's) leaves out.
"""
from __future__ import annotations

import functools

import numpy as np

from harness.scene.camera import light_basis

VALID_MFP = 8.0
MARGINAL_MFP = 2.0
VALID_DIFFUSION_LENGTHS = 4.0
MARGINAL_DIFFUSION_LENGTHS = 1.0
SINGLE_SCATTERING_NOTE = 0.25   # a channel whose single-scattering share exceeds this is named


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
    s_tr = np.sqrt(3.0 * np.asarray(m.sigma_a_per_mm, float) * sigma_t)
    l_d = np.where(s_tr > 0, 1.0 / np.maximum(s_tr, 1e-300), np.inf)
    dl = float(np.min(chord / l_d)) if np.isfinite(chord) else float("nan")
    band, note = _band(tau, dl, chord, l_d)
    notes = [note] if note else []
    ss = single_scattering_share(scene)
    if max(ss) > SINGLE_SCATTERING_NOTE:
        notes.append("single scattering carries " + "/".join(f"{100 * x:.0f}" for x in ss) + "% (R/G/B) of a "
                     "half-space's radiance at normal light and view: a multiple-scattering-only method misses it")
    notes += _grazing(scene, mesh) + _thin_features(scene, mesh)
    return {"mean_chord_mm": chord, "transport_mfp_mm": [float(x) for x in mfp], "optical_thickness": tau,
            "diffusion_length_mm": [float(x) for x in l_d], "diffusion_lengths": dl,
            "single_scattering_share": ss, "diffusion": band, "note": note, "notes": notes}


def _band(tau: float, dl: float, chord: float, l_d) -> tuple:
    """(band, note) from the thickness in mean free paths and the size in diffusion lengths."""
    if not (np.isfinite(tau) and np.isfinite(dl) or np.isinf(dl)):
        return "unknown", "the object's volume is undefined (not a closed mesh)"
    if tau < MARGINAL_MFP:
        return "outside", (f"the object is only {tau:.2g} transport mean free paths thick (mean chord {chord:.3g} mm): "
                           "optically thin, outside the diffusion models' validity (dipole, TSM need >= "
                           f"{VALID_MFP:g}); their error here is the model's, not a bug")
    size = (f"the object is {dl:.2g} diffusion lengths across (mean chord {chord:.3g} mm; 1/sigma_tr "
            + "/".join(f"{x:.3g}" for x in l_d) + " mm R/G/B): light diffuses to its far side, which a half-space "
            "profile does not model")
    if dl < MARGINAL_DIFFUSION_LENGTHS:
        return "outside", size + f" (half-space profiles need >= {VALID_DIFFUSION_LENGTHS:g})"
    if tau < VALID_MFP:
        return "marginal", (f"the object is {tau:.2g} transport mean free paths thick (mean chord {chord:.3g} mm): "
                            f"diffusion (dipole, TSM) is marginal below {VALID_MFP:g}")
    if dl < VALID_DIFFUSION_LENGTHS:
        return "marginal", size + f" (marginal below {VALID_DIFFUSION_LENGTHS:g})"
    return "valid", None


def single_scattering_share(scene) -> list:
    """Per channel, single scattering's share of the radiance of a half-space of the scene's
    medium at its boundary's eta, lit and seen along the normal: Hanrahan-Krueger's closed form
    over adding-doubling's total (harness.physics.oracle)."""
    m = scene.medium
    ss, sa = np.asarray(m.sigma_s_prime_per_mm, float), np.asarray(m.sigma_a_per_mm, float)
    albedo = np.where(ss + sa > 0, ss / np.maximum(ss + sa, 1e-300), 0.0)
    return [_share(round(float(a), 6), round(float(scene.eta_effective), 6)) for a in albedo]


@functools.lru_cache(maxsize=256)
def _share(albedo: float, eta: float) -> float:
    from harness.physics import oracle

    if albedo <= 0:
        return 0.0
    total = oracle.radiance_normal_view(albedo, eta, 0.0)
    return float(oracle.single_scattering(albedo, eta, 0.0, 0.0) / total) if total > 0 else 0.0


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
