"""An independent check of the smooth-dielectric reference: stock Mitsuba under a cone light.

No stock integrator can render a smooth-dielectric object under a *parallel* light (no path
connects a delta light through a delta interface), but stock `volpathmis` can render it under a light of finite angular size, and that render is a
superposition of parallel lights. So, for a cone of half-angle theta about the scene's light:

    stock(far sphere emitter, radiance E / Omega_c, Omega_c = 2 pi (1 - cos theta))
      - stock(the same, albedo 0)                 # paths that never scatter: no directional twin
    ==  mean over directions w in the cone of  reference(parallel light along w, irradiance E)

The directions are rings at the midpoints (in cos) of equal-solid-angle bands, equally spaced in
azimuth, so the quadrature weights are equal within a band (a Fibonacci spiral's centroid offset
biased a control by 5%). The stock side shares no code with the refracted-NEE
integrator: Mitsuba's own dielectric BSDF, medium, integrator and emitter.

What it checks: everything the reference claims for paths with at least one medium scattering,
region by region (visible planes of a planar object, else image blocks). Where it stops: the cone
quadrature is second order in the band width (use few-degree bands), and the far sphere sits at
1e5 object sizes (its parallax is below 1e-5 rad).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from harness.reference import beams, mitsuba, mitsuba as ref
from harness.reference.mitsuba_rules import MitsubaSettings, choose_mitsuba_variant, rr_depth
from harness.reference.mitsuba_scene import _instantiate, origin_shift, scene_dict
from harness.scene.camera import primary_rays
from harness.scene.case import scene_geometry

FAR_DISTANCE_SIZES = 1e5   # the emitter sphere's distance in object sizes


def cone_directions(axis, half_angle_deg: float, bands: int, azimuths) -> tuple[np.ndarray, np.ndarray]:
    """Directions spread uniformly in solid angle over the cone about `axis` (unit travel
    direction): `bands` equal-solid-angle bands, each represented by one ring at its midpoint in
    cos(theta) with `azimuths[k]` equally spaced directions (an int: the same for every band).
    Returns (N, 3) unit directions and (N,) weights summing to 1."""
    a = np.asarray(axis, float)
    a /= np.linalg.norm(a)
    helper = np.array([0.0, 1.0, 0.0]) if abs(a[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    az = [int(azimuths)] * bands if np.isscalar(azimuths) else [int(x) for x in azimuths]
    if len(az) != bands or min(az) < 1:
        raise ValueError("azimuths: one positive count per band")
    one_minus_cos = 1.0 - math.cos(math.radians(half_angle_deg))
    dirs, weights = [], []
    for k in range(bands):
        mu = 1.0 - one_minus_cos * (k + 0.5) / bands
        s = math.sqrt(max(0.0, 1.0 - mu * mu))
        offset = 0.5 * (k % 2)   # stagger alternate rings
        for j in range(az[k]):
            phi = 2.0 * math.pi * (j + offset) / az[k]
            dirs.append(mu * a + s * (math.cos(phi) * e1 + math.sin(phi) * e2))
            weights.append(1.0 / (bands * az[k]))
    return np.asarray(dirs), np.asarray(weights)


def with_light(scene, direction):
    """The scene with its parallel light travelling along `direction` (irradiance unchanged)."""
    return scene.model_copy(update={"light": scene.light.model_copy(update={"direction": tuple(map(float, direction))})})


@dataclass
class Estimate:
    """A Monte Carlo image: per-pixel mean and variance of the mean (H, W, 3), with its cost."""

    mean: np.ndarray
    variance: np.ndarray
    spp: int
    seconds: float
    info: dict = field(default_factory=dict)


def directional_mean(scene, half_angle_deg: float, bands: int, azimuths, spp: int, spp_per_pass: int,
                     seed: int = 0, progress=None) -> Estimate:
    """The project's reference (whatever `mitsuba.render` picks for the scene) averaged over the
    cone's directions with the quadrature weights."""
    dirs, w = cone_directions(scene.light.direction, half_angle_deg, bands, azimuths)
    mean = var = None
    t0 = time.perf_counter()
    info = {}
    for i, (d, wi) in enumerate(zip(dirs, w)):
        r = mitsuba.render(with_light(scene, d), mitsuba.Budget(spp=spp, spp_per_pass=spp_per_pass, seed=seed + i),
                           cache="off", progress=False)
        mean = wi * r.mean if mean is None else mean + wi * r.mean
        var = wi * wi * r.variance if var is None else var + wi * wi * r.variance
        info = {"integrator": r.sidecar["settings"]["integrator"], "beams": r.sidecar.get("beams", {})}
        if progress:
            progress(i + 1, len(dirs))
    info["directions"] = len(dirs)
    return Estimate(mean.astype(np.float64), var.astype(np.float64), spp, time.perf_counter() - t0, info)


