"""tsm-harness: ground-truth validation of Translucent Shadow Maps against path tracing.

Importing the package points Dr.Jit at Debian's LLVM 19 when the user has not said otherwise
(Mitsuba 3.9.1's LLVM variant crashes with Debian 12's default LLVM 15; see DESIGN.md).
"""
import os

__version__ = "0.1.0"

_LLVM19 = "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"
if "DRJIT_LIBLLVM_PATH" not in os.environ and os.path.exists(_LLVM19):
    os.environ["DRJIT_LIBLLVM_PATH"] = _LLVM19
