"""`tsmh compare`: methods against the references, per scene and material; this module keeps
the order of the steps and the evaluation and presentation live below it.

plan (every case and method checked) -> the missing references rendered in one fan-out -> per
case: `against` (the references, the profile ladder's integrals, the noise floors, concavity
flags and validity) -> per method: its render, `compare_one` (the metrics, the error split from
harness.evaluate.split, the record) and its artefacts (harness.present.artifacts) -> the case's
rankings (harness.evaluate.ranking) and artefacts. Dry runs plan the same without rendering.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from harness.core import outputs
from harness.core import fileio
from harness.core.errors import HarnessError, MethodError, SpecError
from harness.evaluate import concavity, metric_registry, metrics, ranking, records, requirements
from harness.evaluate.ranking import mark_pareto, mark_rank_disagreement
from harness.evaluate.split import (HIGH_ERROR_FLIP, approx_fields, ladder_profiles, ladder_table, method_profile, own_model,
                                    signed_stderr, signed_with_stderr, split_fields)
from harness.methods import external, registry as methods_mod
from harness.physics import materials as materials_mod
from harness.pipeline import method_costs
from harness.present.artifacts import write_method_artifacts, write_scene_artifacts
from harness.reference.mitsuba import Budget
from harness.reference.store import DEFAULT as DEFAULT_STORE, ReferenceStore, seconds_to_noise
from harness.scene import spec as spec_mod, validity
from harness.scene.case import Case
from harness.scene.case import scene_geometry
from harness.scene import case as case_mod


@dataclass
class CompareResult:
    records: list = field(default_factory=list)
    artifacts: dict = field(default_factory=dict)   # (scene, material) -> {name: path}
    failures: list = field(default_factory=list)    # {scene, material, variant, error}: a method that failed


@dataclass(frozen=True)
class Options:
    """How a comparison runs, apart from what it compares (the scenes, methods and materials).

    reference: "mitsuba" (the path tracer, the dipole where it is missing and not rendered) or
    "dipole"; out_dir: where artefacts go (None: records only); budget: the path-traced
    references' (harness/reference/budget.py); dipole_samples: the straight-path integrals'
    samples (None: to their target noise); render_missing: render missing references (else the
    dipole stands in); progress and log: bars and lines for a person; executor: where reference
    passes run (harness.core.executor; None: this process); renderers: external renderers
    declared by name; base_dir: where relative method files are found; store: the reference
    store; profiles: extra profiles for the ladder; probe: dry runs probe each scene to estimate."""

    reference: str = "mitsuba"
    out_dir: Path | None = None
    budget: Budget | None = None
    dipole_samples: int | None = None
    render_missing: bool = True
    progress: bool = True
    log: Callable = print
    executor: object = None
    renderers: dict | None = None
    base_dir: Path | None = None
    store: ReferenceStore = DEFAULT_STORE
    profiles: tuple = ()
    probe: bool = False

    def with_(self, **changes) -> "Options":
        return replace(self, **changes)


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
    methods. `scene_paths`: scene files, or scenes already validated (a sweep's steps). Raises
    HarnessError subclasses."""
    meths = methods_mod.resolve_all(variants, renderers, base_dir)
    if out_dir:
        fileio.check_writable_dir(Path(out_dir))
    pairs = []
    for sp in scene_paths:
        base = sp if isinstance(sp, spec_mod.Scene) else spec_mod.load(sp)
        scene_geometry(base)     # the mesh loads and bounds a medium, the camera is outside
        for m in _materials(base, list(materials) if materials else None):
            pairs.append(Case.of(base.with_material(m) if m else base))
    if out_dir:
        outputs.mark_folder(Path(out_dir))   # its files are the harness's from here on
    return pairs, meths


