"""Mitsuba 3 volumetric path-traced reference (the physics): passes as tasks, the job loop that
merges them into the cache, probes, and the sidecar.

Elsewhere: the budget and the refusal of requests too large in `budget.py`; the per-scene rules (variant, integrator, boundary, roulette) in `mitsuba_rules.py`;
the scene conversion and XML export in `mitsuba_scene.py`; the smooth-dielectric integrator in
`refracted_nee/`; accumulation (mean, variance, halves) and `Reference` in `accumulate.py`.
"""
from __future__ import annotations

import math
import platform
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from harness.core.errors import HarnessError
from harness.core.executor import InlineExecutor
from harness.reference import beam_cache, passes, refracted_nee
from harness.reference.passes import (RENDERER_VERSION, PassResult, PassTask, set_mitsuba_variant,  # noqa: F401  (re-exported)
                                      worker_versions)
from harness.reference.accumulate import Accumulator, Reference  # noqa: F401  (re-exported)
from harness.reference.entries import Entries, accumulator_shapes, mitsuba_key  # noqa: F401  (re-exported)

# the rules and the scene conversion live in their own modules; re-exported for callers
from harness.reference.mitsuba_rules import (  # noqa: F401
    MitsubaSettings,
    choose_settings,
    choose_mitsuba_variant,
    gpu_present,
    is_grey,
    rr_depth,
    with_path_classes,
)
from harness.reference.mitsuba_scene import (  # noqa: F401
    _instantiate,
    _mesh_file,
    clip_planes,
    export_xml,
    medium_dict,
    origin_shift,
    scene_dict,
)
from harness.scene.case import scene_geometry
from harness.scene.meshes import Geometry
from harness.scene import case as case_mod


from harness.reference.budget import (MAX_GUESSED_SECONDS, MIN_PASSES, MIN_TARGET_NOISE,  # noqa: F401
                                      SAMPLES_PER_SECOND_GUESS, Budget, check_request, estimate_seconds)


def object_mask_from(acc: Accumulator) -> np.ndarray:
    return acc.mean().max(axis=-1) > 0


PILOT_PASSES = 4   # passes at uniform channel probabilities before a job chooses its own
CARRIED_META = ("work", "light_splats", "light_fraction_from", "channel_pdf_from")   # kept when a cached entry is refined
PATHS_PREFIX = "paths."   # the light-path classes' accumulator arrays in a cache entry


def unprefixed(arrays: dict, prefix: str = PATHS_PREFIX) -> dict:
    """The arrays of a cache entry stored under `prefix`, without it (the path classes' accumulator)."""
    return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}


# What a render does with the cache: "use" reads what is stored and stores every merged pass;
# "fresh" starts over (reads nothing) and stores every merged pass; "off" neither reads nor stores.
CACHE_MODES = ("use", "fresh", "off")


