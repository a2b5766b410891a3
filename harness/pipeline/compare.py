"""`tsmh compare`: TSM variants against the references, per scene and material.

For each (scene, material, variant): the TSM render; the dipole reference (exact integral of the
same model); the Mitsuba reference (cached; rendered to `budget` when missing). Metrics:
total = tsm vs mitsuba, approximation error = tsm vs dipole, model error = dipole vs mitsuba,
noise floor = the Mitsuba reference's two halves. Concavity flags split the FLIP map into
flagged and unflagged pixels. Writes EXR/PNG error maps, image strips and Pareto plots.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.core import images, names, outputs
from harness.core.errors import HarnessError, MethodError, SpecError
from harness.evaluate import concavity, metric_registry, metrics, records, requirements
from harness.methods import external, registry as methods_mod
from harness.physics import materials as materials_mod, profiles
from harness.pipeline import method_costs
from harness.present import plots, viewer
from harness.reference.mitsuba import Budget
from harness.reference.store import DEFAULT as DEFAULT_STORE, ReferenceStore, seconds_to_noise
from harness.scene import spec as spec_mod, validity
from harness.scene.case import Case
from harness.scene.meshes import scene_geometry

HIGH_ERROR_FLIP = 0.2   # a pixel with FLIP above this counts as high error for flag precision/recall


@dataclass
class CompareResult:
    records: list = field(default_factory=list)
    artifacts: dict = field(default_factory=dict)   # (scene, material) -> {name: path}
    failures: list = field(default_factory=list)    # {scene, material, variant, error}: a method that failed


def _materials(scene, materials):
    if not materials:
        return [None]
    if materials == ["all"]:
        return list(materials_mod.jensen2001())
    return materials


def plan(scene_paths, variants, materials, out_dir=None, renderers=None, base_dir=None) -> tuple[list, list]:
    """Validate everything a comparison needs before any rendering (minutes to hours later would
    be too late): every scene loads with its mesh, every material and method (TSM variant,
    variant file, external renderer, plugin) exists, the output folder is writable. Returns the
    Cases (harness/scene/case.py: one per scene x material, the mesh read and hashed once) and the
    methods. Raises HarnessError subclasses."""
    meths = methods_mod.resolve_all(variants, renderers, base_dir)
    if out_dir:
        images.check_writable_dir(Path(out_dir))
    pairs = []
    for sp in scene_paths:
        base = spec_mod.load(sp)
        scene_geometry(base)     # the mesh loads and bounds a medium, the camera is outside
        for m in _materials(base, list(materials) if materials else None):
            pairs.append(Case.of(base.with_material(m) if m else base))
    if out_dir:
        outputs.mark_folder(Path(out_dir))   # its files are the harness's from here on
    return pairs, meths


def dry_run(scene_paths, variants, materials, reference: str = "mitsuba", budget=None, renderers=None,
            base_dir=None, store: "ReferenceStore | None" = None, log=print, executor=None,
            probe: bool = False) -> list[dict]:
    """The plan and its cost, without rendering a reference or a method: every scene x material
    with its methods, whether its Mitsuba reference is cached (spp, noise) or to render, and the
    estimated seconds (from its cached entry's own rate, else the stored references' rates, or
    with `probe` a probe of a few small passes on the scene, which is then all that is
    rendered). Checks everything `plan` checks. Returns the rows."""
    store = store or DEFAULT_STORE
    budget = budget or Budget()
    cases, meths = plan(scene_paths, variants, materials, None, renderers, base_dir)
    wanted = [c.scene for c in cases]
    log(f"plan: {len(wanted)} scene x material, {len(meths)} method(s): {', '.join(m.name for m in meths)}; "
        f"reference: {reference}")
    if executor is not None and reference == "mitsuba":
        d = executor.describe()
        log(f"  reference passes on: {d['kind']}" + (f" at {d['scheduler']}, {len(d.get('workers', {}))} worker(s), "
                                                     f"{d['slots']} slot(s)" if d["kind"] == "dask" else ""))
    if reference == "mitsuba":
        store.check_requests(wanted, budget, budget.force)   # what the run would refuse, refused here
    est = ({(r["scene"], r["material"]): r for r in store.estimate(wanted, budget, probe)}
           if reference == "mitsuba" else {})
    rows = []
    for sc in wanted:
        e = est.get((sc.name, sc.medium.name))
        if reference != "mitsuba":
            status, secs = "dipole reference (its exact integral; seconds)", 0.0
        elif e is None:
            hit = store.mitsuba(sc, None, render_missing=False, progress=False)
            status = (f"cached: {hit.sidecar.get('spp'):,} spp, relative noise {100 * hit.sidecar['relative_noise']:.2f}%"
                      if hit is not None else "cached")
            secs = 0.0
        else:
            status = (f"to render: {e['have_spp']:,} -> {e['want_spp']:,} spp, "
                      + (f"about {_duration(e['seconds'])} (from {e['how']})" if e["seconds"] is not None else
                         f"time unknown ({e['how']})"))
            secs = e["seconds"]
        log(f"  {sc.name}/{sc.medium.name}: {status}")
        rows.append({"scene": sc.name, "material": sc.medium.name, "status": status, "seconds": secs})
    total = sum(r["seconds"] for r in rows if r["seconds"] is not None)
    unknown = sum(r["seconds"] is None for r in rows)
    side = methods_side(store, cases, meths)
    log(f"estimated reference rendering: {'at least ' if unknown else 'about '}{_duration(total)} on this machine"
        + (f" ({unknown} unknown)" if unknown else "") + "; nothing " + ("but the probes " if probe else "") + "was rendered")
    log(f"estimated methods' side: about {_duration(side['seconds'])} (the cases' integrals {_duration(side['cases'])}, "
        f"{len(meths)} method(s) x {len(cases)} case(s) with their metrics {_duration(side['methods'])}; "
        f"{'; '.join(side['how'])})")
    log(f"estimated total: about {_duration(total + side['seconds'])}" + (" and the unknown" if unknown else ""))
    h = method_costs.held()
    log(f"past plans on this machine: actual / planned wall time {h['median_ratio']:.2f} (median of {h['runs']} run(s), "
        f"{h['min']:.2f}-{h['max']:.2f})" if h else "past plans on this machine: none recorded yet (a real run records "
        "its plan and its outcome)")
    if rows:
        rows[0]["methods_side"] = side
    return rows


def methods_side(store, cases, meths) -> dict:
    """The methods' side of a plan (harness.pipeline.method_costs): the cases' integrals and
    each method's render and metrics, from this machine's measured rates."""
    return method_costs.estimate(cases, meths, lambda sc: integrals_cached(store, sc))


def integrals_cached(store, scene, samples: int | None = None) -> bool:
    """Whether a case's dipole integral and the exact profile's (always in the ladder) are cached."""
    return store.has_dipole(scene, samples) and store.has_dipole(scene, samples, profile="exact")


def _plain(obj):
    """A JSON-safe copy (numpy scalars as Python numbers, anything else odd as text)."""
    import json

    return json.loads(json.dumps(obj, default=lambda o: o.item() if hasattr(o, "item") else str(o)))


def _fin(x):
    """x with every non-finite float (at any depth) as None: records go to JSON, which has no NaN."""
    return images.finite_json(x)


@dataclass
class Against:
    """What every method of one (scene, material) is measured against."""

    scene: object
    geom: object
    dip: object              # the dipole reference (Reference)
    mit: object | None       # the path-traced reference, when there is one
    coverage: np.ndarray     # the object's pixel coverage: every EXR's alpha, every metric's mask
    floor: dict              # the reference's noise floor, per metric
    dip_floor: dict
    model: object | None     # dipole vs path tracer (the model error)
    flags: object            # concavity flags
    validity: dict           # where the diffusion models hold (harness.scene.validity)
    ladder: dict = field(default_factory=dict)    # profile -> the straight-path integral with it (Reference)
    case: Case | None = None                        # what this was built from (scene, geometry, hash, coverage)
    ladder_rows: list = field(default_factory=list)   # per profile: FLIP and signed error against the path tracer
    own_models: dict = field(default_factory=dict)    # per case, computed once: "<profile>+single" integrals, "exact_local"

    @property
    def ref(self):
        return self.mit if self.mit is not None else self.dip

    @property
    def ref_name(self) -> str:
        return "mitsuba" if self.mit is not None else "dipole"

    @property
    def tag(self) -> str:
        return f"{self.scene.name}-{self.scene.medium.name}"


def ensure_references(store: ReferenceStore, scenes, reference, budget, render_missing, executor, progress, log) -> None:
    """Render the missing Mitsuba references, all in one fan-out, before any comparison."""
    if reference != "mitsuba" or not render_missing:
        return
    store.check_requests(scenes, budget, budget.force if budget else False)
    rows = store.estimate(scenes, budget)
    if rows:
        secs = sum(r["seconds"] for r in rows if r["seconds"] is not None)
        log(f"{len(rows)} of {len(scenes)} Mitsuba references to render, about {_duration(secs)} on this machine"
            + (" (and some unknown)" if any(r["seconds"] is None for r in rows) else "") + ":")
        for r in rows:
            log(f"  {r['scene']}/{r['material']}: {r['have_spp']:,} -> {r['want_spp']:,} spp, "
                + (f"about {_duration(r['seconds'])} (from {r['how']})" if r["seconds"] is not None else r["how"]))
    n = store.render_missing(scenes, budget, executor, progress)
    if n:
        log(f"rendered {n} missing Mitsuba reference(s)")


def _duration(secs: float) -> str:
    return f"{secs / 3600:.1f} h" if secs > 3600 else f"{secs / 60:.1f} min" if secs > 120 else f"{secs:.0f} s"


def against(store: ReferenceStore, scene, reference, budget, dipole_samples, render_missing, progress, log,
            ladder=None, case: Case | None = None) -> Against:
    case = case or Case.of(scene)
    scene, geom, cov = case.scene, case.geometry, case.coverage
    if not (cov >= 0.5).any():
        W, H = scene.camera.resolution
        raise SpecError(scene.source_file, [(
            "camera", f"the object covers no pixel of the {W} x {H} image (largest coverage {float(cov.max()):.0%}): "
                      "nothing to compare; raise camera.resolution, narrow fov_deg or aim target_mm at the object")])
    valid = dict(validity.diffusion_validity(scene, geom), path_classes=requirements.cached_shares(scene, geom=geom))
    for n in valid["notes"]:
        log(f"{scene.name}/{scene.medium.name}: {n}")
    dip = store.dipole(scene, dipole_samples, progress=progress)
    mit = store.mitsuba(scene, budget, render_missing, progress) if reference == "mitsuba" else None
    if mit is None and reference == "mitsuba":
        log(f"{scene.name}/{scene.medium.name}: no cached Mitsuba reference and rendering disabled; using dipole")
    ref = mit if mit is not None else dip
    floor = metrics.noise_floor(*ref.halves, coverage=cov, samples=ref.sidecar.get("spp"), what=f"{ref_label(mit)} reference")
    dip_floor = (metrics.noise_floor(*dip.halves, coverage=cov, samples=dip.sidecar.get("spp"), what="the dipole reference")
                 if ref is not dip else floor)
    model = metrics.compare(dip.mean, mit.mean, names=("dipole", "mitsuba"), coverage=cov) if mit is not None else None
    a = Against(scene, geom, dip, mit, cov, floor, dip_floor, model, concavity.compute(scene, geom), valid,
                case=case)
    if mit is not None:
        a.ladder = {"dipole": dip}
        for p in ladder_profiles(ladder):
            if p not in a.ladder:
                a.ladder[p] = store.dipole(scene, dipole_samples, progress=progress, profile=p)
        a.ladder_rows = ladder_table(a)
    return a


def method_profile(meth) -> str:
    """The profile a method's approximation part is measured against: a TSM variant's own
    (`profile` in its LUT); `dipole` for renderers whose profile the harness cannot know."""
    return getattr(meth.impl, "profile", "dipole") if meth.kind.startswith("tsm") else "dipole"


def method_model(meth) -> str:
    """The name of the model a method implements: its profile, `+single` where it also adds the
    single-scattering term (a TSM variant with `single_scattering`, such as `paper_single`).
    Its approximation part is measured against that model's exact straight-path integral, so
    the term it adds is not counted as its implementation's error."""
    adds_single = meth.kind.startswith("tsm") and bool(getattr(meth.impl, "single_scattering", False))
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
        from harness.reference import dipole as dipole_ref

        a.own_models[name] = dipole_ref.with_single_scattering(a.scene, base)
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


