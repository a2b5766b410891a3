"""The TSM renderer: scene spec -> linear RGB image (H, W, 3) float32 + sidecar.

Passes (each its own shader under tsm_gl/shaders): TSM from the light (tsm.*), mip-map
(glGenerateMipmap), camera G-buffer (gbuffer.*), then local + global response and compose in
one full-screen pass (shade.frag) or, for `global_per = "vertex"`, a forward pass whose vertex
shader evaluates the global response (forward.*). Background pixels are 0.
"""
from __future__ import annotations

import math
import platform
import statistics
import time
from dataclasses import dataclass, field

import numpy as np

from harness import camera as cammod
from harness import spec as spec_mod
from harness.errors import HarnessError
from harness.meshes import Geometry, scene_geometry
from tsm_gl import context, lut as lutmod, shaders
from tsm_gl import variant_files
from tsm_gl.variants import Variant

# The shaders' constants, defined once here and passed to them as #defines and sampler units.
TERM_LOCAL, TERM_GLOBAL = 1, 2         # bits of u_terms: which responses a frame evaluates
UNITS = {"u_tsm_irr": 0, "u_tsm_geo": 1, "u_lut": 2, "u_gpos": 3, "u_gnormal": 4, "u_peel": 5,
         "u_layer0": 6, "u_global_lr": 7}   # texture unit of each sampler; depth peeling's layer i
# (and the previous layer in the peel pass) use u_layer0 + i: they are bound only in the peel passes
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


def _set(prog, name, value):
    if name in prog:
        u = prog[name]
        if isinstance(value, np.ndarray):
            u.write(np.ascontiguousarray(value, np.float32).tobytes())
        else:
            u.value = value


