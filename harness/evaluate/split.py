"""The error split of one method's image: its approximation part (against the exact
straight-path integral of its own model: its profile, plus single scattering where it adds it),
the profile part (that integral against the exact half-space profile's) and the geometry part
(the exact profile's integral against the path tracer), as parts of one signed relative error
that add up to it, each with its standard error; the geometry part also per light-path class.
Also the profile ladder's rows and the signed error's standard error.

The functions take the case's `Against` (harness.pipeline.compare): the scene, its coverage, the
references and the ladder of integrals."""
from __future__ import annotations

import math

import numpy as np

from harness.evaluate import concavity, metrics, requirements
from harness.physics import profiles


HIGH_ERROR_FLIP = 0.2   # a pixel with FLIP above this counts as high error for flag precision/recall


def method_profile(meth) -> str:
    """The profile a method's approximation part is measured against: a TSM variant's own
    (`profile` in its LUT); `dipole` for renderers whose profile the harness cannot know."""
    return meth.profile


def method_model(meth) -> str:
    """The name of the model a method implements: its profile, `+single` where it also adds the
    single-scattering term (a TSM variant with `single_scattering`, such as `paper_single`).
    Its approximation part is measured against that model's exact straight-path integral, so
    the term it adds is not counted as its implementation's error."""
    adds_single = meth.adds_single_scattering
    return method_profile(meth) + ("+single" if adds_single else "")


def own_model(a: "Against", meth):
    """(model name, the straight-path integral of the method's model): the ladder's integral of
    its profile, plus the single-scattering term integrated exactly where the method adds it
    (dipole.with_single_scattering, deterministic; computed once per case)."""
    name, prof = method_model(meth), method_profile(meth)
    base = a.ladder.get(prof, a.dip)
    if not name.endswith("+single"):
        return name, base
    if name not in a.own_models:
        from harness.reference import straight_path as straight_path_ref

        a.own_models[name] = straight_path_ref.with_single_scattering(a.scene, base)
    return name, a.own_models[name]


def ladder_profiles(requested=None) -> list[str]:
    """The profiles a comparison integrates: those asked for, always with `dipole` (the TSM's)
    and `exact` (the three-way split needs it), in the ladder's order."""
    want = set(requested or profiles.NAMES) | {"dipole", "exact"}
    return [p for p in profiles.NAMES if p in want]


def _signed_parts(image_a, image_b, var_a, var_b, ref_sum, mask):
    """(sum a - sum b) / ref_sum per channel over mask, and its standard error from the images'
    variances (independent renders)."""
    a = np.asarray(image_a, float)[..., :3][mask].sum(0)
    b = np.asarray(image_b, float)[..., :3][mask].sum(0)
    va = np.asarray(var_a, float)[..., :3][mask].sum(0) if var_a is not None else 0.0
    vb = np.asarray(var_b, float)[..., :3][mask].sum(0) if var_b is not None else 0.0
    ok = ref_sum > 0
    rs = np.where(ok, ref_sum, 1.0)
    return np.where(ok, (a - b) / rs, 0.0), np.where(ok, np.sqrt(va + vb) / rs, 0.0)


def ladder_table(a: "Against") -> list[dict]:
    """Every integrated profile against the path tracer: FLIP (with the path tracer's floor
    beside it in the record) and the signed relative error per channel with its noise."""
    rows = []
    for p, ref in a.ladder.items():
        c = metrics.compare(ref.mean, a.mit.mean, names=(f"integral:{p}", "mitsuba"), coverage=a.coverage)
        ref_sum = np.asarray(a.mit.mean, float)[..., :3][c.mask].sum(0)
        signed, noise = _signed_parts(ref.mean, a.mit.mean, ref.variance, a.mit.variance, ref_sum, c.mask)
        rows.append({"profile": p, "flip": c.flip, "signed": signed.tolist(), "signed_noise": noise.tolist(),
                     "integrator_noise": ref.sidecar.get("relative_noise"),
                     "outside_validity": ref.sidecar.get("profile_outside_validity") or []})
    return rows


def signed_stderr(image, ref, mask) -> list | None:
    """One standard error of the signed relative error per channel, (sum T - sum R) / sum R over
    the object pixels, from the reference's variance (the method's image is deterministic):
    sum T / (sum R)^2 x sqrt(sum var R)."""
    if not mask.any() or ref.variance is None:
        return None
    t = np.asarray(image, float)[..., :3][mask].sum(axis=0)
    r = np.asarray(ref.mean, float)[..., :3][mask].sum(axis=0)
    v = np.asarray(ref.variance, float)[..., :3][mask].sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        se = np.where(r > 0, t / np.where(r > 0, r * r, 1.0) * np.sqrt(np.maximum(v, 0.0)), np.nan)
    return [float(x) for x in se]


def signed_with_stderr(values, errors) -> str:
    """`-0.331±0.002/...`: the signed error per channel with its standard error."""
    if not isinstance(values, list):
        return "–"
    errs = errors if isinstance(errors, list) and len(errors) == len(values) else [None] * len(values)
    return "/".join(f"{v:+.3f}" + (f"±{e:.4f}" if isinstance(e, float) and math.isfinite(e) else "")
                    for v, e in zip(values, errs))


