"""The TSM's GL passes, a class each, in the order the renderer runs them:

- `LightMapPass` ("tsm"): the translucent shadow map from the light (tsm.vert/tsm.frag):
  irradiance and geometry (depth, normal, Ft) targets, and layer 0 of a depth peel.
- `DepthPeelPass` ("peel"): the deeper light-space layers and their packing (peel.frag,
  peel_pack.frag); only for `peel_layers > 1`.
- `MipmapPass` ("mipmap"): the two maps' mip chains (glGenerateMipmap).
- `GBufferPass` ("camera"): the camera's positions and normals (gbuffer.*), deferred shading.
- `GlobalLowResPass` ("global"): the global response at 1/global_scale resolution.
- `ShadePass` ("shade"): local + global response and compose, full screen (shade.frag).
- `ForwardPass` ("shade"): G-buffer and shading in one forward pass (forward.*), for
  `global_per = "vertex"` or `camera_pass = "forward"`.

Each pass builds its own GL objects from the renderer's shared state (`TSMRenderer`: the
scene, the variant, the geometry buffers, the light frame), names the programs its uniforms go
to, binds its inputs (`bind`, untimed) and runs (`run`, inside its timer query)."""
from tsm_gl.passes.base import UNITS, GLPass
from tsm_gl.passes.camera import ForwardPass, GBufferPass, GlobalLowResPass, ShadePass
from tsm_gl.passes.light import DepthPeelPass, LightMapPass, MipmapPass

__all__ = ["UNITS", "GLPass", "LightMapPass", "DepthPeelPass", "MipmapPass", "GBufferPass", "GlobalLowResPass",
           "ShadePass", "ForwardPass"]
