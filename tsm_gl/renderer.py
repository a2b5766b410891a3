"""The TSM renderer: scene spec -> linear RGB image (H, W, 3) float32 + sidecar.

The passes are classes (tsm_gl/passes, each with its own shaders under tsm_gl/shaders): the TSM
from the light (tsm.*), depth peeling when asked, the mip chain (glGenerateMipmap), then either
the camera G-buffer (gbuffer.*), the optional low-resolution global response and the full-screen
local + global response and compose (shade.frag), or one forward pass whose vertex shader may
evaluate the global response (forward.*). This module fits the light frame, computes the
response tables, builds the passes and sequences them. Background pixels are 0.
"""
from __future__ import annotations

import math
import platform
import statistics
import time
from dataclasses import dataclass, field

import numpy as np

from harness.core.errors import HarnessError
from harness.scene import camera as cammod
from harness.scene.case import scene_geometry
from harness.scene.meshes import Geometry
from tsm_gl import context, lut as lutmod, passes, variant_files
from tsm_gl.passes.base import UNITS, set_uniform
from tsm_gl.variants import Variant
from harness.scene import case as case_mod

# The shaders' constants, defined once here and passed to them as #defines and sampler units.
TERM_LOCAL, TERM_GLOBAL = 1, 2         # bits of u_terms: which responses a frame evaluates
SINGLE_NODES = 16   # quadrature nodes per channel of the single-scattering term (midpoint rule: -0.1% on a slab)
PASS_ORDER = ("tsm", "peel", "mipmap", "camera", "shade", "global")   # the per-pass timings' keys, in order
RENDERER_VERSION = "tsm-gl-3"  # 3: pattern lods capped at floor(log2 r); 2: zero-border sampler for the global response


@dataclass
class LightFrame:
    """Orthographic light space fitted to the object: basis, map corner, texel size, depth range."""

    lx: np.ndarray
    ly: np.ndarray
    lz: np.ndarray
    origin_mm: np.ndarray   # light-space (x, y) of the map's corner
    extent_mm: float        # map edge
    zmax: float             # light-space z of the near plane
    depth_range_mm: float
    texel_mm: float

    @classmethod
    def fit(cls, geom: Geometry, direction, resolution: int) -> "LightFrame":
        lx, ly, lz = cammod.light_basis(direction)
        v = geom.vertices_mm
        x, y, z = v @ lx, v @ ly, v @ lz
        ext = max(x.max() - x.min(), y.max() - y.min())
        pad = 2.0 * ext / resolution                      # two texels of background around
        ext += 2.0 * pad
        cx, cy = 0.5 * (x.max() + x.min()), 0.5 * (y.max() + y.min())
        zr = z.max() - z.min()
        zmax = z.max() + 0.01 * zr + 1e-3
        return cls(lx, ly, lz, np.array([cx - ext / 2, cy - ext / 2]), ext, zmax,
                   (zmax - z.min()) * 1.01 + 1e-3, ext / resolution)

    def mvp(self) -> np.ndarray:
        M = np.zeros((4, 4))
        M[0, :3] = 2.0 * self.lx / self.extent_mm
        M[0, 3] = -2.0 * self.origin_mm[0] / self.extent_mm - 1.0
        M[1, :3] = 2.0 * self.ly / self.extent_mm
        M[1, 3] = -2.0 * self.origin_mm[1] / self.extent_mm - 1.0
        # depth d = zmax - z.lz in [0, range] -> ndc z in [-1, 1]
        M[2, :3] = -2.0 * self.lz / self.depth_range_mm
        M[2, 3] = 2.0 * self.zmax / self.depth_range_mm - 1.0
        M[3, 3] = 1.0
        return M


@dataclass
class TSMResult:
    image: np.ndarray                 # (H, W, 3) float32 linear radiance, row 0 top
    sidecar: dict
    frame_ms: list = field(default_factory=list)


# uniforms other than the pattern, the point factors and the local weights, in vec4 slots (about
# 40 are declared; the margin covers a driver's own)
_OTHER_UNIFORM_VECTORS = 64


