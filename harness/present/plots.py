"""Figures: false-colour error maps with a colour bar, image strips, Pareto fronts, trends."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from harness.core import fileio, images  # noqa: E402


def error_map_png(path: Path, err: np.ndarray, title: str, vmax: float | None = None, label: str = "") -> Path:
    """A false-colour map with its colour bar and range; `label` (e.g. FLIP's parameters) under it."""
    fig, ax = plt.subplots(figsize=(3.6, 3.2), dpi=100)
    vmax = vmax or (float(np.percentile(err, 99.5)) or 1.0)
    im = ax.imshow(err, cmap="magma", vmin=0, vmax=vmax, interpolation="nearest")
    ax.set_title(title, fontsize=8)
    ax.axis("off")
    cb = fig.colorbar(im, ax=ax, fraction=0.046)
    cb.ax.tick_params(labelsize=7)
    cb.set_label(f"0 to {vmax:g} (values above saturate)", fontsize=7)
    if label:
        fig.text(0.02, 0.01, label, fontsize=5.5, wrap=True)
    fig.tight_layout()
    save_figure(fig, path, vector=False)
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
    # one legend for every panel, outside them: it covers no bar
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 0.95), frameon=False)
    fig.tight_layout()
    save_figure(fig, path)
    return path


def strip_png(path: Path, tiles: list[tuple], exposure: float) -> Path:
    """Side-by-side images with a common exposure (radiance) or as-is (uint8 RGB). A tile
    (name, error_map, vmax) is a false-colour map (magma) with its colour bar."""
    fig, axes = plt.subplots(1, len(tiles), figsize=(2.2 * len(tiles), 2.6), dpi=100)
    for ax, tile in zip(np.atleast_1d(axes), tiles):
        name, img = tile[0], tile[1]
        if len(tile) == 3:
            im = ax.imshow(img, cmap="magma", vmin=0, vmax=tile[2], interpolation="nearest")
            cb = fig.colorbar(im, ax=ax, orientation="horizontal", fraction=0.05, pad=0.03)
            cb.ax.tick_params(labelsize=6)
        else:
            ax.imshow(img if img.dtype == np.uint8 else images.tonemap(img, exposure), interpolation="nearest")
        ax.set_title(name, fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    save_figure(fig, path, vector=False)
    return path


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of points not dominated in (time, error), both lower-is-better."""
    front = []
    for i, (t, e) in enumerate(points):
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for j, (t2, e2) in enumerate(points) if j != i):
            front.append(i)
    return front


def pareto_png(path: Path, labels, frame_ms, flip_vals, floor: float | None, title: str,
               optimal=None, spreads=None) -> Path:
    """Frame time vs FLIP, one point per method. `optimal`: the records' Pareto marks (ties
    within the noise floor, ranking.mark_pareto); `spreads`: (min, max) frame ms over the
    frames timed, drawn as horizontal bars (timings are noisy on a shared machine)."""
    from matplotlib import ticker

    fig, ax = plt.subplots(figsize=(4.6, 3.4), dpi=100)
    keep = [i for i, (t, e) in enumerate(zip(frame_ms, flip_vals))
            if t is not None and e is not None and np.isfinite(t) and np.isfinite(e) and t > 0]
    if not keep:   # e.g. FLIP undefined on a tiny image: say so rather than fail
        ax.text(0.5, 0.5, "no method has a finite frame time and FLIP here", ha="center", va="center", fontsize=8)
        ax.set_axis_off()
        save_figure(fig, path)
        return path
    labels = [labels[i] for i in keep]
    spreads = [spreads[i] for i in keep] if spreads else spreads
    optimal = [optimal[i] for i in keep] if optimal is not None else None
    pts = [(frame_ms[i], flip_vals[i]) for i in keep]
    front = {i for i, o in enumerate(optimal) if o} if optimal is not None else set(pareto_front(pts))
    for i, (lab, (t, e)) in enumerate(zip(labels, pts)):
        if spreads and spreads[i]:
            lo, hi = spreads[i]
            ax.plot([lo, hi], [e, e], color="C3" if i in front else "C0", lw=1, alpha=0.6)
        ax.scatter([t], [e], c="C3" if i in front else "C0", zorder=3)
    # labels: points close together get alternating offsets, so their names do not overlap
    order = sorted(range(len(pts)), key=lambda i: (pts[i][0], pts[i][1]))
    for rank, i in enumerate(order):
        dy = 3 if rank % 2 == 0 else -10
        ax.annotate(labels[i], pts[i], fontsize=7, xytext=(3, dy), textcoords="offset points")
    fr = sorted(pts[i] for i in front)
    if fr:
        ax.plot(*zip(*fr), "C3--", lw=1)
    if floor is not None and np.isfinite(floor):
        ax.axhline(floor, color="grey", ls=":", lw=1, label="reference noise floor")
        ax.legend(fontsize=7)
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(ticker.LogLocator(subs=(1.0, 1.5, 2.0, 3.0, 5.0, 7.0)))
    ax.xaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(ticker.NullFormatter())
    ax.tick_params(labelsize=7)
    ax.set_xlabel("frame time (ms, median; bar: min-max over frames)", fontsize=8)
    ax.set_ylabel("FLIP vs reference", fontsize=8)
    ax.set_title(title, fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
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
    save_figure(fig, path)
    return path


def path_classes_png(path: Path, doc: dict, title: str) -> Path:
    """Stacked bars of the light-path classes' shares of the object's radiance per channel, with
    each class's standard error as an error bar at the top of its segment (`doc`: the
    `requirements.cached_shares` document)."""
    names = list(doc["classes"])
    fig, ax = plt.subplots(figsize=(5.4, 3), dpi=100)
    bottom = np.zeros(3)
    colours = ["#4c72b0", "#55a868", "#c44e52", "#8172b2"]
    for k, name in enumerate(names):
        share = np.asarray(doc["classes"][name]["share"], float)
        err = np.asarray(doc["classes"][name]["stderr"], float)
        ax.bar(range(3), share, bottom=bottom, color=colours[k % len(colours)], label=name.replace("_", " "))
        ax.errorbar(range(3), bottom + share, yerr=err, fmt="none", ecolor="black", capsize=2, lw=0.8)
        bottom += share
    ax.set_xticks(range(3), ["R", "G", "B"])
    ax.set_ylabel("share of the object's radiance")
    ax.set_ylim(0, max(1.05, float(bottom.max()) + 0.05))
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    fig.tight_layout()
    save_figure(fig, path)
    return path


def history_png(path: Path, rows, metric: str, baseline_run: int | None, max_panels: int = 12) -> Path | None:
    """Small multiples of one suite's history: a panel per (scene, material), a line per method,
    integer run ids on the x-axis, the noise floor shaded, the baseline run marked.
    `rows`: history.trend's (run id, date, suite, scene, material, variant, value, floor)."""
    from matplotlib import ticker

    series: dict = {}
    for run_id, _date, _suite, scene, material, variant, value, floor in rows:
        series.setdefault((scene, material), {}).setdefault(variant, []).append((run_id, value, floor))
    if len({r[0] for r in rows}) < 2 or not series:
        return None
    keys = sorted(series)[:max_panels]
    cols = min(3, len(keys))
    nrows = (len(keys) + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(3.4 * cols, 2.5 * nrows), dpi=100, squeeze=False)
    for ax, key in zip(axes.ravel(), keys):
        for j, (variant, pts) in enumerate(sorted(series[key].items())):
            xs, ys, fl = zip(*pts)
            ax.plot(xs, ys, marker="o", ms=3, lw=1, color=f"C{j % 10}", label=variant)
        if baseline_run is not None:
            ax.axvline(baseline_run, color="k", ls=":", lw=1)
        ax.set_title(f"{key[0]} / {key[1]}", fontsize=8)
        ax.xaxis.set_major_locator(ticker.MaxNLocator(integer=True, nbins=6))
        ax.tick_params(labelsize=7)
        ax.set_xlabel("run id" + (f" (dotted: baseline run {baseline_run})" if baseline_run is not None else ""), fontsize=7)
        ax.set_ylabel(metric.upper(), fontsize=7)
    for ax in axes.ravel()[len(keys):]:
        ax.axis("off")
    handles, labels = axes.ravel()[0].get_legend_handles_labels()   # one legend, beside the panels
    fig.legend(handles, labels, fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 0.98), frameon=False)
    fig.tight_layout()
    save_figure(fig, path)
    return path