def ref_label(mit) -> str:
    return "the path-traced (mitsuba)" if mit is not None else "the dipole"


def compare_one(a: Against, meth, res) -> tuple[dict, object]:
    """One method's render against everything: (the record, the Comparison with its maps)."""
    scene, ref = a.scene, a.ref
    total = metrics.compare(res.image, ref.mean, names=(f"{meth.kind}:{meth.name}", a.ref_name), coverage=a.coverage)
    # the approximation error: against the exact integral of the method's own profile
    own, own_ref = own_model(a, meth)
    approx = metrics.compare(res.image, own_ref.mean,
                             names=(f"{meth.kind}:{meth.name}", f"integral:{own}"), coverage=a.coverage)
    fmap, m, flag = total.maps["flip"], total.mask, a.flags.flag
    fl_in, fl_out = flag & m, ~flag & m
    pp = concavity.predictive_power(flag, fmap, m, HIGH_ERROR_FLIP)
    pt_seconds = seconds_to_noise(ref, total.rel_rmse) if a.mit is not None else float("nan")
    model = a.model
    rec = {
        "scene": scene.name, "material": scene.medium.name, "variant": meth.name, "reference": a.ref_name,
        "regime": scene.boundary.kind, "eta": scene.eta_effective,
        "reference_integrator": (ref.sidecar.get("settings") or {}).get("integrator"),
        "reference_omitted_source": _omitted(ref.sidecar),
        "method_kind": meth.kind, "method_hash": meth.content_hash,
        "frame_ms": res.frame_ms, "pass_ms": res.pass_ms,
        "frame_ms_spread": _spread(res.sidecar.get("frame_ms_all")),
        # every registered metric and its noise floor (harness/evaluate/metric_registry.py)
        **{k: total.summary()[k] for k in metric_registry.METRICS},
        **{f"noise_floor_{k}": a.floor[k] for k in metric_registry.METRICS if k in a.floor},
        "relmse": total.relmse, "signed_rel_error": total.signed_rel_error,
        "signed_rel_error_stderr": signed_stderr(res.image, ref, total.mask),
        "significant": bool(total.flip > a.floor["flip"]),
        "approx_error_flip": approx.flip, "approx_error_rmse": approx.rmse,
        "noise_floor_dipole_flip": a.dip_floor["flip"],
        **approx_fields(approx, a, own_ref),
        "model_error_flip": model.flip if model else None,
        "model_error_rmse": model.rmse if model else None,
        **split_fields(res.image, a, meth, total.mask),
        "profile_ladder": a.ladder_rows or None,
        "flagged_fraction": a.flags.flagged_fraction,
        "validity": a.validity,
        "flip_flagged": float(fmap[fl_in].mean()) if fl_in.any() else None,
        "flip_unflagged": float(fmap[fl_out].mean()) if fl_out.any() else None,
        "flag_precision": pp["precision"], "flag_recall": pp["recall"],
        "flag_high_error_threshold_flip": HIGH_ERROR_FLIP,
        "equal_error_pt_seconds": pt_seconds,
        "equal_error_ratio": pt_seconds / (res.frame_ms / 1e3) if math.isfinite(pt_seconds) else None,
        "reference_spp": ref.sidecar.get("spp"), "reference_noise": ref.sidecar.get("relative_noise"),
        "reference_seconds": ref.sidecar.get("seconds"),
        "dipole_noise": a.dip.sidecar.get("relative_noise"),
        "silhouette_pixels": total.silhouette_pixels, "silhouette_policy": "excluded",
        "scene_hash": a.case.scene_hash if a.case else spec_mod.content_hash(scene), "gl_renderer": res.device,
        "frame_ms_source": res.sidecar.get("frame_ms_source", "median of 3 frames after 1 warm-up"),
        "metric_parameters": _plain(total.params),
        "versions": _plain({**(res.sidecar.get("versions") or {}), "reference": (ref.sidecar.get("versions") or {})}),
    }
    rec["metrics_undefined"] = undefined_metrics_reason(total, scene)
    return {k: _fin(v) for k, v in rec.items()}, total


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
    if "exact_local" not in a.own_models:
        from harness.reference import dipole as dipole_ref

        loc = dipole_ref.local_part(a.scene, "exact")
        a.own_models["exact_local"] = np.asarray(loc, float)[..., :3][mask].sum(0)
    local_fraction = np.where(ref_sum > 0, a.own_models["exact_local"] / np.where(ref_sum > 0, ref_sum, 1.0), 0.0)
    return requirements.geometry_by_class(geometry, geometry_n, local_fraction, classes)


