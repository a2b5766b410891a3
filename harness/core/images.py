"""Image files: linear EXR (float32) with a JSON sidecar, and tonemapped sRGB PNG previews
(written whole or not at all, by harness.core.fileio).

Arrays are (H, W, 3) float32, linear Rec.709 radiance, row 0 at the top.
The sidecar of `out.exr` is `out.json`; a variance image is `out.var.exr`.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from harness.core.fileio import json_default, write_atomic, write_json
from harness.core.errors import ImageError


def write_exr(path: str | Path, img: np.ndarray, channels: tuple[str, ...] | None = None,
              attributes: dict | None = None) -> None:
    """Write (H, W, C) float32 linear values to EXR, atomically (temp file, then rename).
    `channels`: names (default R, G, B[, A], or Y for one); `attributes`: header metadata
    (strings and numbers; anything else as JSON), each stored as `tsmh:KEY`."""
    path = Path(path)
    a = np.ascontiguousarray(img, dtype=np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if channels is not None and len(channels) != a.shape[2]:
        raise ValueError(f"{path}: {len(channels)} channel names for {a.shape[2]} channels")

    def write(tmp: Path):
        out = oiio.ImageOutput.create(str(tmp))
        spec = oiio.ImageSpec(a.shape[1], a.shape[0], a.shape[2], oiio.FLOAT)
        spec.attribute("compression", "zip")
        names = channels or {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}.get(a.shape[2])
        if names:
            spec.channelnames = tuple(names)
            spec.alpha_channel = names.index("A") if "A" in names else -1
        for k, v in (attributes or {}).items():
            if v is None:
                continue
            spec.attribute(f"tsmh:{k}", v if isinstance(v, (str, int, float)) and not isinstance(v, bool)
                           else json.dumps(v, default=json_default, sort_keys=True))
        if out is None or not out.open(str(tmp), spec):
            raise ImageError(f"{path}: cannot write EXR ({oiio.geterror()})")
        ok = out.write_image(a)
        out.close()
        if not ok:
            err = oiio.geterror()
            if "space" in err.lower():
                raise OSError(28, "No space left on device")
            raise ImageError(f"{path}: writing the EXR failed ({err})")

    write_atomic(path, write)


def read_exr(path: str | Path, channels: tuple[str, ...] | None = None) -> np.ndarray:
    """Read an image as (H, W, C) float32. With `channels`, those named channels in that order
    (EXR stores channels sorted by name, so named maps are read by name)."""
    path = Path(path)
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise ImageError(f"{path}: cannot read image ({oiio.geterror()})")
    names = list(inp.spec().channelnames)
    a = inp.read_image(format=oiio.FLOAT)
    inp.close()
    if a is None:
        raise ImageError(f"{path}: unreadable pixel data")
    a = np.asarray(a, np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if channels is not None:
        missing = [c for c in channels if c not in names]
        if missing:
            raise ImageError(f"{path}: no channel(s) {', '.join(missing)} (it has {', '.join(names)})")
        a = a[..., [names.index(c) for c in channels]]
    return a


def sidecar_path(exr: str | Path) -> Path:
    return Path(exr).with_suffix(".json")


def variance_path(exr: str | Path) -> Path:
    p = Path(exr)
    return p.with_name(p.stem + ".var.exr")


HEADER_KEYS = ("renderer", "variant", "method", "scene", "scene_hash", "material", "spp", "relative_noise",
               "frame_ms", "versions", "settings")


def header_attributes(sidecar: dict) -> dict:
    """What an EXR's header says about itself: the renderer, variant, spp, noise, scene hash,
    versions and units (the sidecar JSON beside it has everything)."""
    out = {k: sidecar[k] for k in HEADER_KEYS if sidecar.get(k) is not None}
    out["units"] = "linear radiance relative to the light's irradiance; lengths in mm; A = pixel coverage"
    return out


def paths_path(path: str | Path, variance: bool = False) -> Path:
    """OUT.exr -> OUT.paths.exr (the image by light-path class), or OUT.paths.var.exr."""
    path = Path(path)
    return path.with_name(path.stem + (".paths.var" if variance else ".paths") + path.suffix)


def save_path_classes(path: str | Path, paths: dict, sidecar: dict) -> list[Path]:
    """Write a reference's light-path classes beside OUT.exr: OUT.paths.exr (mean) and
    OUT.paths.var.exr (variance of the mean), channels `<class>.R`, `<class>.G`, `<class>.B`
    for each class in paths["names"] (paths["mean"], ["variance"]: (classes, H, W, 3)). The
    classes add up to OUT.exr's RGB. Returns the paths written."""
    names = tuple(f"{c}.{ch}" for c in paths["names"] for ch in "RGB")
    attrs = dict(header_attributes(sidecar), path_classes=",".join(paths["names"]))
    out = []
    for var, key in ((False, "mean"), (True, "variance")):
        a = np.asarray(paths[key], np.float32)
        k, h, w, _ = a.shape
        p = paths_path(path, var)
        write_exr(p, a.transpose(1, 2, 0, 3).reshape(h, w, 3 * k), channels=names, attributes=attrs)
        out.append(p)
    return out


def save_render(path: str | Path, img: np.ndarray, sidecar: dict, variance: np.ndarray | None = None,
                png: bool = False, coverage: np.ndarray | None = None) -> Path:
    """Write OUT.exr (RGBA with A = the object's pixel coverage when given; the sidecar's
    renderer, variant, spp, noise, scene hash and versions in the header) (+ OUT.var.exr) and
    OUT.json; the sidecar last so that its presence means the images are complete."""
    path = Path(path)
    a = np.asarray(img, np.float32)[..., :3]
    if coverage is not None:
        a = np.concatenate([a, np.asarray(coverage, np.float32)[..., None]], -1)
    written = []
    try:
        write_exr(path, a, attributes=header_attributes(sidecar))
        written.append(path)
        if variance is not None:
            write_exr(variance_path(path), variance)
            written.append(variance_path(path))
        if png:
            write_png(path.with_suffix(".png"), tonemap(img))
            written.append(path.with_suffix(".png"))
        write_json(sidecar_path(path), sidecar)
    except ImageError:
        for p in written:   # an image without its sidecar would look complete to no one: remove it
            p.unlink(missing_ok=True)
        raise
    return path


def tonemap(img: np.ndarray, exposure: float | None = None) -> np.ndarray:
    """Linear radiance -> 8-bit sRGB for previews only. exposure: scale so the 99th percentile of
    non-zero pixels maps to 0.9 when None."""
    a = np.asarray(img, np.float64)[..., :3]
    if exposure is None:
        nz = a[a > 0]
        exposure = 0.9 / np.percentile(nz, 99) if nz.size else 1.0
    x = np.clip(a * exposure, 0.0, 1.0)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return (srgb * 255.0 + 0.5).astype(np.uint8)


def write_png(path: str | Path, rgb8: np.ndarray) -> None:
    from PIL import Image

    write_atomic(path, lambda tmp: Image.fromarray(np.ascontiguousarray(rgb8)).save(tmp, format="PNG"))
