"""Writing starting scene specs (`tsmh scene new`)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harness.core import fileio
from harness.core.errors import HarnessError
from harness.scene import spec
from harness.scene import case as case_mod


VIEW_DIRECTION = (0.55, 0.35, 1.0)   # from the camera's target towards it: a three-quarter view from above
FILL = 0.85                          # of the half-width of the view taken by the object's widest vertex


def frame_camera(vertices_mm: np.ndarray, fov_deg: float, direction=VIEW_DIRECTION, fill: float = FILL) -> dict:
    """camera.origin_mm and target_mm that show every vertex, the widest at `fill` of the
    half-view: aimed at the bounding box's centre from `direction`, at the distance where the
    vertices' largest tangent of angle off the axis is fill * tan(fov / 2) (a few fixed-point
    steps from the bounding sphere's distance)."""
    v = np.asarray(vertices_mm, float)
    c = (v.min(axis=0) + v.max(axis=0)) / 2.0
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    right = np.cross([0.0, 1.0, 0.0], d)
    right /= np.linalg.norm(right)
    up = np.cross(d, right)
    rel = v - c
    t_half = math.tan(math.radians(fov_deg) / 2.0)
    dist = float(np.linalg.norm(rel, axis=1).max()) / math.sin(math.radians(fov_deg) / 2.0)
    for _ in range(8):
        depth = dist - rel @ d           # along the view axis, from the camera
        tan_off = np.maximum(np.abs(rel @ right), np.abs(rel @ up)) / np.maximum(depth, 1e-9)
        dist *= float(tan_off.max()) / (fill * t_half)
        dist = max(dist, 1.05 * float((rel @ d).max()) + 1e-6)   # never inside the object's extent
    return {"origin_mm": [round(float(x), 4) for x in c + d * dist], "target_mm": [round(float(x), 4) for x in c]}


def new_scene(out: Path, *, mesh=None, primitive=None, material="Marble", size_mm=10.0,
              resolution=128, fov_deg=30.0, boundary: str = "smooth_dielectric") -> Path:
    """A spec whose camera frames the object (`frame_camera`: a three-quarter view from above,
    its widest vertex at 85% of the half-view), lit by a parallel light at 45 degrees, with an
    explicit [boundary] (smooth_dielectric by default: the material's own eta, the harness's
    validation regime; a spec without the table is index-matched). Validated before writing."""
    if (mesh is None) == (primitive is None):
        raise HarnessError("give exactly one of --mesh PATH or --primitive NAME")
    obj = {"size_mm": float(size_mm)}
    if mesh:
        mp = Path(mesh).resolve()
        try:
            obj["mesh"] = str(mp.relative_to(out.resolve().parent))
        except ValueError:
            obj["mesh"] = str(mp)
    else:
        obj["primitive"] = primitive
    far = [0.0, 0.0, 1000.0 * float(size_mm)]   # placeholder, outside the object, until it is framed
    data = {
        "object": obj,
        "material": {"preset": material},
        "boundary": {"kind": boundary, **({"roughness": 0.3} if boundary == "rough_dielectric" else {})},
        "light": {"direction": [-math.sqrt(0.5), -math.sqrt(0.5), 0.0], "irradiance": [1.0, 1.0, 1.0]},
        "camera": {"origin_mm": far, "target_mm": [0.0, 0.0, 0.0], "fov_deg": fov_deg,
                   "resolution": [resolution, resolution]},
    }
    import tomli_w

    sc = spec.parse(dict(data), out)  # raises SpecError on a bad material name, etc.
    sc.mark_source(out)
    try:   # the mesh must be readable and a closed volume, before anything is written
        geom = case_mod.scene_geometry(sc, require_closed=True)
    except HarnessError as e:
        raise HarnessError(f"--mesh {mesh}: {e}" if mesh else str(e)) from None
    data["camera"].update(frame_camera(geom.mesh.vertices, fov_deg))

    fileio.check_writable(out)
    out.write_text(tomli_w.dumps(data))
    spec.load(out)
    return out
