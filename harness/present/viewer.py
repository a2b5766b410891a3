"""The report's interactive image viewer: per scene x material, every image as linear float data
in a small script beside the page (`images/<tag>.viewer.js`, loaded by a <script> tag, so the
page works from file:// without a server), and one static viewer (templates/viewer.js).

Layers: each method's image, the dipole and path-traced references (radiance, shown with an
exposure), and each method's FLIP map against the reference (shown with the magma colour bar,
dimmed outside the pixels the metrics count, so that the map shows what the numbers measure).
"""
from __future__ import annotations

import base64
import json
import math
from pathlib import Path

import numpy as np

from harness.core import fileio

TEMPLATES_DIR = Path(__file__).resolve().parent / "templates"
VIEWER_JS = TEMPLATES_DIR / "viewer.js"


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype="<f4").tobytes()).decode("ascii")


def write_data(path: Path, key: str, layers: list[dict], reference: np.ndarray, coverage: np.ndarray,
               metric_mask: np.ndarray | None = None) -> Path:
    """layers: {name, kind ('radiance'; 'error': magma over range; 'signed': a diverging map, blue
    below 0, red above), image (H, W, 3) or (H, W), [range, label,
    reference (the one every read-out also shows)]}. `metric_mask`: the pixels the metrics count
    (the interior, silhouette band excluded); error maps are dimmed outside it.
    The default exposure puts the reference's 99th percentile over the object at 0.9."""
    H, W = reference.shape[:2]
    obj = coverage > 0
    p99 = float(np.percentile(reference[obj], 99)) if obj.any() else 1.0
    out = []
    for ly in layers:
        a = np.asarray(ly["image"], np.float32)
        if a.shape[:2] != (H, W):
            raise ValueError(f"viewer layer {ly['name']}: {a.shape[:2]} is not {(H, W)}")
        out.append({"name": ly["name"], "kind": ly["kind"], "channels": 1 if a.ndim == 2 else 3,
                    "range": ly.get("range"), "label": ly.get("label", ""), "data": _b64(a),
                    "reference": bool(ly.get("reference", False))})
    mask = obj if metric_mask is None else np.asarray(metric_mask, bool)
    doc = {"w": W, "h": H, "exposure_ev": math.log2(0.9 / max(p99, 1e-12)), "layers": out,
           "coverage": _b64(coverage), "mask": _b64(mask.astype(np.float32))}
    text = f"(window.TSMH_VIEWER_DATA = window.TSMH_VIEWER_DATA || {{}})[{json.dumps(key)}] = {json.dumps(doc)};\n"
    fileio.write_atomic(path, text)
    return path
