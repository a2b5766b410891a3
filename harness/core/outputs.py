"""Where the harness may write: output folders it owns, output files it names, and the files it
derives from a name (a render's sidecar, variance and preview).

The rule: a file the harness did not write is never replaced without `--force`.

* An output folder (`--out`) is the harness's when it is new or empty, when it holds the marker
  file `.tsmh-output` (written once a run's inputs have been checked, before its first output),
  or when its index.html is a page the harness wrote (the pages carry `<meta name="generator" content="tsm-harness">`;
  older ones are known by their title).
  Any other non-empty folder holds the user's files and is refused, naming some of them.
* An empty `--out` (which would mean the working folder) is refused.
* Two options naming one file are refused (the second writer would replace the first's file).
* A render's derived files (OUT.json, OUT.var.exr, OUT.paths*.exr, OUT.png) are checked before
  any work: an existing OUT.json that is not a harness sidecar is the user's and is refused;
  derived images are the harness's only beside its sidecar (written last), else refused.
"""
from __future__ import annotations

import json
from pathlib import Path

from harness.core import images
from harness.core import fileio
from harness.core.errors import HarnessError

MARKER = ".tsmh-output"
GENERATOR_META = '<meta name="generator" content="tsm-harness">'
LEGACY_PAGE_TITLE = "<title>TSM accuracy report:"   # pages written before the generator tag
FORCE_HINT = "pass --force to replace them"


def _listed(entries: list[str]) -> str:
    shown = ", ".join(entries[:3])
    return shown + (f" and {len(entries) - 3} more" if len(entries) > 3 else "")


def _page_is_ours(index_html: Path) -> bool:
    try:
        with open(index_html, "rb") as f:
            head = f.read(4096)
    except OSError:
        return False
    return GENERATOR_META.encode() in head or LEGACY_PAGE_TITLE.encode() in head


def foreign_entries(folder: Path) -> list[str]:
    """The entries of `folder` the harness cannot vouch for ([] when it is the harness's or empty)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    entries = sorted(p.name for p in folder.iterdir())
    if not entries or MARKER in entries or _page_is_ours(folder / "index.html"):
        return []
    return entries


def check_folder(raw: str | Path | None, option: str = "--out", force: bool = False) -> Path:
    """The output folder `raw` as a Path, or HarnessError when it is empty, not a folder, or holds
    files the harness did not write (unless `force`). Writes nothing (the dry run's check)."""
    if raw is None or not str(raw).strip():
        raise HarnessError(f"{option} is empty: it would write into the working folder; give a folder name "
                           f"(a new or empty folder, or one the harness wrote before)")
    folder = Path(raw)
    if folder.exists() and not folder.is_dir():
        raise HarnessError(f"{option} {folder}: exists and is not a folder; choose another output folder")
    foreign = foreign_entries(folder)
    if foreign and not force:
        raise HarnessError(f"{option} {folder}: the folder holds files the harness did not write ({_listed(foreign)}), "
                           "which this run could replace; choose a new or empty folder, or pass --force to write into it anyway")
    return folder


def mark_folder(folder: Path) -> None:
    """Mark a folder the harness writes into as its own (best effort: the page's generator tag
    is the other sign)."""
    marker = Path(folder) / MARKER
    if not marker.exists():
        try:
            fileio.write_atomic(marker, "This folder was written by tsm-harness; its files may be replaced by the next run.\n")
        except HarnessError:
            pass


def check_distinct(named: dict[str, str | Path | None]) -> None:
    """HarnessError when two options name one file: {option: path or None}."""
    seen: dict[Path, str] = {}
    for option, path in named.items():
        if path is None or not str(path):
            continue
        key = Path(path).resolve()
        if key in seen:
            raise HarnessError(f"{seen[key]} and {option} both name {path}: the second would replace the first's "
                               "file; give each output its own path")
        seen[key] = option


def is_sidecar(path: Path) -> bool:
    """True when `path` is a JSON object with the keys every harness sidecar has."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return isinstance(data, dict) and "renderer" in data and "scene_hash" in data


def check_render_outputs(output: str | Path, derived: list[Path], force: bool = False) -> None:
    """Before a render writes OUT.exr and the files derived from its name: refuse (unless
    `force`) a derived file that exists and is not the harness's. The sidecar OUT.json must be a
    harness sidecar; when it is, the set is the harness's (it is written last, so a set with its
    sidecar is a finished render). Without it, no derived file can be vouched for: an existing
    one is refused (a user's photo.png beside -o photo.exr --png, or the images of a render killed
    before its sidecar: --force replaces them)."""
    side = images.sidecar_path(output)
    if side.exists() and not force:
        if not is_sidecar(side):
            raise HarnessError(f"-o {output}: {side} exists and is not a render's sidecar (the harness would replace it "
                               f"with OUT.exr's JSON); choose another -o, move the file, or pass --force to replace it")
        return
    if force:
        return
    bad = [str(p) for p in derived if p.exists() or p.is_symlink()]
    if bad:
        raise HarnessError(f"-o {output}: {_listed(bad)} exist(s) with no sidecar {side.name} beside them, so the "
                           f"harness cannot tell they are its own; choose another -o, move them, or {FORCE_HINT}")