BEST_METRICS = ("flip", "rel_rmse", "signed", "ssim")
YARDSTICK_METRICS = ("flip", "signed", "rel_rmse")


def yardstick_notes(records: list[dict]) -> list[dict]:
    """Per scene x material with a yardstick (`lambert`: a diffuse surface, no subsurface
    transport): each method that is worse than it beyond the reference's noise floor, under each
    of YARDSTICK_METRICS, as {scene, material, method, yardstick, worse_by: {metric: (method's,
    yardstick's)}, text}. A method listed here is worse, on that case, than no subsurface model."""
    out = []
    for key in dict.fromkeys((r["scene"], r["material"]) for r in records):
        case = [r for r in records if (r["scene"], r["material"]) == key]
        for y in (r for r in case if r.get("method_kind") == "yardstick"):
            for r in case:
                if r.get("method_kind") == "yardstick":
                    continue
                worse = {}
                for m in YARDSTICK_METRICS:
                    v, w = r.get(m), y.get(m)
                    if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in (v, w)):
                        continue
                    margin = metric_registry.noise_margin(m, r.get(f"noise_floor_{m}"))
                    if (v - w if metric_registry.higher_is_worse(m) else w - v) > margin:
                        worse[m] = (v, w)
                if worse:
                    what = ", ".join(f"{m} {v:.3f} against {w:.3f}" for m, (v, w) in worse.items())
                    out.append({"scene": key[0], "material": key[1], "method": r["variant"], "yardstick": y["variant"],
                                "worse_by": worse,
                                "text": f"{key[0]}/{key[1]}: {r['variant']} is worse than the {y['variant']} yardstick "
                                        f"(a diffuse surface, no subsurface transport) by {what}, beyond the "
                                        "reference's noise floor"})
    return out


