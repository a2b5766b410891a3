"""Layer 8, cli: `tsmh`, a thin layer over the library. The group and its error handling
(base) and what the commands share (options); a module per command group: inputs (scene, mesh,
external, materials), render (variants, render, export-mitsuba, profiles), references, requires, compare
(compare, sweep), report (report, accept, history) and bench. Imports point into every layer
below and this one.

The commands import the library inside their bodies, the one place in the project that does: so
`tsmh --help` and the quick commands start in about 0.7 s instead of 1.6 s (Mitsuba, Dr.Jit,
ModernGL and matplotlib load only for a command that uses them)."""
from harness.cli import bench, compare, inputs, references, render, report, requires  # noqa: F401  (each registers its commands)
from harness.cli.base import main

__all__ = ["main"]
