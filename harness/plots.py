"""Figures: false-colour error maps with a colour bar, image strips, Pareto fronts, trends."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from harness import images  # noqa: E402


def error_map_png(path: Path, err: np.ndarray, title: str, vmax: float | None = None) -> Path:
    fig, ax = plt.subplots(figsize=(3.2, 2.8), dpi=100)
    im = ax.imshow(err, cmap="magma", vmin=0, vmax=vmax or (float(np.percentile(err, 99.5)) or 1.0))
    ax.set_title(title, fontsize=8)
    ax.axis("off")
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def magma_rgb8(err: np.ndarray, vmax: float = 1.0) -> np.ndarray:
    """An error map in [0, vmax] as magma-coloured 8-bit RGB (values above vmax saturate: for
    display only; the EXR beside it keeps the values)."""
    rgb = plt.get_cmap("magma")(np.clip(np.asarray(err, float) / vmax, 0.0, 1.0))[..., :3]
    return (rgb * 255 + 0.5).astype(np.uint8)


def error_by_material_png(path: Path, records: list, metric: str = "flip") -> Path:
    """One panel per scene: grouped bars, x = material, one bar per variant."""
    scenes = list(dict.fromkeys(r["scene"] for r in records))
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.5 * len(scenes), 3.2), dpi=100, squeeze=False)
    for ax, sc in zip(axes[0], scenes):
        rs = [r for r in records if r["scene"] == sc]
        mats = list(dict.fromkeys(r["material"] for r in rs))
        vars_ = list(dict.fromkeys(r["variant"] for r in rs))
        w = 0.8 / max(len(vars_), 1)
        for j, v in enumerate(vars_):
            vals = [next((r[metric] or 0 for r in rs if r["material"] == m and r["variant"] == v), 0) for m in mats]
            ax.bar(np.arange(len(mats)) + j * w - 0.4 + w / 2, vals, w, label=v)
        floors = [next((r.get(f"noise_floor_{metric}") or 0 for r in rs if r["material"] == m), 0) for m in mats]
        ax.scatter(np.arange(len(mats)), floors, marker="_", s=400, c="k", label="noise floor", zorder=3)
        ax.set_xticks(range(len(mats)), mats, rotation=30, ha="right", fontsize=8)
        ax.set_title(f"{sc}: {metric.upper()} vs reference", fontsize=9)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def strip_png(path: Path, tiles: list[tuple[str, np.ndarray]], exposure: float) -> Path:
    """Side-by-side images with a common exposure (radiance) or as-is (uint8 RGB)."""
    fig, axes = plt.subplots(1, len(tiles), figsize=(2.2 * len(tiles), 2.4), dpi=100)
    for ax, (name, img) in zip(np.atleast_1d(axes), tiles):
        ax.imshow(img if img.dtype == np.uint8 else images.tonemap(img, exposure), interpolation="nearest")
        ax.set_title(name, fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of points not dominated in (time, error), both lower-is-better."""
    front = []
    for i, (t, e) in enumerate(points):
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for j, (t2, e2) in enumerate(points) if j != i):
            front.append(i)
    return front


def pareto_png(path: Path, labels, frame_ms, flip_vals, floor: float | None, title: str) -> Path:
    pts = list(zip(frame_ms, flip_vals))
    front = set(pareto_front(pts))
    fig, ax = plt.subplots(figsize=(4, 3), dpi=100)
    for i, (lab, (t, e)) in enumerate(zip(labels, pts)):
        ax.scatter([t], [e], c="C3" if i in front else "C0", zorder=3)
        ax.annotate(lab, (t, e), fontsize=7, xytext=(3, 3), textcoords="offset points")
    fr = sorted(pts[i] for i in front)
    if fr:
        ax.plot(*zip(*fr), "C3--", lw=1)
    if floor is not None and np.isfinite(floor):
        ax.axhline(floor, color="grey", ls=":", lw=1, label="reference noise floor")
        ax.legend(fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("TSM frame time (ms)")
    ax.set_ylabel("FLIP vs reference")
    ax.set_title(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def bars_png(path: Path, labels, values, title: str, ylabel: str, log: bool = False) -> Path:
    fig, ax = plt.subplots(figsize=(max(4, 0.5 * len(labels)), 3), dpi=100)
    ax.bar(range(len(values)), values)
    if log:
        ax.set_yscale("log")
    ax.set_xticks(range(len(values)), labels, rotation=45, ha="right", fontsize=7)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
