"""Mitsuba 3 volumetric path-traced reference (the physics).

One function (`scene_dict`) converts a validated scene to a Mitsuba scene dict: the same
world-space mesh, camera and parallel light, the reduced isotropic medium inside the mesh, and
the boundary the scene names (`null` for index_matched, `roughdielectric` for rough_dielectric).
Units: Mitsuba has none; positions are in mm and coefficients in 1/mm, so they agree.

`choose_settings` picks integrator and options from what the scene contains (DESIGN.md: model
only what the scene requires) and the choice is recorded in every sidecar.
"""
from __future__ import annotations

import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from harness import cache, settings
from harness import spec as spec_mod
from harness.errors import HarnessError
from harness.meshes import Geometry, scene_geometry
from harness.reference import refracted_nee
from harness.reference.accumulate import Accumulator

RENDERER_VERSION = "mitsuba-ref-1"


@dataclass(frozen=True)
class MitsubaSettings:
    variant: str
    integrator: str
    max_depth: int
    rr_depth: int
    sample_emitters: bool
    boundary: str
    rfilter: str = "box"
    why: str = ""


@dataclass(frozen=True)
class Budget:
    """When to stop: whichever of spp, seconds or target relative noise comes first."""

    spp: int = settings.REFERENCE_SPP
    seconds: float | None = None
    target_noise: float | None = None
    spp_per_pass: int = settings.SPP_PER_PASS
    seed: int = 0


def gpu_present() -> bool:
    from harness import settings

    return os.path.exists("/dev/nvidia0") or settings.force_cuda()


def choose_variant(needs_jit: bool = False) -> str:
    """cuda_ad_rgb on a GPU; otherwise scalar_rgb (llvm_ad_rgb measured no faster on 2 cores
    and needs LLVM 19), or llvm_ad_rgb when the integrator is a Python one (refracted NEE needs
    a JIT variant). Override with TSMH_MITSUBA_VARIANT."""
    from harness import settings

    env = settings.mitsuba_variant_override()
    if env and not (needs_jit and env.startswith("scalar")):
        return env
    if gpu_present():
        return "cuda_ad_rgb"
    return "llvm_ad_rgb" if needs_jit else "scalar_rgb"


def _is_grey(m) -> bool:
    return len(set(m.sigma_s_prime_per_mm)) == 1 and len(set(m.sigma_a_per_mm)) == 1


def rr_depth(scene) -> int:
    """Depth at which Russian roulette starts: 10 x the typical number of scattering events of a
    path, the smaller of those before escape ((sigma_t' L)^2 for an object of size L) and before
    absorption (1 / (1 - albedo')), clamped to [256, 10^6]. Roulette earlier than that makes the
    weights of high-albedo media heavy-tailed, so finite sample counts read low."""
    m = scene.medium
    st = float(np.max(np.add(m.sigma_s_prime_per_mm, m.sigma_a_per_mm)))
    size = scene.object.size_mm
    L = float(max(size) if isinstance(size, tuple) else size)
    alb = float(np.max(np.asarray(m.sigma_s_prime_per_mm) / np.add(m.sigma_s_prime_per_mm, m.sigma_a_per_mm)))
    escape = (st * L) ** 2
    absorb = 1.0 / (1.0 - alb) if alb < 1.0 else float("inf")
    return int(min(max(10.0 * min(escape, absorb), 256.0), 1e6))


