"""The reference cache: one entry per hash of everything that determines a reference image.

An entry is `<root>/<key>.npz` (the pass accumulators) and `<key>.json` (metadata with the
npz's sha256). Writes go to a temporary file and are renamed into place, so an interrupted
render never leaves a half-written entry; a corrupt entry (bad checksum, unreadable) is reported
and treated as missing. Root: $TSMH_CACHE, else `.cache/references` in the project.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import warnings
from pathlib import Path

import numpy as np

from harness.images import _atomic_path


def cache_root() -> Path:
    from harness import settings

    return settings.cache_root()


def key_for(parts: dict) -> str:
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


class CorruptEntry(UserWarning):
    pass


from harness.settings import COMMITTED_REFERENCES as COMMITTED_ROOT  # noqa: E402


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
    if not npz.exists() or not meta_p.exists():
        return None
    try:
        meta = json.loads(meta_p.read_text())
        raw = npz.read_bytes()
        if hashlib.sha256(raw).hexdigest() != meta.get("npz_sha256"):
            raise ValueError("checksum mismatch")
        if meta.get("key", key) != key:
            raise ValueError(f"it belongs to key {meta.get('key')}")
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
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
    tmp = _atomic_path(p)
    tmp.write_bytes(data)
    os.replace(tmp, p)
    return p


def store(key: str, arrays: dict, meta: dict, root: Path | None = None) -> Path:
    """Write an entry atomically: npz first, then the metadata that vouches for it."""
    root = root or cache_root()
    root.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    raw = buf.getvalue()
    npz = root / f"{key}.npz"
    tmp = _atomic_path(npz)
    tmp.write_bytes(raw)
    os.replace(tmp, npz)
    meta = dict(meta, npz_sha256=hashlib.sha256(raw).hexdigest(), key=key)
    mp = root / f"{key}.json"
    tmp = _atomic_path(mp)
    tmp.write_text(json.dumps(meta, indent=2, sort_keys=True, default=str))
    os.replace(tmp, mp)
    return npz
