"""The one place where GL contexts are created: one headless EGL context per process."""
from __future__ import annotations

import functools

from harness.core.errors import HarnessError


@functools.cache
def get_context():
    """A headless OpenGL 4.1+ context through EGL (Mesa llvmpipe on CPU machines, the vendor
    driver on GPU machines), created once per process."""
    import moderngl

    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=410)
    except Exception as e:
        msg = str(e)
        hint = ("install Mesa's EGL and DRI drivers: apt-get install libegl1 libegl-mesa0 "
                "libgl1-mesa-dri libgbm1 (or run `make deps`)")
        if "libEGL" in msg or "egl" in msg.lower():
            raise HarnessError(f"cannot create a headless GL context: libEGL.so.1 or its driver is "
                               f"missing or unusable ({msg}); {hint}") from None
        raise HarnessError(f"cannot create a headless GL context ({msg}); {hint}") from None
    return ctx


def describe(ctx=None) -> dict:
    ctx = ctx or get_context()
    return {"renderer": ctx.info["GL_RENDERER"], "version": ctx.info["GL_VERSION"],
            "vendor": ctx.info["GL_VENDOR"]}


@functools.cache
def idle_framebuffer():
    """A 1x1 framebuffer that stays alive; bound before a renderer releases its own, since
    ModernGL rebinds the previously bound framebuffer when it creates one (a released one would
    give GL_INVALID_OPERATION)."""
    ctx = get_context()
    return ctx.simple_framebuffer((1, 1))