def choose_settings(scene) -> MitsubaSettings:
    """Rules (measurements behind them in BENCHMARKS.md and DESIGN.md):
    - chromatic medium -> volpathmis (spectral MIS; plain volpath did not converge on Ketchup's red
      channel); grey medium -> volpath (no spectral MIS needed);
    - index_matched -> `null` boundary with the medium's emitter sampling on (NEE through a null
      interface succeeds); rough_dielectric -> `roughdielectric`, emitter sampling off (a delta
      light cannot be reached through the interface by NEE inside the medium; Mitsuba's docs advise
      it off for dielectric-bounded media, measured about twice as fast);
    - unbounded depth; Russian roulette only from `rr_depth(scene)` on, well past the path lengths
      the medium makes typical (measured: with roulette from depth 256 an albedo-0.999 half-space
      rendered 2.7% dark at 4k spp, heavy-tailed weights; without it, +0.4% within noise).
    """
    m = scene.medium
    grey = _is_grey(m)
    rr = rr_depth(scene)
    if scene.boundary.kind == "smooth_dielectric":
        why = (f"smooth dielectric (eta {scene.eta_effective:g}) under a parallel light -> refracted "
               f"next-event estimation ({refracted_nee.NAME}, a Python integrator on a JIT variant: no "
               "stock integrator reaches the paths through a delta light and a delta interface); "
               f"{'grey medium, one channel' if grey else 'chromatic medium -> spectral MIS over channels'}; "
               f"no emitter sampling of the medium (it cannot succeed through the interface); "
               f"Russian roulette from depth {rr}")
        return MitsubaSettings(choose_variant(needs_jit=True), refracted_nee.NAME, -1, rr, False,
                               f"dielectric(eta={scene.eta_effective:g})", "box", why)
    integrator = "volpath" if grey else "volpathmis"
    matched = scene.boundary.kind == "index_matched"
    why = (f"{'grey' if grey else 'chromatic'} medium -> {integrator}; "
           f"{'index-matched -> null boundary, emitter sampling on' if matched else 'rough dielectric boundary -> emitter sampling off'}")
    why += f"; Russian roulette from depth {rr}"
    return MitsubaSettings(choose_variant(), integrator, -1, rr, matched,
                           "null" if matched else f"roughdielectric(alpha={scene.boundary.roughness})",
                           "box", why)


def origin_shift(geom: Geometry) -> np.ndarray:
    """Where the Mitsuba scene's origin is put: the centre of the object's bounds.

    Mitsuba's float32 ray offsets grow with the magnitude of the coordinates (measured: an
    isotropic half-space with its lit face 100 mm from the origin rendered 12% dark at 75 degree
    light, 1.3% with the face at the origin; BENCHMARKS.md), so the scene is translated, camera
    and all, to keep the object's coordinates small. The image is unchanged otherwise."""
    return np.asarray(geom.mesh.bounds.mean(axis=0), float)


def _mesh_file(geom: Geometry, shift: np.ndarray) -> Path:
    """The mesh, translated by -shift, as PLY inside the cache folder, named by its content and
    verified on reuse (cache.put_file)."""
    import trimesh

    data = trimesh.Trimesh(np.asarray(geom.mesh.vertices) - shift, geom.mesh.faces, process=False).export(
        file_type="ply")
    return cache.put_file(cache.mesh_root(), data, ".ply")


def medium_dict(scene) -> dict:
    """Reduced isotropic homogeneous medium: sigma_t as a normalised colour plus `scale`."""
    m = scene.medium
    ss = np.asarray(m.sigma_s_prime_per_mm, float)
    sa = np.asarray(m.sigma_a_per_mm, float)
    st = ss + sa
    scale = float(st.max())
    return {"type": "homogeneous", "scale": scale,
            "sigma_t": {"type": "rgb", "value": (st / scale).tolist()},
            "albedo": {"type": "rgb", "value": (ss / st).tolist()},
            "phase": {"type": "isotropic"}}