def best_methods(records: list[dict]) -> list[dict]:
    """Per scene x material and metric: the most accurate method(s). Methods within the
    reference's noise floor of the best are tied with it (a difference the reference cannot
    see is not a ranking). The FLIP row notes where FLIP's best and the signed error's or
    relative RMSE's best do not overlap (brightness can game FLIP)."""
    out = []
    groups: dict = {}
    for r in records:
        groups.setdefault((r["scene"], r["material"]), []).append(r)
    for (scene, mat), rs in groups.items():
        rows = {}
        for m in BEST_METRICS:
            vals = [(x["variant"], x.get(m)) for x in rs if isinstance(x.get(m), (int, float))]
            if not vals:
                continue
            hi = metric_registry.higher_is_worse(m)
            best = min(v for _, v in vals) if hi else max(v for _, v in vals)
            floor = next((x.get(f"noise_floor_{m}") for x in rs if isinstance(x.get(f"noise_floor_{m}"), (int, float))),
                         0.0)
            margin = metric_registry.noise_margin(m, floor)
            tied = [n for n, v in vals if abs(v - best) <= margin]
            rows[m] = {"scene": scene, "material": mat, "metric": m, "best": tied, "value": best, "floor": floor,
                       "methods": len(vals)}
            if len(tied) > 1:
                rows[m]["separate"] = samples_to_separate(vals, tied, best, margin, rs)
            if m == "signed":   # the largest |signed| ranks; the page shows the signs per channel
                top = next(x for x in rs if x.get(m) == best)
                rows[m]["signed_rgb"] = top.get("signed_rel_error")
                rows[m]["signed_rgb_stderr"] = top.get("signed_rel_error_stderr")
        if "flip" in rows:
            for other in ("signed", "rel_rmse"):
                if other in rows and not set(rows["flip"]["best"]) & set(rows[other]["best"]):
                    rows["flip"]["disagree"] = (f"FLIP ranks {', '.join(rows['flip']['best'])} best, "
                                                f"{other} ranks {', '.join(rows[other]['best'])} best: the metrics "
                                                "disagree (FLIP can reward a brighter image)")
                    break
        out += list(rows.values())
    return out


