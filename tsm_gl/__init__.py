"""tsm_gl: Translucent Shadow Maps (Dachsbacher & Stamminger 2003) in ModernGL, headless (EGL).

`render(scene, variant)` is the entry point; every approximation the method makes is a named,
switchable setting of a `Variant` (see `tsm_gl.variants`)."""
from tsm_gl.variants import VARIANTS, Variant, get_variant  # noqa: F401