def scene_dict(scene, settings: MitsubaSettings | None = None, geom: Geometry | None = None) -> dict:
    """The Mitsuba scene dict for a validated scene (plain Python types; no variant needed)."""
    settings = settings or choose_settings(scene)
    geom = geom or scene_geometry(scene, require_closed=True)
    cam = scene.camera
    med = medium_dict(scene)
    med["sample_emitters"] = settings.sample_emitters
    if scene.boundary.kind == "index_matched":
        bsdf = {"type": "null"}
    elif scene.boundary.kind == "smooth_dielectric":
        bsdf = {"type": "dielectric", "int_ior": scene.medium.eta, "ext_ior": 1.0}
    else:
        bsdf = {"type": "roughdielectric", "distribution": "ggx", "alpha": scene.boundary.roughness,
                "int_ior": scene.medium.eta, "ext_ior": 1.0}
    if settings.integrator == refracted_nee.NAME:
        integ = {"type": settings.integrator,
                 "config": refracted_nee.config(scene, settings.rr_depth, settings.max_depth)}
    else:
        integ = {"type": settings.integrator, "max_depth": settings.max_depth, "rr_depth": settings.rr_depth}
    shift = origin_shift(geom)
    cam_origin = (np.asarray(cam.origin_mm, float) - shift).tolist()
    cam_target = (np.asarray(cam.target_mm, float) - shift).tolist()
    near, far = clip_planes(cam_origin, geom.mesh.bounds - shift)
    return {
        "type": "scene",
        "integrator": integ,
        "sensor": {"type": "perspective", "fov": cam.fov_deg, "fov_axis": "y",
                   "near_clip": near, "far_clip": far,
                   "to_world": ("look_at", cam_origin, cam_target, list(cam.up)),
                   "film": {"type": "hdrfilm", "width": cam.resolution[0], "height": cam.resolution[1],
                            "pixel_format": "rgb", "rfilter": {"type": settings.rfilter}},
                   "sampler": {"type": "independent"}},
        "emitter": {"type": "directional", "direction": list(scene.light.direction),
                    "irradiance": {"type": "rgb", "value": list(scene.light.irradiance)}},
        "object": {"type": "ply", "filename": str(_mesh_file(geom, shift)), "face_normals": True,
                   "bsdf": bsdf, "interior": med},
    }


def clip_planes(cam_origin, bounds) -> tuple[float, float]:
    """Near and far clip distances that enclose the object's bounds (Mitsuba's defaults, 0.01
    and 10^4 scene units, rendered a 10 m object seen from 40 m, or a 1 micrometre one, black)."""
    lo, hi = np.asarray(bounds, float)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    dist = float(np.linalg.norm(np.asarray(cam_origin, float) - centre))
    far = (dist + radius) * 1.01 + 1e-9
    near = max(dist - radius, 0.0) * 0.99
    return float(max(near, far * 1e-7)), float(far)


def _instantiate(d: dict):
    """Turn the plain dict into Mitsuba objects under the current variant."""
    import mitsuba as mi

    def conv(v):
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        if isinstance(v, tuple) and v and v[0] == "look_at":
            return mi.ScalarTransform4f().look_at(origin=v[1], target=v[2], up=v[3])
        return v

    return mi.load_dict(conv(d))


def set_variant(name: str, integrator: str | None = None):
    import mitsuba as mi

    try:
        mi.set_variant(name)
    except Exception as e:
        hint = ("the refracted-NEE integrator needs llvm_ad_rgb (Debian's libllvm19, DRJIT_LIBLLVM_PATH) "
                "or cuda_ad_rgb" if integrator == refracted_nee.NAME else "set TSMH_MITSUBA_VARIANT=scalar_rgb")
        raise HarnessError(f"Mitsuba variant {name!r} unavailable ({e}); {hint}") from None
    if integrator == refracted_nee.NAME:
        refracted_nee.register(name)
    return mi


