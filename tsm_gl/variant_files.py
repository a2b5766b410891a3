"""TSM variants from TOML files: any combination of the `Variant` switches, validated like a scene.

    # mine.toml
    [variant]
    name = "mine"          # optional: the file's stem
    base = "paper"         # optional: the built-in variant the switches start from
    tsm_resolution = 256
    global_scale = 2

Unknown keys, wrong types (no "256" for 256) and impossible combinations are errors naming the
file and the key (exit 2 in the CLI). `content_hash` is the sha256 of the resolved settings, so
two files that mean the same variant hash alike and every record says exactly what ran.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import typing
from pathlib import Path

from pydantic import create_model

from harness.core import names
from harness.core.errors import HarnessError, SpecError
from harness.scene.spec import _Strict, read_toml, validate as spec_validate
from tsm_gl.variants import VARIANTS, Variant, get_variant


def looks_like_file(name: str) -> bool:
    """A variant argument that names a file rather than a built-in variant."""
    return name.endswith(".toml") or "/" in name


def _model():
    """A strict pydantic model with one optional field per Variant switch (types from the dataclass)."""
    hints = typing.get_type_hints(Variant)
    fields = {f.name: (typing.Optional[hints[f.name]], None) for f in dataclasses.fields(Variant) if f.name != "name"}
    return create_model("VariantFile", __base__=_Strict, name=(typing.Optional[str], None),
                        base=(typing.Optional[str], None), **fields)


def load(path: str | Path, base_dir: Path | None = None) -> Variant:
    """Read a variant file (relative paths from `base_dir`, default the working folder)."""
    p = Path(path)
    if not p.is_absolute() and base_dir is not None:
        p = base_dir / p
    data = read_toml(p, "a variant", missing="no such variant file")
    if set(data) != {"variant"} or not isinstance(data["variant"], dict):
        extra = ", ".join(sorted(set(data) - {"variant"})) or "(none)"
        raise SpecError(p, [("(top level)", f"a variant file has one table, [variant]; found keys: {extra}")])
    Model = _model()
    allowed = ", ".join(f.name for f in dataclasses.fields(Variant) if f.name != "name")
    m = spec_validate(Model, data["variant"], p, "variant.", f"unknown key; allowed: name, base, {allowed}")
    given = m.model_dump(exclude_none=True)
    raw_keys = set(given)
    name = given.pop("name", None)
    name = p.stem if name is None else name

    if names.problem(name):
        raise SpecError(p, [("variant.name" if "name" in raw_keys else "(file name)",
                             names.problem(name) + "; set `name` in the [variant] table")])
    base_name = given.pop("base", None) or "paper"
    if base_name not in VARIANTS:
        raise SpecError(p, [("variant.base", f"unknown built-in variant {base_name!r}; known: {', '.join(VARIANTS)}")])
    if name in VARIANTS:
        raise SpecError(p, [("variant.name", f"{name!r} is a built-in variant; give your variant another name")])
    try:
        return dataclasses.replace(VARIANTS[base_name], name=name, **given)
    except HarnessError as e:   # Variant.__post_init__: an impossible combination
        field = str(e).split(": ")[1].split(" ")[0] if ": " in str(e) else "?"
        raise SpecError(p, [(f"variant.{field}", str(e).split(": ", 1)[1])]) from None


def content_hash(v: Variant) -> str:
    """sha256 over the variant's resolved settings (canonical JSON, name excluded)."""
    d = v.settings()
    d.pop("name", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def resolve(name: str, base_dir: Path | None = None) -> Variant:
    """A built-in variant by name, or a variant file by path."""
    if looks_like_file(name):
        return load(name, base_dir)

    return get_variant(name)