def samples_to_separate(vals: list, tied: list, best: float, margin: float, rs: list[dict]) -> dict:
    """What would separate the top two of a tie: the reference's noise margin falls as
    1 / sqrt(spp), so the best and the nearest tied value (difference d) separate at about
    spp x (margin / d)^2 samples, and at the same rate in about seconds x (margin / d)^2.
    {between, spp, seconds, text}; spp None when the two are equal (no budget separates them)."""
    ref = next((x for x in rs if isinstance(x.get("reference_spp"), (int, float))), {})
    spp, secs = ref.get("reference_spp"), ref.get("reference_seconds")
    top = next(n for n, v in vals if v == best)
    runner, d = min(((n, abs(v - best)) for n, v in vals if n in tied and n != top), key=lambda t: t[1])
    if d <= 0 or not spp or margin <= 0:
        return {"between": [top, runner], "spp": None, "seconds": None,
                "text": f"{top} and {runner} are equal here: no reference budget separates them"}
    f = (margin / d) ** 2
    need = int(math.ceil(spp * f))
    t = float(secs) * f if isinstance(secs, (int, float)) else None
    return {"between": [top, runner], "spp": need, "seconds": t,
            "text": f"separating {top} from {runner} (difference {d:.3g}, floor {margin:.3g}) needs about {need:,} "
                    f"reference spp ({f:.1f}x the {int(spp):,} rendered" + (f", about {_duration(t)}" if t else "") + ")"}


def mark_rank_disagreement(recs: list[dict]) -> None:
    """Set `rank_disagreement` on each record of one scene x material: the metrics under which
    its rank differs from its FLIP rank (ranks count the methods better beyond the noise floor),
    or None when they agree."""
    def ranks(m):
        hi = metric_registry.higher_is_worse(m)
        out = {}
        for r in recs:
            v = r.get(m)
            margin = metric_registry.noise_margin(m, r.get(f"noise_floor_{m}"))
            if not isinstance(v, (int, float)):
                continue
            out[r["variant"]] = sum(1 for o in recs if isinstance(o.get(m), (int, float)) and
                                    ((o[m] < v - margin) if hi else (o[m] > v + margin)))
        return out

    rk = {m: ranks(m) for m in ("flip", "signed", "rel_rmse")}
    for r in recs:
        f = rk["flip"].get(r["variant"])
        dis = [m for m in ("signed", "rel_rmse") if f is not None and rk[m].get(r["variant"]) not in (None, f)]
        r["rank_disagreement"] = ({m: {"flip_rank": f + 1, "rank": rk[m][r["variant"]] + 1} for m in dis}
                                  if dis and len(recs) > 1 else None)


def undefined_metrics_reason(total, scene) -> str | None:
    """Why the metrics are undefined (None in the record) when they are: no object pixel outside
    the silhouette band, or an image too small for SSIM's window."""
    W, H = scene.camera.resolution
    if not total.mask.any():
        return (f"no object pixel outside the silhouette band at {W} x {H} (every covered pixel is an edge pixel): "
                "raise camera.resolution")
    und = (total.params.get("ssim") or {}).get("undefined")
    return f"SSIM: {und}" if und else None


def write_method_artifacts(a: Against, meth, res, total, out_dir: Path) -> dict:
    """The method's EXR (RGBA), its FLIP map (EXR + PNG with colour bar) and its image strip."""
    _inside(out_dir, meth.name, f"{a.tag}-{meth.name}")
    out_dir.mkdir(parents=True, exist_ok=True)
    stem, vname, ref, fmap = f"{a.tag}-{meth.name}", meth.name, a.ref, total.maps["flip"]
    arts = {}
    # the method's own alpha when it gives one (external renderers), else the scene's coverage
    images.save_render(out_dir / f"{stem}.exr", res.image, res.sidecar,
                       coverage=res.coverage if res.coverage is not None else a.coverage)
    images.write_exr(out_dir / f"{stem}.flip.exr", fmap.astype(np.float32), channels=("flip",),
                     attributes={"metric": "FLIP", "test": vname, "reference": a.ref_name,
                                 **{f"flip_{k}": v for k, v in total.params["flip"].items()}})
    arts[f"exr:{vname}"] = out_dir / f"{stem}.exr"
    arts[f"exr:FLIP {vname}"] = out_dir / f"{stem}.flip.exr"
    exp = strip_exposure(a)
    label = f"tsm {vname}" if meth.kind.startswith("tsm") else vname
    # the method and its FLIP map only: the references and flags are in the case's own strip, once
    arts[f"strip:{vname}"] = plots.strip_png(
        out_dir / f"{stem}.strip.png", [(label, res.image), ("FLIP vs " + a.ref_name, fmap, 1.0)], exp)
    arts[f"flip:{vname}"] = plots.error_map_png(out_dir / f"{stem}.flip.png", fmap, f"FLIP {stem}", 1.0,
                                                flip_label(total.params["flip"]))
    return arts