def dry_run(scene_paths, variants, materials, options: Options = Options()) -> list[dict]:
    """The plan and its cost, without rendering a reference or a method: every scene x material
    with its methods, whether its Mitsuba reference is cached (spp, noise) or to render, and the
    estimated seconds (from its cached entry's own rate, else the stored references' rates, or
    with `probe` a probe of a few small passes on the scene, which is then all that is
    rendered). Checks everything `plan` checks. Returns the rows."""
    o = options
    store, reference, log, executor, probe = o.store.for_one_run(), o.reference, o.log, o.executor, o.probe
    budget = o.budget or Budget()
    cases, meths = plan(scene_paths, variants, materials, None, o.renderers, o.base_dir)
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
                      + (f"about {ranking.duration_text(e['seconds'])} (from {e['how']})" if e["seconds"] is not None else
                         f"time unknown ({e['how']})"))
            secs = e["seconds"]
        log(f"  {sc.name}/{sc.medium.name}: {status}")
        rows.append({"scene": sc.name, "material": sc.medium.name, "status": status, "seconds": secs})
    total = sum(r["seconds"] for r in rows if r["seconds"] is not None)
    unknown = sum(r["seconds"] is None for r in rows)
    side = methods_side(store, cases, meths, reference)
    log(f"estimated reference rendering: {'at least ' if unknown else 'about '}{ranking.duration_text(total)} on this machine"
        + (f" ({unknown} unknown)" if unknown else "") + "; nothing " + ("but the probes " if probe else "") + "was rendered")
    log(f"estimated methods' side: about {ranking.duration_text(side['seconds'])} (the cases' integrals {ranking.duration_text(side['cases'])}, "
        f"{len(meths)} method(s) x {len(cases)} case(s) with their metrics {ranking.duration_text(side['methods'])}; "
        f"{'; '.join(side['how'])})")
    log(f"estimated total: about {ranking.duration_text(total + side['seconds'])}" + (" and the unknown" if unknown else ""))
    h = method_costs.held()
    log(f"past plans on this machine: actual / planned wall time {h['median_ratio']:.2f} (median of {h['runs']} run(s), "
        f"{h['min']:.2f}-{h['max']:.2f})" if h else "past plans on this machine: none recorded yet (a real run records "
        "its plan and its outcome)")
    if rows:
        rows[0]["methods_side"] = side
    return rows


def methods_side(store, cases, meths, reference: str = "mitsuba") -> dict:
    """The methods' side of a plan (harness.pipeline.method_costs): the cases' integrals and
    each method's render and metrics, from this machine's measured rates."""
    return method_costs.estimate(cases, meths, lambda sc: integrals_cached(store, sc), reference=reference)


def integrals_cached(store, scene, samples: int | None = None) -> bool:
    """Whether a case's dipole integral and the exact profile's (always in the ladder) are cached."""
    return store.has_dipole(scene, samples) and store.has_dipole(scene, samples, profile="exact")


def _plain(obj):
    """A JSON-safe copy (numpy scalars as Python numbers, anything else odd as text)."""
    import json

    return json.loads(json.dumps(obj, default=lambda o: o.item() if hasattr(o, "item") else str(o)))


def _fin(x):
    """x with every non-finite float (at any depth) as None: records go to JSON, which has no NaN."""
    return fileio.finite_json(x)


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
    own_models: dict = field(default_factory=dict)    # "<profile>+single" -> that integral plus single scattering
    exact_local: np.ndarray | None = None             # the exact profile's local image (split.geometry_by_class)
    class_ref: object | None = None                   # the small reference by light-path class, when one is stored

    @property
    def ref(self):
        return self.mit if self.mit is not None else self.dip

    @property
    def ref_name(self) -> str:
        return "mitsuba" if self.mit is not None else "dipole"

    @property
    def tag(self) -> str:
        return f"{self.scene.name}-{self.scene.medium.name}"


def ensure_references(scenes, o: Options) -> float | None:
    """Render the missing Mitsuba references, all in one fan-out, before any comparison. Returns
    the seconds the plan estimated for them (0 when none was missing; None where one's time was
    unknown)."""
    store, budget, log = o.store, o.budget, o.log
    if o.reference != "mitsuba" or not o.render_missing:
        return 0.0
    store.check_requests(scenes, budget, budget.force if budget else False)
    rows = store.estimate(scenes, budget)
    if rows:
        secs = sum(r["seconds"] for r in rows if r["seconds"] is not None)
        log(f"{len(rows)} of {len(scenes)} Mitsuba references to render, about {ranking.duration_text(secs)} on this machine"
            + (" (and some unknown)" if any(r["seconds"] is None for r in rows) else "") + ":")
        for r in rows:
            log(f"  {r['scene']}/{r['material']}: {r['have_spp']:,} -> {r['want_spp']:,} spp, "
                + (f"about {ranking.duration_text(r['seconds'])} (from {r['how']})" if r["seconds"] is not None else r["how"]))
    n = store.render_missing(scenes, budget, o.executor, o.progress)
    if n:
        log(f"rendered {n} missing Mitsuba reference(s)")
    return None if any(r["seconds"] is None for r in rows) else float(sum(r["seconds"] for r in rows))


