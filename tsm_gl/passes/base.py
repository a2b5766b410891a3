"""What every GL pass shares: the sampler units, uniform writes and the pass interface."""
from __future__ import annotations

import numpy as np

# texture unit of each sampler; depth peeling's layer i (and the previous layer in the peel pass)
# use u_layer0 + i: they are bound only in the peel passes
UNITS = {"u_tsm_irr": 0, "u_tsm_geo": 1, "u_lut": 2, "u_gpos": 3, "u_gnormal": 4, "u_peel": 5,
         "u_layer0": 6, "u_global_lr": 7}


def set_uniform(prog, name, value):
    """Write a uniform if the program has it (the compiler drops unused ones)."""
    if name in prog:
        u = prog[name]
        if isinstance(value, np.ndarray):
            u.write(np.ascontiguousarray(value, np.float32).tobytes())
        else:
            u.value = value


def mat_bytes(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(m.T, np.float32).tobytes()  # column-major for GL


class GLPass:
    """One pass: its GL objects, built from the renderer `r` at construction."""

    name = ""                  # its key in the frame's per-pass milliseconds (timer query)
    shading = False            # evaluates the responses: receives the pattern, LUT and shading uniforms

    def __init__(self, r):
        self.r = r

    def programs(self) -> list:
        """The programs that receive the light and medium uniforms every pass shares."""
        return []

    def set_uniforms(self, common: dict) -> None:
        """This pass's own uniforms, after the shared ones (`common`)."""

    def bind(self) -> None:
        """Bind this pass's inputs (before its timer starts)."""

    def run(self) -> None:
        raise NotImplementedError

    def release(self) -> None:
        for name, obj in list(vars(self).items()):
            if name != "r" and hasattr(obj, "release"):
                try:
                    obj.release()
                except Exception:
                    pass
            elif isinstance(obj, list):
                for x in obj:
                    if hasattr(x, "release"):
                        x.release()