def cache_key(scene, settings: MitsubaSettings, geom: Geometry | None = None) -> str:
    import mitsuba as mi

    parts = {"renderer": "mitsuba", "version": RENDERER_VERSION, "scene": spec_mod.content_hash(scene),
             "integrator": settings.integrator, "max_depth": settings.max_depth,
             "rr_depth": settings.rr_depth, "sample_emitters": settings.sample_emitters,
             "rfilter": settings.rfilter, "mitsuba": mi.__version__,
             **({"refracted_nee": refracted_nee.VERSION} if settings.integrator == refracted_nee.NAME else {}),
             "variant_family": "cuda" if settings.variant.startswith("cuda") else "cpu"}
    geom = geom or scene_geometry(scene, require_closed=False)
    shift = origin_shift(geom)
    if settings.integrator == refracted_nee.NAME:
        parts.update(refracted_nee.estimator_tag(geom.mesh.vertices, geom.mesh.faces))
    if np.abs(shift).max() > 1e-9:  # a re-centred scene renders (slightly) differently
        parts["origin_shift_mm"] = [round(float(x), 9) for x in shift]
    return cache.key_for(parts)


@dataclass
class Reference:
    mean: np.ndarray          # (H, W, 3) float32 linear radiance
    variance: np.ndarray      # (H, W, 3) variance of the mean
    halves: tuple             # two independent (H, W, 3) estimates
    sidecar: dict


def accumulator_shapes(scene) -> dict:
    """The shapes a cached reference of this scene must have (its camera resolution)."""
    w, h = scene.camera.resolution
    return {"s1": (2, h, w, 3), "s2": (h, w, 3)}


def object_mask_from(acc: Accumulator) -> np.ndarray:
    return acc.mean().max(axis=-1) > 0


@dataclass(frozen=True)
class PassTask:
    """Everything a worker needs to render one pass of one reference, without the coordinator's
    files: the scene as a plain Mitsuba dict and the world-space mesh as PLY bytes."""

    key: str
    index: int
    seed: int
    spp: int
    variant: str
    scene_dict: dict
    ply_bytes: bytes
    ply_name: str


@dataclass(frozen=True)
class PassResult:
    key: str
    index: int
    seed: int
    spp: int
    image: np.ndarray      # (H, W, 3) float32 mean of `spp` samples
    seconds: float
    worker: str


_WORKER_SCENES: dict = {}


def render_pass(task: PassTask) -> PassResult:
    """Render one pass; runs in the coordinator, a local process or a Dask worker alike. The same
    task (scene, seed, spp, variant) gives the same image wherever it runs."""
    mi = set_variant(task.variant, task.scene_dict["integrator"]["type"])
    ck = (task.key, task.variant)
    scene = _WORKER_SCENES.get(ck)
    if scene is None:
        # the worker's own cache folder; the bytes are verified, never reused by name alone
        ply = cache.put_file(cache.mesh_root(), task.ply_bytes, ".ply")
        sd = dict(task.scene_dict)
        sd["object"] = dict(sd["object"], filename=str(ply))
        scene = _instantiate(sd)
        _WORKER_SCENES.clear()  # one scene at a time per worker process keeps memory flat
        _WORKER_SCENES[ck] = scene
    t0 = time.perf_counter()
    img = np.asarray(mi.render(scene, spp=int(task.spp), seed=int(task.seed)), np.float32)[..., :3]
    dt = time.perf_counter() - t0
    if not np.isfinite(img).all():
        raise HarnessError(f"Mitsuba produced non-finite pixels (reference {task.key}, pass {task.index})")
    return PassResult(task.key, task.index, task.seed, task.spp, img, dt, platform.node())


