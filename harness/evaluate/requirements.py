"""What a scene requires a method to model (`tsmh requires`): the path-traced reference split into
light-path classes (refracted_nee.PATH_CLASSES), each class's share of the object's radiance per
channel with its standard error, and whether a method that leaves the class out would miss more
than a tolerance; and what the cheaper models cost in error:

- **the boundary**: the index-matched reference (eta = 1) against the smooth-dielectric one;
- **the geometry**: the straight-path integral with the exact half-space profile against the path
  tracer (what no half-space profile models: finite and concave shapes, internal reflection,
  oblique light), beside the classes that explain it.

Every figure carries its standard error, and a verdict is made only where the noise allows it:
`required` is True when the share exceeds the tolerance by more than Z_DECIDE standard errors,
False when it is below it by as much, and None (undecided) in between.
"""
from __future__ import annotations

import numpy as np

Z_DECIDE = 3.0   # standard errors between a share and the tolerance before a verdict is made
# A report reads a case's light-path classes from a small reference of its own at this resolution
# (shares need few pixels; `tsmh references build --paths` renders them), never rendering one.
CLASS_RESOLUTION = 32


def class_scene(scene, resolution: int = CLASS_RESOLUTION):
    """The scene at resolution x resolution pixels: the reference that carries its classes."""
    return scene.with_resolution(resolution)


def cached_shares(scene, tolerance: float = 0.05, root=None, geom=None) -> dict | None:
    """The light-path classes of `scene` from a cached or committed class reference (class_scene,
    with its classes), as `shares_document` says; None when there is none (nothing is rendered).
    geom: the scene's geometry when the caller has it (the class scene has the same object: no
    second mesh read)."""
    return shares_document(cached_class_reference(scene, root, geom), tolerance)


def shares_document(ref, tolerance: float = 0.05) -> dict | None:
    """A class reference's shares as {"resolution", "spp", "relative_noise", "tolerance",
    "classes": {name: {share, stderr, required}}} (None for no reference)."""
    if ref is None:
        return None
    shares = class_shares(ref)
    return {"resolution": [int(ref.mean.shape[1]), int(ref.mean.shape[0])], "spp": int(ref.sidecar["spp"]),
            "relative_noise": ref.sidecar.get("relative_noise"), "tolerance": float(tolerance),
            "classes": {n: dict(v, required=verdict(v["share"], v["stderr"], tolerance)) for n, v in shares.items()}}


def class_layers(ref, shape: tuple[int, int]) -> list[dict]:
    """A class reference's images as viewer layers at the case's (H, W) `shape` (nearest pixel:
    the class reference is smaller), one per class, labelled with where they come from; [] for
    no reference."""
    if ref is None:
        return []
    h, w = shape
    ch, cw = ref.mean.shape[:2]
    rows = np.minimum((np.arange(h) + 0.5) * ch / h, ch - 1).astype(int)
    cols = np.minimum((np.arange(w) + 0.5) * cw / w, cw - 1).astype(int)
    return [{"name": f"class {n}", "kind": "radiance", "image": np.asarray(img, np.float32)[rows][:, cols],
             "label": f"light-path class {n} (the {cw} x {ch} class reference, {ref.sidecar['spp']:,} spp, shown at "
                      f"{w} x {h})"} for n, img in zip(ref.paths["names"], ref.paths["mean"])]


def cached_class_reference(scene, root=None, geom=None):
    """The cached or committed class reference of `scene` (a Reference with `paths`), or None
    (the reference store's `class_reference`, which owns its key and its read)."""
    from harness.reference.store import ReferenceStore

    return ReferenceStore(root).class_reference(class_scene(scene), geom)


def verdict(share, stderr, tolerance: float, z: float = Z_DECIDE) -> list:
    """Per channel: True (the share exceeds the tolerance beyond the noise), False (below it beyond
    the noise) or None (the noise cannot decide)."""
    out = []
    for s, e in zip(np.asarray(share, float), np.asarray(stderr, float)):
        out.append(True if s - z * e > tolerance else False if s + z * e < tolerance else None)
    return out


