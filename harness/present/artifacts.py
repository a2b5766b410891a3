"""What a comparison writes beside its records: each method's EXR, FLIP map and strip; per case
the references, the profile ladder's integrals, the concavity flags, the charts and the
viewer's layers (the radiance images, the FLIP maps and the signed differences)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.core import images, names
from harness.evaluate import metrics, requirements
from harness.physics import profiles
from harness.present import plots, viewer
from harness.scene import case as case_mod


def write_method_artifacts(a: Against, meth, res, total, out_dir: Path) -> dict:
    """The method's EXR (RGBA), its FLIP map (EXR + PNG with colour bar) and its image strip."""
    _inside(out_dir, meth.name, f"{a.tag}-{meth.name}")
    out_dir.mkdir(parents=True, exist_ok=True)
    stem, vname, ref, fmap = f"{a.tag}-{meth.name}", meth.name, a.ref, total.maps["flip"]
    arts = {}
    # the method's own alpha when it gives one (external renderers), else the scene's coverage
    images.save_render(out_dir / f"{stem}.exr", res.image, res.sidecar,
                       coverage=res.coverage if res.coverage is not None else a.coverage)
    images.write_exr(out_dir / f"{stem}.flip.exr", fmap.astype(np.float32), channels=("flip",),
                     attributes={"metric": "FLIP", "test": vname, "reference": a.ref_name,
                                 **{f"flip_{k}": v for k, v in total.params["flip"].items()}})
    arts[f"exr:{vname}"] = out_dir / f"{stem}.exr"
    arts[f"exr:FLIP {vname}"] = out_dir / f"{stem}.flip.exr"
    exp = strip_exposure(a)
    label = f"tsm {vname}" if meth.is_tsm else vname
    # the method and its FLIP map only: the references and flags are in the case's own strip, once
    arts[f"strip:{vname}"] = plots.strip_png(
        out_dir / f"{stem}.strip.png", [(label, res.image), ("FLIP vs " + a.ref_name, fmap, 1.0)], exp)
    arts[f"flip:{vname}"] = plots.error_map_png(out_dir / f"{stem}.flip.png", fmap, f"FLIP {stem}", 1.0,
                                                flip_label(total.params["flip"]))
    return arts


def _inside(out_dir: Path, *parts: str) -> None:
    """Every name that becomes part of an output file follows the one rule (harness.core.names) and
    the file stays inside out_dir."""
    for p in parts:
        names.check(p, "output name")
        names.inside(out_dir, Path(out_dir) / f"{p}.exr")


def strip_exposure(a: Against) -> float:
    """One exposure for every strip of a case: the reference's 99th percentile over the object
    maps to 0.9."""
    m = a.coverage >= 0.5
    return 0.9 / max(float(np.percentile(a.ref.mean[m], 99)) if m.any() else 1.0, 1e-12)


def ladder_artifacts(a: Against, out_dir: Path) -> dict:
    """The profile ladder's figure and each integral's EXR with its variance (the dipole's is
    written with the references)."""
    if not a.ladder:
        return {}
    tag, arts = a.tag, {}
    m = profiles.Medium.of(a.scene.medium, a.scene.eta_effective)
    arts["profiles"] = plots.profiles_png(out_dir / f"{tag}.profiles.png",
                                          profiles.document(m, list(a.ladder))["profiles"], f"{tag} profiles")
    for p, ref_p in a.ladder.items():
        if p == "dipole":
            continue
        images.save_render(out_dir / f"{tag}-integral-{p}.exr", ref_p.mean, ref_p.sidecar, variance=ref_p.variance,
                           coverage=a.coverage)
        arts[f"exr:integral, {p} profile"] = out_dir / f"{tag}-integral-{p}.exr"
        arts[f"exr:integral, {p} variance"] = images.variance_path(out_dir / f"{tag}-integral-{p}.exr")
    return arts


