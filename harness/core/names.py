"""The one rule for names that become parts of file names (variants, renderers, plugins, scenes,
suites), and the check that every output path stays inside its output folder.

A name is 1-64 characters from letters, digits, `_`, `-`, `.` and `+`, starts with a letter or a
digit and holds no `..`: no path separator, no parent step, no shell or HTML metacharacter."""
from __future__ import annotations

import re
from pathlib import Path

from harness.core.errors import HarnessError

RULE = ("1-64 characters from letters, digits, '_', '-', '.' and '+', starting with a letter or digit, "
        "without '..'")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")


def problem(name) -> str | None:
    """Why `name` cannot name a file, or None when it can."""
    if not isinstance(name, str) or not _NAME.match(name) or ".." in name:
        return f"{name!r} cannot be part of a file name: use {RULE}"
    return None


def check(name, what: str) -> str:
    """`name` when it follows the rule, else HarnessError naming `what` (e.g. "--renderer-cmd")."""
    p = problem(name)
    if p:
        raise HarnessError(f"{what}: {p}")
    return name


def inside(root: Path, path: Path) -> Path:
    """`path` when it resolves to a place inside `root`, else HarnessError (a name escaped)."""
    r = Path(root).resolve()
    p = Path(path).resolve()
    if p != r and r not in p.parents:
        raise HarnessError(f"refusing to write {p}: it lies outside the output folder {r}")
    return Path(path)
