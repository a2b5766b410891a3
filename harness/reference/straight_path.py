"""The straight-path integrator: Equation 2 of the TSM paper integrated by Monte Carlo over the
lit surface, with the TSM's own model (Schlick Fresnel, eta_effective) and a diffusion profile
from harness/physics/profiles in the role of Rd (the default `dipole` is the paper's, with its sources
along the entry normal).

For every camera pixel centre on the object (primary rays), x_in is sampled around x_out by
probe rays (harness/reference/probe_sampling.py: unbiased on any closed mesh); E = Ft(eta, w_in)
|N.w_in| I where the light reaches x_in (shadow rays with embree); B(x_out) = the estimate of
the integral of E R dA, plus the profile's local part; L = Ft(eta, w_out) B / pi. Eight
independent batches give the variance, and two halves of four, so its noise is estimated like
the path tracer's.
"""
from __future__ import annotations

import platform
import time
from dataclasses import dataclass

import numpy as np
import trimesh

from harness.core import settings
from harness.physics import optics, profiles
from harness.reference import probe_sampling, straight_path_kernel
from harness.reference.accumulate import Reference
from harness.scene import meshes
from harness.scene.camera import camera_hits, interp_normals as _interp_normals  # noqa: F401  (re-exported)
from harness.scene.case import scene_geometry
from harness.scene import case as case_mod

RENDERER_VERSION = "dipole-ref-3"  # 2: the rough boundary's surface lobe, as the TSM; 3: probe sampling, profiles


class Kernel:
    """R(x_in, x_out) of one profile for pairs of points, per channel: the dipole with its sources
    along the entry normal (the TSM paper's Rd), every other profile radially in the distance
    |x_out - x_in| (log-log interpolation of its R(r) on a uniform log-r grid), plus its local
    part (a delta at r = 0, added as E(x_out) times it)."""

    def __init__(self, profile: str, medium, eta: float):
        self.profile = profile
        self.medium, self.eta = medium, eta
        self.m = profiles.Medium.of(medium, eta)
        p = profiles.get(profile)
        self.local = p.local(self.m)
        self.outside_validity = p.outside_validity(self.m)
        self.table = None
        self._density = None
        if profile != "dipole":
            r, logR = profiles.radial_table(profile, self.m)
            self.r, self.table = r, (logR.T, float(np.log(r[0])), float(np.log(r[1] / r[0])))   # logR.T: (3, grid)

    def density(self, diameter_mm: float) -> probe_sampling.RadialDensity:
        """The probes' radial density, fitted to this profile's R(r) (the dipole's radial form)."""
        if self._density is None or self._density[0] != diameter_mm:
            radial = profiles.radial_function(self.profile, self.m)
            self._density = (diameter_mm, probe_sampling.RadialDensity(self.m, radial, profiles.radii_mm(self.m),
                                                                       diameter_mm))
        return self._density[1]

    def dipole_coefficients(self):
        ss, sa = self.medium.sigma_s_prime_per_mm, self.medium.sigma_a_per_mm
        return (optics.z_r_mm(ss, sa), optics.z_v_mm(ss, sa, self.eta), optics.sigma_tr(ss, sa),
                optics.albedo_prime(ss, sa))

    def __call__(self, x_in, n_in, x_out) -> np.ndarray:
        if self.table is None:
            return optics.rd_oriented(x_in, n_in, x_out, self.medium.sigma_s_prime_per_mm,
                                      self.medium.sigma_a_per_mm, self.eta)
        logR, log_r0, dlog = self.table
        d = np.linalg.norm(x_out - x_in, axis=-1)
        x = np.clip((np.log(np.maximum(d, 1e-30)) - log_r0) / dlog, 0.0, len(self.r) - 1 - 1e-4)
        j = np.floor(x).astype(int)
        f = (x - j)[:, None]
        out = np.exp(logR.T[j] * (1 - f) + logR.T[j + 1] * f)
        return np.where((d > self.r[-1])[:, None], 0.0, out)


