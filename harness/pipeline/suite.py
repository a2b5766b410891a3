"""Suites: a named set of scenes, materials, methods, profiles, sweeps and a gate, in one TOML file
(scenes/suites/*.toml), validated like a scene spec: an unknown key, a wrong type, an unknown
material, variant or metric is an error naming the file and the key."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from pydantic import Field, field_validator

from harness.core import names, settings
from harness.core.errors import HarnessError
from harness.evaluate import metric_registry
from harness.methods import external, registry as methods
from harness.physics import materials as materials_mod, profiles as prof
from harness.pipeline import sweep as sweep_mod
from harness.scene import spec as spec_mod
from harness.scene.meshes import PROJECT_ROOT

SUITES_DIR = PROJECT_ROOT / "scenes" / "suites"


@dataclass(frozen=True)
class Suite:
    name: str
    scenes: list
    materials: list
    variants: list
    reference_spp: int
    reference_seconds: float | None
    dipole_samples: int | None
    renderers: dict = None          # name -> harness.methods.external.ExternalRenderer ([[renderers]])
    base_dir: Path | None = None    # the suite file's folder: variant files and commands are relative to it
    gate: dict = None               # [gate]: metric -> absolute fail threshold (harness.evaluate.thresholds)
    sweeps: list = None             # [[sweeps]]: SweepSpec, scene resolved against the suite's folder
    profiles: list | None = None    # the profile ladder (None: every profile)
    gates: list = None              # [[gates]]: scoped gates, {"methods", "fail", "reason"} each

    def all_gates(self) -> list[dict]:
        """[gate] (every method) and the [[gates]] (each its methods), as judge_gates takes them."""
        out = [{"methods": None, "fail": dict(self.gate), "reason": ""}] if self.gate else []
        return out + list(self.gates or [])


class RendererSpec(spec_mod._Strict):
    """One `[[renderers]]` entry: an external renderer (harness/methods/external.py, the protocol)."""

    name: str = Field(..., description="the method's name in records and the report")
    command: str = Field(..., description="command template: {scene_json} {out_exr} {out_json} {workdir} {python}; "
                                          "run in the suite file's folder")
    timeout_s: float = Field(600.0, gt=0, description="seconds per image before it is killed")


class GateSpec(spec_mod._Strict):
    """One `[[gates]]` entry: fail thresholds that judge only the methods it names. The nightly
    gates each method's approximation part (approx_signed: the method against the exact
    integral of its own model) where that part is what an implementer controls."""

    methods: tuple[str, ...] = Field(..., min_length=1, description="the methods this gate judges (the suite's)")
    fail: dict[str, float] = Field(..., min_length=1, description="metric = absolute fail threshold, as in [gate]")
    reason: str = Field("", description="why these methods and thresholds (shown beside the verdicts)")

    @field_validator("fail")
    @classmethod
    def _known_fail_metrics(cls, v):
        return _check_thresholds(v)


def _check_thresholds(v: dict) -> dict:
    import math

    for k, t in v.items():
        if k not in metric_registry.GATEABLE:
            raise ValueError(f"unknown metric {k!r}; known: {', '.join(metric_registry.GATEABLE)}")
        if not (math.isfinite(t) and t >= 0):
            raise ValueError(f"{k} = {t}: a threshold is a finite number >= 0")
    return v


class SweepSpec(spec_mod._Strict):
    """One `[[sweeps]]` entry: a scene with one parameter varied (harness/pipeline/sweep.py)."""

    name: str = Field(..., description="the sweep's name (its folder under sweeps/)")
    scene: str = Field(..., description="the scene spec, relative to the suite file")
    vary: str = Field(..., description="KEY=VALUES, as `tsmh sweep --vary` takes it")
    variants: Optional[tuple[str, ...]] = Field(None, description="methods; default: the suite's")
    materials: Optional[tuple[str, ...]] = Field(None, description="materials; default: the scene's")
    reference_spp: Optional[int] = Field(None, ge=2, description="reference budget per step; default: the suite's")


class SuiteSpec(spec_mod._Strict):
    """A suite file, validated like a scene spec: unknown keys, wrong types and unknown
    materials or variants are errors naming the file and the key."""

    description: str = ""
    scenes: tuple[str, ...] = Field(..., min_length=1, description="scene spec paths, relative to the suite file")
    materials: tuple[str, ...] = ()
    variants: tuple[str, ...] = ("paper",)
    reference_spp: int = Field(settings.REFERENCE_SPP, ge=2, description="budget of a reference that is not cached (>= 2 passes)")
    reference_seconds: Optional[float] = Field(None, gt=0)
    dipole_samples: int | None = Field(None, ge=1)   # None: the integrator picks its strategy
    profiles: tuple[str, ...] = Field((), description="diffusion profiles of the ladder (default: all of "
                                                      "harness/physics/profiles; dipole and exact are always integrated)")
    renderers: tuple[RendererSpec, ...] = Field((), description="external renderers; each is also a method unless "
                                                                 "`variants` names them")
    sweeps: tuple[SweepSpec, ...] = Field((), description="series of one parameter (the paper's Figs. 7-9): "
                                                          "[[sweeps]] name, scene, vary, [variants, materials, "
                                                          "reference_spp]")
    gate: dict[str, float] = Field({}, description="absolute fail thresholds, metric = value (e.g. flip = 0.6, "
                                                   "signed = 0.25): a record worse than one fails the report; one the "
                                                   "reference's noise floor cannot decide is UNDECIDED, not a pass")

    gates: tuple[GateSpec, ...] = Field((), description="[[gates]] methods = [...], fail = {metric = value}, "
                                                         "reason = \"...\": a gate that judges only those methods")

    @field_validator("gate")
    @classmethod
    def _known_gate_metrics(cls, v):
        return _check_thresholds(v)

    @field_validator("materials")
    @classmethod
    def _known_materials(cls, v):
        return tuple(materials_mod.check_name(m) for m in v)


def _refuse_repeats(p: Path, key: str, items: list) -> None:
    """A suite that lists a scene, material or method twice would weigh it twice: refused."""
    seen = set()
    for i, x in enumerate(items):
        if x in seen:
            raise spec_mod.SpecError(p, [(f"{key}[{i}]", f"{x} is listed twice; list each once")])
        seen.add(x)


def check_scene_names_apart(scene_paths: list, error) -> None:
    """Scenes whose names (the `name` key, else the file's stem) are equal would share one set of
    output files, the second overwriting the first: `error(message)` is raised, naming both files
    and the fix. The specs are read without their meshes (cheap)."""
    by_name = {}
    for s in scene_paths:
        name = spec_mod.load(s, check_mesh=False).name
        if name in by_name:
            raise error(f"{by_name[name]} and {s} are both named {name!r}, so their images and page sections "
                        "would be one; give one of them another `name = \"...\"` (or rename its file)")
        by_name[name] = s


def _resolve_methods(p: Path, key: str, variants: list, renderers: dict) -> None:
    try:
        methods.resolve_all(variants, renderers, p.parent.resolve())
    except spec_mod.SpecError:
        raise
    except HarnessError as e:
        raise spec_mod.SpecError(p, [(key, str(e))]) from None


def _load_sweeps(p: Path, ss: SuiteSpec, renderers: dict) -> list:
    """The [[sweeps]] entries checked as completely as the run will check them, before any work:
    names (apart from each other), KEY=VALUES, the scene file, the methods and materials."""
    sweeps, seen = [], {}
    for i, sw in enumerate(ss.sweeps):
        where = f"sweeps[{i}]"
        try:
            names.check(sw.name, "name")
            sweep_mod.parse_vary(sw.vary)
        except HarnessError as e:
            raise spec_mod.SpecError(p, [(where, str(e))]) from None
        if sw.name in seen:
            raise spec_mod.SpecError(p, [(f"{where}.name", f"{sw.name!r} is also the name of sweeps[{seen[sw.name]}]: "
                                                          "the two would share one folder; name them apart")])
        seen[sw.name] = i
        sp = (p.parent / sw.scene).resolve()
        if not sp.is_file():
            raise spec_mod.SpecError(p, [(f"{where}.scene", f"{sp}: no such scene file")])
        if sw.variants is not None:
            if not sw.variants:
                raise spec_mod.SpecError(p, [(f"{where}.variants", "empty: name at least one method, or leave the key "
                                                                   "out to use the suite's")])
            _refuse_repeats(p, f"{where}.variants", list(sw.variants))
            _resolve_methods(p, f"{where}.variants", list(sw.variants), renderers)
        for j, m in enumerate(sw.materials or ()):
            try:
                materials_mod.check_name(m)
            except (HarnessError, ValueError) as e:
                raise spec_mod.SpecError(p, [(f"{where}.materials[{j}]", str(e))]) from None
        sweeps.append(sw.model_copy(update={"scene": str(sp)}))
    return sweeps


def load_suite(name_or_path: str) -> Suite:
    p = Path(name_or_path)
    if not p.suffix:
        p = SUITES_DIR / f"{name_or_path}.toml"
    if not p.is_file():
        known = ", ".join(sorted(x.stem for x in SUITES_DIR.glob("*.toml")))
        what = "is a directory" if p.is_dir() else "no such suite"
        raise HarnessError(f"{p}: {what} (known suites: {known}, or give a suite TOML file)")
    d = spec_mod.read_toml(p, "a suite")
    ss = spec_mod.validate(SuiteSpec, d, p, unknown_key=f"unknown key; allowed: {', '.join(SuiteSpec.model_fields)}")
    scenes = [str((p.parent / s).resolve()) for s in ss.scenes]
    for s in scenes:
        if not Path(s).is_file():
            raise spec_mod.SpecError(p, [("scenes", f"{s}: no such scene file")])
    _refuse_repeats(p, "scenes", scenes)
    _refuse_repeats(p, "materials", list(ss.materials))
    _refuse_repeats(p, "variants", list(ss.variants))
    check_scene_names_apart(scenes, lambda msg: spec_mod.SpecError(p, [("scenes", msg)]))
    renderers = {}
    for i, r in enumerate(ss.renderers):
        try:
            if r.name in renderers:
                raise HarnessError(f"renderer {r.name} declared twice")
            renderers[r.name] = external.ExternalRenderer(r.name, r.command, r.timeout_s, str(p.parent.resolve()),
                                                          declared_in=f"{p}: renderers[{i}]")
        except HarnessError as e:
            raise spec_mod.SpecError(p, [(f"renderers[{i}]", str(e).split(": ", 2)[-1])]) from None
    variants = list(ss.variants) + [n for n in renderers if n not in ss.variants]
    if not variants:
        raise spec_mod.SpecError(p, [("variants", "no method to compare: name at least one (e.g. variants = "
                                                  "[\"paper\"]) or declare a [[renderers]] entry")])
    _resolve_methods(p, "variants", variants, renderers)
    sweeps = _load_sweeps(p, ss, renderers)
    try:
        ladder = prof.parse_models(",".join(ss.profiles)) if ss.profiles else None
    except ValueError as e:
        raise spec_mod.SpecError(p, [("profiles", str(e))]) from None
    gates = []
    for i, g in enumerate(ss.gates):
        for j, m in enumerate(g.methods):
            if m not in variants:
                raise spec_mod.SpecError(p, [(f"gates[{i}].methods[{j}]", f"{m!r} is not one of the suite's methods "
                                                                          f"({', '.join(variants)}); a gate judges "
                                                                          "the suite's own records")])
        gates.append({"methods": list(g.methods), "fail": dict(g.fail), "reason": g.reason})
    return Suite(p.stem, scenes, list(ss.materials), variants, ss.reference_spp,
                 ss.reference_seconds, ss.dipole_samples, renderers, p.parent.resolve(), dict(ss.gate), sweeps, ladder,
                 gates=gates)