def stock_cone_dict(scene, half_angle_deg: float, albedo_zero: bool = False) -> dict:
    """The scene as a stock Mitsuba dict lit by a far uniform sphere emitter that subtends the
    cone (radiance E / Omega_c), rendered by `volpathmis` through Mitsuba's smooth dielectric."""
    geom = scene_geometry(scene, require_closed=True)
    st = MitsubaSettings(choose_mitsuba_variant(needs_jit=True), "volpathmis", -1, rr_depth(scene), False,
                         f"dielectric(eta={scene.eta_effective:g})")
    d = scene_dict(scene, st, geom)
    lo, hi = geom.mesh.bounds - origin_shift(geom)
    size = float(np.max(hi - lo))
    dist = FAR_DISTANCE_SIZES * size
    theta = math.radians(half_angle_deg)
    omega = 2.0 * math.pi * (1.0 - math.cos(theta))
    light = np.asarray(scene.light.direction, float)
    light /= np.linalg.norm(light)
    radiance = (np.asarray(scene.light.irradiance, float) / omega).tolist()
    d["emitter"] = {"type": "sphere", "center": (-light * dist).tolist(), "radius": dist * math.sin(theta),
                    "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
                    "emitter": {"type": "area", "radiance": {"type": "rgb", "value": radiance}}}
    if albedo_zero:
        d["object"]["interior"] = dict(d["object"]["interior"], albedo={"type": "rgb", "value": [0.0, 0.0, 0.0]})
    return d