def uniform_samples(scene, geom, n: int, rng):
    """n area-uniform surface samples, kept where the parallel light reaches them: (points,
    shading normals, geometric normals, E (k, 3)), and the density 1/A of the full set."""
    pts, tri = trimesh.sample.sample_surface(geom.shading_mesh, n, seed=int(rng.integers(2**31)))
    E, nrm = probe_sampling.irradiance_at(scene, geom, pts, tri)
    keep = np.flatnonzero(E.max(-1) > 0)
    return (pts[keep], nrm[keep], geom.shading_mesh.face_normals[tri[keep]], E[keep]), 1.0 / float(geom.shading_mesh.area)


@dataclass(frozen=True)
class GatherPlan:
    """What one batch gathers: the profile's kernel, the area-uniform samples shared by every
    pixel, the probe rays per pixel, and which straight paths count (STRAIGHT_PATHS)."""

    kernel: Kernel
    n_uniform: int
    n_probe: int
    straight_path: str = "through_anything"


def gather(scene, geom, x_out, n_out, plan: GatherPlan, rng):
    """B(x_out) = integral of E(x_in) R(x_in, x_out) dA over the lit surface, (M, 3), by two
    strategies combined with multi-sample MIS (the power heuristic): n_uniform area-uniform
    samples shared by every pixel (the Dr.Jit pair kernel) and n_probe probe rays per pixel
    (harness/reference/probe_sampling.py); plus the profile's local part E(x_out) local."""
    kernel, n_uniform, n_probe, straight_path = plan.kernel, plan.n_uniform, plan.n_probe, plan.straight_path
    density = kernel.density(probe_sampling.object_diameter_mm(geom))
    frames = (n_out, *probe_sampling.tangent_frames(n_out))
    B = np.zeros((len(x_out), 3))
    density_u = 0.0
    if n_uniform:
        smp, inv_area = uniform_samples(scene, geom, n_uniform, rng)
        density_u = n_uniform * inv_area
        vis = (straight_path_visible(geom, smp[0], smp[1], x_out, n_out)
               if straight_path == "inside_only" else None)
        B += straight_path_kernel.pair_sum(x_out, frames, smp, vis, (density_u, n_probe, density), kernel)
    if n_probe:
        pix, loc, tri, pdf = probe_sampling.probe_hits(geom, x_out, n_out, n_probe, density, rng)
        E, n_in = probe_sampling.irradiance_at(scene, geom, loc, tri)
        lit = np.flatnonzero(E.max(-1) > 0)
        if len(lit):
            pix, loc, n_in, E, pdf = pix[lit], loc[lit], n_in[lit], E[lit], pdf[lit]
            pp = n_probe * pdf
            f = E * kernel(loc, n_in, x_out[pix]) * (pp / (density_u * density_u + pp * pp))[:, None]
            if straight_path == "inside_only":
                f *= probe_sampling.segments_inside(geom, loc, n_in, x_out[pix], n_out[pix])[:, None]
            for c in range(3):
                B[:, c] += np.bincount(pix, weights=f[:, c], minlength=len(x_out))
    if np.any(kernel.local):
        E_out, _ = probe_sampling.irradiance_at(scene, geom, x_out, _faces_at(geom, x_out, n_out))
        B += E_out * kernel.local[None, :]
    return B


def _faces_at(geom, x_out, n_out):
    """The triangle under each exit point (for its shading normal)."""
    _, _, tri = trimesh.proximity.closest_point(geom.shading_mesh, x_out)
    return tri