class _Job:
    """One reference being rendered: its accumulator, budget and the passes in flight."""

    def __init__(self, scene, budget, settings, cache_mode: str, cache_root):
        if cache_mode not in CACHE_MODES:
            raise ValueError(f"cache mode {cache_mode!r}: one of {CACHE_MODES}")
        self.scene, self.budget, self.settings = scene, budget, settings
        self.use_cache, self.entries = cache_mode != "off", Entries(cache_root)
        self.cached_spp = 0
        geom = scene_geometry(scene, require_closed=True)
        self.key = mitsuba_key(scene, settings, geom, budget.seed)
        h, w = scene.camera.resolution[1], scene.camera.resolution[0]
        self.acc, self.seconds = Accumulator((h, w, 3)), 0.0
        hit = None
        self.notes: list[str] = []
        if cache_mode == "use":
            hit = self.entries.load(self.key, accumulator_shapes(scene), scene)
            hit = self._classes_of_hit(hit)
            if hit is not None:
                self.acc, self.seconds = Accumulator.from_arrays(hit[0]), float(hit[1].get("seconds", 0.0))
                self.cached_spp = self.acc.spp
        self.paths = Accumulator((4, h, w, 3)) if self.settings.path_classes else None
        if hit is not None and self.paths is not None:
            self.paths = Accumulator.from_arrays(unprefixed(hit[0]))
        settings = self.settings
        d = scene_dict(scene, settings, geom)
        self.extra = {}
        if hit is not None:   # what a cached reference recorded of its choices and work stays with it
            self.extra.update({k: hit[1][k] for k in CARRIED_META if k in hit[1]})
        self.extra["replica_seed"] = int(budget.seed)   # 0: the reference; else an independent replica
        if settings.integrator == refracted_nee.NAME:
            self.extra["beams"] = beam_summary(scene, geom)
        if self.paths is not None:   # in every checkpoint's sidecar: the classes' names, in the arrays' order
            self.extra["path_classes"] = list(refracted_nee.PATH_CLASSES)
        ply = Path(d["object"]["filename"])
        self.ply_bytes, self.ply_name = ply.read_bytes(), ply.name
        d["object"] = dict(d["object"], filename="")
        self.scene_dict = d
        self.pending: dict[int, PassResult] = {}
        self.workers: dict[str, int] = {}  # the hosts that rendered this run's passes: passes each
        self.planned = self.acc.passes
        self.planned_spp = self.acc.spp
        self.channel_pdf = None if self.adapts_channels() else refracted_nee.UNIFORM_CHANNELS
        if hit is not None and self.adapts_channels() and hit[1].get("channel_pdf"):   # chosen when it was rendered
            self.channel_pdf = tuple(hit[1]["channel_pdf"])
        self._choose_channels()
        self.extra["channel_pdf"] = self.channel_pdf
        # light paths per camera sample: chosen after the pilot passes, kept when a cached one is refined
        self.pilot_parts: dict[int, tuple] = {}
        self.light_fraction = 1.0 if not self.adapts_light() else None
        if hit is not None and self.adapts_light():
            self.light_fraction = float(hit[1].get("light_fraction", 1.0)) if (
                "light_fraction" in hit[1] or self.acc.passes >= PILOT_PASSES) else None
        self._choose_light()
        self.extra["light_fraction"] = self.light_fraction

    def _classes_of_hit(self, hit):
        """The cached entry as this job may refine it: one with path classes makes the job tally
        them too (so that they stay the classes of every pass); one without is not used when the
        classes are asked for (they must be rendered: from scratch, replacing it)."""
        from dataclasses import replace

        if hit is None or self.settings.integrator != refracted_nee.NAME:
            return hit
        has = PATHS_PREFIX + "s1" in hit[0] and int(hit[0].get(PATHS_PREFIX + "passes", -1)) == int(hit[0]["passes"])
        if has and not self.settings.path_classes:
            self.settings = replace(self.settings, path_classes=True)
        elif self.settings.path_classes and not has:
            self.notes.append(f"cached reference {self.key} has no light-path classes: they must be rendered, so it is "
                              "rendered anew with them (the cached one is replaced when the first pass is merged)")
            return None
        return hit

    def adapts_light(self) -> bool:
        """Whether this reference chooses its light paths per camera sample from its pilot passes
        (refracted NEE with its light-traced part)."""
        return self.settings.integrator == refracted_nee.NAME

    def _choose_light(self) -> None:
        """Once PILOT_PASSES passes are merged: r from the pilot passes' two parts (their variance
        over the object and their counted work, never their seconds: refracted_nee.light_fraction_of);
        1 if fewer than two pilot passes of this run split them (a cached pilot). The sidecar
        records r and what it was computed from (`light_fraction_from`)."""
        if self.light_fraction is not None or self.acc.passes < PILOT_PASSES:
            return
        recs = [self.pilot_parts[i] for i in sorted(self.pilot_parts)]
        r, inputs = 1.0, {"rule": "1: fewer than two pilot passes of one size split their parts (a cached pilot)"}
        if len(recs) >= 2 and len({rec[3] for rec in recs}) == 1:   # passes of one size
            light = np.stack([rec[1] for rec in recs]).astype(np.float64)
            r, inputs = refracted_nee.light_fraction_of(np.stack([rec[0] for rec in recs]) - light, light,
                                                        [rec[2] for rec in recs])
        self.light_fraction = r
        self.extra["light_fraction"] = r
        self.extra["light_fraction_from"] = inputs
        self.pilot_parts.clear()

    def _count_work(self, p: PassResult) -> None:
        """The sidecar's counted work (summed over the passes, cached ones included) and how the
        light-traced parts were summed."""
        if p.work is None:
            return
        total = self.extra.setdefault("work", {})
        for k, v in p.work.items():
            total[k] = int(total.get(k, 0)) + int(v)
        modes = set(self.extra.get("light_splats", [])) | {p.splat}
        self.extra["light_splats"] = sorted(modes)

    def adapts_channels(self) -> bool:
        """Whether this reference chooses its free-flight channel probabilities from its pilot
        passes (refracted NEE on a chromatic medium, settings.channel_pdf "auto")."""
        return (self.settings.integrator == refracted_nee.NAME and not is_grey(self.scene.medium)
                and self.settings.channel_pdf == "auto")

    def _choose_channels(self) -> None:
        """Once PILOT_PASSES passes are merged: q from their per-channel variance over the object
        (the same choice whatever executor ran them: passes merge in order and later passes wait)."""
        if self.channel_pdf is None and self.acc.passes >= PILOT_PASSES:
            mask = object_mask_from(self.acc)
            var = self.acc.variance_of_mean()[mask].mean(0) if mask.any() else np.zeros(3)
            self.channel_pdf = refracted_nee.channel_pdf_from(var)
            self.extra["channel_pdf"] = self.channel_pdf
            self.extra["channel_pdf_from"] = {"channel_variance": [float(v) for v in var],
                                              "pilot_passes": int(self.acc.passes),
                                              "rule": "q_c proportional to sqrt(variance), floored at 0.1"}

    def noise(self) -> float:
        return self.acc.relative_noise(object_mask_from(self.acc))

    def done(self) -> bool:
        b, acc = self.budget, self.acc
        if acc.spp >= b.spp:
            return True
        if b.seconds is not None and self.seconds >= b.seconds and acc.passes >= 2:
            return True
        if b.target_noise is not None and acc.passes >= 4:
            return self.noise() <= b.target_noise
        return False

    def plan(self, k: int) -> list[PassTask]:
        """Up to k more passes (never beyond the spp budget)."""
        out = []
        b = self.budget
        while len(out) < k and self.planned_spp < b.spp:
            if (self.channel_pdf is None or self.light_fraction is None) and self.planned >= PILOT_PASSES:
                break   # the channel probabilities and the light paths wait for the pilot passes
            # at least two passes, so that both halves and the variance exist
            w, h = self.scene.camera.resolution
            i = self.planned
            full = b.pass_spp(w * h)
            # the pilot passes (uniform q, a light path per camera sample) are a quarter of a pass
            pilot = self.channel_pdf is None or self.light_fraction is None
            n = min(max(full // 4, 1) if pilot else full, max(b.spp // 2, 1), b.spp - self.planned_spp)
            out.append(PassTask(self.key, i, b.seed * 1_000_003 + i, int(n), self.settings.variant,
                                self.scene_dict, self.ply_bytes, self.ply_name,
                                self.channel_pdf or refracted_nee.UNIFORM_CHANNELS,
                                self.light_fraction or 1.0, split=self.light_fraction is None))
            self.planned += 1
            self.planned_spp += n
        return out

    def receive(self, r: PassResult) -> None:
        """Merge results strictly in pass order (so halves and sums are bit-identical to a
        sequential render), checkpointing to the cache after each merged pass."""
        self.pending[r.index] = r
        while self.acc.passes in self.pending:
            p = self.pending.pop(self.acc.passes)
            self.acc.add(p.image, p.spp, p.seed)
            if self.paths is not None:
                if p.classes is None:
                    raise HarnessError(f"pass {p.index} of reference {self.key} came back without its light-path classes")
                self.paths.add(p.classes, p.spp, p.seed)
            self.seconds += p.seconds
            self.workers[p.worker] = self.workers.get(p.worker, 0) + 1
            if p.light is not None and self.light_fraction is None:
                self.pilot_parts[p.index] = (p.image, p.light, p.work or {}, p.spp)
            self._count_work(p)
            self._choose_channels()
            self._choose_light()
            if self.use_cache:
                self.entries.save(self.key, self._arrays(),
                                  _meta(self.scene, self.settings, self.acc, self.seconds, self.noise(), self.extra))

    def _arrays(self) -> dict:
        """The cache entry's arrays: the accumulator's, and the path classes' under PATHS_PREFIX."""
        out = self.acc.to_arrays()
        if self.paths is not None:
            out.update({PATHS_PREFIX + k: v for k, v in self.paths.to_arrays().items()})
        return out

    def status(self) -> dict:
        """Whether the budget's target noise was reached, and what stopped the render."""
        b, n = self.budget, self.noise()
        reached = None if b.target_noise is None else bool(np.isfinite(n) and n <= b.target_noise)
        stop = ("target noise" if reached else "seconds" if b.seconds is not None and self.seconds >= b.seconds
                else "spp" if self.acc.spp >= b.spp else "unknown")
        return {"target_noise": b.target_noise, "target_reached": reached, "stopped_by": stop,
                "from_cache_spp": self.cached_spp, "rendered_on": sorted(self.workers),
                "passes_by_worker": dict(sorted(self.workers.items()))}

    def result(self) -> Reference:
        extra = dict(self.extra, **self.status())
        paths = None
        if self.paths is not None:
            paths = {"names": list(refracted_nee.PATH_CLASSES), "mean": self.paths.mean(),
                     "variance": self.paths.variance_of_mean()}
        meta = _meta(self.scene, self.settings, self.acc, self.seconds, self.noise(), extra)
        return Reference(self.acc.mean(), self.acc.variance_of_mean(), (self.acc.half(0), self.acc.half(1)), meta,
                         paths)


def _noise_text(n: float) -> str:
    return f"{n:.2%}" if np.isfinite(n) else "n/a (needs 2 passes)"


def render_many(scenes, budget: Budget = Budget(), *, executor=None, cache: str = "use", progress: bool = True,
                cache_root: Path | None = None, settings: MitsubaSettings | None = None,
                path_classes: bool = False) -> list[Reference]:
    """Render (or refine cached) references for several scenes until each meets the budget.

    Passes are tasks for `executor` (harness.core.executor; in-process when None), issued in rounds
    that keep every slot busy; the coordinating process alone merges them and writes the cache
    (atomically, after every merged pass), so an interrupted run keeps every pass that finished
    and two workers never write one entry. cache: one of CACHE_MODES. path_classes: also tally
    each image by light-path class (Reference.paths; the reference's key and mean are those it
    has without them). Progress lines go to stderr."""
    import sys

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    executor = executor or InlineExecutor()
    def settings_of(sc):
        st = settings or choose_settings(sc)
        return with_path_classes(sc, st) if path_classes else st

    jobs = [_Job(sc, budget, settings_of(sc), cache, cache_root) for sc in scenes]
    tty = progress and sys.stderr.isatty()
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    if progress:
        _say_cached(jobs, say)
    set_mitsuba_variant(jobs[0].settings.variant, jobs[0].settings.integrator) if jobs else None
    total = sum(max(budget.spp, j.acc.spp) for j in jobs)
    started = (time.perf_counter(), sum(j.acc.spp for j in jobs))
    prog = Progress(TextColumn("mitsuba references"), BarColumn(), TextColumn("{task.fields[info]}"),
                    TimeElapsedColumn(), TimeRemainingColumn(), disable=not tty, transient=False)
    with prog:
        bar = prog.add_task("", total=total, completed=sum(j.acc.spp for j in jobs), info="")
        while True:
            live = [j for j in jobs if not j.done()]
            if not live:
                break
            per_job = max(1, executor.slots // len(live))
            tasks = [t for j in live for t in j.plan(per_job)]
            if not tasks:
                break
            by_key = {j.key: j for j in live}

            def on_result(r: PassResult, stats: dict):
                job = by_key[r.key]
                job.receive(r)
                done_spp = sum(j.acc.spp for j in jobs)
                worst = max((j.noise() for j in jobs), default=float("inf"))
                info = (f"{stats['done']} done, {stats['running']} running, {stats['failed']} failed, "
                        f"{done_spp:,} spp, worst noise {_noise_text(worst)}")
                prog.update(bar, completed=done_spp, info=info)
                if progress and not tty:   # a log line per pass where nobody watches a bar
                    say(f"{job.scene.name}/{job.scene.medium.name}: pass {r.index}: {job.acc.spp:,} spp, "
                        f"{job.seconds:.0f} s, noise {_noise_text(job.noise())}{_eta_text(jobs, started)}")

            executor.run(passes.render_pass, tasks, on_result, log=say)
    out = [j.result() for j in jobs]
    if progress:
        _say_unmet(jobs, out, say)
    return out


def _say_cached(jobs, say) -> None:
    for j in jobs:
        for note in j.notes:
            say(f"{j.scene.name}/{j.scene.medium.name}: {note}")
        if j.cached_spp:
            say(f"{j.scene.name}/{j.scene.medium.name}: cached: {j.cached_spp:,} spp, {_noise_text(j.noise())} noise, "
                f"{j.seconds:.0f} s when rendered" + (" (meets the budget)" if j.done() else "; refining"))


def _say_unmet(jobs, refs, say) -> None:
    for j, r in zip(jobs, refs):
        st = r.sidecar
        if st.get("target_reached") is False:
            say(f"{j.scene.name}/{j.scene.medium.name}: target noise {st['target_noise']:.2%} NOT reached: stopped by "
                f"{st['stopped_by']} at {st['spp']:,} spp, noise {_noise_text(st['relative_noise'])}")


# The probe: after the scene's setup (tables, camera grid, and a first untimed 1-spp pass that
# compiles the kernels), a timed pass of 1 spp and one of k spp, k chosen so that it takes about
# PROBE_SECONDS (at most the budget's pass size). Their difference is the cost of a sample, the
# rest a pass's fixed cost (0.35-0.85 s of Python tracing on these machines). Passes of 1 and 3
# spp differ by less than the timing noise on a cheap scene; this keeps the difference large.
PROBE_SECONDS = 15.0
# A larger image is probed at a smaller resolution of the same view (a sample costs about the
# same at any resolution; a 1-spp pass of 8192 x 8192 takes half an hour on 2 cores) and its
# per-sample cost is scaled by the ratio of pixel counts.
PROBE_PIXELS_MAX = 128 * 128


def probe(scene, settings: MitsubaSettings | None = None, pass_spp: int | None = None) -> dict:
    """Measure what a reference of `scene` costs on this machine: {setup_s (geometry, tables,
    compilation: paid once per process), pass_s (the fixed cost of a pass), spp_s (seconds per
    sample of the whole image)}. Passes on the scene itself, so a mesh's cost is in it (a median
    over other scenes' references said "about 0 s" for a bunny that took 11 minutes)."""
    t0 = time.perf_counter()
    w, h = scene.camera.resolution
    full = scene
    if w * h > PROBE_PIXELS_MAX:
        f = math.sqrt(PROBE_PIXELS_MAX / (w * h))
        scene = scene.with_resolution(max(1, round(w * f)), max(1, round(h * f)))
        pass_spp = None   # the small image's own pass size
    pw, ph = scene.camera.resolution
    pass_spp = int(pass_spp or Budget().pass_spp(pw * ph))
    job = _Job(scene, Budget(spp=pass_spp, spp_per_pass=pass_spp), settings or choose_settings(full), "off", None)
    set_mitsuba_variant(job.settings.variant, job.settings.integrator)

    def timed(i, n):
        task = PassTask(job.key, i, 977 + i, int(n), job.settings.variant, job.scene_dict, job.ply_bytes, job.ply_name)
        return passes.render_pass(task).seconds

    timed(0, 1)                       # compiles
    t1 = timed(1, 1)
    k = int(min(max(round(PROBE_SECONDS / max(t1, 1e-3)), 2), max(pass_spp, 2)))
    tk = timed(2, k)
    total = time.perf_counter() - t0
    spp_s = max((tk - t1) / (k - 1), 1e-6)
    pass_s = max(t1 - spp_s, 0.0)
    return {"setup_s": max(total - t1 - tk, 0.0), "pass_s": pass_s, "spp_s": spp_s * (w * h) / (pw * ph),
            "probe_s": total, "probe_spp": [1, k], "resolution": [w, h], "probe_resolution": [pw, ph]}


def _eta_text(jobs, started) -> str:
    """`, about N s left`: from this run's own rate (wall seconds per sample merged so far) times
    the samples still to go (to the spp budget, or to the target noise at noise ~ 1/sqrt(spp))."""
    t0, spp0 = started
    done = sum(j.acc.spp for j in jobs) - spp0
    if done <= 0:
        return ""
    left = 0.0
    for j in jobs:
        if j.done():
            continue
        want = j.budget.spp
        n = j.noise()
        if j.budget.target_noise and not (np.isfinite(n) and n > 0):
            return ""    # its noise is not known yet (one pass): no honest estimate
        if j.budget.target_noise:
            want = min(want, int(j.acc.spp * (n / j.budget.target_noise) ** 2) + 1)
        left += max(want - j.acc.spp, 0)
    secs = (time.perf_counter() - t0) / done * left
    return f", about {secs:.0f} s left" if left else ""


def render(scene, budget: Budget = Budget(), *, cache: str = "use", progress: bool = True,
           cache_root: Path | None = None, settings: MitsubaSettings | None = None, executor=None,
           path_classes: bool = False) -> Reference:
    """Render (or refine a cached) reference until the budget is met; returns mean, variance of
    the mean, two independent halves and the sidecar. Every pass is checkpointed to the cache
    (cache: one of CACHE_MODES), so an interrupted render keeps every pass that finished.
    `settings` overrides the per-scene choice (for measuring the rules; the choice made is always
    in the sidecar). path_classes: also the image by light-path class (`render_many`)."""
    return render_many([scene], budget, executor=executor, cache=cache, progress=progress,
                       cache_root=cache_root, settings=settings, path_classes=path_classes)[0]


def beam_summary(scene, geom: Geometry) -> dict:
    """What the refracted-NEE integrator's beam tables hold for this scene and what they leave
    out (`omitted`: the estimated fraction of the first-collision source, per channel)."""
    import json

    shift = origin_shift(geom)
    cfg = json.loads(refracted_nee.config(scene, rr_depth(scene)))
    # the vertices as the integrator sees them (Mitsuba stores positions in float32): the same
    # bytes, so the summary and the render share one build (it was built twice: 31 s more, bunny)
    v = (np.asarray(geom.mesh.vertices) - shift).astype(np.float32).astype(np.float64)
    t = beam_cache.tables_for(v, np.asarray(geom.mesh.faces), cfg)
    return t.summary()


def _meta(scene, settings, acc: Accumulator, seconds: float, noise: float, extra: dict | None = None) -> dict:
    import drjit
    import mitsuba as mi

    return {"renderer": "mitsuba", "scene": scene.name, "scene_hash": case_mod.content_hash(scene),
            "material": scene.medium.name, "settings": asdict(settings), "spp": acc.spp,
            "resolution": list(scene.camera.resolution),
            "passes": acc.passes, "seeds": acc.seeds, "seconds": seconds, "relative_noise": noise,
            "noise_definition": "RMS per-pixel std. dev. of the mean / mean radiance, object pixels",
            "versions": {"mitsuba": mi.__version__, "drjit": drjit.__version__,
                         "harness": RENDERER_VERSION}, "machine": platform.node(),
            "silhouette": "box pixel filter: edge pixels are area-averaged (antialiased)",
            "normals": "face normals (the flat-faced mesh itself; no shading normals)", **(extra or {})}