def against(case: Case, o: Options, ladder=None) -> Against:
    """Everything one case's methods are measured against: the references (the dipole's integral
    and, by `o.reference`, the path tracer's), their noise floors, the profile ladder, the
    concavity flags and the validity notes."""
    store, budget, dipole_samples, progress, log = o.store, o.budget, o.dipole_samples, o.progress, o.log
    scene, geom, cov = case.scene, case.geometry, case.coverage
    if not (cov >= 0.5).any():
        W, H = scene.camera.resolution
        raise SpecError(scene.source_file, [(
            "camera", f"the object covers no pixel of the {W} x {H} image (largest coverage {float(cov.max()):.0%}): "
                      "nothing to compare; raise camera.resolution, narrow fov_deg or aim target_mm at the object")])
    class_ref = store.class_reference(requirements.class_scene(scene), geom)
    valid = dict(validity.diffusion_validity(scene, geom), path_classes=requirements.shares_document(class_ref))
    for n in valid["notes"]:
        log(f"{scene.name}/{scene.medium.name}: {n}")
    dip = store.dipole(scene, dipole_samples, progress=progress)
    mit = store.mitsuba(scene, budget, o.render_missing, progress) if o.reference == "mitsuba" else None
    if mit is None and o.reference == "mitsuba":
        log(f"{scene.name}/{scene.medium.name}: no cached Mitsuba reference and rendering disabled; using dipole")
    ref = mit if mit is not None else dip
    floor = metrics.noise_floor(*ref.halves, coverage=cov, samples=ref.sidecar.get("spp"), what=f"{ref_label(mit)} reference")
    dip_floor = (metrics.noise_floor(*dip.halves, coverage=cov, samples=dip.sidecar.get("spp"), what="the dipole reference")
                 if ref is not dip else floor)
    model = metrics.compare(dip.mean, mit.mean, names=("dipole", "mitsuba"), coverage=cov) if mit is not None else None
    a = Against(scene, geom, dip, mit, cov, floor, dip_floor, model, concavity.compute(scene, geom), valid,
                case=case, class_ref=class_ref)
    if mit is not None:
        a.ladder = {"dipole": dip}
        for p in ladder_profiles(ladder):
            if p not in a.ladder:
                a.ladder[p] = store.dipole(scene, dipole_samples, progress=progress, profile=p)
        a.ladder_rows = ladder_table(a)
    return a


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
        "scene_hash": a.case.scene_hash if a.case else case_mod.content_hash(scene), "gl_renderer": res.device,
        "frame_ms_source": res.sidecar.get("frame_ms_source", "median of 3 frames after 1 warm-up"),
        "metric_parameters": _plain(total.params),
        "versions": _plain({**(res.sidecar.get("versions") or {}), "reference": (ref.sidecar.get("versions") or {})}),
    }
    rec["metrics_undefined"] = undefined_metrics_reason(total, scene)
    return {k: _fin(v) for k, v in rec.items()}, total


def undefined_metrics_reason(total, scene) -> str | None:
    """Why the metrics are undefined (None in the record) when they are: no object pixel outside
    the silhouette band, or an image too small for SSIM's window."""
    W, H = scene.camera.resolution
    if not total.mask.any():
        return (f"no object pixel outside the silhouette band at {W} x {H} (every covered pixel is an edge pixel): "
                "raise camera.resolution")
    und = (total.params.get("ssim") or {}).get("undefined")
    return f"SSIM: {und}" if und else None


def run(scene_paths, variants=("paper",), materials=None, options: Options = Options()) -> CompareResult:
    """plan -> ensure_references -> per (scene, material): against, then per method: render,
    compare_one, write_method_artifacts; write_scene_artifacts.

    `variants` are method names (harness.methods.registry: TSM variants, variant files, renderers
    declared in `options.renderers` {name: ExternalRenderer}, plugins). `options.executor`
    (harness.core.executor) runs the missing Mitsuba references' passes; the local default
    renders them in this process. A method that fails is recorded in `failures` and the rest of
    the run goes on. Each reference is read once in the run (the store's `for_one_run`)."""
    o = options.with_(store=options.store.for_one_run(), out_dir=Path(options.out_dir) if options.out_dir else None)
    cases, meths = plan(scene_paths, variants, materials, o.out_dir, o.renderers, o.base_dir)
    out = CompareResult()
    costs = references_then_costs(cases, meths, o)
    for n_done, case in enumerate(cases):
        n_recs, ref_name, seconds = _one_case(case, meths, o, costs, out)
        if o.progress:
            o.log(f"[{n_done + 1}/{len(cases)}] {case.tag}: {n_recs} of {len(meths)} method(s) compared against "
                  f"{ref_name} in {seconds:.1f} s")
        o.store.done_with(case.scene)
    costs.save()
    return out