def profiles_png(path: Path, docs: list[dict], title: str) -> Path:
    """r R(r) against r on log-log axes, one panel per colour channel, the profiles side by side
    (the papers' way of showing a profile: r R(r) is the reflectance per unit log radius / 2 pi)."""
    fig, axes = plt.subplots(1, 3, figsize=(10.5, 3.3), dpi=100, sharey=True)
    for c, (ax, ch) in enumerate(zip(axes, "RGB")):
        for d in docs:
            r = np.asarray(d["radii_mm"], float)
            R = np.asarray(d["R_per_mm2"][ch], float)
            ok = R > 0
            loc = (d.get("local") or [0.0, 0.0, 0.0])[c]
            extra = f"; {loc:.3g} of it a delta at r = 0" if loc > 0 else ""
            ax.loglog(r[ok], (r * R)[ok], lw=1.2, label=f"{d['name']} (total {d['total'][c]:.3g}{extra})")
        ax.set_title(f"{title}: {ch}", fontsize=8)
        ax.set_xlabel("r (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6)
        top = max(float(np.nanmax(np.asarray(d["radii_mm"]) * np.asarray(d["R_per_mm2"][ch]))) for d in docs)
        ax.set_ylim(top * 1e-6, top * 3)
    axes[0].set_ylabel("r R(r)  (1/mm)", fontsize=8)
    fig.tight_layout()
    fileio.write_atomic(Path(path), _fig_bytes(fig))
    plt.close(fig)
    return Path(path)


def save_figure(fig, path: Path, vector: bool = True) -> Path:
    """The figure as PNG at `path` (for the page) and, for a chart (`vector`), as SVG beside it
    (vector, for papers; image maps and strips are pixels, PNG only), each written whole or not
    at all, cropped to the box that holds every artist; the figure is closed."""
    path = Path(path)
    try:
        # a tight box holds every artist: no title, tick label or outside legend is cut off
        fileio.write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", bbox_inches="tight", pad_inches=0.05))
        if vector:
            fileio.write_atomic(path.with_suffix(".svg"),
                                lambda tmp: fig.savefig(tmp, format="svg", bbox_inches="tight", pad_inches=0.05))
    finally:
        plt.close(fig)
    return path


def _fig_bytes(fig) -> bytes:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


SPLIT_COLOURS = {"approximation": "#4c72b0", "profile": "#dd8452", "geometry": "#55a868"}


def split_by_case_png(path: Path, rows: list[dict], title: str) -> Path:
    """The error split per case as stacked bars: for each case (x) the approximation, profile
    and geometry parts of one method's signed relative error (mean over R, G, B), stacked from
    zero (negative parts downward), the total as a black tick with its standard error. `rows`:
    pages.glance_rows' entries, each with `split` = {"method", "parts", "total", "total_stderr"}."""
    rows = [r for r in rows if r.get("split")]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(rows) + 2.6), 2.8), dpi=100)
    x = np.arange(len(rows))
    pos, neg = np.zeros(len(rows)), np.zeros(len(rows))
    for name, colour in SPLIT_COLOURS.items():
        v = np.array([float(np.mean(r["split"]["parts"][name])) for r in rows])
        base = np.where(v >= 0, pos, neg)
        ax.bar(x, v, bottom=base, color=colour, width=0.6, label=name)
        pos, neg = pos + np.maximum(v, 0), neg + np.minimum(v, 0)
    tot = np.array([float(np.mean(r["split"]["total"])) for r in rows])
    err = np.array([float(np.sqrt(np.mean(np.square(r["split"]["total_stderr"])))) for r in rows])
    ax.errorbar(x, tot, yerr=err, fmt="_", color="black", markersize=18, capsize=3, lw=1, label="total ± s.e.")
    ax.axhline(0, color="#444", lw=0.6)
    ax.set_xticks(x, [f"{r['scene']}\n{r['material']}\n({r['split']['method']})" for r in rows], fontsize=7)
    ax.set_ylabel("signed error / path tracer", fontsize=8)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    save_figure(fig, path)
    return path
