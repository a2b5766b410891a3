"""The passes from the light: the translucent shadow map, its depth-peeled layers, its mip chain."""
from __future__ import annotations

import math

from tsm_gl import shaders
from tsm_gl.passes.base import UNITS, GLPass, mat_bytes, set_uniform


class DepthPeelPass(GLPass):
    """Light-space layers 1..L-1 (layer 0 is a third target of the TSM pass), each the next
    surface crossing behind the previous layer, packed into one RGBA texture (`t_peel`)."""

    name = "peel"

    def __init__(self, r):
        super().__init__(r)
        ctx, mgl, defines, N = r.ctx, r.mgl, r.defines, r.variant.tsm_resolution
        self.p_peel = shaders.program(ctx, "tsm.vert", "peel.frag", defines)
        self.vao_peel = ctx.vertex_array(self.p_peel, [(r.vbo, "3f 12x", "in_position")], r.ibo)
        self.peel_depth = ctx.depth_renderbuffer((N, N))
        self.t_layers = [ctx.texture((N, N), 1, dtype="f4") for _ in range(r.variant.peel_layers)]
        for t in self.t_layers:
            t.filter = (mgl.NEAREST, mgl.NEAREST)
        self.peel_fbos = [ctx.framebuffer([t], self.peel_depth) for t in self.t_layers[1:]]
        self.t_peel = ctx.texture((N, N), 4, dtype="f4")
        self.t_peel.filter = (mgl.NEAREST, mgl.NEAREST)
        self.fbo_pack = ctx.framebuffer([self.t_peel])
        self.p_pack = shaders.program(ctx, "fullscreen.vert", "peel_pack.frag", defines)
        self.vao_pack = ctx.vertex_array(self.p_pack, [])

    @property
    def layer0(self):
        return self.t_layers[0]

    def set_uniforms(self, common: dict) -> None:
        fl = self.r.frame_l
        self.p_peel["u_light_mvp"].write(mat_bytes(fl.mvp()))
        for k in ("u_lx", "u_ly", "u_lz", "u_zmax"):
            set_uniform(self.p_peel, k, common[k])
        set_uniform(self.p_peel, "u_prev_depth", UNITS["u_layer0"])
        set_uniform(self.p_peel, "u_peel_eps_mm", float(1e-3 * fl.depth_range_mm))
        for i in range(4):
            set_uniform(self.p_pack, f"u_layer{i}", UNITS["u_layer0"] + i)
        set_uniform(self.p_pack, "u_layers", int(self.r.variant.peel_layers))

    def run(self) -> None:
        ctx, mgl = self.r.ctx, self.r.mgl
        for i, fbo in enumerate(self.peel_fbos):   # every face: the layers alternate entries and exits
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


class LightMapPass(GLPass):
    """The translucent shadow map: irradiance (`t_irr`, the variant's precision) and geometry
    (`t_geo`: depth, normal, Ft; always float32) rendered from the light, plus `extra_target`
    (depth peeling's layer 0) when given. Read by the camera passes through `sampler`."""

    name = "tsm"

    def __init__(self, r, extra_target=None):
        super().__init__(r)
        ctx, mgl, v = r.ctx, r.mgl, r.variant
        N = v.tsm_resolution
        dt = "f2" if v.precision == "float16" else "f4"
        # the geometry target (depth, normal, Ft) is always float32: RGBA16F mip chains round
        # depth down on llvmpipe (-0.02 mm by lod 3-6, +0.8% in B; driver-dependent), so half
        # precision applies to the irradiance target only
        self.p_tsm = shaders.program(ctx, "tsm.vert", "tsm.frag", r.defines)
        self.vao_tsm = ctx.vertex_array(self.p_tsm, [(r.vbo, "3f 3f", "in_position", "in_normal")], r.ibo)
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
        self.sampler = ctx.sampler(filter=(mgl.LINEAR_MIPMAP_NEAREST, mgl.LINEAR), border_color=(0.0, 0.0, 0.0, 0.0))
        targets = [self.t_irr, self.t_geo] + ([extra_target] if extra_target is not None else [])
        self.depth = ctx.depth_renderbuffer((N, N))   # kept, so that release() frees it too
        self.fbo_tsm = ctx.framebuffer(targets, self.depth)

    def programs(self) -> list:
        return [self.p_tsm]

    def set_uniforms(self, common: dict) -> None:
        self.p_tsm["u_light_mvp"].write(mat_bytes(self.r.frame_l.mvp()))

    def bind(self) -> None:
        ctx, mgl, r = self.r.ctx, self.r.mgl, self.r
        # for a closed, outward mesh the surface nearest the light always faces it, so faces
        # turned away from the light can be culled in the TSM pass (not for open meshes, nor
        # when peeling: deeper layers need faces turned away from the light)
        if r.variant.cull_back_faces and r.geom.mesh.is_watertight and r.peel is None:
            ctx.enable(mgl.CULL_FACE)
        else:
            ctx.disable(mgl.CULL_FACE)

    def run(self) -> None:
        self.fbo_tsm.use()
        self.fbo_tsm.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self.vao_tsm.render(self.r.mgl.TRIANGLES)
        self.r.ctx.disable(self.r.mgl.CULL_FACE)

    def bind_maps(self) -> None:
        """The maps and their zero-border sampler on the units the camera passes read."""
        self.t_irr.use(UNITS["u_tsm_irr"])
        self.t_geo.use(UNITS["u_tsm_geo"])
        self.sampler.use(UNITS["u_tsm_irr"])
        self.sampler.use(UNITS["u_tsm_geo"])

    def unbind_maps(self) -> None:
        self.sampler.clear(UNITS["u_tsm_irr"])
        self.sampler.clear(UNITS["u_tsm_geo"])


class MipmapPass(GLPass):
    """The mip chains of the light map's two targets (the global response's filtered reads)."""

    name = "mipmap"

    def __init__(self, r, light: LightMapPass):
        super().__init__(r)
        self.light = light

    def run(self) -> None:
        lm = self.light
        lm.t_irr.build_mipmaps(0, lm.levels - 1)
        lm.t_geo.build_mipmaps(0, lm.levels - 1)

    def release(self) -> None:   # the textures are the light pass's
        pass

