"""The methods `compare` measures: built-in TSM variants, variant files, external renderers and
in-process plugins, behind one interface, so that records, Pareto, equal-error and the report
treat them alike.

A method name in `--variants` or a suite's `variants` is, in this order: a renderer declared with
`--renderer-cmd`/`[[renderers]]`, a variant file (a path ending in .toml), a built-in yardstick
(`lambert`: harness/methods/lambert.py, a diffuse surface a subsurface method should beat), an
installed plugin (entry-point group `tsmh.renderers`), or a built-in TSM variant (`tsmh variants`).
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.core.errors import HarnessError
from harness.methods import external
from harness.methods.lambert import YARDSTICKS
from tsm_gl import variant_files
from tsm_gl.variants import VARIANTS


@dataclass
class MethodResult:
    image: np.ndarray              # (H, W, 3) linear radiance
    coverage: np.ndarray | None    # (H, W) 0..1 when the method gives it
    sidecar: dict
    frame_ms: float
    pass_ms: dict = field(default_factory=dict)
    device: str = ""


@dataclass(frozen=True)
class Method:
    name: str
    kind: str                      # "tsm" | "tsm_file" | "external" | "plugin" | "yardstick"
    settings: dict
    impl: object                   # a Variant, ExternalRenderer, PluginRenderer or LambertRenderer

    @property
    def content_hash(self) -> str:
        """sha256 over what defines the method: a TSM variant's resolved switches (a variant file
        and the built-in variant it equals hash alike), a renderer's command line or entry point."""
        kind = "tsm" if self.kind.startswith("tsm") else self.kind
        return hashlib.sha256(json.dumps({"kind": kind, **self.settings}, sort_keys=True,
                                         default=str).encode()).hexdigest()

    def render(self, scene, geom) -> MethodResult:
        if self.kind in ("tsm", "tsm_file"):
            import tsm_gl.renderer as tsm

            r = tsm.render(scene, self.impl)
            return MethodResult(r.image, None, r.sidecar, r.sidecar["frame_ms"], r.sidecar["pass_ms"],
                                r.sidecar["gl"]["renderer"])
        rgb, cov, sc = self.impl.render(scene, geom)
        sc = {"renderer": self.kind, "method": self.name, "settings": self.settings, **sc}
        return MethodResult(rgb, cov, sc, float(sc["frame_ms"]), dict(sc.get("pass_ms") or {}),
                            str(sc.get("device") or self.kind))


def _tsm(v, kind) -> Method:
    d = v.settings()
    d.pop("name", None)
    return Method(v.name, kind, d, v)


def resolve(name: str, renderers: dict | None = None, base_dir: Path | None = None) -> Method:
    """One method by name or path (see the module docstring); HarnessError when unknown."""
    renderers = renderers or {}
    if name in renderers:
        clash = ("a built-in TSM variant" if name in VARIANTS else
                 "an installed plugin" if name in external.plugins() else None)
        if clash:
            raise HarnessError(f"renderer {name!r} ({renderers[name].declared_in}) has the name of {clash}; a "
                               "declared renderer cannot replace it: give the renderer another NAME")
        r = renderers[name]
        return Method(r.name, "external", r.settings(), r)
    if variant_files.looks_like_file(name):
        return _tsm(variant_files.load(name, base_dir), "tsm_file")
    if name in YARDSTICKS:
        return Method(name, "yardstick", YARDSTICKS[name].settings(), YARDSTICKS[name])
    plug = external.plugins()
    if name in VARIANTS:
        if name in plug:
            raise HarnessError(f"plugin {name!r} (entry point {plug[name].settings()}) has the name of a built-in TSM "
                               "variant; rename the plugin's entry point")
        return _tsm(VARIANTS[name], "tsm")
    if name in plug:
        return Method(name, "plugin", plug[name].settings(), plug[name])
    extra = f"; declared renderers: {', '.join(renderers)}" if renderers else ""
    extra += f"; plugins: {', '.join(plug)}" if plug else ""
    raise HarnessError(f"unknown method {name!r}: not a TSM variant (known: {', '.join(VARIANTS)}; `tsmh variants`), "
                       f"not a yardstick ({', '.join(YARDSTICKS)}), "
                       f"not a variant file (*.toml){extra}. Declare your own renderer with "
                       "--renderer-cmd NAME=\"cmd {scene_json} {out_exr}\"")


def resolve_all(names, renderers=None, base_dir=None) -> list[Method]:
    out = [resolve(n, renderers, base_dir) for n in names]
    seen = {}
    for m in out:
        if m.name in seen and (seen[m.name][0] != m.kind or seen[m.name][1] != m.settings):
            raise HarnessError(f"two different methods are both called {m.name!r} (a {seen[m.name][0]} and a {m.kind}); "
                               "rename one (its variant file's `name`, or the renderer's NAME)")
        seen[m.name] = (m.kind, m.settings)
    return out