def _inside(out_dir: Path, *parts: str) -> None:
    """Every name that becomes part of an output file follows the one rule (harness.core.names) and
    the file stays inside out_dir."""
    for p in parts:
        names.check(p, "output name")
        names.inside(out_dir, Path(out_dir) / f"{p}.exr")


def strip_exposure(a: Against) -> float:
    """One exposure for every strip of a case: the reference's 99th percentile over the object
    maps to 0.9."""
    m = a.coverage >= 0.5
    return 0.9 / max(float(np.percentile(a.ref.mean[m], 99)) if m.any() else 1.0, 1e-12)


def ladder_artifacts(a: Against, out_dir: Path) -> dict:
    """The profile ladder's figure and each integral's EXR with its variance (the dipole's is
    written with the references)."""
    if not a.ladder:
        return {}
    tag, arts = a.tag, {}
    m = profiles.Medium.of(a.scene.medium, a.scene.eta_effective)
    arts["profiles"] = plots.profiles_png(out_dir / f"{tag}.profiles.png",
                                          profiles.document(m, list(a.ladder))["profiles"], f"{tag} profiles")
    for p, ref_p in a.ladder.items():
        if p == "dipole":
            continue
        images.save_render(out_dir / f"{tag}-integral-{p}.exr", ref_p.mean, ref_p.sidecar, variance=ref_p.variance,
                           coverage=a.coverage)
        arts[f"exr:integral, {p} profile"] = out_dir / f"{tag}-integral-{p}.exr"
        arts[f"exr:integral, {p} variance"] = images.variance_path(out_dir / f"{tag}-integral-{p}.exr")
    return arts


def write_scene_artifacts(a: Against, recs: list, shown: list, out_dir: Path) -> dict:
    """Per (scene, material): the Pareto and equal-error plots, the references' EXRs, the flag
    maps and the viewer's data (`shown`: (method, image, FLIP map, FLIP parameters))."""
    tag, ref, dip, ref_name = a.tag, a.ref, a.dip, a.ref_name
    _inside(out_dir, tag, f"{tag}-{ref_name}")
    exp = strip_exposure(a)
    # the case's thumbnails, once: the reference, the dipole integral and the concavity flags
    arts = {"strip:case": plots.strip_png(out_dir / f"{tag}.case.strip.png",
                                          [(ref_name, ref.mean), ("dipole", dip.mean),
                                           ("flags", _overlay(ref.mean, a.flags.flag, exp))], exp)}
    arts["pareto"] = plots.pareto_png(out_dir / f"{tag}.pareto.png", [r["variant"] for r in recs],
                                      [r["frame_ms"] for r in recs], [r["flip"] for r in recs],
                                      a.floor["flip"], f"{tag}: speed vs accuracy",
                                      [r["pareto_optimal"] for r in recs], [r["frame_ms_spread"] for r in recs])
    ratios = [(r["variant"], r["equal_error_ratio"]) for r in recs if r["equal_error_ratio"]]
    if ratios:
        arts["equal_error"] = plots.bars_png(
            out_dir / f"{tag}.equal_error.png", [v for v, _ in ratios], [x for _, x in ratios],
            f"{tag}: path-tracer seconds to the method's error / its frame time", "ratio (log)", log=True)
    arts.update(ladder_artifacts(a, out_dir))
    if a.validity.get("path_classes"):
        arts["path_classes"] = plots.path_classes_png(out_dir / f"{tag}.path_classes.png", a.validity["path_classes"],
                                                      f"{tag}: light-path classes")
    images.write_png(out_dir / f"{tag}.flags.png", _overlay(ref.mean, a.flags.flag, 0.9 / max(float(ref.mean.max()), 1e-12)))
    arts["flags"] = out_dir / f"{tag}.flags.png"
    # the references themselves, beside the methods' images, so the page links every input
    images.save_render(out_dir / f"{tag}-{ref_name}.exr", ref.mean, ref.sidecar, variance=ref.variance,
                       coverage=a.coverage)
    arts[f"exr:{ref_name} reference"] = out_dir / f"{tag}-{ref_name}.exr"
    arts[f"exr:{ref_name} variance"] = images.variance_path(out_dir / f"{tag}-{ref_name}.exr")
    if ref is not dip:
        images.save_render(out_dir / f"{tag}-dipole.exr", dip.mean, dip.sidecar, variance=dip.variance,
                           coverage=a.coverage)
        arts["exr:dipole reference"] = out_dir / f"{tag}-dipole.exr"
        arts["exr:dipole variance"] = images.variance_path(out_dir / f"{tag}-dipole.exr")
    # the flag map and its two scores, as named channels: flag (0/1), segment_score,
    # crossings (of the surface before x_out along the light ray)
    f = a.flags
    images.write_exr(out_dir / f"{tag}.flags.exr", np.stack(
        [f.flag.astype(np.float32), f.segment_score.astype(np.float32), f.crossings.astype(np.float32)], -1),
        channels=("flag", "segment_score", "crossings"),
        attributes={"scene": a.scene.name, "scene_hash": spec_mod.content_hash(a.scene)})
    arts["exr:concavity flags"] = out_dir / f"{tag}.flags.exr"
    layers = [{"name": n, "kind": "radiance", "image": im} for n, im, _, _ in shown]
    layers += [{"name": "dipole", "kind": "radiance", "image": dip.mean}] if ref is not dip else []
    layers += [{"name": ref_name, "kind": "radiance", "image": ref.mean, "reference": True}]
    if a.validity.get("path_classes"):
        layers += requirements.class_layers(a.scene, ref.mean.shape[:2], geom=a.geom)
    layers += [{"name": f"FLIP {n}", "kind": "error", "image": fm, "range": [0, 1],
                "label": f"FLIP of {n} vs {ref_name}: {flip_label(fp)}"} for n, _, fm, fp in shown]
    layers += signed_layers(shown, ref.mean, a.coverage, ref_name)
    interior, _ = metrics.object_masks(ref.mean, coverage=a.coverage)
    arts["viewer"] = viewer.write_data(out_dir / f"{tag}.viewer.js", tag, layers, ref.mean, a.coverage, interior)
    return arts


