"""One pass of a Mitsuba reference, wherever it runs: the task a coordinator sends (the scene as a
plain Mitsuba dict and the mesh as PLY bytes, the seed, spp, the channel probabilities and light
fraction), the result a worker returns (the pass's mean image, its light-traced part and path
classes where asked, its counted work), and the versions that must match between the
coordinator and its workers for bit-identical references. The same task gives the same image in
this process, a local process pool or a Dask worker."""
from __future__ import annotations

import platform
import time
from dataclasses import dataclass

import numpy as np

from harness import __version__
from harness.core import cache
from harness.core.errors import HarnessError
from harness.reference import refracted_nee
from harness.reference.mitsuba_scene import _instantiate


RENDERER_VERSION = "mitsuba-ref-1"


def set_mitsuba_variant(name: str, integrator: str | None = None):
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
    channel_pdf: tuple = refracted_nee.UNIFORM_CHANNELS
    light_fraction: float = 1.0     # light paths per camera sample (refracted NEE's light-traced part)
    split: bool = False             # a pilot pass: return the light-traced part apart as well


def worker_versions() -> dict:
    """What must match between coordinator and Dask workers for bit-identical references (run
    on every worker by harness.core.executor.DaskExecutor, and here for the coordinator's view)."""
    import drjit
    import mitsuba

    return {"mitsuba": mitsuba.__version__, "drjit": drjit.__version__, "tsm-harness": __version__,
            "reference": RENDERER_VERSION, "python": platform.python_version()}


@dataclass(frozen=True)
class PassResult:
    key: str
    index: int
    seed: int
    spp: int
    image: np.ndarray      # (H, W, 3) float32 mean of `spp` samples
    seconds: float
    worker: str
    light: np.ndarray | None = None   # a pilot pass's light-traced part (in `image` too)
    seconds_light: float = 0.0
    classes: np.ndarray | None = None   # with path classes: (4, H, W, 3) float32, adding up to `image`
    work: dict | None = None   # refracted NEE: the pass's counted work (refracted_nee.work), machine-independent
    splat: str = ""            # refracted NEE: how its light-traced part was summed ("fixed": deterministic)

_WORKER_SCENES: dict = {}


def render_pass(task: PassTask) -> PassResult:
    """Render one pass; runs in the coordinator, a local process or a Dask worker alike. The same
    task (scene, seed, spp, variant) gives the same image wherever it runs."""
    mi = set_mitsuba_variant(task.variant, task.scene_dict["integrator"]["type"])
    ck = (task.key, task.variant, task.scene_dict["integrator"].get("config"))   # one key, with or without classes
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
    light, t_light, classes, work, splat = None, 0.0, None, None, ""
    if task.scene_dict["integrator"]["type"] == refracted_nee.NAME:
        parts = refracted_nee.render_parts(scene, task.spp, task.seed, task.channel_pdf, task.light_fraction)
        work, splat = parts["work"], parts["splat"]
        img = (parts["camera"] + parts["light"]).astype(np.float32)
        if task.split:
            light, t_light = parts["light"].astype(np.float32), parts["seconds_light"]
        if "camera_classes" in parts:
            classes = (parts["camera_classes"] + parts["light_classes"]).astype(np.float32)
    else:
        img = np.asarray(mi.render(scene, spp=int(task.spp), seed=int(task.seed)), np.float32)[..., :3]
    dt = time.perf_counter() - t0
    if not np.isfinite(img).all():
        raise HarnessError(f"Mitsuba produced non-finite pixels (reference {task.key}, pass {task.index})")
    if classes is not None and not np.isfinite(classes).all():
        raise HarnessError(f"Mitsuba produced non-finite path-class pixels (reference {task.key}, pass {task.index})")
    return PassResult(task.key, task.index, task.seed, task.spp, img, dt, platform.node(), light, t_light, classes,
                      work, splat)
