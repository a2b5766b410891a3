"""Layer 8, cli: `tsmh`, a thin layer over the library. The group and its error handling
(base); the commands over inputs (inputs: scene, mesh, external, materials) and over runs (run:
render, references, compare, report, sweep, bench, profiles...). Imports point into every layer
below and this one.

The commands import the library inside their bodies, the one place in the project that does: so
`tsmh --help` and the quick commands start in about 0.7 s instead of 1.6 s (Mitsuba, Dr.Jit,
ModernGL and matplotlib load only for a command that uses them)."""
from harness.cli import inputs, run  # noqa: F401  (each registers its commands on `main`)
from harness.cli.base import main

__all__ = ["main"]