LUMINANCE = np.array([0.2126, 0.7152, 0.0722])   # Rec. 709


def signed_layers(shown, reference: np.ndarray, coverage: np.ndarray, ref_name: str) -> list[dict]:
    """Per method, where its image is too dark or too bright: (method - reference) luminance per
    pixel in units of the reference's mean luminance over the object, on a symmetric range (the
    99th percentile of |difference| over all methods, at least 0.05)."""
    obj = coverage > 0
    ref_y = reference[..., :3] @ LUMINANCE
    mean = float(ref_y[obj].mean()) if obj.any() and ref_y[obj].mean() > 0 else 1.0
    diffs = [(n, ((np.asarray(im)[..., :3] @ LUMINANCE) - ref_y) / mean) for n, im, _, _ in shown]
    tops = [float(np.percentile(np.abs(d[obj]), 99)) for _, d in diffs if obj.any()]
    r = float(f"{max(max(tops, default=0.0), 0.05):.2g}")
    return [{"name": f"signed {n}", "kind": "signed", "image": d.astype(np.float32), "range": [-r, r],
             "label": f"{n} - {ref_name}: luminance difference in units of the reference's mean over the object "
                      "(blue: darker than the reference, red: brighter)"} for n, d in diffs]


def run(scene_paths, variants=("paper",), materials=None, reference: str = "mitsuba",
        out_dir: Path | None = None, budget: Budget | None = None, dipole_samples: int | None = None,
        render_missing: bool = True, progress: bool = True, log=print, executor=None,
        renderers: dict | None = None, base_dir: Path | None = None, store: ReferenceStore = DEFAULT_STORE,
        profiles=None) -> CompareResult:
    """plan -> ensure_references -> per (scene, material): against, then per method: render,
    compare_one, write_method_artifacts; write_scene_artifacts.

    `variants` are method names (harness.methods.registry: TSM variants, variant files, renderers
    declared in `renderers` {name: ExternalRenderer}, plugins). `executor` (harness.core.executor)
    runs the missing Mitsuba references' passes; the local default renders them in this
    process. A method that fails is recorded in `failures` and the rest of the run goes on."""
    cases, meths = plan(scene_paths, variants, materials, out_dir, renderers, base_dir)
    out = CompareResult()
    out_dir = Path(out_dir) if out_dir else None
    costs = method_costs.Recorder(_planned_seconds(store, cases, meths, reference, budget, render_missing))
    ensure_references(store, [c.scene for c in cases], reference, budget, render_missing, executor, progress, log)
    for n_done, case in enumerate(cases):
        scene = case.scene
        t_scene = time.perf_counter()
        built = not integrals_cached(store, scene, dipole_samples)
        a = against(store, scene, reference, budget, dipole_samples, render_missing, progress, log,
                    ladder_profiles(list(profiles or []) + [method_profile(m) for m in meths]) if profiles else None,
                    case=case)
        pixels = scene.camera.resolution[0] * scene.camera.resolution[1]
        costs.case(pixels, time.perf_counter() - t_scene, built)
        arts, shown, recs = {}, [], []
        for meth in meths:
            t_meth = time.perf_counter()
            try:
                res, cov_check = _render_method(meth, scene, a)
            except MethodError as e:
                log(f"{a.tag}: {e}")
                out.failures.append({"scene": scene.name, "material": scene.medium.name, "variant": meth.name,
                                     "error": e.what, "stderr_tail": e.stderr_tail})
                continue
            rec, total = compare_one(a, meth, res)
            if rec["metrics_undefined"] and meth is meths[0]:
                log(f"{a.tag}: metrics undefined: {rec['metrics_undefined']}")
            rec["coverage_check"] = cov_check   # external renderers: their coverage against the scene's
            if cov_check is not None and cov_check.get("note"):
                log(f"{a.tag}: renderer {meth.name}: {cov_check['note']}")
            recs.append(rec)
            shown.append((meth.name, res.image, total.maps["flip"], total.params["flip"]))
            if out_dir:
                m_arts = write_method_artifacts(a, meth, res, total, out_dir)
                rec["maps"] = {k: str(v) for k, v in m_arts.items() if k.startswith(("exr:", "flip:", "strip:"))}
                arts.update(m_arts)
            costs.method(meth.name, meth.kind, pixels, time.perf_counter() - t_meth)
        mark_pareto(recs)
        mark_rank_disagreement(recs)
        out.records += recs
        if out_dir and recs:
            arts.update(write_scene_artifacts(a, recs, shown, out_dir))
        out.artifacts[(scene.name, scene.medium.name)] = arts
        if progress:
            log(f"[{n_done + 1}/{len(cases)}] {a.tag}: {len(recs)} of {len(meths)} method(s) compared against "
                f"{a.ref_name} in {time.perf_counter() - t_scene:.1f} s")
    costs.save()
    return out


