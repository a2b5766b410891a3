"""The comparison record: one (scene, material, method) as compare, report.json, --json and the
history keep it. The model is the one definition of its fields (types and meanings); the JSON
Schema of report.json's records is generated from it (`record_schema`, committed as part of
harness/schemas/report.schema.json and checked by a test), and `validate_records` checks records
against it. Fields beyond these (per-metric extras a metric registry adds) are allowed.
"""
from __future__ import annotations

from typing import Any, Optional

from pydantic import BaseModel, ConfigDict, Field


class Record(BaseModel):
    model_config = ConfigDict(extra="allow")

    frame_ms: Optional[float] = Field(..., title='ms', description='frame time in milliseconds (median of the frames timed)')
    ssim: Optional[float] = Field(...)
    flip: Optional[float] = Field(...)
    rmse: Optional[float] = Field(...)
    rel_rmse: Optional[float] = Field(None)
    relmse: Optional[float] = Field(None)
    noise_floor_ssim: Optional[float] = Field(..., title='SSIM ceiling', description=(
          "SSIM between the reference's two independent halves. SSIM is higher-better, so this is a "
          "ceiling, not a floor: a method's SSIM within 1 - ceiling of it (or above it) cannot be told "
          "from the reference's own noise"))
    noise_floor_flip: Optional[float] = Field(..., title='FLIP floor', description=(
          "FLIP between the reference's two independent halves: no smaller FLIP can be resolved"))
    noise_floor_rmse: Optional[float] = Field(None)
    noise_floor_dipole_flip: Optional[float] = Field(None)
    approx_error_flip: Optional[float] = Field(..., title='approx FLIP', description=(
          'FLIP of the method against the exact integral of its own model: its profile (the dipole for '
          'TSM variants without a profile switch and for external renderers), plus the single-scattering '
          'term where the method adds one (paper_single)'))
    approx_error_rmse: Optional[float] = Field(None)
    model_error_flip: Optional[float] = Field(..., title='model FLIP', description=(
          'FLIP of the dipole integral against the path tracer: what the profile and the geometry cost together'))
    model_error_rmse: Optional[float] = Field(None)
    flagged_fraction: Optional[float] = Field(...)
    flip_flagged: Optional[float] = Field(..., title='FLIP flagged', description='FLIP over the pixels flagged concave')
    flip_unflagged: Optional[float] = Field(..., title='FLIP unflagged', description='FLIP over the other pixels')
    flag_precision: Optional[float] = Field(None)
    flag_recall: Optional[float] = Field(None)
    equal_error_pt_seconds: Optional[float] = Field(None)
    equal_error_ratio: Optional[float] = Field(None, title='PT s / frame at equal error', description=(
          "seconds the path tracer needs to reach this method's error, per frame of the method"))
    reference_noise: Optional[float] = Field(...)
    reference_seconds: Optional[float] = Field(None)
    dipole_noise: Optional[float] = Field(None)
    scene: str = Field(..., title='scene')
    material: str = Field(..., title='material')
    variant: str = Field(..., title='variant', description='the method: a TSM variant, a variant file, a renderer or a plugin')
    reference: str = Field(...)
    reference_spp: Optional[int] = Field(...)
    signed_rel_error: list[float] = Field(..., title='signed err RGB', description=(
          'mean signed relative error per channel over the object (method - reference) / reference'))
    signed_rel_error_stderr: Optional[list[Optional[float]]] = Field(None, title='its s.e.', description=(
          "one standard error of signed_rel_error per channel, from the reference's variance"))
    significant: Optional[bool] = Field(None)
    silhouette_policy: Optional[Any] = Field(None)
    pass_ms: Optional[dict] = Field(None)
    regime: str = Field(..., title='boundary', description=(
          "the boundary of the comparison: index_matched (eta = 1) or the material's own eta"))
    eta: Optional[float] = Field(None, description='eta both renderers used')
    reference_integrator: Optional[str] = Field(None)
    reference_omitted_source: Optional[float] = Field(None, description=(
          'largest per-channel fraction of the first-collision source the reference leaves out '
          '(refracted NEE), null when not applicable'))
    pareto_optimal: Optional[bool] = Field(None, title='Pareto', description=(
          'no other variant of this scene and material is both faster and more accurate (FLIP within '
          'the noise floor counts as a tie)'))
    metric_parameters: Optional[dict] = Field(None, description=(
          'the parameters each metric used (SSIM window and HDR scale, FLIP mode and exposures, '
          'pointwise epsilon), as metrics.compare returned them'))
    method_kind: Optional[str] = Field(None, description=(
          'built-in TSM variant, variant file, external renderer command, in-process plugin'))
    method_hash: Optional[str] = Field(None, description=(
          "sha256 of the method's settings (variant switches, or the command line)"))
    frame_ms_source: Optional[str] = Field(None)
    frame_ms_spread: Optional[list[float]] = Field(None, description=(
          'min and max frame ms over the frames timed (timings are noisy)'))
    dominant: Optional[str] = Field(None, title='dominant part', description=(
          'the largest part of the signed split by mean magnitude over R, G, B: approximation (method'
          " vs the integral with its profile), profile (that integral vs the exact profile's) or "
          "geometry (the exact profile's integral vs the path tracer); '–' without a path tracer"))
    maps: Optional[dict] = Field(None, description="paths of this record's EXRs, FLIP maps and strips")
    versions: Optional[dict] = Field(None, description="the method's and the reference's versions")
    signed: Optional[float] = Field(None, description='largest absolute signed relative error over R, G, B')
    noise_floor_signed: Optional[float] = Field(None, description=(
          "the same between the reference's two halves"))
    noise_floor_rel_rmse: Optional[float] = Field(None)
    split_signed: Optional[dict] = Field(None, description=(
          'the signed relative error per channel as approximation + profile + geometry parts, which '
          'add up to it; model = profile + geometry'))
    validity: Optional[dict] = Field(None, description=(
          "the object's thickness in transport mean free paths and whether diffusion holds "
          '(harness/scene/validity.py)'))
    coverage_check: Optional[dict] = Field(None, description=(
          "external renderers: their coverage against the scene's"))
    metrics_undefined: Optional[str] = Field(None, description='why the metrics are None, when they are')
    rank_disagreement: Optional[dict] = Field(None, description=(
          "metrics under which the method's rank differs from its FLIP rank"))
    sweep: Optional[dict] = Field(None, description="for a sweep's records: {key, value, index[, name]}")
    profile: Optional[str] = Field(None, description=(
          "the model the method's approximation part is measured against: a diffusion profile "
          "(harness/physics/profiles), with `+single` where the method adds the single-scattering term"))
    geometry_by_class: Optional[dict] = Field(None, description=(
          "the geometry part of split_signed as parts per light-path class that add up to it (single, "
          "multiple_and_internal_reflection, reentry: {part, stderr, what}), from the case's cached class shares; "
          "None without them (harness/evaluate/requirements.geometry_by_class)"))
    profile_error_flip: Optional[float] = Field(None, title='profile FLIP', description=(
          "FLIP of the integral with the method's profile against the integral with `exact`"))
    geometry_error_flip: Optional[float] = Field(None, title='geometry FLIP', description=(
          'FLIP of the integral with `exact` against the path tracer'))
    noise_floor_profile_flip: Optional[float] = Field(None, description=(
          "the larger of the two integrals' own FLIP noise floors"))
    noise_floor_geometry_flip: Optional[float] = Field(None, description=(
          "the larger of the exact integral's and the path tracer's FLIP noise floors"))
    flag_precision_geometry: Optional[float] = Field(None, description=(
          "concavity flags' precision on pixels whose geometry-part FLIP exceeds "
          'flag_high_error_threshold_flip'))
    flag_recall_geometry: Optional[float] = Field(None, description="concavity flags' recall on those pixels")
    profile_ladder: Optional[list] = Field(None, description=(
          'every integrated profile against the path tracer, per scene x material'))
    approx_flip: Optional[float] = Field(None, description=(
          'approx_error_flip under its gateable name (metric_registry.PART_METRICS)'))
    approx_signed: Optional[float] = Field(None, title='approx |signed|', description=(
          "the largest absolute signed relative error over R, G, B against the exact integral of the "
          "method's own model (its profile, plus single scattering where it adds it): the part an "
          "implementer controls (gateable)"))
    noise_floor_approx_signed: Optional[float] = Field(None, description=(
          'the same between the halves of that integral'))
    profile_signed: Optional[float] = Field(None, description='the largest absolute profile part of split_signed (gateable)')
    noise_floor_profile_signed: Optional[float] = Field(None, description="two standard errors of that part")
    geometry_signed: Optional[float] = Field(None, description='the largest absolute geometry part of split_signed (gateable)')
    noise_floor_geometry_signed: Optional[float] = Field(None, description="two standard errors of that part")
    noise_floor_approx_flip: Optional[float] = Field(None, title='its floor', description=(
          "FLIP noise floor of the integral the approximation part is measured against (the method's "
          'own model)'))


