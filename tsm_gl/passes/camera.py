"""The passes from the camera: deferred (G-buffer, optional low-resolution global response,
full-screen shading) or forward (one pass, for per-vertex global response or a forward camera
pass). Either ends in `t_out`, the linear RGB image."""
from __future__ import annotations

from tsm_gl import shaders
from tsm_gl.passes.base import UNITS, GLPass, mat_bytes, set_uniform


def _mesh_vao(r, prog):
    return r.ctx.vertex_array(prog, [(r.vbo, "3f 3f", "in_position", "in_normal")], r.ibo)


def _rasterise(r, fbo, vao) -> None:
    """The mesh from the camera into `fbo`, cleared first (colour 0, depth 1)."""
    fbo.use()
    fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
    vao.render(r.mgl.TRIANGLES)


def _cull_if_closed(r) -> None:
    if r.variant.cull_back_faces:
        r.ctx.enable(r.mgl.CULL_FACE)   # closed outward mesh: back faces are never visible


class GBufferPass(GLPass):
    """World positions and normals of the visible surface, per camera pixel."""

    name = "camera"

    def __init__(self, r):
        super().__init__(r)
        ctx, mgl = r.ctx, r.mgl
        W, H = r.scene.camera.resolution
        self.p_g = shaders.program(ctx, "gbuffer.vert", "gbuffer.frag", r.defines)
        self.vao_g = _mesh_vao(r, self.p_g)
        self.depth_cam = ctx.depth_renderbuffer((W, H))
        self.t_gpos = ctx.texture((W, H), 4, dtype="f4")
        self.t_gnrm = ctx.texture((W, H), 4, dtype="f4")
        for t in (self.t_gpos, self.t_gnrm):
            t.filter = (mgl.NEAREST, mgl.NEAREST)
        self.fbo_g = ctx.framebuffer([self.t_gpos, self.t_gnrm], self.depth_cam)

    def programs(self) -> list:
        return [self.p_g]

    def set_uniforms(self, common: dict) -> None:
        self.p_g["u_mvp"].write(mat_bytes(self.r.mvp))

    def bind(self) -> None:
        _cull_if_closed(self.r)

    def run(self) -> None:
        _rasterise(self.r, self.fbo_g, self.vao_g)
        # the full-screen passes after it read the G-buffer and test no depth
        self.r.ctx.disable(self.r.mgl.DEPTH_TEST)
        self.t_gpos.use(UNITS["u_gpos"])
        self.t_gnrm.use(UNITS["u_gnormal"])


class GlobalLowResPass(GLPass):
    """The global response at 1/global_scale of the camera's resolution (`t_glr`), which the
    shade pass upsamples."""

    name = "global"
    shading = True

    def __init__(self, r):
        super().__init__(r)
        ctx, mgl, s = r.ctx, r.mgl, r.variant.global_scale
        W, H = r.scene.camera.resolution
        self.t_glr = ctx.texture(((W + s - 1) // s, (H + s - 1) // s), 4, dtype="f4")
        self.t_glr.filter = (mgl.NEAREST, mgl.NEAREST)
        self.fbo_glr = ctx.framebuffer([self.t_glr])
        self.p_glr = shaders.program(ctx, "fullscreen.vert", "global_lowres.frag", r.defines)
        self.vao_glr = ctx.vertex_array(self.p_glr, [])

    def programs(self) -> list:
        return [self.p_glr]

    def run(self) -> None:
        self.fbo_glr.use()
        self.vao_glr.render(self.r.mgl.TRIANGLES, vertices=3)
        self.t_glr.use(UNITS["u_global_lr"])


class _OutputPass(GLPass):
    """A pass that writes the final image (`t_out`) with its camera program `p_cam`, the one
    program that reads the packed peel layers."""

    name = "shade"
    shading = True

    def programs(self) -> list:
        return [self.p_cam]

    def set_uniforms(self, common: dict) -> None:
        if "u_mvp" in self.p_cam:
            self.p_cam["u_mvp"].write(mat_bytes(self.r.mvp))
        set_uniform(self.p_cam, "u_peel", UNITS["u_peel"])
        set_uniform(self.p_cam, "u_peel_layers", int(self.r.variant.peel_layers))


class ShadePass(_OutputPass):
    """Local + global response and compose, one full-screen triangle (shade.frag) -> `t_out`."""

    def __init__(self, r):
        super().__init__(r)
        ctx = r.ctx
        W, H = r.scene.camera.resolution
        self.t_out = ctx.texture((W, H), 4, dtype="f4")
        self.p_cam = shaders.program(ctx, "fullscreen.vert", "shade.frag", r.defines)
        self.vao_cam = ctx.vertex_array(self.p_cam, [])
        self.fbo_out = ctx.framebuffer([self.t_out])

    def run(self) -> None:
        self.fbo_out.use()
        self.vao_cam.render(self.r.mgl.TRIANGLES, vertices=3)


class ForwardPass(_OutputPass):
    """G-buffer and shading together: the mesh rasterised from the camera, every fragment
    shaded (forward.vert evaluates the global response per vertex when the variant says so)."""

    def __init__(self, r):
        super().__init__(r)
        ctx = r.ctx
        W, H = r.scene.camera.resolution
        self.t_out = ctx.texture((W, H), 4, dtype="f4")
        self.depth_cam = ctx.depth_renderbuffer((W, H))
        self.p_cam = shaders.program(ctx, "forward.vert", "forward.frag", r.defines)
        self.vao_cam = _mesh_vao(r, self.p_cam)
        self.fbo_out = ctx.framebuffer([self.t_out], self.depth_cam)

    def bind(self) -> None:
        _cull_if_closed(self.r)

    def run(self) -> None:
        _rasterise(self.r, self.fbo_out, self.vao_cam)
