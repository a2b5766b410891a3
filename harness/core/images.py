"""Image files: linear EXR (float32) with a JSON sidecar, and tonemapped sRGB PNG previews.

Arrays are (H, W, 3) float32, linear Rec.709 radiance, row 0 at the top.
The sidecar of `out.exr` is `out.json`; a variance image is `out.var.exr`.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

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
                           else json.dumps(v, default=_json_default, sort_keys=True))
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
    return json.dumps(finite_json(data), indent=2, sort_keys=sort_keys, default=_json_default, allow_nan=False)


def write_json(path: str | Path, data, sort_keys: bool = True) -> None:
    write_atomic(path, json_text(data, sort_keys))


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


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