def class_shares(ref) -> dict:
    """{class: {"share": [r, g, b], "stderr": [r, g, b]}} over the object's pixels (pixels the
    reference lit), from a reference with path classes (`mitsuba.render(path_classes=True)`).
    The shares' standard errors take the pixels as independent (a pixel's variance of the mean
    summed over the object), the total's noise neglected beside the class's. The total is the
    classes' sum, which is the image's except where a reference's mean was projected onto 0
    (`accumulate.Reference`), so the shares add up to 1."""
    obj = ref.mean.max(-1) > 0
    total = np.maximum(np.sum([np.asarray(m, np.float64)[obj].sum(0) for m in ref.paths["mean"]], axis=0), 1e-300)
    out = {}
    for name, mean, var in zip(ref.paths["names"], ref.paths["mean"], ref.paths["variance"]):
        out[name] = {"share": (mean[obj].sum(0) / total).tolist(),
                     "stderr": (np.sqrt(np.asarray(var[obj], np.float64).sum(0)) / total).tolist()}
    return out


def signed_error(approx_mean, approx_var, ref) -> dict:
    """The signed relative error of an approximation's sum over the object against the
    reference's, per channel, with its standard error (the two renders are independent)."""
    obj = ref.mean.max(-1) > 0
    s_ref = np.maximum(ref.mean[obj].astype(np.float64).sum(0), 1e-300)
    s_app = np.asarray(approx_mean, np.float64)[obj].sum(0)
    v = np.asarray(approx_var, np.float64)[obj].sum(0) + np.asarray(ref.variance, np.float64)[obj].sum(0)
    ratio = s_app / s_ref
    return {"signed": (ratio - 1.0).tolist(), "stderr": (np.sqrt(v) / s_ref).tolist()}


def assess(scene, budget, tolerance: float = 0.05, models: bool = True, progress: bool = True) -> dict:
    """The `tsmh requires` document for one scene (see the module docstring): renders (or reads
    from the cache) the reference with its path classes within `budget`, and with `models` the
    index-matched reference (smooth-dielectric scenes) and the exact-profile straight-path
    integral."""
    from harness.reference import mitsuba

    ref = mitsuba.render(scene, budget, progress=progress, path_classes=True)
    shares = class_shares(ref)
    doc = {"scene": scene.name, "material": scene.medium.name, "boundary": scene.boundary.kind,
           "tolerance": float(tolerance), "z_decide": Z_DECIDE,
           "reference": {"spp": ref.sidecar["spp"], "relative_noise": ref.sidecar["relative_noise"],
                         "integrator": ref.sidecar["settings"]["integrator"]},
           "classes": {name: dict(s, required=verdict(s["share"], s["stderr"], tolerance))
                       for name, s in shares.items()}}
    if models:
        doc["models"] = _cheaper_models(scene, budget, ref, tolerance, progress)
    return doc


def _cheaper_models(scene, budget, ref, tolerance: float, progress: bool) -> dict:
    """What the index-matched boundary and the exact half-space profile on the straight path cost
    against the reference, each with its verdict at the tolerance."""
    from harness.reference import straight_path, mitsuba

    out = {}
    if scene.boundary.kind == "smooth_dielectric":
        matched = scene.model_copy(update={"boundary": scene.boundary.model_copy(update={"kind": "index_matched"})})
        m = mitsuba.render(matched, budget, progress=progress)
        e = signed_error(m.mean, m.variance, ref)
        out["index_matched"] = dict(e, what="the index-matched reference (eta = 1) against this one: is the boundary needed?",
                                    exceeds=verdict(np.abs(e["signed"]), e["stderr"], tolerance))
    geo = straight_path.render(scene, profile="exact", progress=progress)
    e = signed_error(geo.mean, geo.variance, ref)
    out["geometry"] = dict(e, what="the straight-path integral with the exact half-space profile against the path "
                                   "tracer (finite and concave shape, internal reflection, oblique light)",
                           exceeds=verdict(np.abs(e["signed"]), e["stderr"], tolerance))
    local = local_fraction(straight_path.local_part(scene, "exact"), ref.mean, ref.mean.max(-1) > 0)
    out["geometry"]["by_class"] = geometry_by_class(e["signed"], e["stderr"], local, class_shares(ref))
    return out


