"""The exact half-space response to a normally incident pencil beam, by Monte Carlo (Dr.Jit).

A semi-infinite, isotropically scattering medium (the reduced medium of similarity theory, as
every renderer here uses) behind a smooth dielectric boundary of relative index eta. Photons
enter at the origin along the inward normal (per *entering* photon: the entry transmittance is
the caller's), fly exponential free paths, scatter isotropically, and meet the boundary from
inside, where they reflect with the exact Fresnel reflectance (total internal reflection
included) or leave. Lengths are in mean free paths (sigma_t' = 1); a physical table is this one
with r scaled by 1/sigma_t' and densities by sigma_t'^2.

Two radial tables come out, in annular bins of the exit radius r:
  * `exitance`: the fraction of entering photons that leave through each annulus, per unit
    area (its integral is the total diffuse reflectance inside the boundary, "A");
  * `radiance_up`: the radiance inside the boundary travelling along the outward normal at
    radius r, per unit area per entering photon, by a collision estimator (each scattering at
    depth z adds weight x albedo x exp(-z) / 4 pi to the column above it). The first collision
    lies on the beam's axis, so its share is a delta at r = 0 whose weight is known in closed
    form: albedo / (8 pi). `radiance_up` holds the other collisions only.
Each bin's standard error comes from independent batches. Tables are cached on disk by
(albedo, eta, photons, seed, VERSION); those of the default materials are committed under
scenes/references/profiles.
"""
from __future__ import annotations

import math

import numpy as np

from harness.core import cache, settings

VERSION = 2          # 2: the long-walk roulette (albedo 1 terminates)
N_BINS = 72
# without absorption (albedo 1: Spectralon) a walk ends only by leaving, and the return time to a
# plane has no finite mean, so the longest of a batch never ends: past LONG_WALK collisions each
# further one is a roulette (survive with LONG_WALK_SURVIVAL, weight divided by it). It is exact
# in expectation but heavy-tailed, so it is used only where absorption cannot end the walks.
LONG_WALK = 20000
LONG_WALK_SURVIVAL = 0.9995
LONG_WALK_ALBEDO = 0.99999
R_MIN_MFP = 1e-3
BATCHES = 8


def r_max_mfp(albedo: float) -> float:
    """Outer edge of the table: 30 diffusion lengths (1/sigma_tr in mfp), at least 40 mfp."""
    s_tr = math.sqrt(3.0 * max(1.0 - albedo, 0.0))
    return float(min(max(40.0, 30.0 / max(s_tr, 1e-12)), 2e4))


def edges_mfp(albedo: float) -> np.ndarray:
    """Bin edges: [0, R_MIN] then log-spaced up to r_max."""
    return np.concatenate([[0.0], np.geomspace(R_MIN_MFP, r_max_mfp(albedo), N_BINS)])


def _fresnel_inside(ci, eta: float):
    """The exact unpolarised Fresnel reflectance for light inside (index eta) meeting air at
    cosine ci (1 beyond the critical angle; 0 at eta = 1)."""
    import drjit as dr
    from drjit.llvm import Float

    if eta == 1.0:
        return Float(0.0)
    st2 = (1.0 - ci * ci) * eta * eta
    ct = dr.safe_sqrt(1.0 - st2)
    rs = (eta * ci - ct) / (eta * ci + ct)
    rp = (ci - eta * ct) / (ci + eta * ct)
    return dr.select(st2 >= 1.0, 1.0, 0.5 * (rs * rs + rp * rp))


def _isotropic(rng, coll, d):
    """A new isotropic direction where the photon collided, `d` elsewhere (two draws)."""
    import drjit as dr
    from drjit.llvm import Array3f

    u1, u2 = rng.next_float32(), rng.next_float32()
    cz = 1.0 - 2.0 * u1
    sz = dr.safe_sqrt(1.0 - cz * cz)
    phi = 2.0 * math.pi * u2
    return dr.select(coll, Array3f(sz * dr.cos(phi), sz * dr.sin(phi), cz), d)


def _roulettes(rng, coll, w, n, alive, albedo: float):
    """The two roulettes after a collision (two draws), both exact in expectation: below a tenth
    of the entering weight, survive with 1/2; past LONG_WALK collisions where albedo cannot end
    the walk (LONG_WALK_ALBEDO), survive with LONG_WALK_SURVIVAL. Returns (w, n, alive)."""
    import drjit as dr

    low = coll & (w < 0.1)
    survive = rng.next_float32() < 0.5
    w = dr.select(low & survive, w * 2.0, w)
    alive = alive & ~(low & ~survive) & (w > 0.0)
    n = dr.select(coll, n + 1, n)
    long = coll & (n > LONG_WALK) & (albedo >= LONG_WALK_ALBEDO)
    u4 = rng.next_float32()
    w = dr.select(long, w / LONG_WALK_SURVIVAL, w)
    return w, n, alive & ~(long & (u4 >= LONG_WALK_SURVIVAL))


def _bin_index(edges: np.ndarray):
    """r -> its annulus (0 below edges[1], log-spaced after; len(edges) - 1 past the last edge,
    which the accumulators drop)."""
    import drjit as dr
    from drjit.llvm import UInt32

    n_bins = len(edges) - 1
    log_lo, log_hi = math.log(edges[1]), math.log(edges[-1])
    step = (log_hi - log_lo) / (n_bins - 1)

    def bin_of(r):
        b = dr.floor((dr.log(dr.maximum(r, 1e-30)) - log_lo) / step) + 1.0
        b = dr.select(r < edges[1], 0.0, b)
        return UInt32(dr.clip(b, 0.0, float(n_bins)))
    return bin_of


