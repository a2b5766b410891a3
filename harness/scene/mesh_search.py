"""Where a scene's mesh file is found: the search path and the geometry version.

Search path for a spec's `object.mesh` (first hit wins): the spec file's directory,
`scenes/meshes` of this project, then each entry of `TSMH_MESH_PATH` (os.pathsep-separated).
The lowest of the scene modules: the spec (to check a mesh exists), the content hash and the
mesh loader all use it.
"""
from __future__ import annotations

from pathlib import Path

from harness.core import settings
from harness.core.settings import PROJECT_ROOT

# Bump when primitive tessellation or shading-normal construction changes: it is part of every
# scene's content hash, so cached references of the old geometry are not reused.
GEOMETRY_VERSION = 1


def search_path(spec_dir: Path | None = None) -> list[Path]:
    dirs = []
    if spec_dir is not None:
        dirs.append(Path(spec_dir))
    dirs.append(PROJECT_ROOT / "scenes" / "meshes")

    dirs.extend(settings.mesh_path())
    return dirs


def find_mesh(name: str, spec_dir: Path | None = None) -> Path:
    """Resolve a mesh name; FileNotFoundError says where it looked and how to fix it."""
    if not str(name).strip():
        raise FileNotFoundError("the mesh name is empty; name a mesh file (OBJ/PLY/STL), or use object.primitive")
    p = Path(name).expanduser()
    if p.is_absolute():
        if p.is_file():
            return p
        _refuse_non_file(p, str(p))
        raise FileNotFoundError(f"mesh file {p} does not exist")
    tried = search_path(spec_dir)
    for d in tried:
        if (d / p).is_file():
            return (d / p).resolve()
    for d in tried:
        _refuse_non_file(d / p, repr(name))
    raise FileNotFoundError(
        f"mesh {name!r} not found in {', '.join(str(d) for d in tried)}; put it beside the spec "
        "or add its folder to TSMH_MESH_PATH")


def _refuse_non_file(p: Path, shown: str) -> None:
    """FileNotFoundError naming what `p` is when it exists but is not a regular file: a folder,
    a device (/dev/zero) or a pipe (reading either would never end or never start)."""
    import stat

    try:
        mode = p.stat().st_mode
    except OSError:
        return
    if stat.S_ISDIR(mode):
        raise FileNotFoundError(f"mesh {shown} is a directory ({p}); name a mesh file (OBJ/PLY/STL) in it")
    if not stat.S_ISREG(mode):
        kind = "a pipe" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "a socket"
        where = "" if shown == str(p) else f" ({p})"
        raise FileNotFoundError(f"mesh {shown}{where} is not a regular file ({kind}); name a mesh file (OBJ/PLY/STL)")