class _Job:
    """One reference being rendered: its accumulator, budget and the passes in flight."""

    def __init__(self, scene, budget, settings, use_cache, cache_root):
        self.scene, self.budget, self.settings = scene, budget, settings
        self.use_cache, self.cache_root = use_cache, cache_root
        geom = scene_geometry(scene, require_closed=True)
        self.key = cache_key(scene, settings, geom)
        h, w = scene.camera.resolution[1], scene.camera.resolution[0]
        self.acc, self.seconds = Accumulator((h, w, 3)), 0.0
        if use_cache:
            hit = cache.load(self.key, cache_root, shapes=accumulator_shapes(scene))
            if hit is not None:
                self.acc, self.seconds = Accumulator.from_arrays(hit[0]), float(hit[1].get("seconds", 0.0))
        d = scene_dict(scene, settings, geom)
        self.extra = {}
        if settings.integrator == refracted_nee.NAME:
            self.extra["beams"] = beam_summary(scene, geom)
        ply = Path(d["object"]["filename"])
        self.ply_bytes, self.ply_name = ply.read_bytes(), ply.name
        d["object"] = dict(d["object"], filename="")
        self.scene_dict = d
        self.pending: dict[int, PassResult] = {}
        self.planned = self.acc.passes
        self.planned_spp = self.acc.spp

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
            # at least two passes, so that both halves and the variance exist
            n = min(b.spp_per_pass, max(b.spp // 2, 1), b.spp - self.planned_spp)
            i = self.planned
            out.append(PassTask(self.key, i, b.seed * 1_000_003 + i, int(n), self.settings.variant,
                                self.scene_dict, self.ply_bytes, self.ply_name))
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
            self.seconds += p.seconds
            if self.use_cache:
                cache.store(self.key, self.acc.to_arrays(),
                            _meta(self.scene, self.settings, self.acc, self.seconds, self.noise(), self.extra), self.cache_root)

    def result(self) -> Reference:
        meta = _meta(self.scene, self.settings, self.acc, self.seconds, self.noise(), self.extra)
        return Reference(self.acc.mean(), self.acc.variance_of_mean(), (self.acc.half(0), self.acc.half(1)), meta)


def render_many(scenes, budget: Budget = Budget(), *, executor=None, use_cache: bool = True,
                progress: bool = True, cache_root: Path | None = None,
                settings: MitsubaSettings | None = None) -> list[Reference]:
    """Render (or refine cached) references for several scenes until each meets the budget.

    Passes are tasks for `executor` (harness.executor; in-process when None), issued in rounds
    that keep every slot busy; the coordinating process alone merges them and writes the cache
    (atomically, after every merged pass), so an interrupted run keeps every pass that finished
    and two workers never write one entry."""
    from harness.executor import InlineExecutor

    executor = executor or InlineExecutor()
    jobs = [_Job(sc, budget, settings or choose_settings(sc), use_cache, cache_root) for sc in scenes]
    set_variant(jobs[0].settings.variant, jobs[0].settings.integrator) if jobs else None
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    total = sum(max(budget.spp, j.acc.spp) for j in jobs)
    prog = Progress(TextColumn("mitsuba references"), BarColumn(), TextColumn("{task.fields[info]}"),
                    TimeElapsedColumn(), disable=not progress, transient=True)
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
                by_key[r.key].receive(r)
                done_spp = sum(j.acc.spp for j in jobs)
                worst = max((j.noise() for j in jobs), default=float("inf"))
                prog.update(bar, completed=done_spp,
                            info=f"{stats['done']} done, {stats['running']} running, {stats['failed']} failed, "
                                 f"{done_spp} spp, worst noise {worst:.2%}")

            executor.run(render_pass, tasks, on_result)
    return [j.result() for j in jobs]


def render(scene, budget: Budget = Budget(), *, use_cache: bool = True, progress: bool = True,
           cache_root: Path | None = None, settings: MitsubaSettings | None = None, executor=None) -> Reference:
    """Render (or refine a cached) reference until the budget is met; returns mean, variance of
    the mean, two independent halves and the sidecar. Every pass is checkpointed to the cache,
    so an interrupted render keeps every pass that finished. `settings` overrides the per-scene
    choice (for measuring the rules; the choice made is always in the sidecar)."""
    return render_many([scene], budget, executor=executor, use_cache=use_cache, progress=progress,
                       cache_root=cache_root, settings=settings)[0]


def beam_summary(scene, geom: Geometry) -> dict:
    """What the refracted-NEE integrator's beam tables hold for this scene and what they leave
    out (`omitted`: the estimated fraction of the first-collision source, per channel)."""
    import json

    shift = origin_shift(geom)
    cfg = json.loads(refracted_nee.config(scene, rr_depth(scene)))
    t = refracted_nee.tables_for(np.asarray(geom.mesh.vertices) - shift, np.asarray(geom.mesh.faces), cfg)
    return t.summary()


def _meta(scene, settings, acc: Accumulator, seconds: float, noise: float, extra: dict | None = None) -> dict:
    import drjit
    import mitsuba as mi

    return {"renderer": "mitsuba", "scene": scene.name, "scene_hash": spec_mod.content_hash(scene),
            "material": scene.medium.name, "settings": asdict(settings), "spp": acc.spp,
            "resolution": list(scene.camera.resolution),
            "passes": acc.passes, "seeds": acc.seeds, "seconds": seconds, "relative_noise": noise,
            "noise_definition": "RMS per-pixel std. dev. of the mean / mean radiance, object pixels",
            "versions": {"mitsuba": mi.__version__, "drjit": drjit.__version__,
                         "harness": RENDERER_VERSION}, "machine": platform.node(),
            "silhouette": "box pixel filter: edge pixels are area-averaged (antialiased)",
            "normals": "face normals (the flat-faced mesh itself; no shading normals)", **(extra or {})}


def export_xml(scene, out: Path) -> Path:
    """Write the scene as Mitsuba 3 XML (same conversion as the renderer uses)."""
    import xml.etree.ElementTree as ET

    settings = choose_settings(scene)
    d = scene_dict(scene, settings)
    root = ET.Element("scene", version="3.0.0")

    def add(parent, name, v):
        if isinstance(v, dict):
            tag = {"integrator": "integrator", "sensor": "sensor", "emitter": "emitter", "film": "film",
                   "sampler": "sampler", "rfilter": "rfilter", "bsdf": "bsdf", "phase": "phase"}.get(name)
            if name == "interior":
                el = ET.SubElement(parent, "medium", type=v["type"], name="interior")
            elif name in ("sigma_t", "albedo", "irradiance"):
                ET.SubElement(parent, "rgb", name=name, value=", ".join(f"{x:.9g}" for x in v["value"]))
                return
            elif name == "object":
                el = ET.SubElement(parent, "shape", type=v["type"])
            else:
                el = ET.SubElement(parent, tag or name, type=v["type"])
            for k, x in v.items():
                if k != "type":
                    add(el, k, x)
        elif isinstance(v, tuple) and v[0] == "look_at":
            t = ET.SubElement(parent, "transform", name=name)
            ET.SubElement(t, "lookat", origin=",".join(map(str, v[1])), target=",".join(map(str, v[2])),
                          up=",".join(map(str, v[3])))
        elif isinstance(v, bool):
            ET.SubElement(parent, "boolean", name=name, value=str(v).lower())
        elif isinstance(v, int):
            ET.SubElement(parent, "integer", name=name, value=str(v))
        elif isinstance(v, float):
            ET.SubElement(parent, "float", name=name, value=f"{v:.9g}")
        elif isinstance(v, list):
            ET.SubElement(parent, "vector", name=name, x=str(v[0]), y=str(v[1]), z=str(v[2]))
        else:
            ET.SubElement(parent, "string", name=name, value=str(v))

    if settings.integrator == refracted_nee.NAME:
        root.append(ET.Comment(
            " refracted_nee is this project's Python integrator: register it before loading, "
            "`import mitsuba as mi; mi.set_variant('llvm_ad_rgb'); from harness.reference import refracted_nee; "
            "refracted_nee.register('llvm_ad_rgb'); mi.load_file(...)` "))
    for k, v in d.items():
        if k != "type":
            add(root, k, v)
    ET.indent(root)
    out.write_text(ET.tostring(root, encoding="unicode"))
    return out