def check_context_limits(ctx, v: Variant, camera_resolution) -> None:
    """Refuse, before any GL object exists, a variant whose resources this context cannot hold:
    the shading program's uniform vectors, the TSM's and the camera's texture sizes, the LUT's 3D
    texture. The static bounds in `tsm_gl.variants.LIMITS` hold on common contexts; a context with
    less (GL 4.1 guarantees 256 fragment uniform vectors) is caught here, naming the key."""
    info = ctx.info

    def limit(key, default):
        try:
            return int(info.get(key, default))
        except (TypeError, ValueError):
            return default

    need = v.samples * (1 if v.rd == "lut" else 2) + v.local_size ** 2 + _OTHER_UNIFORM_VECTORS
    have = limit("GL_MAX_FRAGMENT_UNIFORM_VECTORS", 256)
    if v.global_per == "vertex":
        have = min(have, limit("GL_MAX_VERTEX_UNIFORM_VECTORS", 256))
    if need > have:
        raise HarnessError(f"variant {v.name}: samples {v.samples} and local_size {v.local_size} need about {need} "
                           f"uniform vectors; this GL context has {have}: lower local_size (its square counts) "
                           f"or samples")
    tex = min(limit("GL_MAX_TEXTURE_SIZE", 16384), limit("GL_MAX_RENDERBUFFER_SIZE", 16384))
    if v.tsm_resolution > tex:
        raise HarnessError(f"variant {v.name}: tsm_resolution {v.tsm_resolution}: this GL context's textures "
                           f"are at most {tex}; use {tex} or less")
    if max(camera_resolution) > tex:
        raise HarnessError(f"camera.resolution {tuple(camera_resolution)}: this GL context's textures are at most "
                           f"{tex} pixels wide; lower the camera's resolution")
    if v.rd == "lut" and max(v.lut_shape) > limit("GL_MAX_3D_TEXTURE_SIZE", 2048):
        raise HarnessError(f"variant {v.name}: lut_shape {list(v.lut_shape)}: this GL context's 3D textures are "
                           f"at most {limit('GL_MAX_3D_TEXTURE_SIZE', 2048)} on a side")