def approx_fields(approx, a: "Against", own_ref) -> dict:
    """The approximation part as gateable metrics (metric_registry.PART_METRICS): the method's
    FLIP and largest |signed| error against the exact integral of its own model, with that
    integral's own floors (the same metrics between its two halves)."""
    floor = (a.dip_floor if own_ref is a.dip else
             metrics.noise_floor(*own_ref.halves, coverage=a.coverage, what="the method's own integral"))
    return {"approx_flip": approx.flip, "noise_floor_approx_flip": floor["flip"],
            "approx_signed": approx.signed, "noise_floor_approx_signed": floor["signed"]}


def _part_gates(parts: dict, noise: dict) -> dict:
    """profile_signed and geometry_signed (the largest |part| over R, G, B) with floors of two
    standard errors of the part (the largest over the channels)."""
    out = {}
    for name in ("profile", "geometry"):
        out[f"{name}_signed"] = float(np.abs(parts[name]).max())
        out[f"noise_floor_{name}_signed"] = float(2.0 * np.max(noise[name]))
    return out


def split_fields(image, a: "Against", meth, mask) -> dict:
    """The error split as parts of one additive quantity. Per channel, the signed relative
    error (sum over object pixels of method - path tracer, over the path tracer's sum) is
    exactly the sum of three parts over the same sum:
      approximation = method - integral(P)      (P: the method's model: its profile, `dipole` for
                                                 the TSM, plus single scattering where it adds it)
      profile       = integral(P) - integral(exact)   (the model's choice of profile and terms)
      geometry      = integral(exact) - path tracer   (shape, incidence, internal reflection)
    each with its standard error from the images' variances. `model` = profile + geometry (the
    dipole against the path tracer, as before). `dominant` names the part with the larger mean
    magnitude over R, G, B; the FLIP of each part stays beside it as the perceptual view
    (approx/profile/geometry_error_flip), but FLIPs do not add, so they do not decide it."""
    if a.mit is None or not mask.any() or "exact" not in a.ladder:
        return {"split_signed": None, "dominant": "–", "profile": "dipole", "geometry_by_class": None}
    prof, integral_p = own_model(a, meth)
    exact = a.ladder["exact"]
    r = np.asarray(a.mit.mean, float)[..., :3][mask].sum(axis=0)
    approx, approx_n = _signed_parts(image, integral_p.mean, None, integral_p.variance, r, mask)
    profile_part, profile_n = _signed_parts(integral_p.mean, exact.mean, integral_p.variance, exact.variance, r, mask)
    geometry, geometry_n = _signed_parts(exact.mean, a.mit.mean, exact.variance, a.mit.variance, r, mask)
    parts = {"approximation": approx, "profile": profile_part, "geometry": geometry}
    dom = max(parts, key=lambda k: float(np.abs(parts[k]).mean()))
    pf = metrics.compare(integral_p.mean, exact.mean, names=(f"integral:{prof}", "integral:exact"), coverage=a.coverage)
    gf = metrics.compare(exact.mean, a.mit.mean, names=("integral:exact", "mitsuba"), coverage=a.coverage)
    hi_geo = concavity.predictive_power(a.flags.flag, gf.maps["flip"], gf.mask, HIGH_ERROR_FLIP)
    int_floor = lambda ref: metrics.noise_floor(*ref.halves, coverage=a.coverage, what="the integral")["flip"]  # noqa: E731
    by_class = geometry_by_class(a, geometry, geometry_n, r, mask)
    return {"profile": prof, "geometry_by_class": by_class,
            "split_signed": {"total": (approx + profile_part + geometry).tolist(), "approximation": approx.tolist(),
                             "profile": profile_part.tolist(), "geometry": geometry.tolist(),
                             "model": (profile_part + geometry).tolist(),
                             "noise": {"approximation": approx_n.tolist(), "profile": profile_n.tolist(),
                                       "geometry": geometry_n.tolist()},
                             "definition": "per channel, (sum method - sum path tracer) / sum path tracer over object "
                                           "pixels = approximation (method - integral with its profile) + profile "
                                           "(that integral - integral with exact) + geometry (integral with exact - "
                                           "path tracer); noise: each part's standard error"},
            "dominant": dom,
            **_part_gates(parts, {"profile": profile_n, "geometry": geometry_n}),
            "profile_error_flip": pf.flip, "geometry_error_flip": gf.flip,
            "noise_floor_profile_flip": max(int_floor(integral_p), int_floor(exact)),
            "noise_floor_geometry_flip": max(int_floor(exact), a.floor["flip"]),
            "flag_precision_geometry": hi_geo["precision"], "flag_recall_geometry": hi_geo["recall"]}


def geometry_by_class(a: "Against", geometry, geometry_n, ref_sum, mask) -> dict | None:
    """The geometry part as parts per light-path class (requirements.geometry_by_class), where
    the case's class shares are cached; None otherwise. The exact profile's local image is
    computed once per case."""
    classes = (a.validity.get("path_classes") or {}).get("classes")
    if not classes:
        return None
    if a.exact_local is None:
        from harness.reference import straight_path as straight_path_ref

        a.exact_local = straight_path_ref.local_part(a.scene, "exact")
    local = requirements.local_fraction(a.exact_local, a.mit.mean, mask)
    return requirements.geometry_by_class(geometry, geometry_n, local, classes)