def straight_path_visible(geom, pts, nrm, x_out, n_out, chunk: int = 1 << 20) -> np.ndarray:
    """(K, M) bool: does the segment from entry sample k to exit point m stay inside the mesh?
    A segment that crosses the surface between its endpoints (after a small inward offset of
    both) leaves the object: the pair is dropped by the "inside_only" dipole."""
    K, M = len(pts), len(x_out)
    out = np.ones((K, M), bool)
    rows = max(1, chunk // max(M, 1))
    for i in range(0, K, rows):
        a = np.repeat(pts[i:i + rows], M, axis=0)
        na = np.repeat(nrm[i:i + rows], M, axis=0)
        b = np.tile(x_out, (len(pts[i:i + rows]), 1))
        nb = np.tile(n_out, (len(pts[i:i + rows]), 1))
        out[i:i + rows] = probe_sampling.segments_inside(geom, a, na, b, nb).reshape(-1, M)
    return out


def surface_term(scene, geom: "meshes.Geometry", x_out, n_out, dirs):
    """(M, 3) surface reflection of a rough dielectric at the exit points (None for other
    boundaries: a smooth interface reflects the parallel light only into its mirror direction,
    and index matching has none). The same lobe as the TSM's compose.glsl, so that the
    approximation split compares like with like; shadowed points (a ray towards the light meets
    the mesh) get none, as the TSM's depth test gives none."""
    if scene.boundary.kind != "rough_dielectric" or len(x_out) == 0:
        return None
    wl = -np.asarray(scene.light.direction, float)
    eps = 1e-4 * float(geom.mesh.scale)
    lit = ~geom.mesh.ray.intersects_any(x_out + n_out * eps + wl * eps, np.broadcast_to(wl, x_out.shape))
    f = optics.ggx_reflection(n_out, np.broadcast_to(wl, n_out.shape), -dirs, scene.boundary.roughness,
                              scene.eta_effective)
    return (f * lit)[:, None] * np.asarray(scene.light.irradiance, float)[None, :]


STRAIGHT_PATHS = ("through_anything", "inside_only")


BATCHES = 8   # independent batches of probes: the variance comes from their spread
MAX_ROUNDS = 4
WIDE = 30.0   # an object whose area exceeds WIDE x pi r90^2 of its profile is "wide": probes only


def choose_strategy(geom, kernel: "Kernel", samples, probes) -> tuple[int, int, str]:
    """(uniform samples per half, probes per pixel per half, why). Given explicitly, both are
    kept (0 switches a strategy off; both > 0 combines them by MIS). Left as None, the object's
    area against the profile's footprint pi r90^2 (r90: the radius holding 90% of R r dr, mean
    over channels) decides: area-uniform samples on a compact object, where they serve every
    pixel at once; probes on a wide one, where uniform samples rarely land near a pixel (a
    60 mm slab at albedo 0.96: 11% noise from 20,000 uniform samples, 1.2% from 16 probes).
    A profile whose R r peaks at r = 0 (pbd, cb15) adds half as many probes on a compact object
    (Marble sphere, cb15: 29% noise from uniform samples alone, 16% with 8 probes per pixel)."""
    area = float(geom.shading_mesh.area)
    d = kernel.density(probe_sampling.object_diameter_mm(geom))
    cum = np.cumsum(d.mass)
    r90 = float(d.edges[1:][np.searchsorted(cum, 0.9)])
    ratio = area / (np.pi * r90 * r90)
    near = profiles.get(kernel.profile).singular_near_field
    if samples is None and probes is None:
        if ratio > WIDE:
            return 0, settings.DIPOLE_PROBES, f"probes: area {ratio:.0f} x pi r90^2 (> {WIDE:g}, a wide object)"
        if near:
            return (settings.DIPOLE_SAMPLES, settings.DIPOLE_PROBES // 2,
                    f"mis: area {ratio:.0f} x pi r90^2 (<= {WIDE:g}, a compact object), probes for the profile's "
                    "singular near field")
        return settings.DIPOLE_SAMPLES, 0, f"area-uniform: area {ratio:.0f} x pi r90^2 (<= {WIDE:g}, a compact object)"
    if probes is None:
        probes = (settings.DIPOLE_PROBES // 2 if near else 0) if samples else settings.DIPOLE_PROBES
    if samples is None:
        samples = 0 if probes else settings.DIPOLE_SAMPLES
    s, p = int(samples), int(probes)
    why = "mis" if s and p else "area-uniform" if s else "probes"
    return s, p, f"{why} (as asked); area {ratio:.0f} x pi r90^2"


@dataclass(frozen=True)
class NoiseTarget:
    """Rounds of BATCHES more batches until the relative noise is at most `relative_noise`, or
    `max_rounds` rounds have run."""

    relative_noise: float
    max_rounds: int = MAX_ROUNDS


def render(scene, samples: int | None = None, seed: int = 0, progress: bool = True,
           straight_path: str = "through_anything", profile: str = "dipole",
           probes: int | None = None, target_noise: "float | NoiseTarget | None" = None) -> Reference:
    """The straight-path integral with `samples` area-uniform surface samples and `probes` probes
    per pixel in each of two independent halves (each half is four batches; the variance is
    that of the eight batches' mean). Both None: `choose_strategy` picks by the object's size.
With `target_noise` (a relative noise, or a NoiseTarget with its own round limit), rounds of
eight more batches follow until the relative noise (RMS over object pixels / mean) is at most
it, or MAX_ROUNDS rounds have run; the sidecar says how many batches ran.

    profile: the R of Equation 2 (harness/physics/profiles): `dipole` (default, the TSM paper's),
    `better_dipole`, `pbd`, `cb15` or `exact`.
    straight_path: "through_anything" is Equation 2 as the paper states it (every lit x_in
    reaches every x_out, the assumption the TSM makes); "inside_only" drops pairs whose straight
    segment leaves the object (what a depth-peeled TSM tries to approximate). Both are recorded
    in the sidecar."""
    if straight_path not in STRAIGHT_PATHS:
        raise ValueError(f"straight_path must be one of {STRAIGHT_PATHS}")
    t0 = time.perf_counter()
    geom = scene_geometry(scene)
    mask, x_out, n_out, dirs = camera_hits(scene, geom)
    rng = np.random.default_rng(seed)
    eta = scene.eta_effective
    kernel = Kernel(profile, scene.medium, eta)
    ft_out = optics.schlick_transmittance(eta, np.abs(np.einsum("ij,ij->i", n_out, dirs)))
    samples, probes, strategy = choose_strategy(geom, kernel, samples, probes)
    per_batch = max(1, -(-2 * samples // BATCHES)) if samples else 0
    probes_per_batch = max(1, -(-2 * probes // BATCHES)) if probes else 0
    if not (per_batch or probes_per_batch):
        raise ValueError("the straight-path integrator needs samples or probes > 0")
    stop = target_noise if isinstance(target_noise, NoiseTarget) or target_noise is None else NoiseTarget(target_noise)
    target_noise = stop.relative_noise if stop else None
    plan = GatherPlan(kernel, per_batch, probes_per_batch, straight_path)
    batches = _run_batches(scene, geom, (mask, x_out, n_out, ft_out), plan, rng, stop, progress)
    surface = surface_term(scene, geom, x_out, n_out, dirs)
    if surface is not None:
        for img in batches:
            img[mask] += surface.astype(np.float32)
    stack = np.stack(batches).astype(np.float64)
    half = len(batches) // 2
    halves = (stack[:half].mean(0).astype(np.float32), stack[half:].mean(0).astype(np.float32))
    mean = stack.mean(0).astype(np.float32)
    var = (stack.var(0, ddof=1) / len(batches)).astype(np.float32)      # variance of the mean
    noise = _relative_noise(mean, var, mask)
    meta = {"renderer": "dipole", "profile": profile, "scene": scene.name, "scene_hash": case_mod.content_hash(scene),
            "material": scene.medium.name, "samples_per_half": per_batch * half,
            "probes_per_pixel_per_half": probes_per_batch * half,
            "spp": (per_batch + probes_per_batch) * len(batches), "batches": len(batches),
            "target_noise": target_noise,
            "strategy": strategy,
            "sampling": ("area-uniform surface samples and probe rays per pixel, multi-sample MIS "
                         "(harness/reference/straight_path_kernel.py, probe_sampling.py)"),
            "straight_path": straight_path, "profile_outside_validity": kernel.outside_validity,
            "surface": ("GGX reflection lobe of the rough boundary (optics.ggx_reflection), where the light "
                        "reaches x_out: the TSM's own surface term" if surface is not None else "none"),
            "seed": seed, "seconds": time.perf_counter() - t0, "relative_noise": noise,
            "eta_effective": eta, "machine": platform.node(),
            "silhouette": "pixel centres only (no antialiasing), like the rasteriser",
            "versions": {"harness": RENDERER_VERSION}}
    return Reference(mean, var, halves, meta)


def with_single_scattering(scene, ref: Reference) -> Reference:
    """The straight-path integral with the single-scattering term under the TSM's model added
    (harness/reference/single_scattering.py; deterministic, so the variance is unchanged)."""
    from harness.reference import single_scattering

    s = single_scattering.render(scene)
    meta = dict(ref.sidecar, single_scattering="Jensen 2001 along the refracted view ray, the light's path from the first "
                "lit surface (single_scattering.render)")
    return Reference(ref.mean + s, ref.variance, tuple(h + s for h in ref.halves), meta)


def _relative_noise(mean, var_of_mean, mask) -> float:
    """RMS standard error over the object's pixels / their mean (inf where there is no signal)."""
    m = mean[mask]
    return float(np.sqrt(var_of_mean[mask].mean()) / m.mean()) if mask.any() and m.mean() > 0 else float("inf")


def _run_batches(scene, geom, exits, plan: GatherPlan, rng, stop: NoiseTarget | None, progress) -> list:
    """Rounds of BATCHES independent batch images until `stop` (None: one round). exits: (the
    object's pixel mask, the exit points, their normals, the exit transmittance). A bar where
    someone watches one; where output is a log (make, CI) a transient bar left a blank line per
    reference."""
    import sys

    from rich.progress import Progress

    batches = []
    with Progress(transient=True, disable=not (progress and sys.stderr.isatty())) as bar:
        mask, x_out, n_out, ft_out = exits
        task = bar.add_task(f"{plan.kernel.profile} integral {scene.name}/{scene.medium.name}", total=BATCHES)
        while True:
            for _ in range(BATCHES):
                B = gather(scene, geom, x_out, n_out, plan, rng)
                img = np.zeros((*mask.shape, 3), np.float32)
                img[mask] = (ft_out[:, None] * B / np.pi).astype(np.float32)
                batches.append(img)
                bar.advance(task)
            if stop is None or len(batches) >= stop.max_rounds * BATCHES:
                break
            stack = np.stack(batches).astype(np.float64)
            if _relative_noise(stack.mean(0), stack.var(0, ddof=1) / len(stack), mask) <= stop.relative_noise:
                break
            bar.update(task, total=len(batches) + BATCHES)
    return batches


def local_part(scene, profile: str = "exact") -> np.ndarray:
    """(H, W, 3): the image of the profile's local part alone (its delta at r = 0, for `exact`
    the first collision's share: single scattering under the half-space model), as the
    integrator adds it: L = Ft(eta, w_out) E(x_out) local / pi at each pixel centre on the
    object. Deterministic. Zero for a profile without a local part."""
    geom = scene_geometry(scene)
    mask, x_out, n_out, dirs = camera_hits(scene, geom)
    img = np.zeros((*mask.shape, 3), np.float32)
    kernel = Kernel(profile, scene.medium, scene.eta_effective)
    if not np.any(kernel.local) or not len(x_out):
        return img
    ft_out = optics.schlick_transmittance(scene.eta_effective, np.abs(np.einsum("ij,ij->i", n_out, dirs)))
    E_out, _ = probe_sampling.irradiance_at(scene, geom, x_out, _faces_at(geom, x_out, n_out))
    img[mask] = (ft_out[:, None] * E_out * kernel.local[None, :] / np.pi).astype(np.float32)
    return img