class TSMRenderer:
    """GL resources for one (scene, variant); `frame()` runs every pass once, in order."""

    def __init__(self, scene, variant: Variant | str = "paper", geom: Geometry | None = None):
        import moderngl

        self.mgl = moderngl
        self.scene = scene
        # a built-in variant's name or a variant file's path (tsm_gl/variant_files.py)
        self.variant = variant_files.resolve(variant) if isinstance(variant, str) else variant
        self.ctx = context.get_context()
        self.geom = geom or scene_geometry(scene)   # the one mesh check (harness.scene.meshes.check)
        self.frame_l = LightFrame.fit(self.geom, scene.light.direction, self.variant.tsm_resolution)
        self.eta = scene.eta_effective
        self._response_tables()
        self.defines = self._defines()
        v = self.variant
        self.forward = v.global_per == "vertex" or v.camera_pass == "forward"
        if self.forward and v.filter == "exhaustive":
            raise HarnessError(f"variant {v.name}: the exhaustive filter runs in the deferred camera pass only")
        check_context_limits(self.ctx, v, scene.camera.resolution)
        self.passes = []
        try:
            self._build()
        except HarnessError:
            raise
        except Exception as e:   # a driver refusal the limits above did not foresee
            self.release()
            raise HarnessError(f"variant {v.name}: the GL context ({context.describe(self.ctx)['renderer']}) "
                               f"refused its resources: {str(e).strip().splitlines()[0][:300]}; try a smaller "
                               f"tsm_resolution, lut_shape, samples or local_size (`tsmh variants` lists the "
                               f"bounds)") from None

    def _response_tables(self) -> None:
        """The medium's coefficients, the sample pattern, the local window's weights, the point
        normalisation, the depth windows and which responses a frame evaluates."""
        v, med = self.variant, self.scene.medium
        N, h = v.tsm_resolution, self.frame_l.texel_mm
        self.coeff = lutmod.coefficients(med, self.eta)
        reach = lutmod.reach_mm(med)
        self.pattern = lutmod.pattern(v.samples, v.local_size, N, reach / h)
        self.cells = lutmod.cells(v.samples, v.local_size, N, reach / h)
        self.local_w = lutmod.local_weights(med, self.eta, v.local_size, h, profile=v.profile)
        self.point_norm = lutmod.point_normalisation(med, self.eta, self.cells, self.pattern, h, v.profile)
        mfp_rgb = 1.0 / (np.asarray(med.sigma_s_prime_per_mm) + np.asarray(med.sigma_a_per_mm))
        # the local response's depth window, per channel (a window from the channel-averaged mean
        # free path was 2.8 blue mean free paths for Ketchup); at least one texel
        self.proximity_rgb_mm = v.proximity_mfp * mfp_rgb
        # the tolerance of the lit test (surface lobe) and of the depth-peel inside test: one
        # channel-averaged mean free path, at least two texels (a surface's own depth jitter)
        self.proximity_mm = max(float(np.mean(mfp_rgb)), 2.0 * h)
        # a pass runs only if its term can matter: the global response is skipped when Rd has
        # fallen off inside the local window (very dense media)
        self.terms = TERM_LOCAL | (0 if reach < 0.5 * v.local_size * h else TERM_GLOBAL)
        self.notes = []
        if not self.terms & TERM_GLOBAL:
            self.notes.append(f"global response skipped: Rd reach {reach:.3g} mm is inside the local window")
        if v.filter == "exhaustive":
            self.terms = TERM_LOCAL | TERM_GLOBAL

    def _defines(self) -> dict:
        v = self.variant
        defines = {"N_SAMPLES": v.samples, "LOCAL_HALF": v.local_size // 2,
                   "TERM_LOCAL": TERM_LOCAL, "TERM_GLOBAL": TERM_GLOBAL}
        switches = {"RD_LUT": v.rd == "lut", "GLOBAL_PER_VERTEX": v.global_per == "vertex",
                    "DEPTH_PEEL": v.peel_layers > 1}
        defines.update({k: None for k, on in switches.items() if on})
        if v.global_scale > 1:
            defines["GLOBAL_SCALE"] = v.global_scale
        if v.filter == "exhaustive":
            defines["FILTER_EXHAUSTIVE"] = None
            defines["EXHAUSTIVE_LOD"] = v.exhaustive_lod
        if v.single_scattering:
            defines["SINGLE_SCATTERING"] = None
            defines["SINGLE_NODES"] = SINGLE_NODES
        return defines

    # ------------------------------------------------------------------ resources
    def _build(self):
        """The mesh buffers, the LUT, then each pass's GL objects, in the order they run."""
        ctx, v, g = self.ctx, self.variant, self.geom
        data = np.hstack([g.vertices_mm, g.normals]).astype("f4")
        self.vbo = ctx.buffer(data.tobytes())
        self.ibo = ctx.buffer(g.faces.astype("i4").tobytes())
        self.t_lut = self._build_lut() if v.rd == "lut" else None
        self.mvp = self._camera_mvp()
        self.peel = passes.DepthPeelPass(self) if v.peel_layers > 1 else None
        self.light = passes.LightMapPass(self, extra_target=self.peel.layer0 if self.peel else None)
        self.light_passes = [self.light] + ([self.peel] if self.peel else []) + [passes.MipmapPass(self, self.light)]
        if self.forward:
            self.camera_passes = [passes.ForwardPass(self)]
        else:
            self.camera_passes = [passes.GBufferPass(self)] + (
                [passes.GlobalLowResPass(self)] if v.global_scale > 1 else []) + [passes.ShadePass(self)]
        self.passes = self.light_passes + self.camera_passes
        self.output = self.camera_passes[-1]
        self._uniforms()
        present = {p.name for p in self.passes}
        self.queries = {k: ctx.query(time=True) for k in PASS_ORDER if k in present}

    def _build_lut(self):
        S, T, R = self.variant.lut_shape
        self.lut_dz_mm = self.frame_l.depth_range_mm
        self.lut_dz_scale_mm = lutmod.dz_scale_mm(self.scene.medium)
        layout = lutmod.LutLayout(self.lut_dz_mm, self.variant.lut_shape, self.lut_dz_scale_mm)
        cells = lutmod.LutCells(self.cells, self.proximity_mm, self.variant.lut_weights == "cell") if self.cells is not None else None
        lut = lutmod.build_lut(self.scene.medium, self.eta, self.pattern, self.frame_l.texel_mm, layout, cells,
                               profile=self.variant.profile)
        # stored as log(Rd) (floored at 1e-30 1/mm^2), interpolated in the shader in log space
        log_lut = np.log(np.maximum(lut, 1e-30)).astype(np.float32)
        t = self.ctx.texture3d((S, T, R), 3, log_lut.tobytes(), dtype="f4")
        t.filter = (self.mgl.NEAREST, self.mgl.NEAREST)
        return t

    def _camera_mvp(self) -> np.ndarray:
        """The camera's projection x view, its depth range fitted to a sphere around the bounds
        (trimesh's minimal bounding sphere needs qhull, which fails on degenerate input)."""
        cam = self.scene.camera
        lo, hi = self.geom.mesh.bounds
        centre, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
        dist = np.linalg.norm(np.asarray(cam.origin_mm) - centre)
        near = max(dist - radius * 1.1, 1e-3 * dist)
        far = dist + radius * 1.1
        return cammod.projection_matrix(cam, near, far) @ cammod.view_matrix(cam)

    def _uniforms(self):
        """The light and medium uniforms every program shares, the shading uniforms of the passes
        that evaluate the responses, then each pass's own."""
        fl, sc = self.frame_l, self.scene
        common = {"u_zr": tuple(self.coeff["zr"]), "u_zv": tuple(self.coeff["zv"]),
                  "u_sigma_tr": tuple(self.coeff["sigma_tr"]), "u_albedo": tuple(self.coeff["albedo"]),
                  "u_eta": float(self.eta), "u_irradiance": tuple(sc.light.irradiance),
                  "u_lx": tuple(fl.lx), "u_ly": tuple(fl.ly), "u_lz": tuple(fl.lz), "u_zmax": float(fl.zmax)}
        shading = self._shading_uniforms()
        for p in self.passes:
            for prog in p.programs():
                for k, val in common.items():
                    set_uniform(prog, k, val)
                if p.shading:
                    for k, val in shading.items():
                        set_uniform(prog, k, val)
            p.set_uniforms(common)

    def _shading_uniforms(self) -> dict:
        fl, sc, v = self.frame_l, self.scene, self.variant
        cam = sc.camera
        rough = sc.boundary.roughness if sc.boundary.kind == "rough_dielectric" else 0.0
        return {"u_tsm_size": float(v.tsm_resolution), "u_texel_mm": float(fl.texel_mm),
                "u_lorigin_mm": tuple(fl.origin_mm), "u_proximity_mm": float(self.proximity_mm),
                "u_proximity_rgb_mm": tuple(float(x) for x in self.proximity_rgb_mm),
                "u_cam_pos": tuple(cam.origin_mm), "u_roughness": float(rough),
                "u_light_dir": tuple(sc.light.direction), "u_terms": int(self.terms),
                "u_lut_nbins": int(math.isqrt(v.lut_shape[0])),
                "u_lut_dz_mm": float(getattr(self, "lut_dz_mm", 1.0)),
                "u_lut_dz_scale_mm": float(getattr(self, "lut_dz_scale_mm", 1.0)),
                "u_lut_T": int(v.lut_shape[1]),
                **{k: UNITS[k] for k in ("u_tsm_irr", "u_tsm_geo", "u_lut", "u_gpos", "u_gnormal", "u_global_lr")},
                "u_cam_pos_lr": tuple(cam.origin_mm),
                "u_sigma_s": tuple(float(x) for x in sc.medium.sigma_s_prime_per_mm),
                "u_sigma_t": tuple(float(a) + float(b) for a, b in zip(sc.medium.sigma_s_prime_per_mm,
                                                                       sc.medium.sigma_a_per_mm)),
                "u_pattern": self.pattern, "u_local_w": self.local_w, "u_point_norm": self.point_norm}

    # ------------------------------------------------------------------ one frame
    def _timed(self, p) -> None:
        p.bind()
        with self.queries[p.name]:
            p.run()

    def frame(self, terms: int | None = None) -> dict:
        """Run every pass once; returns GPU milliseconds per pass (timer queries). `terms`
        (TERM_LOCAL | TERM_GLOBAL bits) overrides, for this frame, which responses are shaded."""
        ctx, mgl = self.ctx, self.mgl
        ctx.enable(mgl.DEPTH_TEST)
        for p in self.light_passes:
            self._timed(p)
        self.light.bind_maps()
        if self.t_lut is not None:
            self.t_lut.use(UNITS["u_lut"])
        if self.peel is not None:
            self.peel.t_peel.use(UNITS["u_peel"])
        camera_prog = self.output.p_cam
        if terms is not None:
            camera_prog["u_terms"].value = terms
        for p in self.camera_passes:
            self._timed(p)
        if terms is not None:
            camera_prog["u_terms"].value = self.terms
        ctx.finish()
        self.light.unbind_maps()
        return {k: q.elapsed / 1e6 for k, q in self.queries.items()}

    def read(self) -> np.ndarray:
        W, H = self.scene.camera.resolution
        a = np.frombuffer(self.output.t_out.read(), np.float32).reshape(H, W, 4)[..., :3]
        return np.ascontiguousarray(a[::-1])

    def check_gl(self):
        err = self.ctx.error
        if err != "GL_NO_ERROR":
            raise RuntimeError(f"GL error after TSM frame: {err}")

    def release(self):
        context.idle_framebuffer().use()
        for p in self.passes:
            p.release()
        for obj in [getattr(self, k, None) for k in ("vbo", "ibo", "t_lut")] + list(getattr(self, "queries", {}).values()):
            if obj is not None:
                try:
                    obj.release()
                except Exception:
                    pass


