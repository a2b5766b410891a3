"""Derived structures of a mesh that the smooth-dielectric integrator needs, built once and kept:
the beam tables (light chains into the medium, harness.reference.beams.build), the camera grid
(candidate faces for light tracing, beams.camera_grid) and the fluence grid (the control
variates' field, harness.reference.fluence_grid). In process, the last few are kept by key;
on disk, in the cache folder (`beams/`, `camera_grids/`, `fluence_grids/`), checksummed and rebuilt when they do not
load. Keys cover the mesh's bytes and everything each structure depends on, so a changed mesh,
medium, light, pinhole or eta never reuses one.
"""
from __future__ import annotations

import json

import numpy as np

from harness.core import cache
from harness.core import fileio
from harness.core.errors import HarnessError
from harness.reference import beams

_TABLES: dict = {}


def tables_for(vertices, faces, cfg: dict, grid_dims=None):
    """Beam tables for a mesh and an integrator config (the last few kept per process: the
    coordinator's sidecar summary and an in-process render share one build)."""
    import hashlib

    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    what = {k: cfg[k] for k in ("sigma_s", "sigma_a", "eta", "light_dir", "irradiance")}
    what["build"] = beams.BUILD_VERSION
    what["prune"] = bool(cfg.get("prune_pairs", True))
    key = hashlib.sha256(v.tobytes() + f.tobytes() + json.dumps([what, grid_dims], sort_keys=True,
                                                                  default=list).encode()).hexdigest()
    return _kept(_TABLES, key, lambda: _tables_on_disk(key, lambda: _built_with_notice(
        "beam tables", len(f), lambda: beams.build(v, f, cfg["light_dir"], cfg["irradiance"], cfg["eta"],
                                                   np.add(cfg["sigma_s"], cfg["sigma_a"]), grid_dims=grid_dims,
                                                   prune=what["prune"]))))


def _kept(store: dict, key: str, make, keep: int = 4):
    """store[key], made by make() when missing; the last `keep` made are kept (per process)."""
    if key not in store:
        if len(store) >= keep:
            store.pop(next(iter(store)))
        store[key] = make()
    return store[key]




# Meshes with more faces than this say on stderr when their tables or camera grid are built (the
# bunny's took 80 s and 55 s, silently).
SLOW_BUILD_FACES = 5000


def _built_with_notice(what: str, n_faces: int, build):
    import sys
    import time

    if n_faces < SLOW_BUILD_FACES:
        return build()
    print(f"building the {what} for {n_faces:,} faces (once; cached for the next run) ...", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    out = build()
    print(f"built the {what} in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return out


def _on_disk(folder_name: str, key: str, build, to_bytes, from_bytes):
    """A derived structure from the cache folder (`FOLDER/KEY.npz` beside its sha256, keyed by
    the mesh's bytes and what it depends on), else built and stored atomically; an entry that is
    missing, fails its checksum or does not load is rebuilt. A read-only or full cache folder
    costs a rebuild next time, nothing else."""
    import hashlib

    folder = cache.cache_root() / folder_name
    path, sums = folder / f"{key[:32]}.npz", folder / f"{key[:32]}.sha256"
    try:
        data = path.read_bytes()
        if hashlib.sha256(data).hexdigest() == sums.read_text().strip():
            return from_bytes(data)
    except Exception:   # missing, truncated, swapped or from an older layout: build it again
        pass
    out = build()
    try:
        data = to_bytes(out)
        fileio.write_atomic(path, data)
        fileio.write_atomic(sums, hashlib.sha256(data).hexdigest())
    except (OSError, HarnessError):
        pass
    return out


def _tables_on_disk(key: str, build):
    """Beam tables from the cache folder's `beams/` (see `_on_disk`)."""
    return _on_disk("beams", key, build, lambda t: t.to_bytes(), beams.BeamTables.from_bytes)


_CAMERA_GRIDS: dict = {}


def camera_grid_for(vertices, faces, cam_origin, eta):
    """The camera grid for a mesh, pinhole and eta (the last few kept per process)."""
    import hashlib

    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    key = hashlib.sha256(v.tobytes() + f.tobytes() + json.dumps([list(map(float, cam_origin)), float(eta)]).encode()
                         ).hexdigest()
    key = hashlib.sha256(f"camera-grid/{CAMERA_GRID_VERSION}/{key}".encode()).hexdigest()
    return _kept(_CAMERA_GRIDS, key, lambda: _on_disk(
        "camera_grids", key,
        lambda: _built_with_notice("camera grid", len(f), lambda: beams.camera_grid(v, f, cam_origin, eta)),
        _grid_to_bytes, _grid_from_bytes))


_FLUENCE_GRIDS: dict = {}


def fluence_grid_for(vertices, faces, cfg: dict, build):
    """The control variates' fluence grid (`fluence_grid.build`, made by `build()`) for a mesh and
    what the light inside depends on: the medium, eta, the light (the last few kept per process)."""
    import hashlib

    from harness.reference import fluence_grid

    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    what = {k: cfg[k] for k in ("sigma_s", "sigma_a", "eta", "light_dir", "irradiance")}
    what.update(tables=beams.BUILD_VERSION, prune=bool(cfg.get("prune_pairs", True)), grid=fluence_grid.BUILD_VERSION,
                cells=fluence_grid.CELLS_ALONG_LONGEST_AXIS, depth=fluence_grid.MIN_DEPTH_MFP)
    key = hashlib.sha256(b"fluence-grid/" + v.tobytes() + f.tobytes()
                         + json.dumps(what, sort_keys=True, default=list).encode()).hexdigest()
    return _kept(_FLUENCE_GRIDS, key, lambda: _on_disk(
        "fluence_grids", key, lambda: _built_with_notice("fluence grid", len(f), build),
        lambda g: g.to_bytes(), fluence_grid.FluenceGrid.from_bytes))


CAMERA_GRID_VERSION = 1   # bump when beams.camera_grid changes what it returns (part of its disk key)
_GRID_PARTS = ("origin", "cell", "dims", "start", "faces")


def _grid_to_bytes(grid) -> bytes:
    import io

    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(x) for k, x in zip(_GRID_PARTS, grid)})
    return buf.getvalue()


def _grid_from_bytes(data: bytes):
    import io

    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        out = tuple(z[k] for k in _GRID_PARTS)
    return tuple(x.item() if x.ndim == 0 else x for x in out)
