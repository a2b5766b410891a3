"""Sweeps: one scene, one parameter varied over a series of values, every method compared at every
step, and the error plotted against the parameter (the paper's Figs. 7-9 as measured series).

`tsmh sweep SCENE --vary KEY=VALUES`. VALUES is a list (`0.25,0.5,1,2,4`), a linear range
`START:STOP:COUNT` (both ends included: `0:360:13`), or a log range `log:START:STOP:COUNT`. The
keys (SWEEP_KEYS) are the scene's own fields: `material.density`, `material.eta`, `material.albedo`,
`light.azimuth_deg` and `light.elevation_deg` (the light's direction as angles, spec.LightSpec),
`object.size_mm`, `object.rotation_deg.x|y|z`. Each step is a scene file of its own
(OUT/steps/NAME.toml, with the mesh path made absolute: a person can render it again), its
references are cached like any other scene's, and `compare` takes the validated step scenes
themselves (nothing is written to be read back); the records are compare's, each with
`sweep = {key, value, index}`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.core import images, outputs
from harness.core import fileio
from harness.core.errors import HarnessError
from harness.pipeline import compare, pages
from harness.scene import meshes, spec as spec_mod

SWEEP_KEYS = {
    "material.density": "multiplies both coefficients (paper Fig. 8, 9)",
    "material.eta": "the material's refractive index (1 to 3)",
    "material.albedo": "the reduced albedo sigma_s' / (sigma_s' + sigma_a), every channel, at the material's own "
                       "sigma_t' per channel",
    "light.azimuth_deg": "where the light comes from, about +y from +z towards +x (paper Fig. 7: a rotating light)",
    "light.elevation_deg": "the light's elevation above the x-z plane (90: from above; negative: from below, back-lit)",
    "object.size_mm": "the object's largest extent (with density / k: a similarity, which must change nothing)",
    "object.rotation_deg.x": "rotation about x, degrees",
    "object.rotation_deg.y": "rotation about y, degrees",
    "object.rotation_deg.z": "rotation about z, degrees",
}
MAX_STEPS = 64


def parse_values(text: str) -> list[float]:
    """`a,b,c` | `start:stop:count` | `log:start:stop:count` -> the values, HarnessError naming
    the form when the text is none of them."""
    t = text.strip()
    form = "a list (0.25,0.5,1), a range START:STOP:COUNT (0:360:13) or log:START:STOP:COUNT (log:0.01:100:9)"
    try:
        if t.startswith("log:"):
            a, b, n = t[4:].split(":")
            a, b, n = float(a), float(b), int(n)
            if a <= 0 or b <= 0:
                raise HarnessError(f"--vary values {text!r}: a log range needs positive ends")
            vals = list(np.geomspace(a, b, n)) if n > 1 else [a]
        elif ":" in t:
            a, b, n = t.split(":")
            a, b, n = float(a), float(b), int(n)
            vals = list(np.linspace(a, b, n)) if n > 1 else [a]
        else:
            vals = [float(x) for x in t.split(",") if x.strip()]
    except ValueError:
        raise HarnessError(f"--vary values {text!r}: give {form}") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise HarnessError(f"--vary values {text!r}: give {form}, with finite numbers")
    if len(vals) > MAX_STEPS:
        raise HarnessError(f"--vary values {text!r}: {len(vals)} steps; at most {MAX_STEPS}")
    repeated = sorted({v for v in vals if vals.count(v) > 1})
    if repeated:
        raise HarnessError(f"--vary values {text!r}: {', '.join(f'{v:g}' for v in repeated)} given more than once; "
                           "give each value once (a repeated step would be rendered and weighed twice)")
    return [float(v) for v in vals]


def parse_vary(text: str) -> tuple[str, list[float]]:
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or key not in SWEEP_KEYS:
        raise HarnessError(f"--vary {text!r}: give KEY=VALUES with KEY one of: {', '.join(SWEEP_KEYS)}")
    return key, parse_values(values)


def _angles(direction) -> tuple[float, float]:
    """(azimuth_deg, elevation_deg) the light comes from, for a travel direction."""
    fx, fy, fz = (-float(x) for x in direction)
    el = math.degrees(math.asin(max(-1.0, min(1.0, fy))))
    az = math.degrees(math.atan2(fx, fz))
    return az, el


def step_dict(scene, key: str, value: float) -> dict:
    """The scene as a spec dict with `key` set to `value` (mesh path absolute, so the step file
    loads from anywhere)."""
    d = scene.model_dump(mode="json", exclude_none=True)
    d.pop("name", None)
    if d["object"].get("mesh"):
        d["object"]["mesh"] = str(meshes.find_mesh(d["object"]["mesh"], scene.source_dir).resolve())
    section, field, *comp = key.split(".")
    if section == "light":
        az, el = _angles(scene.light.direction)
        az, el = (value, el) if field == "azimuth_deg" else (az, value)
        d["light"] = {"azimuth_deg": az, "elevation_deg": el, "irradiance": d["light"]["irradiance"]}
    elif field == "albedo":
        if not 0.0 < value < 1.0:
            raise HarnessError(f"--vary material.albedo={value:g}: an albedo lies strictly between 0 and 1")
        m = scene.medium
        st = [a + b for a, b in zip(m.sigma_s_prime_per_mm, m.sigma_a_per_mm)]
        d["material"] = {"sigma_s_prime_per_mm": [value * x for x in st],
                         "sigma_a_per_mm": [(1.0 - value) * x for x in st], "eta": m.eta}
    elif field == "rotation_deg":
        rot = list(d["object"].get("rotation_deg", [0.0, 0.0, 0.0]))
        rot["xyz".index(comp[0])] = value
        d["object"]["rotation_deg"] = rot
    else:
        d[section][field] = value
    return d


def step_name(base: str, key: str, value: float, digits: int = 6) -> str:
    """A step's scene name: the base scene's, the varied field and the value to `digits`
    significant digits (plan_steps takes as many as keep every step's name apart)."""
    short = key.split(".", 1)[1].replace(".", "_")
    return f"{base}-{short}{value:.{digits}g}"


def step_digits(values: list[float]) -> int:
    """The fewest significant digits (6 at least) at which the values' names differ: 0.1 and
    0.1000001 are named apart instead of sharing one step's files. parse_values refuses repeats."""
    for d in range(6, 18):
        if len({f"{v:.{d}g}" for v in values}) == len(values):
            return d
    return 17


@dataclass(frozen=True)
class Step:
    """One step of a sweep: the value, its scene file (OUT/steps/NAME.toml) and the scene."""

    value: float
    path: Path
    scene: object


def plan_steps(scene_path, key: str, values: list[float], out_dir: Path) -> list[Step]:
    """Write one scene file per step into OUT/steps (each validated); the Steps."""
    import tomli_w

    base = spec_mod.load(scene_path)
    steps_dir = Path(out_dir) / "steps"
    steps_dir.mkdir(parents=True, exist_ok=True)
    outputs.mark_folder(Path(out_dir))   # the folder's files are the harness's from here on
    out = []
    digits = step_digits(values)
    for v in values:
        name = step_name(base.name, key, v, digits)
        d = step_dict(base, key, v)
        d["name"] = name
        p = steps_dir / f"{name}.toml"
        try:
            scene = spec_mod.parse(d, p)
        except HarnessError as e:
            raise HarnessError(f"{scene_path}: --vary {key}={v:g}: that step is not a valid scene: {e}") from None
        fileio.write_atomic(p, tomli_w.dumps(d))
        scene.mark_source(p)
        out.append(Step(v, p, scene))
    return out


def tag_records(records: list[dict], steps, key: str) -> None:
    """Add `sweep = {key, value, index, material}` to every record of a step; `material` is the
    series' material (a density step names its medium `NAMExDENSITY`, materials.Material.scaled),
    so that a series is grouped by it across its steps."""
    by_name = {s.scene.name: (i, s.value) for i, s in enumerate(steps)}
    for r in records:
        i, v = by_name[r["scene"]]
        base = r["material"]
        if key == "material.density" and base.endswith(f"x{v:g}"):
            base = base[: -len(f"x{v:g}")]
        r["sweep"] = {"key": key, "value": v, "index": i, "material": base}


def plots(records: list[dict], key: str, out_dir: Path, title: str) -> list[Path]:
    """Error against the parameter, per method: FLIP with the reference's noise floor as a band;
    signed relative error per channel; the signed split (method and model parts); frame time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(dict.fromkeys(r["variant"] for r in records))
    mats = list(dict.fromkeys(r["sweep"]["material"] for r in records))
    paths = []
    for mat in mats:
        rs = [r for r in records if r["sweep"]["material"] == mat]
        fig, axes = plt.subplots(1, 4, figsize=(16, 3.6), dpi=90)
        xs_all = sorted({r["sweep"]["value"] for r in rs})
        floor = [next((r.get("noise_floor_flip") for r in rs if r["sweep"]["value"] == x), None) for x in xs_all]
        fl = np.array([f if isinstance(f, (int, float)) else np.nan for f in floor])
        axes[0].fill_between(xs_all, 0, fl, color="grey", alpha=0.3, label="reference noise floor")
        for m in methods:
            mr = sorted((r for r in rs if r["variant"] == m), key=lambda r: r["sweep"]["value"])
            x = [r["sweep"]["value"] for r in mr]

            def col(k, mr=mr):
                return np.array([r.get(k) if isinstance(r.get(k), (int, float)) else np.nan for r in mr], float)

            axes[0].plot(x, col("flip"), "o-", label=m)
            sre = np.array([r.get("signed_rel_error") or [np.nan] * 3 for r in mr], float)
            err = np.array([r.get("signed_rel_error_stderr") or [np.nan] * 3 for r in mr], float)
            line = axes[1].errorbar(x, sre[:, 0], yerr=err[:, 0], fmt="o-", capsize=2, label=f"{m} R").lines[0]
            for c, fmt in ((1, "s--"), (2, "^:")):
                axes[1].errorbar(x, sre[:, c], yerr=err[:, c], fmt=fmt, capsize=2, color=line.get_color(), alpha=0.7)
            sp = [r.get("split_signed") for r in mr]
            if all(sp):
                axes[2].errorbar(x, [np.mean(s["approximation"]) for s in sp], yerr=[_part_stderr(s, ("approximation",))
                                 for s in sp], fmt="o-", capsize=2, color=line.get_color(), label=f"{m}: method")
                axes[2].errorbar(x, [np.mean(s["model"]) for s in sp], yerr=[_part_stderr(s, ("profile", "geometry"))
                                 for s in sp], fmt="x:", capsize=2, color=line.get_color(), label=f"{m}: model")
            axes[3].plot(x, col("frame_ms"), "o-", label=m)
        axes[1].axhline(0, color="k", lw=0.5)
        axes[2].axhline(0, color="k", lw=0.5)
        for ax, t in zip(axes, ("FLIP vs reference (band: noise floor)", "signed rel. error (R o, G s, B ^; bars: 1 s.e.)",
                                 "signed split, mean over RGB (bars: 1 s.e.)", "frame ms")):
            ax.set_title(t, fontsize=8)
            ax.set_xlabel(key, fontsize=8)
            ax.tick_params(labelsize=7)
        if key in ("material.density", "object.size_mm") and min(xs_all) > 0:
            for ax in axes:
                ax.set_xscale("log")
        for ax in (axes[0], axes[2]):
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=6)
        paths.append(_save(fig, f"{title} · {mat}", Path(out_dir) / f"sweep-{mat}.png"))
    return paths


def _part_stderr(split: dict, parts: tuple[str, ...]) -> float:
    """The standard error of a split part's mean over R, G, B (the parts' noise, in quadrature;
    the channels' errors averaged as independent)."""
    noise = split.get("noise") or {}
    per_channel = [np.hypot.reduce([float((noise.get(p) or [0.0] * 3)[c]) for p in parts]) for c in range(3)]
    return float(np.sqrt(np.sum(np.square(per_channel))) / 3.0)


def _save(fig, title: str, path: Path, vector: bool = True) -> Path:
    from harness.present import plots as plots_mod

    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return plots_mod.save_figure(fig, path, vector)   # PNG, and for a chart SVG beside it


def strips(res, records: list[dict], key: str, out_dir: Path) -> list[Path]:
    """Per material, a grid like the paper's figures: one row per image source (the reference
    first, then each method), one column per step, each tonemapped with the reference's exposure
    of its step, the parameter's value above each column."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = []
    for mat in dict.fromkeys(r["sweep"]["material"] for r in records):
        rs = sorted((r for r in records if r["sweep"]["material"] == mat), key=lambda r: r["sweep"]["index"])
        steps = list(dict.fromkeys((r["scene"], r["sweep"]["value"], r["material"]) for r in rs))
        methods = list(dict.fromkeys(r["variant"] for r in rs))
        arts_of = {sc: res.artifacts.get((sc, m), {}) for sc, _, m in steps}
        refs = {sc: arts_of[sc].get("exr:mitsuba reference") or arts_of[sc].get("exr:dipole reference")
                for sc, _, _ in steps}
        rows = [("reference", None)] + [(m, m) for m in methods]
        fig, axes = plt.subplots(len(rows), len(steps), figsize=(1.6 * len(steps) + 0.8, 1.6 * len(rows)),
                                 dpi=100, squeeze=False)
        for j, (sc, v, _) in enumerate(steps):
            ref_p = refs[sc]
            ref = images.read_exr(ref_p)[..., :3] if ref_p else None
            nz = ref[ref > 0] if ref is not None else np.zeros(0)
            expo = 0.9 / np.percentile(nz, 99) if nz.size else 1.0
            for i, (label, meth) in enumerate(rows):
                ax = axes[i][j]
                ax.set_xticks([])
                ax.set_yticks([])
                p = ref_p if meth is None else arts_of[sc].get(f"exr:{meth}")
                if p is not None:
                    ax.imshow(images.tonemap(images.read_exr(p)[..., :3], expo), interpolation="nearest")
                if i == 0:
                    ax.set_title(f"{v:g}", fontsize=8)
                if j == 0:
                    ax.set_ylabel(label, fontsize=8)
        out.append(_save(fig, f"{key} · {mat}", Path(out_dir) / f"sweep-strip-{mat}.png", vector=False))
    return out


def run(scene_path, key: str, values: list[float], variants, materials=None, out_dir: Path = Path("reports/sweep"),
        options: "compare.Options" = None, dry_run: bool = False):
    """Plan the steps, print the plan and its cost, compare every method at every step, tag the
    records, plot and strip them, and write the page (OUT/index.html). Returns compare's result.
    `options`: how each step's comparison runs (compare.Options; its out_dir is OUT/images, its
    probe is used by dry runs only)."""
    options = options or compare.Options()
    log = options.log
    out_dir = Path(out_dir)
    steps = plan_steps(scene_path, key, values, out_dir)
    log(f"sweep of {spec_mod.load(scene_path).name}: {key} over {len(steps)} values "
        f"({', '.join(f'{s.value:g}' for s in steps)})")
    paths = [s.scene for s in steps]
    o = options.with_(base_dir=options.base_dir or Path.cwd(), out_dir=out_dir / "images")
    compare.dry_run(paths, variants, materials, o.with_(probe=o.probe and dry_run))
    if dry_run:
        return None
    res = compare.run(paths, variants, materials, o.with_(probe=False))
    tag_records(res.records, steps, key)
    pl = plots(res.records, key, out_dir, f"{spec_mod.load(scene_path).name}: {key}") if res.records else []
    st = strips(res, res.records, key, out_dir) if res.records else []
    pages.write_compare_page(res, out_dir, extra={"page_title": f"sweep of {key}", "sweep": {"key": key, "values": [s.value for s in steps],
                                                             "description": SWEEP_KEYS[key],
                                                             "images": [p.name for p in pl + st]}})
    return res