# A frame slower than this (software GL at thousands of pixels a side: minutes) is timed once
# after its warm-up instead of `frames` times, and says so on stderr.
SLOW_FRAME_S = 5.0
NOTICE_PIXELS = 2048 * 2048   # larger frames say what they are before the first (it can take minutes)


def render(scene, variant: Variant | str = "paper", *, frames: int = 3, warmup: int = 1) -> TSMResult:
    """Render a scene with a TSM variant; frame time is the median over `frames` after `warmup`
    (one timed frame where the warm-up took more than SLOW_FRAME_S)."""
    import sys

    r = TSMRenderer(scene, variant)
    w, h = scene.camera.resolution
    if w * h > NOTICE_PIXELS:
        print(f"TSM {r.variant.name}: rendering {w} x {h} on {context.describe(r.ctx).get('renderer', 'this GL')} ...",
              file=sys.stderr, flush=True)
    try:
        per_pass, walls = [], []
        i = 0
        while i < warmup + frames:
            t0 = time.perf_counter()
            ms = r.frame()
            wall = (time.perf_counter() - t0) * 1e3
            if i >= warmup:
                per_pass.append(ms)
                walls.append(wall)
            elif wall > SLOW_FRAME_S * 1e3 and frames > 1:
                frames = 1
                print(f"TSM {r.variant.name} at {w} x {h}: the warm-up frame took {wall / 1e3:.0f} s on {context.describe(r.ctx).get('renderer', 'this GL')}; "
                      "timing one frame, not three", file=sys.stderr, flush=True)
            i += 1
        r.check_gl()
        img = r.read()
        if not np.isfinite(img).all():
            raise RuntimeError(f"TSM produced non-finite pixels ({scene.name}, {r.variant.name})")
        med = {k: statistics.median(p[k] for p in per_pass) for k in per_pass[0]}
        sidecar = {
            "renderer": "tsm", "scene": scene.name, "scene_hash": case_mod.content_hash(scene),
            "material": scene.medium.name, "variant": r.variant.name, "settings": r.variant.settings(),
            "frame_ms": statistics.median(walls), "frame_ms_all": walls, "pass_ms": med,
            "gl": context.describe(r.ctx), "machine": platform.node(),
            "tsm": {"texel_mm": r.frame_l.texel_mm, "extent_mm": r.frame_l.extent_mm,
                    "proximity_mm": r.proximity_mm, "terms": {"local": bool(r.terms & TERM_LOCAL), "global": bool(r.terms & TERM_GLOBAL)},
                    "pattern": r.pattern.tolist(), "eta_effective": r.eta, "notes": r.notes},
            "versions": {"tsm_gl": RENDERER_VERSION},
        }
        return TSMResult(img, sidecar, walls)
    finally:
        r.release()
