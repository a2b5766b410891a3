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


def run(frames: int = 10, variant: str = "paper", resolution: int = 512, log=print) -> list[dict]:
    import tsm_gl.renderer as tsm
    from tsm_gl import context

    rows = []
    log(f"GL: {context.describe()['renderer']}; variant {variant}; {resolution}x{resolution}; median of {frames} frames")
    for name, obj in MODELS:
        if "mesh" in obj:
            try:
                find_mesh(obj["mesh"])
            except FileNotFoundError:
                log(f"{name}: skipped ({obj['mesh']} not on the mesh search path; set TSMH_MESH_PATH)")
                continue
        sc = spec.parse({"object": {**obj, "size_mm": 20.0}, "material": {"preset": "Skin1"},
                         "camera": {"origin_mm": [0, 0, 80], "fov_deg": 20.0, "resolution": [resolution, resolution]}})
        r = tsm.TSMRenderer(sc, variant)
        try:
            for _ in range(2):
                r.frame()
            walls, passes = [], []
            for _ in range(frames):
                t0 = time.perf_counter()
                passes.append(r.frame())
                walls.append((time.perf_counter() - t0) * 1e3)
            med = statistics.median(walls)
            row = {"model": name, "triangles": int(len(r.geom.faces)), "frame_ms": med, "fps": 1e3 / med,
                   "pass_ms": {k: statistics.median(p[k] for p in passes) for k in passes[0]},
                   "paper_fps": PAPER_FPS.get(name), "gl_renderer": context.describe()["renderer"]}
        finally:
            r.release()
        rows.append(row)
        log(f"{name:12s} {row['triangles']:7d} tris  {med:8.1f} ms  {row['fps']:6.1f} fps  "
            + " ".join(f"{k}={v:.1f}" for k, v in row["pass_ms"].items())
            + (f"  (paper {row['paper_fps']} fps)" if row["paper_fps"] else ""))
    return rows
