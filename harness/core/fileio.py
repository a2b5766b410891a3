"""Files written whole or not at all (`write_atomic`: a temporary beside the file, renamed over
it), outputs checked writable before any work, and strict JSON (no NaN tokens: non-finite
numbers become null)."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from harness.core import faults
from harness.core.errors import ImageError, os_error_message


def _atomic_path(path: Path) -> Path:
    """A temporary file beside `path` (renamed over it when complete), readable by everyone
    (0644, like any output a web server may serve). ImageError if the folder is not writable."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    except OSError as e:
        raise ImageError(f"{path}: cannot write here ({e.strerror or e}); choose another output path") from None
    os.close(fd)
    os.chmod(tmp, 0o644)
    return Path(tmp)


def write_atomic(path: str | Path, content, fault: str | None = None) -> None:
    """Write a whole file or nothing: `content` (str, bytes, or a function that writes the
    temporary path it is given) goes to a temporary file beside `path`, which is renamed over
    `path` when complete. A crash at any point leaves the old file or the new one, never a part;
    a full disk or any other OSError is an ImageError naming `path`, and the temporary is
    removed. `fault`: a test fault point (harness.core.faults) just before the rename."""
    path = Path(path)
    tmp = _atomic_path(path)
    try:
        if callable(content):
            content(tmp)
        elif isinstance(content, bytes):
            tmp.write_bytes(content)
        else:
            tmp.write_text(content)
        if fault:
            faults.point(fault)
        os.replace(tmp, path)
    except OSError as e:
        raise ImageError(os_error_message(path, e)) from None
    finally:
        if tmp.exists():
            tmp.unlink()   # never leave a partial temporary file behind


def check_writable(path: str | Path) -> None:
    """Fail early (ImageError naming the path) when `path` cannot be written, before any work."""
    path = Path(path)
    if path.is_dir():
        raise ImageError(f"{path}: is a directory; give a file name")
    tmp = _atomic_path(path)
    tmp.unlink()


def check_writable_dir(path: str | Path) -> None:
    """Fail early when the folder `path` cannot be created or written."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ImageError(f"{path}: exists and is not a folder; choose another output folder")
    check_writable(path / ".tsmh-write-test")


def finite_json(x):
    """x with every non-finite float (at any depth) as None: JSON has no NaN or Infinity, and a
    `NaN` token makes a file that strict readers refuse."""
    if isinstance(x, dict):
        return {k: finite_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_json(v) for v in x]
    if isinstance(x, (float, np.floating)) and not np.isfinite(x):
        return None
    if isinstance(x, np.ndarray):
        return finite_json(x.tolist())
    return x


def json_text(data, sort_keys: bool = True) -> str:
    """Strict JSON (no NaN tokens: non-finite numbers become null), indented."""
    return json.dumps(finite_json(data), indent=2, sort_keys=sort_keys, default=json_default, allow_nan=False)


def write_json(path: str | Path, data, sort_keys: bool = True) -> None:
    write_atomic(path, json_text(data, sort_keys))


def json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")