def stock_cone(scene, half_angle_deg: float, spp: int, spp_per_pass: int, *, albedo_zero: bool = False,
               seed: int = 0) -> Estimate:
    """Render the stock cone-light image in independent passes (mean and variance of the mean)."""
    import mitsuba as mi

    d = stock_cone_dict(scene, half_angle_deg, albedo_zero)
    ref.set_mitsuba_variant(ref.choose_mitsuba_variant(needs_jit=True))
    sc = _instantiate(d)
    t0 = time.perf_counter()
    passes = max(2, spp // spp_per_pass)
    s1 = s2 = None
    for k in range(passes):
        img = np.asarray(mi.render(sc, spp=spp_per_pass, seed=seed * 7919 + k), np.float64)[..., :3]
        s1 = img if s1 is None else s1 + img
        s2 = img * img if s2 is None else s2 + img * img
    mean = s1 / passes
    var = np.maximum(s2 / passes - mean * mean, 0.0) / (passes - 1)
    return Estimate(mean, var, passes * spp_per_pass, time.perf_counter() - t0)


def region_labels(scene) -> tuple[np.ndarray, list[str]]:
    """Per pixel (H, W) int label (-1: background) and the labels' names: the visible plane of a
    planar object (few planes) at the pixel centre, else one of up to 3 x 3 image blocks over the
    object's pixels."""
    geom = scene_geometry(scene, require_closed=True)
    m = geom.mesh
    o, dd = primary_rays(scene.camera)
    H, W = dd.shape[:2]
    loc, ray_idx, tri = m.ray.intersects_location(o.reshape(-1, 3), dd.reshape(-1, 3), multiple_hits=False)
    n = np.asarray(m.face_normals, float)
    pid, n_planes = beams.plane_ids(n, np.einsum("ij,ij->i", n, m.vertices[m.faces[:, 0]]), float(m.extents.max()))
    lab = np.full(H * W, -1, int)
    if n_planes <= beams.PLANAR_MAX_PLANES:
        lab[ray_idx] = pid[tri]
        names = {}
        for p in np.unique(pid[tri]):
            j = np.nonzero(pid == p)[0][0]
            nn = n[j]
            off = float(nn @ m.vertices[m.faces[j, 0]])
            names[int(p)] = "plane n=(" + ",".join(f"{c:+.0f}" for c in nn) + f") n.x={off:+.1f}mm"
        keys = sorted(names)
        remap = {k: i for i, k in enumerate(keys)}
        lab = np.array([remap.get(int(x), -1) if x >= 0 else -1 for x in lab])
        return lab.reshape(H, W), [names[k] for k in keys]
    hit = np.zeros(H * W, bool)
    hit[ray_idx] = True
    hit = hit.reshape(H, W)
    ys, xs = np.nonzero(hit)
    lab = np.full((H, W), -1, int)
    if len(ys) == 0:
        return lab, []
    by = np.minimum(((ys - ys.min()) * 3) // max(ys.max() - ys.min() + 1, 1), 2)
    bx = np.minimum(((xs - xs.min()) * 3) // max(xs.max() - xs.min() + 1, 1), 2)
    lab[ys, xs] = by * 3 + bx
    return lab, [f"block row {k // 3} col {k % 3}" for k in range(9)]


def compare(directional: Estimate, stock: Estimate, stock_zero: Estimate, labels: np.ndarray, names: list[str],
            min_pixels: int = 4) -> dict:
    """Ratio (directional mean / (stock - stock albedo 0)) and z per channel, over all object
    pixels and per region, from the summed radiance of the region's pixels."""
    scattered = stock.mean - stock_zero.mean
    svar = stock.variance + stock_zero.variance

    def one(mask):
        a = directional.mean[mask].sum(0)
        b = scattered[mask].sum(0)
        sig = np.sqrt(directional.variance[mask].sum(0) + svar[mask].sum(0))
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(b > 0, a / b, np.nan)
            z = np.where(sig > 0, (a - b) / sig, 0.0)
            rel_sigma = np.where(b > 0, sig / b, np.nan)
        return {"pixels": int(mask.sum()), "ratio": ratio.tolist(), "z": z.tolist(), "rel_sigma": rel_sigma.tolist()}

    obj = labels >= 0
    out = {"all": one(obj), "regions": {}}
    for i, name in enumerate(names):
        m = labels == i
        if m.sum() >= min_pixels:
            out["regions"][name] = one(m)
    return out


def agrees(row: dict, rel: float, z: float) -> bool:
    """Every channel within `rel` relative or |z| < `z`."""
    return all((abs(r - 1.0) <= rel) or (abs(zz) < z) for r, zz in zip(row["ratio"], row["z"]))


@dataclass(frozen=True)
class ConeSetup:
    """The check's light and samples: the cone's half angle, its directions (bands x azimuths
    around the axis) for the integrator's directional renders, and the samples per pixel (and
    per pass) of those renders and of the stock integrator's cone-light render."""

    half_angle_deg: float = 15.0
    bands: int = 3
    azimuths: int = 6
    spp_directional: int = 256
    spp_stock: int = 16384
    spp_per_pass_stock: int = 1024
    spp_per_pass_directional: int = 64


def run(scene, setup: ConeSetup = ConeSetup(), seed: int = 0, progress=None) -> dict:
    """The whole check for one scene: returns the comparison (overall and per region) and costs."""
    half_angle_deg, bands, azimuths = setup.half_angle_deg, setup.bands, setup.azimuths
    spp_directional, spp_per_pass_directional = setup.spp_directional, setup.spp_per_pass_directional
    spp_stock, spp_per_pass_stock = setup.spp_stock, setup.spp_per_pass_stock
    lab, names = region_labels(scene)
    dmean = directional_mean(scene, half_angle_deg, bands, azimuths, spp_directional, spp_per_pass_directional,
                             seed, progress)
    st = stock_cone(scene, half_angle_deg, spp_stock, spp_per_pass_stock, seed=seed + 1)
    st0 = stock_cone(scene, half_angle_deg, max(spp_stock // 8, 2 * spp_per_pass_stock), spp_per_pass_stock,
                     albedo_zero=True, seed=seed + 2)
    res = compare(dmean, st, st0, lab, names)
    res["costs_s"] = {"directional": dmean.seconds, "stock": st.seconds, "stock_albedo0": st0.seconds}
    res["setup"] = {"half_angle_deg": half_angle_deg, "bands": bands, "azimuths": azimuths,
                    "directions": dmean.info.get("directions"), "spp_directional": spp_directional,
                    "spp_stock": st.spp, "integrator": dmean.info.get("integrator")}
    res["beams"] = dmean.info.get("beams", {})
    return res