def _one_case(case: Case, meths, o: Options, costs, out: CompareResult) -> tuple[int, str, float]:
    """One case: its integrals and references (`against`), then each method rendered, measured,
    recorded and written; the case's rankings and artefacts last. Returns (records made, the
    reference's name, seconds)."""
    scene = case.scene
    t_scene = time.perf_counter()
    built = not integrals_cached(o.store, scene, o.dipole_samples)
    a = against(case, o, ladder_profiles(list(o.profiles) + [method_profile(m) for m in meths]) if o.profiles else None)
    pixels = scene.camera.resolution[0] * scene.camera.resolution[1]
    costs.case(pixels, time.perf_counter() - t_scene, built, o.reference)
    arts, shown, recs = {}, [], []
    for meth in meths:
        t_meth = time.perf_counter()
        try:
            res, cov_check = _render_method(meth, scene, a)
        except MethodError as e:
            o.log(f"{a.tag}: {e}")
            out.failures.append({"scene": scene.name, "material": scene.medium.name, "variant": meth.name,
                                 "error": e.what, "stderr_tail": e.stderr_tail})
            continue
        rec, total = compare_one(a, meth, res)
        if rec["metrics_undefined"] and meth is meths[0]:
            o.log(f"{a.tag}: metrics undefined: {rec['metrics_undefined']}")
        rec["coverage_check"] = cov_check   # external renderers: their coverage against the scene's
        if cov_check is not None and cov_check.get("note"):
            o.log(f"{a.tag}: renderer {meth.name}: {cov_check['note']}")
        recs.append(rec)
        shown.append((meth.name, res.image, total.maps["flip"], total.params["flip"]))
        if o.out_dir:
            m_arts = write_method_artifacts(a, meth, res, total, o.out_dir)
            rec["maps"] = {k: str(v) for k, v in m_arts.items() if k.startswith(("exr:", "flip:", "strip:"))}
            arts.update(m_arts)
        costs.method(meth.name, meth.kind, pixels, time.perf_counter() - t_meth)
    mark_pareto(recs)
    mark_rank_disagreement(recs)
    out.records += recs
    if o.out_dir and recs:
        arts.update(write_scene_artifacts(a, recs, shown, o.out_dir))
    out.artifacts[(scene.name, scene.medium.name)] = arts
    return len(recs), a.ref_name, time.perf_counter() - t_scene


def references_then_costs(cases, meths, o: Options):
    """The missing references rendered (ensure_references), under the clock of the run's cost
    recorder, which also keeps what a dry run would have planned, so later plans say how they held."""
    costs = method_costs.Recorder()   # from here on its clock runs: the references' rendering counts
    ref_seconds = ensure_references([c.scene for c in cases], o)
    costs.planned_s = None if ref_seconds is None else ref_seconds + methods_side(o.store, cases, meths, o.reference)["seconds"]
    return costs


def _render_method(meth, scene, a):
    """One method's image of the scene, and (external renderers and plugins) its coverage checked
    against the scene's. Any failure of the method (its own error, GL, a plugin's bug) is a
    MethodError naming it, so that the run's other records are kept."""
    try:
        res = meth.render(scene, a.geom)
        cov_check = (external.check_coverage(meth.name, res.image, res.coverage, a.coverage)
                     if meth.checks_coverage else None)
        return res, cov_check
    except MethodError:
        raise
    except HarnessError as e:
        raise MethodError(meth.name, str(e)) from e
    except Exception as e:
        raise MethodError(meth.name, f"{type(e).__name__}: {e}") from e


def _spread(frames):
    """(min, max) of the frame times measured, or None when only one was."""
    if not frames or len(frames) < 2:
        return None
    return [float(min(frames)), float(max(frames))]


def _omitted(sidecar: dict):
    """The largest per-channel fraction of the first-collision source a refracted-NEE reference
    does not table (its sidecar's beams.omitted: carried by the light walk and light tracing
    except for paths with no straight medium link whose camera side reflects inside first, so an
    upper bound on what it leaves out), plus what its pruning may drop; None otherwise."""
    b = sidecar.get("beams")
    if not b:
        return None
    return float(max(b["omitted"]["fraction"])) + float(b.get("pruned_source_fraction_max", 0.0))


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