def _mat(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(m.T, np.float32).tobytes()  # column-major for GL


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
    """GL resources for one (scene, variant); `frame()` runs every pass once."""

    def __init__(self, scene, variant: Variant | str = "paper", geom: Geometry | None = None):
        import moderngl

        self.mgl = moderngl
        self.scene = scene
        # a built-in variant's name or a variant file's path (tsm_gl/variant_files.py)
        self.variant = variant_files.resolve(variant) if isinstance(variant, str) else variant
        self.ctx = context.get_context()
        self.geom = geom or scene_geometry(scene)   # the one mesh check (harness.meshes.check)
        v = self.variant
        N = v.tsm_resolution
        self.frame_l = LightFrame.fit(self.geom, scene.light.direction, N)
        med = scene.medium
        self.eta = scene.eta_effective
        self.coeff = lutmod.coefficients(med, self.eta)
        h = self.frame_l.texel_mm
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
        defines = {"N_SAMPLES": v.samples, "LOCAL_HALF": v.local_size // 2,
                   "TERM_LOCAL": TERM_LOCAL, "TERM_GLOBAL": TERM_GLOBAL}
        if v.rd == "lut":
            defines["RD_LUT"] = None
        if v.global_per == "vertex":
            defines["GLOBAL_PER_VERTEX"] = None
        if v.peel_layers > 1:
            defines["DEPTH_PEEL"] = None
        if v.global_scale > 1:
            defines["GLOBAL_SCALE"] = v.global_scale
        if v.filter == "exhaustive":
            defines["FILTER_EXHAUSTIVE"] = None
            defines["EXHAUSTIVE_LOD"] = v.exhaustive_lod
            self.terms = TERM_LOCAL | TERM_GLOBAL
        self.forward = v.global_per == "vertex" or v.camera_pass == "forward"
        if self.forward and v.filter == "exhaustive":
            raise HarnessError(f"variant {v.name}: the exhaustive filter runs in the deferred camera pass only")
        check_context_limits(self.ctx, v, scene.camera.resolution)
        try:
            self._build(defines)
        except HarnessError:
            raise
        except Exception as e:   # a driver refusal the limits above did not foresee
            self.release()
            raise HarnessError(f"variant {v.name}: the GL context ({context.describe(self.ctx)['renderer']}) "
                               f"refused its resources: {str(e).strip().splitlines()[0][:300]}; try a smaller "
                               f"tsm_resolution, lut_shape, samples or local_size (`tsmh variants` lists the "
                               f"bounds)") from None

    # ------------------------------------------------------------------ resources
    def _build(self, defines):
        ctx, v, g = self.ctx, self.variant, self.geom
        mgl = self.mgl
        N = v.tsm_resolution
        dt = "f2" if v.precision == "float16" else "f4"
        # the geometry target (depth, normal, Ft) is always float32: RGBA16F mip chains round
        # depth down on llvmpipe (-0.02 mm by lod 3-6, +0.8% in B; driver-dependent), so half
        # precision applies to the irradiance target only
        data = np.hstack([g.vertices_mm, g.normals]).astype("f4")
        self.vbo = ctx.buffer(data.tobytes())
        self.ibo = ctx.buffer(g.faces.astype("i4").tobytes())
        self.p_tsm = shaders.program(ctx, "tsm.vert", "tsm.frag", defines)
        self.vao_tsm = ctx.vertex_array(self.p_tsm, [(self.vbo, "3f 3f", "in_position", "in_normal")], self.ibo)
        self.t_irr = ctx.texture((N, N), 4, dtype=dt)
        self.t_geo = ctx.texture((N, N), 4, dtype="f4")
        self.levels = int(math.log2(N)) + 1
        for t in (self.t_irr, self.t_geo):
            t.build_mipmaps(0, self.levels - 1)
            t.filter = (mgl.LINEAR_MIPMAP_NEAREST, mgl.LINEAR)  # pattern lods are integers
            t.repeat_x = t.repeat_y = False
        # the global response's filtered reads: outside the map there is nothing (a zero
        # border), so a pattern sample fades out as it leaves the map instead of being dropped
        # at its edge (dropping it made the image jump where lo.xy + offset crossed the edge:
        # rings and lines of constant light-space x or y, measured on the sphere)
        self.s_tsm = ctx.sampler(filter=(mgl.LINEAR_MIPMAP_NEAREST, mgl.LINEAR), border_color=(0.0, 0.0, 0.0, 0.0))
        self.peel_fbos = []
        self.t_layers = []
        if v.peel_layers > 1:
            # layer 0 is written by the TSM pass itself (a float32 third target); the TSM pass
            # then must not cull, since deeper layers need faces turned away from the light
            self.p_peel = shaders.program(ctx, "tsm.vert", "peel.frag", defines)
            self.vao_peel = ctx.vertex_array(self.p_peel, [(self.vbo, "3f 12x", "in_position")], self.ibo)
            self.peel_depth = ctx.depth_renderbuffer((N, N))
            self.t_layers = [ctx.texture((N, N), 1, dtype="f4") for _ in range(v.peel_layers)]
            for t in self.t_layers:
                t.filter = (mgl.NEAREST, mgl.NEAREST)
            self.peel_fbos = [ctx.framebuffer([t], self.peel_depth) for t in self.t_layers[1:]]
            self.t_peel = ctx.texture((N, N), 4, dtype="f4")
            self.t_peel.filter = (mgl.NEAREST, mgl.NEAREST)
            self.fbo_pack = ctx.framebuffer([self.t_peel])
            self.p_pack = shaders.program(ctx, "fullscreen.vert", "peel_pack.frag", defines)
            self.vao_pack = ctx.vertex_array(self.p_pack, [])
        self.fbo_tsm = ctx.framebuffer([self.t_irr, self.t_geo, *self.t_layers[:1]], ctx.depth_renderbuffer((N, N)))
        W, H = self.scene.camera.resolution
        self.t_out = ctx.texture((W, H), 4, dtype="f4")
        self.depth_cam = ctx.depth_renderbuffer((W, H))
        if self.forward:
            self.p_cam = shaders.program(ctx, "forward.vert", "forward.frag", defines)
            self.vao_cam = ctx.vertex_array(self.p_cam, [(self.vbo, "3f 3f", "in_position", "in_normal")], self.ibo)
            self.fbo_out = ctx.framebuffer([self.t_out], self.depth_cam)
        else:
            self.p_g = shaders.program(ctx, "gbuffer.vert", "gbuffer.frag", defines)
            self.vao_g = ctx.vertex_array(self.p_g, [(self.vbo, "3f 3f", "in_position", "in_normal")], self.ibo)
            self.t_gpos = ctx.texture((W, H), 4, dtype="f4")
            self.t_gnrm = ctx.texture((W, H), 4, dtype="f4")
            for t in (self.t_gpos, self.t_gnrm):
                t.filter = (mgl.NEAREST, mgl.NEAREST)
            self.fbo_g = ctx.framebuffer([self.t_gpos, self.t_gnrm], self.depth_cam)
            self.p_cam = shaders.program(ctx, "fullscreen.vert", "shade.frag", defines)
            self.vao_cam = ctx.vertex_array(self.p_cam, [])
            self.fbo_out = ctx.framebuffer([self.t_out])
            if v.global_scale > 1:
                s_ = v.global_scale
                self.t_glr = ctx.texture(((W + s_ - 1) // s_, (H + s_ - 1) // s_), 4, dtype="f4")
                self.t_glr.filter = (mgl.NEAREST, mgl.NEAREST)
                self.fbo_glr = ctx.framebuffer([self.t_glr])
                self.p_glr = shaders.program(ctx, "fullscreen.vert", "global_lowres.frag", defines)
                self.vao_glr = ctx.vertex_array(self.p_glr, [])
        self.t_lut = None
        if v.rd == "lut":
            S, T, R = v.lut_shape
            self.lut_dz_mm = self.frame_l.depth_range_mm
            self.lut_dz_scale_mm = lutmod.dz_scale_mm(self.scene.medium)
            lut = lutmod.build_lut(self.scene.medium, self.eta, self.pattern, self.frame_l.texel_mm,
                                   self.lut_dz_mm, v.lut_shape, self.cells,
                                   exclude_near_mm=self.proximity_mm, integrate=v.lut_weights == "cell",
                                   dz_scale=self.lut_dz_scale_mm, profile=v.profile)
            # stored as log(Rd) (floored at 1e-30 1/mm^2), interpolated in the shader in log space
            log_lut = np.log(np.maximum(lut, 1e-30)).astype(np.float32)
            self.t_lut = ctx.texture3d((S, T, R), 3, log_lut.tobytes(), dtype="f4")
            self.t_lut.filter = (mgl.NEAREST, mgl.NEAREST)
        self._uniforms()
        names = ("tsm", "peel", "mipmap", "camera", "shade") if self.peel_fbos else ("tsm", "mipmap", "camera", "shade")
        if getattr(self, "p_glr", None) is not None:
            names = names + ("global",)
        self.queries = {k: ctx.query(time=True) for k in names}

    def _uniforms(self):
        fl, sc = self.frame_l, self.scene
        cam = sc.camera
        # a sphere around the bounds (trimesh's minimal bounding sphere needs qhull, which fails on
        # degenerate input)
        lo, hi = self.geom.mesh.bounds
        centre, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
        dist = np.linalg.norm(np.asarray(cam.origin_mm) - centre)
        near = max(dist - radius * 1.1, 1e-3 * dist)
        far = dist + radius * 1.1
        mvp = cammod.projection_matrix(cam, near, far) @ cammod.view_matrix(cam)
        common = {"u_zr": tuple(self.coeff["zr"]), "u_zv": tuple(self.coeff["zv"]),
                  "u_sigma_tr": tuple(self.coeff["sigma_tr"]), "u_albedo": tuple(self.coeff["albedo"]),
                  "u_eta": float(self.eta), "u_irradiance": tuple(sc.light.irradiance),
                  "u_lx": tuple(fl.lx), "u_ly": tuple(fl.ly), "u_lz": tuple(fl.lz), "u_zmax": float(fl.zmax)}
        progs = [self.p_tsm, self.p_cam] + ([self.p_g] if hasattr(self, "p_g") else []) + \
            ([self.p_glr] if getattr(self, "p_glr", None) is not None else [])
        for p in progs:
            for k, val in common.items():
                _set(p, k, val)
        self.p_tsm["u_light_mvp"].write(_mat(fl.mvp()))
        p = self.p_cam
        if "u_mvp" in p:
            p["u_mvp"].write(_mat(mvp))
        if hasattr(self, "p_g"):
            self.p_g["u_mvp"].write(_mat(mvp))
        rough = sc.boundary.roughness if sc.boundary.kind == "rough_dielectric" else 0.0
        shading = [p] + ([self.p_glr] if getattr(self, "p_glr", None) is not None else [])
        for k, val in {"u_tsm_size": float(self.variant.tsm_resolution), "u_texel_mm": float(fl.texel_mm),
                       "u_lorigin_mm": tuple(fl.origin_mm), "u_proximity_mm": float(self.proximity_mm),
                       "u_proximity_rgb_mm": tuple(float(x) for x in self.proximity_rgb_mm),
                       "u_cam_pos": tuple(cam.origin_mm), "u_roughness": float(rough),
                       "u_light_dir": tuple(sc.light.direction), "u_terms": int(self.terms),
                       "u_lut_nbins": int(math.isqrt(self.variant.lut_shape[0])),
                       "u_lut_dz_mm": float(getattr(self, "lut_dz_mm", 1.0)),
                       "u_lut_dz_scale_mm": float(getattr(self, "lut_dz_scale_mm", 1.0)),
                       "u_lut_T": int(self.variant.lut_shape[1]),
                       **{k: UNITS[k] for k in ("u_tsm_irr", "u_tsm_geo", "u_lut", "u_gpos", "u_gnormal", "u_global_lr")},
                       "u_cam_pos_lr": tuple(cam.origin_mm)}.items():
            for prog in shading:
                _set(prog, k, val)
        _set(p, "u_peel", UNITS["u_peel"])
        _set(p, "u_peel_layers", int(self.variant.peel_layers))
        if self.peel_fbos:
            for prog in (self.p_peel,):
                prog["u_light_mvp"].write(_mat(fl.mvp()))
                for k in ("u_lx", "u_ly", "u_lz", "u_zmax"):
                    _set(prog, k, common[k])
            _set(self.p_peel, "u_prev_depth", UNITS["u_layer0"])
            _set(self.p_peel, "u_peel_eps_mm", float(1e-3 * fl.depth_range_mm))
            for i in range(4):
                _set(self.p_pack, f"u_layer{i}", UNITS["u_layer0"] + i)
            _set(self.p_pack, "u_layers", int(self.variant.peel_layers))
        for prog in shading:
            _set(prog, "u_pattern", self.pattern)
            _set(prog, "u_local_w", self.local_w)
            _set(prog, "u_point_norm", self.point_norm)
        self.mvp = mvp

    # ------------------------------------------------------------------ one frame
    def frame(self, terms: int | None = None) -> dict:
        """Run every pass once; returns GPU milliseconds per pass (timer queries)."""
        ctx, mgl, q = self.ctx, self.mgl, self.queries
        ctx.enable(mgl.DEPTH_TEST)
        # for a closed, outward mesh the surface nearest the light always faces it, so faces
        # turned away from the light can be culled in the TSM pass (not for open meshes)
        if self.variant.cull_back_faces and self.geom.mesh.is_watertight and not self.peel_fbos:
            ctx.enable(mgl.CULL_FACE)
        else:
            ctx.disable(mgl.CULL_FACE)
        with q["tsm"]:
            self.fbo_tsm.use()
            self.fbo_tsm.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            self.vao_tsm.render(mgl.TRIANGLES)
        ctx.disable(mgl.CULL_FACE)
        if self.peel_fbos:
            with q["peel"]:  # every face: the layers alternate entries and exits
                for i, fbo in enumerate(self.peel_fbos):
                    fbo.use()
                    fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
                    self.t_layers[i].use(UNITS["u_layer0"])
                    self.vao_peel.render(mgl.TRIANGLES)
                ctx.disable(mgl.DEPTH_TEST)
                for i, t in enumerate(self.t_layers):
                    t.use(UNITS["u_layer0"] + i)
                self.fbo_pack.use()
                self.vao_pack.render(mgl.TRIANGLES, vertices=3)
                ctx.enable(mgl.DEPTH_TEST)
        with q["mipmap"]:
            self.t_irr.build_mipmaps(0, self.levels - 1)
            self.t_geo.build_mipmaps(0, self.levels - 1)
        self.t_irr.use(UNITS["u_tsm_irr"])
        self.t_geo.use(UNITS["u_tsm_geo"])
        self.s_tsm.use(UNITS["u_tsm_irr"])
        self.s_tsm.use(UNITS["u_tsm_geo"])
        if self.t_lut is not None:
            self.t_lut.use(UNITS["u_lut"])
        if self.peel_fbos:
            self.t_peel.use(UNITS["u_peel"])
        if terms is not None:
            self.p_cam["u_terms"].value = terms
        cull = mgl.CULL_FACE if self.variant.cull_back_faces else 0
        if self.forward:
            with q["shade"]:  # one forward pass: G-buffer and shading together
                if cull:
                    ctx.enable(mgl.CULL_FACE)  # closed outward mesh: back faces are never visible
                self.fbo_out.use()
                self.fbo_out.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
                self.vao_cam.render(mgl.TRIANGLES)
        else:
            with q["camera"]:
                if cull:
                    ctx.enable(mgl.CULL_FACE)
                self.fbo_g.use()
                self.fbo_g.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
                self.vao_g.render(mgl.TRIANGLES)
            ctx.disable(mgl.DEPTH_TEST)
            self.t_gpos.use(UNITS["u_gpos"])
            self.t_gnrm.use(UNITS["u_gnormal"])
            if getattr(self, "p_glr", None) is not None:
                with q["global"]:
                    self.fbo_glr.use()
                    self.vao_glr.render(mgl.TRIANGLES, vertices=3)
                self.t_glr.use(UNITS["u_global_lr"])
            with q["shade"]:
                self.fbo_out.use()
                self.vao_cam.render(mgl.TRIANGLES, vertices=3)
        if terms is not None:
            self.p_cam["u_terms"].value = self.terms
        ctx.finish()
        ran = tuple(k for k in q if not (self.forward and k == "camera"))
        self.s_tsm.clear(UNITS["u_tsm_irr"])
        self.s_tsm.clear(UNITS["u_tsm_geo"])
        return {k: q[k].elapsed / 1e6 for k in ran}

    def read(self) -> np.ndarray:
        W, H = self.scene.camera.resolution
        a = np.frombuffer(self.t_out.read(), np.float32).reshape(H, W, 4)[..., :3]
        return np.ascontiguousarray(a[::-1])

    def check_gl(self):
        err = self.ctx.error
        if err != "GL_NO_ERROR":
            raise RuntimeError(f"GL error after TSM frame: {err}")

    def release(self):
        context.idle_framebuffer().use()
        for name in list(vars(self)):
            obj = getattr(self, name)
            if hasattr(obj, "release") and name not in ("ctx", "mgl"):
                try:
                    obj.release()
                except Exception:
                    pass
            if isinstance(obj, dict):
                for x in obj.values():
                    if hasattr(x, "release"):
                        x.release()


def render(scene, variant: Variant | str = "paper", *, frames: int = 3, warmup: int = 1) -> TSMResult:
    """Render a scene with a TSM variant; frame time is the median over `frames` after `warmup`."""
    r = TSMRenderer(scene, variant)
    try:
        per_pass, walls = [], []
        for i in range(warmup + frames):
            t0 = time.perf_counter()
            ms = r.frame()
            wall = (time.perf_counter() - t0) * 1e3
            if i >= warmup:
                per_pass.append(ms)
                walls.append(wall)
        r.check_gl()
        img = r.read()
        if not np.isfinite(img).all():
            raise RuntimeError(f"TSM produced non-finite pixels ({scene.name}, {r.variant.name})")
        med = {k: statistics.median(p[k] for p in per_pass) for k in per_pass[0]}
        sidecar = {
            "renderer": "tsm", "scene": scene.name, "scene_hash": spec_mod.content_hash(scene),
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
