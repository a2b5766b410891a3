"""A validated scene as a Mitsuba scene: the dict the renderer loads and the XML users export.
Mitsuba has no units; positions are in mm and coefficients in 1/mm, so they agree. The scene is
re-centred on the object (float32 ray offsets grow with coordinates)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.core import cache
from harness.core import fileio
from harness.reference import refracted_nee
from harness.reference.mitsuba_rules import MitsubaSettings, choose_settings
from harness.scene.case import scene_geometry
from harness.scene.meshes import Geometry


def origin_shift(geom: Geometry) -> np.ndarray:
    """Where the Mitsuba scene's origin is put: the centre of the object's bounds.

    Mitsuba's float32 ray offsets grow with the magnitude of the coordinates (measured: an
    isotropic half-space with its lit face 100 mm from the origin rendered 12% dark at 75 degree
    light, 1.3% with the face at the origin; BENCHMARKS.md), so the scene is translated, camera
    and all, to keep the object's coordinates small. The image is unchanged otherwise."""
    return np.asarray(geom.mesh.bounds.mean(axis=0), float)


def _mesh_file(geom: Geometry, shift: np.ndarray) -> Path:
    """The mesh, translated by -shift, as PLY inside the cache folder, named by its content and
    verified on reuse (cache.put_file)."""
    import trimesh

    data = trimesh.Trimesh(np.asarray(geom.mesh.vertices) - shift, geom.mesh.faces, process=False).export(
        file_type="ply")
    return cache.put_file(cache.mesh_root(), data, ".ply")


def medium_dict(scene) -> dict:
    """Reduced isotropic homogeneous medium: sigma_t as a normalised colour plus `scale`."""
    m = scene.medium
    ss = np.asarray(m.sigma_s_prime_per_mm, float)
    sa = np.asarray(m.sigma_a_per_mm, float)
    st = ss + sa
    scale = float(st.max())
    return {"type": "homogeneous", "scale": scale,
            "sigma_t": {"type": "rgb", "value": (st / scale).tolist()},
            "albedo": {"type": "rgb", "value": (ss / st).tolist()},
            "phase": {"type": "isotropic"}}


def clip_planes(cam_origin, bounds) -> tuple[float, float]:
    """Near and far clip distances that enclose the object's bounds (Mitsuba's defaults, 0.01
    and 10^4 scene units, rendered a 10 m object seen from 40 m, or a 1 micrometre one, black)."""
    lo, hi = np.asarray(bounds, float)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    dist = float(np.linalg.norm(np.asarray(cam_origin, float) - centre))
    far = (dist + radius) * 1.01 + 1e-9
    near = max(dist - radius, 0.0) * 0.99
    return float(max(near, far * 1e-7)), float(far)


def scene_dict(scene, settings: MitsubaSettings | None = None, geom: Geometry | None = None) -> dict:
    """The Mitsuba scene dict for a validated scene (plain Python types; no variant needed)."""
    settings = settings or choose_settings(scene)
    geom = geom or scene_geometry(scene, require_closed=True)
    cam = scene.camera
    med = medium_dict(scene)
    med["sample_emitters"] = settings.sample_emitters
    if scene.boundary.kind == "index_matched":
        bsdf = {"type": "null"}
    elif scene.boundary.kind == "smooth_dielectric":
        bsdf = {"type": "dielectric", "int_ior": scene.medium.eta, "ext_ior": 1.0}
    else:
        bsdf = {"type": "roughdielectric", "distribution": "ggx", "alpha": scene.boundary.roughness,
                "int_ior": scene.medium.eta, "ext_ior": 1.0}
    shift = origin_shift(geom)
    cam_origin = (np.asarray(cam.origin_mm, float) - shift).tolist()
    cam_target = (np.asarray(cam.target_mm, float) - shift).tolist()
    if settings.integrator == refracted_nee.NAME:
        camera = {"origin": cam_origin, "target": cam_target, "up": list(cam.up), "fov_deg": cam.fov_deg,
                  "resolution": list(cam.resolution)}
        integ = {"type": settings.integrator,
                 "config": refracted_nee.config(scene, settings.rr_depth, settings.max_depth, camera,
                                                path_classes=settings.path_classes)}
    else:
        integ = {"type": settings.integrator, "max_depth": settings.max_depth, "rr_depth": settings.rr_depth}
    near, far = clip_planes(cam_origin, geom.mesh.bounds - shift)
    return {
        "type": "scene",
        "integrator": integ,
        "sensor": {"type": "perspective", "fov": cam.fov_deg, "fov_axis": "y",
                   "near_clip": near, "far_clip": far,
                   "to_world": ("look_at", cam_origin, cam_target, list(cam.up)),
                   "film": {"type": "hdrfilm", "width": cam.resolution[0], "height": cam.resolution[1],
                            "pixel_format": "rgb", "rfilter": {"type": settings.rfilter}},
                   "sampler": {"type": "independent"}},
        "emitter": {"type": "directional", "direction": list(scene.light.direction),
                    "irradiance": {"type": "rgb", "value": list(scene.light.irradiance)}},
        "object": {"type": "ply", "filename": str(_mesh_file(geom, shift)), "face_normals": True,
                   "bsdf": bsdf, "interior": med},
    }


def _with_transforms(v):
    """The plain dict with its ("look_at", origin, target, up) tuples as Mitsuba transforms
    (under the current variant)."""
    import mitsuba as mi

    if isinstance(v, dict):
        return {k: _with_transforms(x) for k, x in v.items()}
    if isinstance(v, tuple) and v and v[0] == "look_at":
        return mi.ScalarTransform4f().look_at(origin=v[1], target=v[2], up=v[3])
    return v


def _instantiate(d: dict):
    """Turn the plain dict into Mitsuba objects under the current variant."""
    import mitsuba as mi

    return mi.load_dict(_with_transforms(d))


def export_xml(scene, out: Path, spp: int = 1024) -> tuple[Path, list[str]]:
    """Write the scene as portable Mitsuba 3 XML with Mitsuba's own writer (mitsuba.parser):
    the same conversion as the renderer uses, the mesh copied beside it (`meshes/`, referenced
    relatively), `sample_count` = spp. Returns the path and notes for the user.

    A smooth-dielectric scene is rendered here by this project's refracted-NEE integrator, a
    Python plugin whose beam tables no XML file can carry; the export uses Mitsuba's own
    `volpathmis` instead (the same physics, unbiased, much slower to converge), and says so."""
    import mitsuba as mi

    notes = []
    settings = choose_settings(scene)
    d = scene_dict(scene, settings)
    if settings.integrator == refracted_nee.NAME:
        d["integrator"] = {"type": "volpathmis", "max_depth": settings.max_depth, "rr_depth": settings.rr_depth}
        notes.append("integrator: volpathmis (Mitsuba's own) instead of this project's refracted_nee, which is a "
                     "Python plugin; same physics, slower to converge")
    d["sensor"]["sampler"]["sample_count"] = int(spp)
    import contextlib

    if mi.variant() is None:          # nothing to restore afterwards (scoped_set_variant needs one)
        mi.set_variant("scalar_rgb")
    with mi.scoped_set_variant("scalar_rgb") if mi.variant() != "scalar_rgb" else contextlib.nullcontext():
        import mitsuba.parser as mp

        cfg = mp.ParserConfig("scalar_rgb")
        state = mp.parse_dict(cfg, _with_transforms(d))
        out = Path(out).resolve()
        mp.transform_relocate(cfg, state, mi.filesystem.path(str(out.parent)))

        fileio.write_atomic(out, lambda tmp: mp.write_file(state, mi.filesystem.path(str(tmp))))
    return out, notes
