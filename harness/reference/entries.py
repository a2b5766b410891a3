"""The reference entries: the one owner of every reference's cache key, its reads and its writes.

Where references live: the user cache (`$TSMH_CACHE`, default .cache/references; also the
path tracer's mesh PLYs, in its `meshes/` folder), then the small references committed under
scenes/references (read-only to a run; `tsmh references build` writes them). Entries are keyed by
everything that determines an image (harness/core/cache.py checks checksum, key, finiteness and
shapes before use). The path tracer's job loop (harness/reference/mitsuba.py) reads and writes
its passes through `Entries`; the reference store (harness/reference/store.py) is `Entries` with
the rendering on top.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.core import cache
from harness.reference import refracted_nee, straight_path
from harness.reference.mitsuba_rules import MitsubaSettings, choose_settings
from harness.reference.mitsuba_scene import origin_shift
from harness.reference.passes import RENDERER_VERSION
from harness.scene import case as case_mod


def accumulator_shapes(scene) -> dict:
    """The shapes a cached path-traced reference of this scene must have (its camera resolution)."""
    w, h = scene.camera.resolution
    return {"s1": (2, h, w, 3), "s2": (h, w, 3)}


def mitsuba_key(scene, settings: MitsubaSettings | None = None, geom=None, replica: int = 0) -> str:
    """A path-traced reference's cache key: everything that decides its image (settings: the
    per-scene choice unless given). `replica` (a budget's seed) other than 0 names an independent
    replica, with passes of its own (seed 0's keys stay as they were, so committed references
    still match)."""
    import mitsuba as mi

    settings = settings or choose_settings(scene)
    parts = {"renderer": "mitsuba", "version": RENDERER_VERSION, "scene": case_mod.content_hash(scene),
             "integrator": settings.integrator, "max_depth": settings.max_depth,
             "rr_depth": settings.rr_depth, "sample_emitters": settings.sample_emitters,
             "rfilter": settings.rfilter, "mitsuba": mi.__version__,
             **({"refracted_nee": refracted_nee.VERSION} if settings.integrator == refracted_nee.NAME else {}),
             "variant_family": "cuda" if settings.variant.startswith("cuda") else "cpu"}
    geom = geom or case_mod.scene_geometry(scene, require_closed=False)
    shift = origin_shift(geom)
    if np.abs(shift).max() > 1e-9:  # a re-centred scene renders (slightly) differently
        parts["origin_shift_mm"] = [round(float(x), 9) for x in shift]
    if replica:
        parts["replica_seed"] = int(replica)
    return cache.key_for(parts)


def integral_key(scene, samples: int | None, seed: int = 0, profile: str = "dipole", probes: int | None = None,
                 target_noise: float | None = None) -> str:
    """A straight-path integral's cache key."""
    return cache.key_for({"renderer": "dipole", "version": straight_path.RENDERER_VERSION,
                          "scene": case_mod.content_hash(scene), "samples": samples, "seed": seed,
                          "profile": profile, "probes": probes, "target_noise": target_noise})


@dataclass(frozen=True)
class Entries:
    """The entries under `root`: where new references are written and first looked up (None: the
    user cache, then the committed references). `mesh_root`: where the path tracer's PLY copies go.

    `reads`: None, every question reads the entry's files again; a dict (a run's own,
    `for_one_run`), each entry is read once in the run, whatever asks for it (the plan, the
    estimate, the case's integrals, each method's own model), forgotten when this store writes
    or renders it, and let go when its case is done (`done_with`)."""

    root: Path | None = None
    reads: dict | None = field(default=None, compare=False, repr=False)

    def for_one_run(self) -> "Entries":
        """These entries (the same class) with a memo of their own: a run reads each reference once."""
        return type(self)(self.root, reads={})

    @staticmethod
    def _case_of(scene) -> str:
        """What a held entry belongs to: the case without its camera (a case's small class
        reference, another resolution of its camera, belongs to it too)."""
        return case_mod.content_hash(scene, ("object", "material", "boundary", "light"))

    def load(self, key: str, shapes: dict, scene):
        """(arrays, meta) of the entry `key` (cache.load: verified, of these shapes), or None;
        with a run's memo, read once (`scene`: the case it belongs to, for `done_with`)."""
        if self.reads is None:
            return cache.load(key, self.root, shapes=shapes)
        if key not in self.reads:
            self.reads[key] = (self._case_of(scene), cache.load(key, self.root, shapes=shapes))
        return self.reads[key][1]

    def save(self, key: str, arrays: dict, meta: dict) -> None:
        """Write the entry (atomically, cache.store) under this store's root (None: the user cache)."""
        cache.store(key, arrays, meta, self.root)
        self._forget(key)

    def _forget(self, key: str) -> None:
        if self.reads is not None:
            self.reads.pop(key, None)

    def done_with(self, scene) -> None:
        """A run is done with this case: let its entries go (its references and integrals)."""
        if self.reads is not None:
            mine = self._case_of(scene)
            for key in [k for k, (owner, _) in self.reads.items() if owner == mine]:
                del self.reads[key]

    # ------------------------------------------------------------------ keys
    @staticmethod
    def mitsuba_key(scene, replica: int = 0) -> str:
        return mitsuba_key(scene, replica=replica)

    @staticmethod
    def dipole_key(scene, samples: int | None, seed: int = 0, profile: str = "dipole", probes: int | None = None,
                   target_noise: float | None = None) -> str:
        return integral_key(scene, samples, seed, profile, probes, target_noise)

    @property
    def mesh_root(self) -> Path:
        return cache.mesh_root()

    def roots(self) -> list[Path]:
        return [self.root] if self.root is not None else [cache.cache_root(), cache.COMMITTED_ROOT]
