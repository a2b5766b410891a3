"""Benchmarks: the paper's Table 1 rows on this machine (512 x 512 TSM and camera view)."""
from __future__ import annotations

import statistics
import time

from harness import spec
from harness.meshes import find_mesh

PAPER_FPS = {"Simple Cube": 99.7, "Horse-100k": 10.0, "Bunny-70k": 11.9}
MODELS = [("Simple Cube", {"primitive": "box"}), ("Sphere-20k", {"primitive": "sphere"}),
          ("Horse-100k", {"mesh": "horse.ply"}), ("Bunny-70k", {"mesh": "stanford-bunny.obj"}),
          ("Cow", {"mesh": "cow.obj"}), ("Spot", {"mesh": "spot.obj"}), ("Teapot", {"mesh": "teapot.obj"})]


def available(models, log=print):
    """The (name, object) rows whose mesh is on the search path; says which are skipped."""
    for name, obj in models:
        if "mesh" in obj:
            try:
                find_mesh(obj["mesh"])
            except FileNotFoundError:
                log(f"{name}: skipped ({obj['mesh']} not on the mesh search path; set TSMH_MESH_PATH)")
                continue
        yield name, obj


def run(frames: int = 10, variant: str = "paper", resolution: int = 512, log=print) -> list[dict]:
    from tsm_gl import context

    rows = []
    log(f"GL: {context.describe()['renderer']}; variant {variant}; {resolution}x{resolution}; median of {frames} frames")
    for name, obj in available(MODELS, log):
        med, passes, tris = time_frames(_scene_for(obj, resolution), variant, frames)
        row = {"model": name, "triangles": tris, "frame_ms": med, "fps": 1e3 / med, "pass_ms": passes,
               "paper_fps": PAPER_FPS.get(name), "gl_renderer": context.describe()["renderer"]}
        rows.append(row)
        log(f"{name:12s} {row['triangles']:7d} tris  {med:8.1f} ms  {row['fps']:6.1f} fps  "
            + " ".join(f"{k}={v:.1f}" for k, v in row["pass_ms"].items())
            + (f"  (paper {row['paper_fps']} fps)" if row["paper_fps"] else ""))
    return rows


def _scene_for(obj: dict, resolution: int):
    return spec.parse({"object": {**obj, "size_mm": 20.0}, "material": {"preset": "Skin1"},
                       "camera": {"origin_mm": [0, 0, 80], "fov_deg": 20.0, "resolution": [resolution, resolution]}})


def time_frames(scene, variant, frames: int) -> tuple[float, dict, int]:
    """(median wall ms, median GPU ms per pass, triangles) over `frames` after two warm-up frames."""
    import tsm_gl.renderer as tsm

    r = tsm.TSMRenderer(scene, variant)
    try:
        for _ in range(2):
            r.frame()
        walls, passes = [], []
        for _ in range(frames):
            t0 = time.perf_counter()
            passes.append(r.frame())
            walls.append((time.perf_counter() - t0) * 1e3)
        return (statistics.median(walls), {k: statistics.median(p[k] for p in passes) for k in passes[0]},
                int(len(r.geom.faces)))
    finally:
        r.release()


def sweep(frames: int = 5, variant: str = "paper", log=print) -> list[dict]:
    """Camera and TSM resolution 256..2048 on the horse (the 20k sphere when it is absent)."""
    from dataclasses import replace

    from tsm_gl.variants import get_variant

    try:
        find_mesh("horse.ply")
        name, obj = "Horse-100k", {"mesh": "horse.ply"}
    except FileNotFoundError:
        name, obj = "Sphere-20k", {"primitive": "sphere"}
    base = get_variant(variant)
    rows = []
    for axis in ("camera", "tsm"):
        for res in (256, 512, 1024, 2048):
            v = replace(base, name=f"{variant}@tsm{res}", tsm_resolution=res) if axis == "tsm" else base
            sc = _scene_for(obj, res if axis == "camera" else 512)
            med, passes, tris = time_frames(sc, v, frames)
            row = {"sweep": axis, "model": name, "resolution": res, "frame_ms": med, "pass_ms": passes}
            rows.append(row)
            log(f"sweep {axis:6s} {res:5d}  {med:8.1f} ms  " + " ".join(f"{k}={x:.1f}" for k, x in passes.items()))
    return rows


PAIR_MODELS = [("Simple Cube", {"primitive": "box"}), ("Horse-100k", {"mesh": "horse.ply"}),
               ("Bunny-70k", {"mesh": "stanford-bunny.obj"})]


def compare_variants(variants: list[str], frames: int = 7, log=print) -> list[dict]:
    """Before/after pairs in one run: each variant on the cube, horse and bunny (512 x 512)."""
    rows = []
    for name, obj in available(PAIR_MODELS, log):
        for v in variants:
            med, passes, tris = time_frames(_scene_for(obj, 512), v, frames)
            rows.append({"model": name, "variant": v, "frame_ms": med, "pass_ms": passes})
            log(f"{name:12s} {v:22s} {med:7.1f} ms  " + " ".join(f"{k}={x:.1f}" for k, x in passes.items()))
    return rows
