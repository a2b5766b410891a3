"""Benchmarks: the paper's Table 1 rows on this machine (512 x 512 TSM and camera view)."""
from __future__ import annotations

import statistics
import time

from harness.scene import spec
from harness.scene.camera import camera_hits
from harness.scene.case import scene_geometry
from harness.scene.mesh_search import find_mesh
from tsm_gl.variant_files import resolve as get_variant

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
    """Table 1 on this machine, each row with its shade pass as a fraction of the texel-fetch
    speed of light (`texel_fetch_limit`): fetch-limited ms / measured shade ms, so CPU figures
    compare across machines."""
    from tsm_gl import context

    rows = []
    limit = texel_fetch_limit()
    log(f"GL: {context.describe()['renderer']}; variant {variant}; {resolution}x{resolution}; median of {frames} frames; "
        f"texel fetch limit {limit['fetches_per_s'] / 1e9:.2f} G/s")
    for name, obj in available(MODELS, log):
        med, passes, tris = time_frames(_scene_for(obj, resolution), variant, frames)
        row = {"model": name, "triangles": tris, "frame_ms": med, "fps": 1e3 / med, "pass_ms": passes,
               "paper_fps": PAPER_FPS.get(name), "gl_renderer": context.describe()["renderer"],
               "texel_fetch_limit_per_s": limit["fetches_per_s"]}
        if "shade" in passes and passes["shade"] > 0:
            px = _object_pixels(_scene_for(obj, resolution))
            bound_ms = px * shade_fetches_per_pixel(variant) / limit["fetches_per_s"] * 1e3
            row["shade_fetch_bound_ms"] = bound_ms
            row["shade_fraction_of_limit"] = bound_ms / passes["shade"]
        rows.append(row)
        log(f"{name:12s} {row['triangles']:7d} tris  {med:8.1f} ms  {row['fps']:6.1f} fps  "
            + " ".join(f"{k}={v:.1f}" for k, v in row["pass_ms"].items())
            + (f"  shade at {100 * row['shade_fraction_of_limit']:.0f}% of the fetch limit" if "shade_fraction_of_limit" in row else "")
            + (f"  (paper {row['paper_fps']} fps)" if row["paper_fps"] else ""))
    return rows


def _object_pixels(scene) -> int:
    """Pixels of the camera image that see the object (the ray-cast silhouette)."""
    return int(camera_hits(scene, scene_geometry(scene))[0].sum())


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


def texel_fetch_limit(size: int = 512, fetches: int = 128, repeats: int = 5) -> dict:
    """This machine's texel-fetch throughput (the shade pass's speed of light): a full-screen
    pass at size x size reading `fetches` RGBA32F texels per pixel, minus the same pass with
    none, by wall time to glFinish (median of `repeats`). Returns fetches per second and the ms."""
    import moderngl
    import numpy as np

    from tsm_gl import context, shaders

    ctx = context.get_context()
    tex = ctx.texture((size, size), 4, np.random.default_rng(0).random((size, size, 4), np.float32).tobytes(), dtype="f4")
    tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
    out = ctx.texture((size, size), 4, dtype="f4")
    fbo = ctx.framebuffer([out])
    times = {}
    try:
        for n in (0, fetches):
            prog = shaders.program(ctx, "fullscreen.vert", "fetch_bench.frag", {"N_FETCH": n})
            vao = ctx.vertex_array(prog, [])
            if "u_tex" in prog:
                prog["u_tex"].value = 0
            if "u_size" in prog:
                prog["u_size"].value = size
            tex.use(0)
            fbo.use()
            ms = []
            for _ in range(repeats + 1):   # wall time to completion (llvmpipe's timer queries
                ctx.finish()               # measured submission only: 10 G fetches/s on 2 cores)
                t0 = time.perf_counter()
                vao.render(moderngl.TRIANGLES, vertices=3)
                ctx.finish()
                ms.append((time.perf_counter() - t0) * 1e3)
            times[n] = statistics.median(ms[1:])
            vao.release()
            prog.release()
    finally:
        fbo.release()
        out.release()
        tex.release()
    dt = max(times[fetches] - times[0], 1e-6)
    return {"fetches_per_s": size * size * fetches / (dt / 1e3), "ms_with": times[fetches], "ms_without": times[0],
            "size": size, "fetches_per_pixel": fetches, "gl_renderer": context.describe()["renderer"]}


def shade_fetches_per_pixel(variant) -> int:
    """Texel reads of one shade-pass pixel: the local window, two TSM reads and (LUT variants) two
    LUT reads per global sample, one G-buffer read of position and normal each."""
    v = get_variant(variant) if isinstance(variant, str) else variant
    per_sample = 2 + (2 if v.rd == "lut" else 0)
    return v.local_size ** 2 + (v.samples - 1) * per_sample + 2


def interleaved(scene_paths, variants: list[str], rounds: int = 15, materials=None, log=print) -> list[dict]:
    """Frame times of `variants` on the given scene files, interleaved (round r times every
    variant once, so load on a shared machine hits all alike): per (scene, material, variant)
    the median wall ms to glFinish, its quartiles, and the speed-up over the first variant."""
    import numpy as np

    import tsm_gl.renderer as tsm

    rows = []
    for sp in scene_paths:
        base = spec.load(sp)
        for mat in materials or [None]:
            sc = base.with_material(mat) if mat else base
            rs = {v: tsm.TSMRenderer(sc, v) for v in variants}
            try:
                for r in rs.values():
                    r.frame()
                    r.frame()
                walls = {v: [] for v in variants}
                for _ in range(rounds):
                    for v, r in rs.items():
                        t0 = time.perf_counter()
                        r.frame()
                        walls[v].append((time.perf_counter() - t0) * 1e3)
            finally:
                for r in rs.values():
                    r.release()
            base_ms = statistics.median(walls[variants[0]])
            for v in variants:
                q1, med, q3 = np.percentile(walls[v], [25, 50, 75])
                rows.append({"scene": sc.name, "material": sc.medium.name, "variant": v, "frame_ms": float(med),
                             "frame_ms_q1": float(q1), "frame_ms_q3": float(q3), "rounds": rounds,
                             "speedup_vs_first": base_ms / float(med)})
                log(f"{sc.name:10s} {sc.medium.name:8s} {v:16s} {med:7.2f} ms (IQR {q1:.2f}-{q3:.2f})  "
                    f"x{base_ms / med:.2f} vs {variants[0]}")
    return rows
