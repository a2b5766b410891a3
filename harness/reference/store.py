"""The reference store: the references a run needs, read from their entries
(harness/reference/entries.py: the one owner of their keys, reads and writes) or rendered.
Both references are stored alike: the straight-path integral's two halves are its accumulator
passes.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.core import settings
from harness.reference import straight_path, mitsuba, rates
from harness.reference.accumulate import Accumulator, Reference
from harness.reference.entries import Entries, accumulator_shapes, mitsuba_key
from harness.reference.mitsuba import Budget
from harness.scene import spec as spec_mod


def seconds_to_noise(ref: Reference, target: float) -> float:
    """Path-tracer seconds to reach relative noise `target`, from noise ~ 1/sqrt(time)."""
    n, t = ref.sidecar.get("relative_noise", np.inf), ref.sidecar.get("seconds", np.nan)
    return float(t * (n / target) ** 2) if np.isfinite(n) and target > 0 else float("nan")


def held(acc: Accumulator, meta: dict) -> dict:
    """The entry's metadata with what the arrays themselves say in place of what it claims: the
    sample count, the passes, their seeds and the relative noise are derived from the
    accumulator, so an entry can never report more samples or less noise than it holds."""
    return {**meta, "spp": acc.spp, "passes": acc.passes, "seeds": acc.seeds,
            "relative_noise": acc.relative_noise(mitsuba.object_mask_from(acc))}


@dataclass(frozen=True)
class ReferenceStore(Entries):
    """The references a run needs: `Entries` (keys, reads, writes, the run's memo) with the
    rendering on top: the path-traced reference read or rendered to a budget, the missing ones
    rendered in one fan-out, estimates, the straight-path integrals, and `build`."""

    # ------------------------------------------------------------------ the path tracer
    def _mitsuba_hit(self, scene, budget: Budget | None = None):
        return self.load(self.mitsuba_key(scene, budget.seed if budget else 0), accumulator_shapes(scene), scene)

    def mitsuba(self, scene, budget: Budget | None = None, render_missing: bool = True, progress: bool = True):
        """The Mitsuba reference: the stored entry when it meets `budget` (or no budget is
        given); else rendered or refined to the budget. None when nothing is stored and
        render_missing is False."""
        hit = self._mitsuba_hit(scene, budget)
        if hit is not None:
            acc = Accumulator.from_arrays(hit[0])
            if budget is None or not self.needs_render(scene, budget) or not render_missing:
                return Reference(acc.mean(), acc.variance_of_mean(), (acc.half(0), acc.half(1)), held(acc, hit[1]))
        if not render_missing:
            return None
        # mitsuba.render picks up the stored passes itself and adds to them
        self._forget(self.mitsuba_key(scene, budget.seed if budget else 0))
        return mitsuba.render(scene, budget or Budget(), progress=progress, cache_root=self.root)

    def needs_render(self, scene, budget: Budget | None) -> bool:
        """True when no stored Mitsuba reference meets `budget` (any stored one does if None)."""
        hit = self._mitsuba_hit(scene, budget)
        if hit is None:
            return True
        if budget is None:
            return False
        acc = Accumulator.from_arrays(hit[0])
        spent = budget.seconds is not None and float(hit[1].get("seconds") or 0.0) >= budget.seconds and acc.passes >= 2
        return acc.spp < budget.spp and not spent

    def check_requests(self, scenes, budget: Budget | None, force: bool = False) -> None:
        """Refuse (mitsuba.check_request) before any work a reference to render that no machine
        here would finish: every scene whose stored reference falls short of `budget`."""
        budget = budget or Budget()
        for s in scenes:
            if self.needs_render(s, budget):
                mitsuba.check_request(s, budget, force)

    def estimate(self, scenes, budget: Budget | None, probe: bool = False) -> list[dict]:
        """Per scene whose Mitsuba reference is missing or short of `budget`: {scene, have_spp,
        want_spp, seconds, how}. The rate is the scene's own from its cached entry when one
        exists (seconds per sample it took); else, with `probe`, a probe (`mitsuba.probe`: small
        passes on the scene, mesh cost included); else the stored references' rates
        (harness/reference/rates.py: nothing rendered; seconds None where none is stored)."""
        budget = budget or Budget()
        costs = None
        out = []
        for s in scenes:
            if not self.needs_render(s, budget):
                continue
            hit = self._mitsuba_hit(s, budget)
            have = Accumulator.from_arrays(hit[0]).spp if hit is not None else 0
            if hit is not None and hit[1].get("seconds") and have:
                passes = max(int(hit[1].get("passes") or 1), 1)
                rate = {"spp_s": float(hit[1]["seconds"]) / have, "pass_s": 0.0}
                how = f"its cached entry ({have:,} spp in {float(hit[1]['seconds']):.0f} s over {passes} passes)"
                setup = 0.0
            elif not probe:
                costs = rates.stored_costs(self.roots()) if costs is None else costs
                rate = rates.rate_from_stored(s, mitsuba.choose_settings(s).integrator, costs)
                how = rate["how"] if rate else "nothing stored to estimate from; --probe measures the scene"
                setup = 0.0
            else:
                rate = mitsuba.probe(s, pass_spp=budget.spp_per_pass)
                pw, ph = rate.get("probe_resolution", rate["resolution"])
                at = "" if [pw, ph] == list(rate["resolution"]) else f" at {pw} x {ph}, scaled by pixels"
                how = (f"a probe on the scene{at} (passes of {rate['probe_spp'][0]} and {rate['probe_spp'][1]} spp: "
                       f"{rate['spp_s']:.3g} s per spp, {rate['pass_s']:.2g} s per pass; setup "
                       f"{rate['setup_s']:.0f} s)")
                setup = rate["setup_s"]
            out.append({"scene": s.name, "material": s.medium.name, "have_spp": have, "want_spp": budget.spp,
                        "seconds": setup + mitsuba.estimate_seconds(rate, budget, have) if rate else None,
                        "how": how})
        return out

    def estimate_seconds(self, scenes, budget: Budget | None) -> tuple[int, float | None]:
        """(references to render, expected seconds) for the scenes whose reference is missing."""
        rows = self.estimate(scenes, budget)
        known = [r["seconds"] for r in rows if r["seconds"] is not None]
        return len(rows), (sum(known) if known else None)

    def render_missing(self, scenes, budget: Budget | None, executor=None, progress: bool = True) -> int:
        """Render every missing or too-shallow reference in one fan-out over `executor`."""
        todo = [s for s in scenes if self.needs_render(s, budget)]
        for s in todo:
            self._forget(self.mitsuba_key(s, budget.seed if budget else 0))
        if todo:
            mitsuba.render_many(todo, budget or Budget(), executor=executor, progress=progress, cache_root=self.root)
        return len(todo)

    def class_reference(self, scene, geom=None):
        """The stored reference of `scene` (a class scene: harness.evaluate.requirements) with its
        light-path classes, as a Reference with `paths`; None when there is none, or it carries no
        classes, or the boundary has none (nothing is rendered)."""
        try:
            st = mitsuba.with_path_classes(scene, mitsuba.choose_settings(scene))
            hit = self.load(mitsuba_key(scene, st, geom), accumulator_shapes(scene), scene)
        except Exception:   # a boundary without classes, an unreadable entry: no classes to show
            return None
        if hit is None or mitsuba.PATHS_PREFIX + "s1" not in hit[0]:
            return None
        acc = Accumulator.from_arrays(hit[0])
        paths = Accumulator.from_arrays(mitsuba.unprefixed(hit[0]))
        return Reference(acc.mean(), acc.variance_of_mean(), (acc.half(0), acc.half(1)), dict(hit[1], spp=int(acc.spp)),
                         {"names": list(hit[1].get("path_classes") or mitsuba.refracted_nee.PATH_CLASSES),
                          "mean": paths.mean(), "variance": paths.variance_of_mean()})

    # ------------------------------------------------------------------ the dipole
    def has_dipole(self, scene, samples: int | None = None, profile: str = "dipole") -> bool:
        """Whether the integral `dipole(scene, samples, profile=profile)` would be read, not built
        (its entry's files are there; a corrupt one would still be rebuilt)."""
        target = None if samples is not None else settings.DIPOLE_TARGET_NOISE
        key = self.dipole_key(scene, samples, 0, profile, None, target)
        return any((r / f"{key}.npz").is_file() and (r / f"{key}.json").is_file() for r in self.roots())

    def dipole(self, scene, samples: int | None = None, seed: int = 0, progress: bool = True, profile: str = "dipole",
               probes: int | None = None, target_noise: float | None = settings.DIPOLE_TARGET_NOISE) -> Reference:
        """The straight-path integral with `profile` (cached by everything that decides it).
        `target_noise` refines it only where the sample count is the integrator's own choice:
        an explicit `samples` (a suite's dipole_samples) is a budget and is kept."""
        if samples is not None:
            target_noise = None
        key = self.dipole_key(scene, samples, seed, profile, probes, target_noise)
        w, h = scene.camera.resolution
        hit = self.load(key, {k: (h, w, 3) for k in ("mean", "var", "h0", "h1")}, scene)
        if hit is not None:
            a = hit[0]
            return Reference(a["mean"], a["var"], (a["h0"], a["h1"]), hit[1])
        r = straight_path.render(scene, samples, seed, progress=progress, profile=profile, probes=probes,
                          target_noise=target_noise)
        self.save(key, {"mean": r.mean, "var": r.variance, "h0": r.halves[0], "h1": r.halves[1]}, r.sidecar)
        return r


def build(suite, into, budget: Budget, scenes=None, materials=None, log=print, progress: bool = False,
          paths_resolution: int | None = None) -> list[dict]:
    """Render (or refine) the Mitsuba references of a suite's scenes x materials into the store
    folder `into` (e.g. scenes/references, the committed ones), each until the budget's
    `target_noise` or `seconds` of rendering (cumulative with what is already there; its `spp`
    is a cap, its `spp_per_pass` the pass size). `suite`: a loaded suite
    (harness.pipeline.suite.load_suite: the store does not read suite files). `scenes`/`materials`
    narrow it (scene file stems, material names). `progress`: a bar on a terminal, else a line per
    merged pass on stderr (a build at 128 x 128 runs for hours). `paths_resolution`: instead, the
    small references that carry each case's light-path classes, at that resolution (the report
    reads them). Returns one row per reference."""
    store = ReferenceStore(Path(into))
    rows = []
    for sp in suite.scenes:
        if scenes and Path(sp).stem not in scenes:
            continue
        base = spec_mod.load(sp)
        for m in suite.materials or [None]:
            if materials and m not in materials:
                continue
            sc = base.with_material(m) if m else base
            if paths_resolution:
                sc = sc.with_resolution(paths_resolution)
            r = mitsuba.render(sc, budget, progress=progress, cache_root=store.root, path_classes=bool(paths_resolution))
            sd = r.sidecar
            row = {"scene": sc.name, "material": sc.medium.name, "spp": sd["spp"], "seconds": sd["seconds"],
                   "relative_noise": sd["relative_noise"],
                   "left_out": (sd.get("beams") or {}).get("omitted", {}).get("fraction")}
            rows.append(row)
            log(f"{row['scene']} {row['material']}: {row['spp']} spp, {row['seconds']:.0f} s, "
                f"noise {row['relative_noise']:.2%}" + (f", left out {max(row['left_out']):.2g}" if row["left_out"] else ""))
    return rows


DEFAULT = ReferenceStore()
