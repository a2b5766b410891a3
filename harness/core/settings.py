"""Every setting the harness reads from its environment, and every default budget, defined once.

Environment variables (README "Environment variables"):
    TSMH_CACHE            reference cache folder            (default: <project>/.cache/references)
    TSMH_MESH_PATH        mesh search path, os.pathsep-separated folders
    TSMH_CLUSTER          Dask scheduler address for reference passes
    TSMH_MITSUBA_VARIANT  force a Mitsuba variant
    TSMH_FORCE_CUDA       "1": choose cuda_ad_rgb as if a GPU were present
    TSMH_FAULT            tests only: crash at a named point (harness.core.faults)
    DRJIT_LIBLLVM_PATH    LLVM for Dr.Jit's LLVM backend (default: Debian's libLLVM.so.19.1)
A leaf module: it imports nothing from the harness."""
from __future__ import annotations

import math
import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[2]
REPORTS_DIR = PROJECT_ROOT / "reports"
DEFAULT_HISTORY = REPORTS_DIR / "history.sqlite"
COMMITTED_REFERENCES = PROJECT_ROOT / "scenes" / "references"
LLVM19 = "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"

# default budgets: one value each, used by the CLI, compare, report and the reference getters
REFERENCE_SPP = 1024          # a Mitsuba reference that is not cached or committed
DIPOLE_SAMPLES = 20000        # straight-path integrator: area-uniform surface samples per half
DIPOLE_PROBES = 16            # straight-path integrator: probe rays per pixel per half
DIPOLE_TARGET_NOISE = 0.04    # compare and report: integrals refined to this relative noise (4 rounds at most)
SPP_PER_PASS = 64             # samples per independent pass where no resolution decides (two halves, variance)
# a reference's pass: about PASS_SAMPLES samples over the whole image, SPP_PER_PASS_RANGE per pixel.
# A pass has a fixed cost (kernel tracing, launches: measured 0.81 s on the 64 x 64 sphere, 42% of a
# 64-spp pass), so larger passes are cheaper per sample; 2^20 lanes stay well within memory.
PASS_SAMPLES = 1 << 20
SPP_PER_PASS_RANGE = (16, 256)


def spp_per_pass_for(pixels: int) -> int:
    """Samples per pixel of one pass for an image of `pixels` pixels: PASS_SAMPLES / pixels as a
    power of 2 within SPP_PER_PASS_RANGE (64 x 64 -> 256, 128 x 128 -> 64, 256 x 256 -> 16)."""
    lo, hi = SPP_PER_PASS_RANGE
    k = 2 ** round(math.log2(max(PASS_SAMPLES / max(int(pixels), 1), 1.0)))
    return int(min(max(k, lo), hi))


def env(name: str, default: str | None = None) -> str | None:
    return os.environ.get(name, default)


def cache_root() -> Path:
    return Path(env("TSMH_CACHE") or PROJECT_ROOT / ".cache" / "references")


def mesh_path() -> list[Path]:
    return [Path(e) for e in (env("TSMH_MESH_PATH") or "").split(os.pathsep) if e]


def cluster_address() -> str | None:
    return env("TSMH_CLUSTER") or None


def mitsuba_variant_override() -> str | None:
    return env("TSMH_MITSUBA_VARIANT") or None


def force_cuda() -> bool:
    return env("TSMH_FORCE_CUDA") == "1"


def fault_point() -> str | None:
    return env("TSMH_FAULT")


def point_drjit_at_llvm19() -> None:
    """Mitsuba 3.9.1's LLVM variant crashes with Debian 12's LLVM 15 ("Cannot select ... fminimum"); it runs with LLVM 19."""
    if "DRJIT_LIBLLVM_PATH" not in os.environ and os.path.exists(LLVM19):
        os.environ["DRJIT_LIBLLVM_PATH"] = LLVM19


def snapshot() -> dict:
    """The settings in effect, for the record of every run (report.json `settings`)."""
    return {"TSMH_CACHE": str(cache_root()), "TSMH_MESH_PATH": [str(p) for p in mesh_path()],
            "TSMH_CLUSTER": cluster_address(), "TSMH_MITSUBA_VARIANT": mitsuba_variant_override(),
            "TSMH_FORCE_CUDA": force_cuda(), "DRJIT_LIBLLVM_PATH": env("DRJIT_LIBLLVM_PATH"),
            "REFERENCE_SPP": REFERENCE_SPP, "DIPOLE_SAMPLES": DIPOLE_SAMPLES, "SPP_PER_PASS": SPP_PER_PASS,
            "PASS_SAMPLES": PASS_SAMPLES, "SPP_PER_PASS_RANGE": list(SPP_PER_PASS_RANGE)}
