"""The reference cache: one entry per hash of everything that determines a reference image.

An entry is one file, `<root>/<key>.npz`: the pass accumulators and, as the array `__meta__`, the
metadata (JSON). It is written to a temporary file and renamed into place, so a crash at any point
leaves the old entry or the new one, never a mix (an entry of two files, renamed one after the
other, could lose every checkpointed pass to a kill between the renames). The zip's CRC-32 of each
member covers the arrays and the metadata alike. `<key>.json` beside it is a readable copy of the
metadata, for people and the time estimate; it is never trusted. Entries of the older two-file
format (metadata in the .json, with the .npz's sha256) are still read. A corrupt entry (bad
checksum, unreadable) is reported and treated as missing. Root: $TSMH_CACHE, else
`.cache/references` in the project.
"""
from __future__ import annotations

import hashlib
import io
import json
import warnings
from pathlib import Path

import numpy as np

from harness.core import fileio
from harness.core.errors import ImageError, os_error_message

META = "__meta__"


def cache_root() -> Path:
    return settings.cache_root()


def key_for(parts: dict) -> str:
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


class CorruptEntry(UserWarning):
    pass


from harness.core import settings
from harness.core.settings import COMMITTED_REFERENCES as COMMITTED_ROOT  # noqa: E402


def load(key: str, root: Path | None = None, shapes: dict | None = None) -> tuple[dict, dict] | None:
    """(arrays, meta) of a valid entry, or None if absent or corrupt (with a warning).

    Valid means: its checksum matches, it names this key, every array is finite, and (with
    `shapes`, {array name: expected shape}) each named array has the shape the scene needs, so
    an entry of another resolution or with NaN is never handed back as an image.
    Without an explicit root, the user cache is tried first, then the small references committed
    under `scenes/references/` (so a fresh clone's first report does not wait for hours)."""
    if root is None:
        for r in (cache_root(), COMMITTED_ROOT):
            hit = load(key, r, shapes)
            if hit is not None:
                return hit
        return None
    npz, meta_p = root / f"{key}.npz", root / f"{key}.json"
    if not npz.exists():
        return None
    try:
        raw = npz.read_bytes()
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}   # reading a member checks its CRC-32
        if META in arrays:
            meta = json.loads(arrays.pop(META).tobytes().decode())
        elif meta_p.exists():                      # the older two-file format
            meta = json.loads(meta_p.read_text())
            if hashlib.sha256(raw).hexdigest() != meta.get("npz_sha256"):
                raise ValueError("checksum mismatch")
        else:
            return None
        if meta.get("key", key) != key:
            raise ValueError(f"it belongs to key {meta.get('key')}")
        for name, a in arrays.items():
            if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
                raise ValueError(f"array {name!r} holds NaN or inf")
        for name, want in (shapes or {}).items():
            if name not in arrays or tuple(arrays[name].shape) != tuple(want):
                got = tuple(arrays[name].shape) if name in arrays else "missing"
                raise ValueError(f"array {name!r} has shape {got}, the scene needs {tuple(want)}")
    except Exception as e:  # any failure to read back means the entry cannot be trusted
        warnings.warn(f"reference cache entry {npz} is corrupt ({e}); it will be re-rendered",
                      CorruptEntry, stacklevel=2)
        return None
    return arrays, meta


def mesh_root() -> Path:
    """Where the path tracer's PLY copies of scene meshes live: inside the cache folder."""
    return cache_root() / "meshes"


def put_file(folder: Path, data: bytes, suffix: str) -> Path:
    """A content-addressed file (named by the sha256 of `data`) in `folder`: written atomically,
    and an existing file of that name is verified byte for byte and rewritten if it differs, so
    a swapped or truncated file is never reused by name."""
    digest = hashlib.sha256(data).hexdigest()[:32]
    p = folder / f"{digest}{suffix}"
    try:
        if p.is_file() and hashlib.sha256(p.read_bytes()).hexdigest()[:32] == digest:
            return p
    except OSError:
        pass
    fileio.write_atomic(p, data)
    return p


def store(key: str, arrays: dict, meta: dict, root: Path | None = None) -> Path:
    """Write an entry: one file, renamed into place (the module docstring), then its readable
    metadata copy. ImageError naming the path on a full disk (the previous entry stays)."""
    root = root or cache_root()
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ImageError(os_error_message(root, e)) from None
    meta = dict(meta, key=key, format="tsmh-cache/2 (metadata inside the npz)")
    text = fileio.json_text(meta)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays, **{META: np.frombuffer(text.encode(), np.uint8)})
    npz = root / f"{key}.npz"
    fileio.write_atomic(npz, buf.getvalue())
    fileio.write_atomic(root / f"{key}.json", text, fault="cache-json-copy")
    return npz
