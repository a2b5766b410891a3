"""What an external renderer hands back, checked before it is measured: its image (the camera's
resolution, RGB or RGBA, finite, non-negative, at most MAX_RADIANCE_PER_IRRADIANCE times the
light's irradiance), its coverage against the scene's (a flipped or mirrored image is refused),
and its sidecar (each field's type, a frame time within a day). Every refusal is a RendererError
naming the renderer, the file and the field, with the tail of its stderr."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from harness.core import images
from harness.core.errors import HarnessError, MethodError


STDERR_TAIL_LINES = 15


def printable(text: str) -> str:
    """`text` with every control character escaped (ESC as \\x1b, CR as \\r, ...): a renderer's
    output reaches the user's terminal and page, where an escape sequence could rewrite what
    they see."""
    return "".join(c if c.isprintable() or c == "\t" else repr(c)[1:-1] for c in text)


class RendererError(MethodError):
    """An external renderer failed; the message names it and shows the tail of its stderr."""

    def __init__(self, renderer: str, what: str, stderr: str = ""):
        tail = "\n".join(printable(line) for line in stderr.strip().splitlines()[-STDERR_TAIL_LINES:])
        msg = f"renderer {renderer}: {what}"
        if tail:
            msg += "\n  --- last lines of its stderr ---\n  " + tail.replace("\n", "\n  ")
        HarnessError.__init__(self, msg)
        self.method = self.renderer = renderer
        self.what, self.stderr_tail = what, tail


def check_image(renderer: str, img, resolution, stderr: str = "", what: str = "its image") -> tuple:
    """(rgb (H, W, 3) float32, coverage (H, W) or None), or RendererError naming what is wrong."""
    W, H = resolution
    a = np.asarray(img, dtype=np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[:2] != (H, W):
        raise RendererError(renderer, f"{what} is {a.shape[1] if a.ndim >= 2 else '?'} x {a.shape[0]}"
                            f" pixels; the camera is {W} x {H} (scene.json camera.resolution)", stderr)
    if a.shape[2] not in (3, 4):
        raise RendererError(renderer, f"{what} has {a.shape[2]} channels; give RGB or RGBA (A = coverage)", stderr)
    bad = ~np.isfinite(a)
    if bad.any():
        raise RendererError(renderer, f"{what} has {int(bad.any(-1).sum())} pixels with NaN or inf", stderr)
    if (a < 0).any():
        raise RendererError(renderer, f"{what} has {int((a < 0).any(-1).sum())} pixels with negative values "
                            f"(min {float(a.min()):.3g}); radiance is >= 0", stderr)
    cov = None
    if a.shape[2] == 4:
        cov = a[..., 3]
        if (cov > 1.0 + 1e-4).any():
            raise RendererError(renderer, f"{what}: alpha (coverage) above 1 (max {float(cov.max()):.3g})", stderr)
    return np.ascontiguousarray(a[..., :3]), cov

# A frame or pass time above a day is not a measurement (1e308 was accepted, `true` read as 1 ms).
MAX_TIME_MS = 86_400_000.0


def _time_ms(value) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and 0.0 <= value <= MAX_TIME_MS)


def check_sidecar(renderer: str, d, where: str = "its sidecar", stderr: str = "") -> dict:
    """The sidecar's fields, or RendererError naming the field: `frame_ms` a number of ms in
    (0, 1 day], `pass_ms` {name: ms in [0, 1 day]}, `device` a string, `settings` an object.
    Booleans are not numbers here, and NaN never reaches a record (it would make --json invalid)."""
    if not isinstance(d, dict):
        raise RendererError(renderer, f"{where} must be a JSON object (got {type(d).__name__})", stderr)
    fm = d.get("frame_ms")
    if fm is not None and not (_time_ms(fm) and fm > 0):
        raise RendererError(renderer, f"{where}: frame_ms must be a number of milliseconds, > 0 and at most "
                            f"{MAX_TIME_MS:.0f} (got {fm!r})", stderr)
    pm = d.get("pass_ms")
    if pm is not None:
        if not isinstance(pm, dict):
            raise RendererError(renderer, f"{where}: pass_ms must be an object {{pass name: milliseconds}} "
                                f"(got {pm!r:.80})", stderr)
        for k, v in pm.items():
            if not _time_ms(v):
                raise RendererError(renderer, f"{where}: pass_ms[{k!r}] must be a number of milliseconds, >= 0 and "
                                    f"at most {MAX_TIME_MS:.0f} (got {v!r:.80})", stderr)
    if d.get("device") is not None and not isinstance(d["device"], str):
        raise RendererError(renderer, f"{where}: device must be a string (got {d['device']!r:.80})", stderr)
    if d.get("settings") is not None and not isinstance(d["settings"], dict):
        raise RendererError(renderer, f"{where}: settings must be an object (got {type(d['settings']).__name__})",
                            stderr)
    return d


def _sidecar(renderer: str, path: Path, stderr: str) -> dict:
    if not path.exists():
        return {}
    try:
        d = json.loads(path.read_text(), parse_constant=lambda c: float("nan"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RendererError(renderer, f"its sidecar {path.name} is not JSON ({e})", stderr) from None
    return check_sidecar(renderer, d, f"its sidecar {path.name}", stderr)


def read_output_image(renderer: str, path: Path, stderr: str = "") -> np.ndarray:
    """{out_exr} as (H, W, 3 | 4) float32 R, G, B[, A], or RendererError: it must be an OpenEXR
    file (a PNG there is display-referred 8-bit, not radiance) whose channels are R, G, B and
    optionally A (XYZ or Y would be read as RGB)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise RendererError(renderer, f"its image is not a readable EXR ({oiio.geterror() or path.name})", stderr)
    try:
        fmt, names = inp.format_name(), list(inp.spec().channelnames)
    finally:
        inp.close()
    if fmt != "openexr":
        raise RendererError(renderer, f"{{out_exr}} holds a {fmt} image, not OpenEXR: write linear float radiance "
                            "as EXR (a PNG or JPEG is tonemapped 8-bit, not radiance)", stderr)
    upper = [n.upper() for n in names]
    want = ["R", "G", "B"] + (["A"] if "A" in upper else [])
    if not all(c in upper for c in ("R", "G", "B")) or len(upper) != len(want):
        raise RendererError(renderer, f"its EXR has channels {', '.join(names)}; the harness reads linear RGB: "
                            "channels R, G, B and optionally A (coverage). Convert other colour spaces (XYZ, Y) "
                            "to linear Rec.709 RGB first", stderr)

    return images.read_exr(path, tuple(names[upper.index(c)] for c in want))