def local_fraction(local_image, ref_mean, mask) -> np.ndarray:
    """The exact profile's local (first-collision) image's sum over `mask` as a share of the
    reference's, per channel (0 where the reference has no light)."""
    ref_sum = np.asarray(ref_mean, float)[..., :3][mask].sum(0)
    loc_sum = np.asarray(local_image, float)[..., :3][mask].sum(0)
    return np.where(ref_sum > 0, loc_sum / np.where(ref_sum > 0, ref_sum, 1.0), 0.0)


GEOMETRY_PARTS = {
    "single": "the exact profile's first-collision part (its local term) against the path tracer's single scattering",
    "multiple_and_internal_reflection": "the exact profile's diffuse part (multiple scattering and the half-space's own "
                                        "internal reflection) against the path tracer's multiple and internal_reflection",
    "reentry": "light that leaves into the air and enters again, which a half-space profile has none of",
}


def geometry_by_class(geometry, geometry_stderr, local_fraction, classes: dict) -> dict:
    """The geometry part of the split (per channel, (integral with `exact` - path tracer) / path
    tracer) as parts that add up to it, one per light-path class the half-space model stands in
    for (GEOMETRY_PARTS): with L the exact profile's local (first-collision) image's share of the
    path tracer's sum and s_c the path tracer's class shares (which add up to 1),

        single                            = L - s_single
        multiple_and_internal_reflection  = (1 + geometry - L) - (s_multiple + s_internal_reflection)
        reentry                           = -s_reentry

    Each with its standard error (the class shares' and, for the diffuse part, the geometry
    part's). The shares come from the case's class reference, so the parts are estimates at its
    noise; their sum is the geometry part exactly."""
    g = np.asarray(geometry, float)
    ge = np.asarray(geometry_stderr, float)
    L = np.asarray(local_fraction, float)
    sh = {k: np.asarray(v["share"], float) for k, v in classes.items()}
    se = {k: np.asarray(v["stderr"], float) for k, v in classes.items()}
    zero = np.zeros(3)
    diffuse = ("multiple", "internal_reflection")
    parts = {"single": (L - sh.get("single", zero), se.get("single", zero)),
             "multiple_and_internal_reflection": (
                 1.0 + g - L - sum(sh.get(k, zero) for k in diffuse),
                 np.sqrt(ge ** 2 + sum(se.get(k, zero) ** 2 for k in diffuse))),
             "reentry": (-sh.get("reentry", zero), se.get("reentry", zero))}
    return {k: {"part": v.tolist(), "stderr": e.tolist(), "what": GEOMETRY_PARTS[k]} for k, (v, e) in parts.items()}


def text(doc: dict) -> list[str]:
    """The document as lines for a terminal."""
    def cell(v, e):
        return f"{100 * v:6.1f} +- {100 * e:4.1f}%"

    def mark(r):
        return {True: "required", False: "not required", None: "undecided (noise)"}[r]

    lines = [f"{doc['scene']}/{doc['material']} ({doc['boundary']}; reference {doc['reference']['spp']:,} spp, "
             f"{doc['reference']['relative_noise']:.1%} noise): tolerance {doc['tolerance']:.1%}, verdicts at "
             f"{doc['z_decide']:g} standard errors"]
    lines.append(f"  {'class':<20} {'R':>15} {'G':>15} {'B':>15}   verdict (R/G/B)")
    for name, c in doc["classes"].items():
        lines.append(f"  {name:<20} " + " ".join(f"{cell(v, e):>15}" for v, e in zip(c["share"], c["stderr"]))
                     + "   " + " / ".join(mark(r) for r in c["required"]))
    for name, m in doc.get("models", {}).items():
        lines.append(f"  {name:<20} " + " ".join(f"{cell(v, e):>15}" for v, e in zip(m["signed"], m["stderr"]))
                     + "   " + " / ".join({True: "exceeds", False: "within", None: "undecided"}[r] for r in m["exceeds"])
                     + f"  ({m['what']})")
        for part, c in (m.get("by_class") or {}).items():
            lines.append(f"    {part:<32} " + " ".join(f"{cell(v, e):>15}" for v, e in zip(c["part"], c["stderr"]))
                         + f"  ({c['what']})")
    return lines