def write_scene_artifacts(a: Against, recs: list, shown: list, out_dir: Path) -> dict:
    """Per (scene, material): the Pareto and equal-error plots, the references' EXRs, the flag
    maps and the viewer's data (`shown`: (method, image, FLIP map, FLIP parameters))."""
    tag, ref, dip, ref_name = a.tag, a.ref, a.dip, a.ref_name
    _inside(out_dir, tag, f"{tag}-{ref_name}")
    exp = strip_exposure(a)
    # the case's thumbnails, once: the reference, the dipole integral and the concavity flags
    arts = {"strip:case": plots.strip_png(out_dir / f"{tag}.case.strip.png",
                                          [(ref_name, ref.mean), ("dipole", dip.mean),
                                           ("flags", _overlay(ref.mean, a.flags.flag, exp))], exp)}
    arts["pareto"] = plots.pareto_png(out_dir / f"{tag}.pareto.png", [r["variant"] for r in recs],
                                      [r["frame_ms"] for r in recs], [r["flip"] for r in recs],
                                      a.floor["flip"], f"{tag}: speed vs accuracy",
                                      [r["pareto_optimal"] for r in recs], [r["frame_ms_spread"] for r in recs])
    ratios = [(r["variant"], r["equal_error_ratio"]) for r in recs if r["equal_error_ratio"]]
    if ratios:
        arts["equal_error"] = plots.bars_png(
            out_dir / f"{tag}.equal_error.png", [v for v, _ in ratios], [x for _, x in ratios],
            f"{tag}: path-tracer seconds to the method's error / its frame time", "ratio (log)", log=True)
    arts.update(ladder_artifacts(a, out_dir))
    if a.validity.get("path_classes"):
        arts["path_classes"] = plots.path_classes_png(out_dir / f"{tag}.path_classes.png", a.validity["path_classes"],
                                                      f"{tag}: light-path classes")
    images.write_png(out_dir / f"{tag}.flags.png", _overlay(ref.mean, a.flags.flag, 0.9 / max(float(ref.mean.max()), 1e-12)))
    arts["flags"] = out_dir / f"{tag}.flags.png"
    # the references themselves, beside the methods' images, so the page links every input
    images.save_render(out_dir / f"{tag}-{ref_name}.exr", ref.mean, ref.sidecar, variance=ref.variance,
                       coverage=a.coverage)
    arts[f"exr:{ref_name} reference"] = out_dir / f"{tag}-{ref_name}.exr"
    arts[f"exr:{ref_name} variance"] = images.variance_path(out_dir / f"{tag}-{ref_name}.exr")
    if ref is not dip:
        images.save_render(out_dir / f"{tag}-dipole.exr", dip.mean, dip.sidecar, variance=dip.variance,
                           coverage=a.coverage)
        arts["exr:dipole reference"] = out_dir / f"{tag}-dipole.exr"
        arts["exr:dipole variance"] = images.variance_path(out_dir / f"{tag}-dipole.exr")
    # the flag map and its two scores, as named channels: flag (0/1), segment_score,
    # crossings (of the surface before x_out along the light ray)
    f = a.flags
    images.write_exr(out_dir / f"{tag}.flags.exr", np.stack(
        [f.flag.astype(np.float32), f.segment_score.astype(np.float32), f.crossings.astype(np.float32)], -1),
        channels=("flag", "segment_score", "crossings"),
        attributes={"scene": a.scene.name, "scene_hash": case_mod.content_hash(a.scene)})
    arts["exr:concavity flags"] = out_dir / f"{tag}.flags.exr"
    layers = [{"name": n, "kind": "radiance", "image": im} for n, im, _, _ in shown]
    layers += [{"name": "dipole", "kind": "radiance", "image": dip.mean}] if ref is not dip else []
    layers += [{"name": ref_name, "kind": "radiance", "image": ref.mean, "reference": True}]
    if a.validity.get("path_classes"):
        layers += requirements.class_layers(a.class_ref, ref.mean.shape[:2])
    layers += [{"name": f"FLIP {n}", "kind": "error", "image": fm, "range": [0, 1],
                "label": f"FLIP of {n} vs {ref_name}: {flip_label(fp)}"} for n, _, fm, fp in shown]
    layers += signed_layers(shown, ref.mean, a.coverage, ref_name)
    interior, _ = metrics.object_masks(ref.mean, coverage=a.coverage)
    arts["viewer"] = viewer.write_data(out_dir / f"{tag}.viewer.js", tag, layers, ref.mean, a.coverage, interior)
    return arts

LUMINANCE = np.array([0.2126, 0.7152, 0.0722])   # Rec. 709


def signed_layers(shown, reference: np.ndarray, coverage: np.ndarray, ref_name: str) -> list[dict]:
    """Per method, where its image is too dark or too bright: (method - reference) luminance per
    pixel in units of the reference's mean luminance over the object, on a symmetric range (the
    99th percentile of |difference| over all methods, at least 0.05)."""
    obj = coverage > 0
    ref_y = reference[..., :3] @ LUMINANCE
    mean = float(ref_y[obj].mean()) if obj.any() and ref_y[obj].mean() > 0 else 1.0
    diffs = [(n, ((np.asarray(im)[..., :3] @ LUMINANCE) - ref_y) / mean) for n, im, _, _ in shown]
    tops = [float(np.percentile(np.abs(d[obj]), 99)) for _, d in diffs if obj.any()]
    r = float(f"{max(max(tops, default=0.0), 0.05):.2g}")
    return [{"name": f"signed {n}", "kind": "signed", "image": d.astype(np.float32), "range": [-r, r],
             "label": f"{n} - {ref_name}: luminance difference in units of the reference's mean over the object "
                      "(blue: darker than the reference, red: brighter)"} for n, d in diffs]


def flip_label(params: dict) -> str:
    """FLIP's parameters in words: mode, pixels per degree, the HDR exposure range."""
    p = params
    txt = f"{p.get('mode', 'HDR')} FLIP, {p.get('ppd', float('nan')):.1f} pixels per degree"
    if "startExposure" in p:
        txt += (f", exposures {p['startExposure']:+.2f} to {p['stopExposure']:+.2f} stops "
                f"({p.get('numExposures')}, {p.get('tonemapper', '')} tonemapper)")
    return txt


def _overlay(img, flag, exposure):
    rgb = images.tonemap(img, exposure).copy()
    rgb[flag] = (0.5 * rgb[flag] + 0.5 * np.array([255, 0, 255])).astype(np.uint8)
    return rgb