# A pixel brighter than this many times the light's irradiance is not radiance from a lit object
# (a white Lambertian surface facing the light reads irradiance / pi); 3e38 was accepted.
MAX_RADIANCE_PER_IRRADIANCE = 1000.0


def check_radiance(renderer: str, rgb: np.ndarray, irradiance, stderr: str = "") -> None:
    cap = MAX_RADIANCE_PER_IRRADIANCE * max(float(max(irradiance)), 1e-30)
    if rgb.size and float(rgb.max()) > cap:
        n = int((rgb > cap).any(-1).sum())
        raise RendererError(renderer, f"its image has {n} pixels above {cap:.3g} (max {float(rgb.max()):.3g}): "
                            f"more than {MAX_RADIANCE_PER_IRRADIANCE:g} x the light's irradiance; radiance is in "
                            "the harness's unit (a white Lambertian surface facing the light reads irradiance / pi)",
                            stderr)

# The renderer's coverage (its alpha, or where its image is non-zero) and the scene's true one
# disagree on more than this fraction of the object's pixels: said in the record and the log.
COVERAGE_MISMATCH_WARN = 0.1


def check_coverage(renderer: str, rgb: np.ndarray, cov: np.ndarray | None, true_cov: np.ndarray) -> dict:
    """Compare the renderer's coverage with the scene's (ray-cast pixel coverage): a
    {source, mismatch} record, RendererError when a flipped or mirrored image matches far better
    (row 0 must be the top, column 0 the left). Symmetric views cannot show a flip; only where
    the silhouette is asymmetric is one caught."""
    t = np.asarray(true_cov, float)
    if cov is not None:
        c, source = np.clip(np.asarray(cov, float), 0.0, 1.0), "alpha"
    elif (rgb.max(-1) <= 0).any():
        c, source = (rgb.max(-1) > 0).astype(float), "non-zero pixels"
    else:
        return {"source": None, "mismatch": None, "note": "no alpha and no zero background: not checked"}
    area = max(float(t.sum()), 1.0)

    def mismatch(x):
        return float(np.abs(x - t).sum()) / area

    m0 = mismatch(c)
    if m0 > 2 * COVERAGE_MISMATCH_WARN:
        flips = {"upside down (row 0 must be the top of the image)": c[::-1],
                 "mirrored left to right": c[:, ::-1], "rotated by 180 degrees": c[::-1, ::-1]}
        if c.shape[0] == c.shape[1]:
            flips["transposed (rows and columns swapped)"] = c.T
        what, best = min(((k, mismatch(v)) for k, v in flips.items()), key=lambda kv: kv[1])
        if best < 0.5 * m0 and best < COVERAGE_MISMATCH_WARN:
            raise RendererError(renderer, f"its image is {what}: its {source} matches the object's silhouette on "
                                f"{1 - best:.0%} of the pixels that way round and on {1 - min(m0, 1):.0%} as given")
    rec = {"source": source, "mismatch": round(m0, 4)}
    if m0 > COVERAGE_MISMATCH_WARN:
        rec["note"] = (f"its {source} differs from the object's coverage on {m0:.0%} of the object's area "
                       "(camera, geometry or alpha convention?)")
    return rec