# kernel loop: one Dr.Jit symbolic loop over the photons' collisions, its body a step over the
# named helpers above (the draws in a fixed order: flight, Fresnel, direction, two roulettes)
def _walk(albedo: float, eta: float, photons: int, seed: int, edges: np.ndarray):
    """One batch: (exitance counts, radiance_up sums) per bin, weights per entering photon."""
    import drjit as dr
    from drjit.llvm import PCG32, Array3f, Bool, Float, UInt32

    n_bins = len(edges) - 1
    bin_of = _bin_index(edges)
    exit_acc = dr.zeros(Float, n_bins + 1)
    rad_acc = dr.zeros(Float, n_bins + 1)
    rng = PCG32(size=photons, initstate=dr.arange(UInt32, photons) + UInt32(seed * photons),
                initseq=UInt32(seed + 1))
    # z > 0 is inside; position, direction, weight, first collision still ahead, alive, count
    state = (Array3f(0.0, 0.0, 0.0), Array3f(0.0, 0.0, 1.0), Float(1.0), Bool(True), Bool(True), rng, UInt32(0))

    def body(p, d, w, first, alive, rng, n):
        t = -dr.log(1.0 - rng.next_float32())
        leaves = p.z + t * d.z < 0.0
        s = dr.select(leaves, -p.z / dr.select(d.z < 0.0, d.z, -1.0), t)   # to the boundary
        p = p + s * d
        F = _fresnel_inside(dr.abs(d.z), eta)
        reflect = leaves & (rng.next_float32() < F)
        escape = leaves & ~reflect
        r = dr.sqrt(p.x * p.x + p.y * p.y)
        dr.scatter_add(exit_acc, w, bin_of(r), escape)
        p = Array3f(p.x, p.y, dr.select(leaves, 0.0, p.z))
        d = Array3f(d.x, d.y, dr.select(reflect, -d.z, d.z))
        coll = ~leaves   # a collision inside: the column above it gets the upward radiance it scatters
        dr.scatter_add(rad_acc, w * albedo * dr.exp(-p.z) / (4.0 * math.pi), bin_of(r), coll & ~first)
        first = first & ~coll
        w = dr.select(coll, w * albedo, w)
        d = _isotropic(rng, coll, d)
        w, n, alive = _roulettes(rng, coll, w, n, alive & ~escape, albedo)
        return p, d, w, first, alive, rng, n

    dr.while_loop(state, lambda p, d, w, first, alive, rng, n: alive, body)
    return np.asarray(exit_acc, np.float64)[:n_bins], np.asarray(rad_acc, np.float64)[:n_bins]


def table(albedo: float, eta: float, photons: int = 1 << 18, seed: int = 0, use_cache: bool = True) -> dict:
    """The radial tables for one reduced albedo and eta, in mfp units (module docstring):
    `edges`, `exitance` and `radiance_up` per unit area with their standard errors
    (`*_stderr`, from BATCHES independent batches), `exitance_total` (A) with its standard
    error, and `delta_radiance_up` = albedo / (8 pi), the first collision's share at r = 0."""
    if not (0.0 <= albedo <= 1.0) or not math.isfinite(albedo):
        raise ValueError(f"reduced albedo {albedo} outside [0, 1]")
    if not (1.0 <= eta <= 10.0):
        raise ValueError(f"eta {eta} outside [1, 10]")
    key = cache.key_for({"what": "halfspace-mc", "version": VERSION, "albedo": round(float(albedo), 12),
                         "eta": round(float(eta), 12), "photons": int(photons), "seed": int(seed),
                         "bins": N_BINS})
    root = settings.cache_root() / "profiles"
    if use_cache:
        # the user's cache, then the tables committed beside the references (default materials)
        for where in (root, cache.COMMITTED_ROOT / "profiles"):
            hit = cache.load(key, where)
            if hit is not None:
                arrays, meta = hit
                return {**{k: v for k, v in arrays.items()}, **meta["scalars"]}
    edges = edges_mfp(albedo)
    per = max(1, photons // BATCHES)
    ex, rad = [], []
    for b in range(BATCHES):
        e, r = _walk(float(albedo), float(eta), per, seed * BATCHES + b, edges)
        ex.append(e / per)
        rad.append(r / per)
    ex, rad = np.array(ex), np.array(rad)
    area = np.pi * (edges[1:] ** 2 - edges[:-1] ** 2)
    se = lambda a: a.std(axis=0, ddof=1) / math.sqrt(len(a))  # noqa: E731
    totals = ex.sum(axis=1)
    out = {"edges": edges, "exitance": ex.mean(0) / area, "exitance_stderr": se(ex) / area,
           "radiance_up": rad.mean(0) / area, "radiance_up_stderr": se(rad) / area}
    scalars = {"albedo": float(albedo), "eta": float(eta), "photons": per * BATCHES,
               "exitance_total": float(totals.mean()),
               "exitance_total_stderr": float(totals.std(ddof=1) / math.sqrt(len(totals))),
               "radiance_up_total": float(rad.sum(axis=1).mean()),
               "radiance_up_total_stderr": float(rad.sum(axis=1).std(ddof=1) / math.sqrt(len(rad))),
               "delta_radiance_up": float(albedo) / (8.0 * math.pi)}
    if use_cache:
        cache.store(key, {k: np.asarray(v) for k, v in out.items()}, {"scalars": scalars, "version": VERSION}, root)
    return {**out, **scalars}
