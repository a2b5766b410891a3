"""Image metrics on object pixels: SSIM, FLIP, RMSE, relative MSE, signed relative error.

Every metric returns its summary, its map and the parameters it used (so that a number can be traced to how it was computed). Bad
input raises ImageError naming the image and the problem; nothing is clamped.

Silhouette policy: the one-pixel band at the object's silhouette, where the path tracer's box
filter antialiases and the rasteriser does not, is EXCLUDED from every summary (both sides are
treated the same); the band is reported as `silhouette_pixels`.
HDR mapping before SSIM: both images are divided by the reference's 99th percentile over object
pixels (no clamping; values above 1 stay) and SSIM gets data_range = 1.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from harness.core.errors import ImageError

SSIM_PARAMS = {"gaussian_weights": True, "sigma": 1.5, "use_sample_covariance": False, "data_range": 1.0}
SSIM_MIN_SIDE = 3   # below, SSIM is undefined (NaN in the record, with the reason in its parameters)


def check_image(img, name: str) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise ImageError(f"{name}: expected an (H, W, 3) RGB image, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ImageError(f"{name}: {int((~np.isfinite(a)).sum())} NaN or infinite values")
    if (a < 0).any():
        raise ImageError(f"{name}: {int((a < 0).sum())} negative radiance values (min {a.min():.3g})")
    return a.astype(np.float64)


def object_masks(*imgs, coverage=None) -> tuple[np.ndarray, np.ndarray]:
    """(interior mask, silhouette band). With `coverage` (camera.pixel_coverage): the object is
    every pixel with coverage > 0; the interior is fully covered and has no uncovered
    4-neighbour. Without it (images from outside a scene): the object is guessed as any image
    non-zero, the band being its one-pixel inner border."""
    if coverage is not None:
        obj = np.asarray(coverage) > 0
        interior = ndimage.binary_erosion(obj, border_value=0) & (np.asarray(coverage) >= 1.0)
        return interior, obj & ~interior
    obj = np.zeros(imgs[0].shape[:2], bool)
    for im in imgs:
        obj |= np.asarray(im).max(axis=-1) > 0
    interior = ndimage.binary_erosion(obj, border_value=0)
    return interior, obj & ~interior


def _pair(test, ref, names):
    t = check_image(test, names[0])
    r = check_image(ref, names[1])
    if t.shape != r.shape:
        raise ImageError(f"{names[0]} is {t.shape[:2]} but {names[1]} is {r.shape[:2]}: render both at the scene's resolution")
    return t, r


def ssim(test, ref, mask, names=("test", "reference")) -> dict:
    from skimage.metrics import structural_similarity

    t, r = _pair(test, ref, names)
    scale = float(np.percentile(r[mask], 99)) if mask.any() else 1.0
    scale = scale if scale > 0 else 1.0
    side = min(r.shape[:2])
    if side < SSIM_MIN_SIDE:   # its window needs 7 x 7 pixels (3 x 3 at the least)
        return {"value": float("nan"), "map": np.full(r.shape[:2], np.nan),
                "params": dict(SSIM_PARAMS, undefined=f"image {r.shape[1]} x {r.shape[0]}: SSIM needs at least "
                               f"{SSIM_MIN_SIDE} pixels on each side")}
    win = min(7, side if side % 2 else side - 1)
    val, smap = structural_similarity(t / scale, r / scale, channel_axis=-1, full=True, win_size=win, **SSIM_PARAMS)
    smap = smap.mean(axis=-1)
    return {"value": float(smap[mask].mean()) if mask.any() else float("nan"), "map": smap,
            "params": dict(SSIM_PARAMS, win_size=win, hdr_scale=scale, mapping="divide by reference p99 over object")}


def flip(test, ref, mask, names=("test", "reference")) -> dict:
    import flip_evaluator

    t, r = _pair(test, ref, names)
    if not (r > 0).any():
        raise ImageError(f"{names[1]}: all pixels are zero; FLIP's HDR exposure range is undefined")
    # HDR-FLIP chooses its exposures from the reference, so it is invariant to scaling both images
    # (to 1e-7, measured from 1e-5 to 1e3); FLIP's own code aborts the process when a near-black
    # reference (1e-9) gives it an empty exposure range, so the pair is divided by the reference's
    # maximum first
    scale = float(r.max())
    fmap, _, params = flip_evaluator.evaluate((r / scale).astype(np.float32), (t / scale).astype(np.float32), "HDR",
                                                inputsRGB=False, applyMagma=False)
    fmap = np.asarray(fmap).reshape(r.shape[:2])
    fmap = np.asarray(fmap, np.float64)
    return {"value": float(fmap[mask].mean()) if mask.any() else float("nan"), "map": fmap,
            "params": {"mode": "HDR", "normalised_by": scale, **{k: (float(v) if isinstance(v, (int, float, np.number)) else v) for k, v in dict(params).items()}}}


def pointwise(test, ref, mask, names=("test", "reference")) -> dict:
    t, r = _pair(test, ref, names)
    d = t - r
    tm, rm = t[mask], r[mask]
    eps = 1e-3 * float(rm.mean()) if mask.any() else 1e-12
    rel = (tm - rm) ** 2 / (rm**2 + eps**2)
    sums = rm.sum(axis=0)
    signed = np.where(sums > 0, (tm.sum(axis=0) - sums) / np.where(sums > 0, sums, 1), 0.0)
    return {"rmse": float(np.sqrt((d[mask] ** 2).mean())) if mask.any() else float("nan"),
            "rel_rmse": float(np.sqrt(((tm - rm) ** 2).mean()) / rm.mean()) if mask.any() else float("nan"),
            "relmse": float(rel.mean()) if mask.any() else float("nan"),
            "signed_rel_error": signed.tolist(),
            "abs_error_map": np.abs(d).mean(axis=-1),
            "params": {"relmse_eps": eps, "signed": "(sum test - sum ref)/sum ref per channel, object pixels"}}


@dataclass
class Comparison:
    ssim: float
    flip: float
    rmse: float
    rel_rmse: float
    relmse: float
    signed_rel_error: list
    maps: dict = field(repr=False)
    params: dict = field(repr=False)
    mask: np.ndarray = field(repr=False)
    silhouette_pixels: int = 0

    @property
    def signed(self) -> float:
        """The largest absolute signed relative error over the channels."""
        vals = [abs(x) for x in self.signed_rel_error if x is not None and np.isfinite(x)]
        return float(max(vals)) if vals else float("nan")

    def summary(self) -> dict:
        return {"ssim": self.ssim, "flip": self.flip, "rmse": self.rmse, "rel_rmse": self.rel_rmse,
                "relmse": self.relmse, "signed_rel_error": self.signed_rel_error, "signed": self.signed,
                "silhouette_pixels": self.silhouette_pixels, "silhouette_policy": "excluded"}


def compare(test, ref, mask=None, names=("test", "reference"), coverage=None) -> Comparison:
    """All metrics of `test` against `ref` on the interior object mask (silhouette excluded;
    from the object's `coverage` when given)."""
    t, r = _pair(test, ref, names)
    interior, band = object_masks(t, r, coverage=coverage)
    mask = interior if mask is None else mask
    s, f, p = ssim(t, r, mask, names), flip(t, r, mask, names), pointwise(t, r, mask, names)
    return Comparison(s["value"], f["value"], p["rmse"], p["rel_rmse"], p["relmse"], p["signed_rel_error"],
                      {"ssim": s["map"], "flip": f["map"], "abs": p["abs_error_map"]},
                      {"ssim": s["params"], "flip": f["params"], "pointwise": p["params"]}, mask, int(band.sum()))


def noise_floor(half_a, half_b, mask=None, coverage=None, samples=None, what: str = "the reference") -> dict:
    """The same metrics between two independent halves of a Monte Carlo reference: what the
    reference's own noise alone gives. Each half has half the samples, so this is an upper
    bound on the full reference's contribution. A half with no light at all (too few samples
    for a thin or dark object) is an ImageError that says to render more."""
    for name, h in (("A", half_a), ("B", half_b)):
        if not (np.asarray(h) > 0).any():
            at = f" at {samples} samples" if samples else ""
            raise ImageError(f"{what}: its half {name} has no non-zero pixel{at}: too few of its samples reached the "
                             "camera (an optically thin, very dark or tiny object?). Render it with more samples "
                             "(`--spp`, or the suite's reference_spp / dipole_samples), and see the record's "
                             "`validity` (harness/scene/validity.py) for whether diffusion applies at all")
    c = compare(half_a, half_b, mask, ("reference half A", "reference half B"), coverage)
    return {"ssim": c.ssim, "flip": c.flip, "rmse": c.rmse, "rel_rmse": c.rel_rmse, "signed": c.signed}


def significant(value: float, floor: float, higher_is_worse: bool = True) -> bool:
    """A difference is significant only when it is worse than the noise floor."""
    return value > floor if higher_is_worse else value < floor
