"""Shaders are named files under tsm_gl/shaders, loaded by name.

`#include "file"` is expanded once per file; `#define`s are injected after `#version`, followed
by `#line` directives so that driver errors point at the right file line. A define whose value is
0 is still emitted (`#define NAME 0`), never dropped.
"""
from __future__ import annotations

from pathlib import Path

from harness.core.errors import HarnessError

_DIR = Path(__file__).resolve().parent / "shaders"


def names() -> list[str]:
    return sorted(p.name for p in _DIR.iterdir() if p.name.split(".")[-1] in ("vert", "frag", "glsl"))


def read(name: str) -> str:
    p = _DIR / name
    if not p.is_file():
        raise HarnessError(f"unknown shader {name!r}; known: {', '.join(names())}")
    return p.read_text()


def source(name: str, defines: dict | None = None) -> str:
    """Preprocessed source of shader `name` with `defines` (value None -> `#define NAME`)."""
    files = [name]
    seen: set[str] = set()

    def expand(fname: str, file_no: int) -> list[str]:
        out = []
        for i, line in enumerate(read(fname).splitlines(), start=1):
            s = line.strip()
            if s.startswith("#include"):
                inc = s.split('"')[1]
                if inc not in seen:
                    seen.add(inc)
                    files.append(inc)
                    out.extend(expand(inc, len(files) - 1))
                out.append(f"#line {i + 1} {file_no}")
            else:
                out.append(line)
        return out

    lines = expand(name, 0)
    if not lines or not lines[0].startswith("#version"):
        raise HarnessError(f"shader {name} must start with #version")
    head = [lines[0]]
    for k, v in (defines or {}).items():
        head.append(f"#define {k}" if v is None else f"#define {k} {v}")
    head.append("#line 2 0")
    return "\n".join(head + lines[1:]) + "\n"


def program(ctx, vert: str, frag: str | None = None, defines: dict | None = None):
    try:
        return ctx.program(vertex_shader=source(vert, defines),
                           fragment_shader=source(frag, defines) if frag else None)
    except Exception as e:
        raise HarnessError(f"shader {vert}/{frag} failed to compile or link:\n{e}") from None
