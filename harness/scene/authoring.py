"""Writing starting scene specs (`tsmh scene new`)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harness.core import images
from harness.core.errors import HarnessError
from harness.scene import meshes, spec


def new_scene(out: Path, *, mesh=None, primitive=None, material="Marble", size_mm=10.0,
              resolution=128, fov_deg=30.0, boundary: str = "smooth_dielectric") -> Path:
    """A spec whose camera frames the object (bounding sphere fills ~80% of the view) from the
    front and slightly above, lit by a parallel light at 45 degrees, with an explicit [boundary]
    (smooth_dielectric by default: the material's own eta, the harness's validation regime; a spec
    without the table is index-matched). Validated before writing."""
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
    radius = 0.5 * size_mm * math.sqrt(3.0)
    dist = radius / math.sin(math.radians(fov_deg) / 2.0) / 0.8
    d = np.array([0.0, 0.3, 1.0])
    d /= np.linalg.norm(d)
    data = {
        "object": obj,
        "material": {"preset": material},
        "boundary": {"kind": boundary, **({"roughness": 0.3} if boundary == "rough_dielectric" else {})},
        "light": {"direction": [-math.sqrt(0.5), -math.sqrt(0.5), 0.0], "irradiance": [1.0, 1.0, 1.0]},
        "camera": {"origin_mm": [round(float(x), 4) for x in d * dist], "target_mm": [0.0, 0.0, 0.0],
                   "fov_deg": fov_deg, "resolution": [resolution, resolution]},
    }
    import tomli_w

    sc = spec.parse(dict(data), out)  # raises SpecError on a bad material name, etc.
    if mesh:
        # the mesh itself must be readable and a closed volume, before anything is written

        sc._source_dir = out.resolve().parent
        try:
            meshes.scene_geometry(sc, require_closed=True)
        except HarnessError as e:
            raise HarnessError(f"--mesh {mesh}: {e}") from None

    images.check_writable(out)
    out.write_text(tomli_w.dumps(data))
    spec.load(out)
    return out
