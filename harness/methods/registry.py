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
from typing import ClassVar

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
    """One method compare measures. A kind is a subclass: what differs between kinds (how it
    renders, which profile it models, whether its coverage is checked against the scene's) is a
    method or a class attribute here, never a test of `kind`'s text. `kind` is the record's
    `method_kind`."""

    name: str
    settings: dict
    impl: object                   # a Variant, ExternalRenderer, PluginRenderer or LambertRenderer

    kind: ClassVar[str] = ""
    family: ClassVar[str] = ""         # what the content hash names: a variant file hashes like its variant
    is_tsm: ClassVar[bool] = False     # a TSM variant (built in or from a file)
    checks_coverage: ClassVar[bool] = False   # it hands back a coverage, checked against the scene's

    @property
    def content_hash(self) -> str:
        """sha256 over what defines the method: a TSM variant's resolved switches (a variant file
        and the built-in variant it equals hash alike), a renderer's command line or entry point."""
        return hashlib.sha256(json.dumps({"kind": self.family or self.kind, **self.settings}, sort_keys=True,
                                         default=str).encode()).hexdigest()

    @property
    def profile(self) -> str:
        """The diffusion profile the method models (its own model's integral uses it)."""
        return "dipole"

    @property
    def adds_single_scattering(self) -> bool:
        return False

    def render(self, scene, geom) -> MethodResult:
        rgb, cov, sc = self.impl.render(scene, geom)
        sc = {"renderer": self.kind, "method": self.name, "settings": self.settings, **sc}
        return MethodResult(rgb, cov, sc, float(sc["frame_ms"]), dict(sc.get("pass_ms") or {}),
                            str(sc.get("device") or self.kind))


class TsmMethod(Method):
    """A built-in TSM variant (tsm_gl.variants), rendered by tsm_gl."""

    kind = "tsm"
    family = "tsm"
    is_tsm = True

    @property
    def profile(self) -> str:
        return getattr(self.impl, "profile", "dipole")

    @property
    def adds_single_scattering(self) -> bool:
        return bool(getattr(self.impl, "single_scattering", False))

    def render(self, scene, geom) -> MethodResult:
        import tsm_gl.renderer as tsm

        r = tsm.render(scene, self.impl)
        return MethodResult(r.image, None, r.sidecar, r.sidecar["frame_ms"], r.sidecar["pass_ms"],
                            r.sidecar["gl"]["renderer"])


class TsmFileMethod(TsmMethod):
    """A TSM variant from a variant file (tsm_gl.variant_files)."""

    kind = "tsm_file"


class ExternalMethod(Method):
    """A renderer run as a process (harness.methods.external)."""

    kind = "external"
    checks_coverage = True


class PluginMethod(Method):
    """A renderer installed as a plugin (entry-point group `tsmh.renderers`), run in this process."""

    kind = "plugin"
    checks_coverage = True


class YardstickMethod(Method):
    """A built-in yardstick (harness.methods.lambert)."""

    kind = "yardstick"


def _tsm(v, cls=TsmMethod) -> Method:
    d = v.settings()
    d.pop("name", None)
    return cls(v.name, d, v)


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
        return ExternalMethod(r.name, r.settings(), r)
    if variant_files.looks_like_file(name):
        return _tsm(variant_files.load(name, base_dir), TsmFileMethod)
    if name in YARDSTICKS:
        return YardstickMethod(name, YARDSTICKS[name].settings(), YARDSTICKS[name])
    plug = external.plugins()
    if name in VARIANTS:
        if name in plug:
            raise HarnessError(f"plugin {name!r} (entry point {plug[name].settings()}) has the name of a built-in TSM "
                               "variant; rename the plugin's entry point")
        return _tsm(VARIANTS[name])
    if name in plug:
        return PluginMethod(name, plug[name].settings(), plug[name])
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
