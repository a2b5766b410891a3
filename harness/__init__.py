"""tsm-harness: ground-truth validation of Translucent Shadow Maps against path tracing.

Importing the package points Dr.Jit at Debian's LLVM 19 when the user has not said otherwise
(Mitsuba 3.9.1's LLVM variant crashes with Debian 12's default LLVM 15 with "Cannot select ...
fminimum"; it runs with Debian's libllvm19 and DRJIT_LIBLLVM_PATH pointing at libLLVM.so.19.1).
"""

__version__ = "0.1.0"

from harness.core import settings as _settings  # noqa: E402

_settings.point_drjit_at_llvm19()