def _planned_seconds(store, cases, meths, reference, budget, render_missing) -> float | None:
    """What a dry run would have planned for this run (the references to render and the
    methods' side), recorded beside the outcome so later plans can say how estimates held.
    None where a reference's time is unknown."""
    secs = 0.0
    if reference == "mitsuba" and render_missing:
        rows = store.estimate([c.scene for c in cases], budget or Budget())
        if any(r["seconds"] is None for r in rows):
            return None
        secs += sum(r["seconds"] for r in rows)
    return secs + methods_side(store, cases, meths)["seconds"]


def _render_method(meth, scene, a):
    """One method's image of the scene, and (external renderers and plugins) its coverage checked
    against the scene's. Any failure of the method (its own error, GL, a plugin's bug) is a
    MethodError naming it, so that the run's other records are kept."""
    try:
        res = meth.render(scene, a.geom)
        cov_check = (external.check_coverage(meth.name, res.image, res.coverage, a.coverage)
                     if meth.kind in ("external", "plugin") else None)
        return res, cov_check
    except MethodError:
        raise
    except HarnessError as e:
        raise MethodError(meth.name, str(e)) from e
    except Exception as e:
        raise MethodError(meth.name, f"{type(e).__name__}: {e}") from e


def mark_pareto(recs: list[dict], cost: str = "frame_ms", error: str = "flip") -> None:
    """Set `pareto_optimal` on each record: no other record of the list is at least as fast and
    at least as accurate and strictly better in one (frame ms vs FLIP against the reference).
    Differences within the reference's FLIP noise floor count as ties."""
    for r in recs:
        c, e = r.get(cost), r.get(error)
        if c is None or e is None:
            r["pareto_optimal"] = None
            continue
        floor = r.get("noise_floor_flip") or 0.0
        dominated = False
        for o in recs:
            oc, oe = o.get(cost), o.get(error)
            if o is r or oc is None or oe is None:
                continue
            if oc <= c and oe <= e + floor and (oc < c or oe < e - floor):
                dominated = True
                break
        r["pareto_optimal"] = not dominated


def _spread(frames):
    """(min, max) of the frame times measured, or None when only one was."""
    if not frames or len(frames) < 2:
        return None
    return [float(min(frames)), float(max(frames))]


def flip_label(params: dict) -> str:
    """FLIP's parameters in words: mode, pixels per degree, the HDR exposure range."""
    p = params
    txt = f"{p.get('mode', 'HDR')} FLIP, {p.get('ppd', float('nan')):.1f} pixels per degree"
    if "startExposure" in p:
        txt += (f", exposures {p['startExposure']:+.2f} to {p['stopExposure']:+.2f} stops "
                f"({p.get('numExposures')}, {p.get('tonemapper', '')} tonemapper)")
    return txt


def _omitted(sidecar: dict):
    """The largest per-channel fraction of the first-collision source a refracted-NEE reference
    does not table (its sidecar's beams.omitted: carried by the light walk and light tracing
    except for paths with no straight medium link whose camera side reflects inside first, so an
    upper bound on what it leaves out), plus what its pruning may drop; None otherwise."""
    b = sidecar.get("beams")
    if not b:
        return None
    return float(max(b["omitted"]["fraction"])) + float(b.get("pruned_source_fraction_max", 0.0))


def _overlay(img, flag, exposure):
    rgb = images.tonemap(img, exposure).copy()
    rgb[flag] = (0.5 * rgb[flag] + 0.5 * np.array([255, 0, 255])).astype(np.uint8)
    return rgb


# the CLI's column titles: the metrics' own, then those the Record model declares (harness/evaluate/records.py)
COLUMN_TITLES = {**metric_registry.titles(), **records.column_titles()}


def table_rows(records):
    """The CLI table's columns and rows; the signed error per channel carries its standard error."""
    cols = ["material", "regime", "variant", "pareto_optimal", "frame_ms", "ssim", "flip", "noise_floor_flip", "rmse", "signed_rel_error",
            "approx_error_flip", "geometry_error_flip", "dominant", "flip_flagged", "flip_unflagged"]

    def cell(r, c):
        if c == "signed_rel_error":
            return signed_with_stderr(r.get(c), r.get("signed_rel_error_stderr"))
        return r.get(c)
    return cols, [[cell(r, c) for c in cols] for r in records]