def record_schema() -> dict:
    """The JSON Schema of one record, generated from `Record`."""
    return Record.model_json_schema()


def column_titles() -> dict:
    """{field: short column title} for the fields that declare one (the CLI's and the page's tables)."""
    return {name: f.title for name, f in Record.model_fields.items() if f.title}


def column_descriptions() -> dict:
    """{field: what it means} for the fields that say (the page's column tooltips)."""
    return {name: f.description for name, f in Record.model_fields.items() if f.description}



# ------------------------------------------------------------------ CSV
CSV_SKIPPED = ("maps", "frame_ms_all", "validity.path_classes")   # file paths and long series: in the JSON


def flatten(record: dict, prefix: str = "") -> dict:
    """One record as flat scalar columns: a nested table as `table.key`, a per-channel list of 3
    as `key.r`, `key.g`, `key.b`, any other list as its JSON text; CSV_SKIPPED left out."""
    import json

    out = {}
    for k, v in record.items():
        name = f"{prefix}{k}"
        if name in CSV_SKIPPED:
            continue
        if isinstance(v, dict):
            out.update(flatten(v, f"{name}."))
        elif isinstance(v, (list, tuple)) and len(v) == 3 and all(isinstance(x, (int, float)) or x is None for x in v):
            out.update({f"{name}.{c}": x for c, x in zip("rgb", v)})
        elif isinstance(v, (list, tuple)):
            out[name] = json.dumps(v, default=str)
        else:
            out[name] = v
    return out


def csv_text(records: list[dict]) -> str:
    """The records as CSV: a header of every flattened column (in order of first appearance),
    one row per record; an absent or undefined value is an empty cell."""
    import csv
    import io
    import math

    rows = [flatten(r) for r in records]
    cols = list(dict.fromkeys(c for r in rows for c in r))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r.get(c) is None or (isinstance(r.get(c), float) and not math.isfinite(r[c])) else r[c]
                    for c in cols])
    return buf.getvalue()
