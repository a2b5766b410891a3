"""Forced collisions for the beam lookups (the diagnostics' `forced_nee`): the beams of a ray-cast
inside flight are looked up at a point drawn on it before the surface, instead of at its collision.

Also the light walk's segment connection at camera vertices after a surface event, with and
without its line partner (`segment_partner`): the same means, and the partner's density and
weights against their closed forms.

Against truth: on a thin index-matched slab (most flights leave it without a collision) the camera
walk's single scattering equals Hanrahan-Krueger's closed form per channel of a chromatic medium
(the channel mixture's truncated densities differ per channel), with a variance well below the
collision estimator's. Against the collision estimator: the same means per channel and image
quadrant on poses and lights the default scenes do not use, a concave mesh (ray casts per term)
and a convex one.
"""
import math

import numpy as np
import pytest

from harness.physics import oracle
from harness.reference import mitsuba, refracted_nee
from harness.scene import spec

pytestmark = pytest.mark.timeout(900)

SIGMA_T = (0.24, 1.04, 1.48)   # Ketchup's, 1/mm: three truncations per flight


def _thin_slab(thickness_mm: float, light_deg: float):
    st = np.array(SIGMA_T)
    th = math.radians(light_deg)
    return spec.parse({
        "object": {"primitive": "box", "size_mm": [60.0, thickness_mm, 60.0]},
        "material": {"sigma_s_prime_per_mm": list(0.5 * st), "sigma_a_per_mm": list(0.5 * st), "eta": 1.0},
        "boundary": {"kind": "smooth_dielectric"},
        "light": {"direction": [math.sin(th), -math.cos(th), 0.0]},
        "camera": {"origin_mm": [0.0, thickness_mm / 2 + 40.0, 0.0], "target_mm": [0.0, thickness_mm / 2, 0.0],
                   "up": [1.0, 0.0, 0.0], "fov_deg": 0.5, "resolution": [8, 8]}})


def _scene(sc, **changes):
    from harness.pipeline.bench.measure import _with_config

    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    return _with_config(mitsuba.scene_dict(sc, st), **changes)


def _pass_means(scene, spp: int, passes: int, seed0: int):
    return np.array([refracted_nee.render_image(scene, spp, seed0 + k).astype(np.float64)[..., :3].mean((0, 1))
                     for k in range(passes)])


def test_forced_collisions_match_single_scattering_on_a_thin_slab():
    """Optical thickness 0.3 / 1.3 / 1.8 (R, G, B) under light at 35 degrees, eta 1: every channel
    within 4 standard errors of Hanrahan-Krueger, and the forced estimator's variance below the
    collision estimator's (which gathers nothing on the 75% / 27% / 17% of first flights that
    leave): measured 42x, 3.5x and 2.1x lower (R, G, B) over 24 passes; asserted 10x in red, 1.5x
    summed over the channels."""
    H = 1.25
    sc = _thin_slab(H, 35.0)
    want = np.array([float(oracle.single_scattering(0.5, 1.0, 35.0, 0.0, optical_thickness=H * s)) for s in SIGMA_T])
    out = {}
    for on in (True, False):
        m = _pass_means(_scene(sc, single_scattering_only=True, forced_nee=on), 256, 24, 40)
        mean, se = m.mean(0), m.std(0, ddof=1) / math.sqrt(len(m))
        assert np.all(np.abs(mean - want) < 4 * se + 1e-4 * want), (on, mean / want, se / want)
        out[on] = m.var(0, ddof=1)
    assert out[False][0] > 10.0 * out[True][0] and out[False].sum() > 1.5 * out[True].sum(), out


@pytest.mark.parametrize("primitive,material,light,changes", [
    ("u_block", "Ketchup", [0.2, -0.9, -0.35], {"forced_nee": True}),
    ("sphere", "Skin1", [-0.6, -0.5, 0.62], {"forced_nee": True}),
    ("sphere", "Ketchup", [0.5, -0.7, 0.5], {"segment_partner": True})], ids=["forced-u_block", "forced-sphere", "partner"])
def test_the_new_estimators_change_the_variance_not_the_mean(primitive, material, light, changes):
    """Forced lookups against collision lookups, and the segment connection with its line partner
    against without (the tessellated sphere's internally reflected light is the light walk's, so
    its camera vertices after a surface event connect to segments): independent passes of the
    camera part (light walk and its MIS pair included; no light tracing, so the entry refraction's
    first vertices get the partner too), |z| < 4 per channel and image quadrant. The partner's
    comparison (the segment connections alone) has little power: the unpartnered estimator's
    variance diverges, which is the partner's reason. Its exactness rests on the density and weight
    tests below: the two techniques' balance weights sum to 1 by construction."""
    from harness.pipeline.bench.guiding import quadrant_z

    sc = spec.parse({"object": {"primitive": primitive, "size_mm": 9.0, "rotation_deg": [15.0, 40.0, 0.0]},
                     "material": {"preset": material}, "boundary": {"kind": "smooth_dielectric"},
                     "light": {"direction": light},
                     "camera": {"origin_mm": [4.0, 8.0, 36.0], "target_mm": [0.0, 0.0, 0.0], "fov_deg": 22.0,
                                "resolution": [16, 16]}})
    # no light tracing: then every flight from a surface event, the entry refraction's too, has the partner
    # the partner's case compares the segment connections alone (a small part of the image)
    keep = {"tally": ("segment_medium", "segment_first", "segment_other")} if "segment_partner" in changes else {}
    a = _scene(sc, light_trace=False, **keep, **{k: False for k in changes})
    b = _scene(sc, light_trace=False, **keep, **changes)

    def camera(s, seed):
        return refracted_nee.render_parts(s, 64, seed)["camera"]

    ia = [camera(a, 300 + i) for i in range(16)]
    ib = [camera(b, 900 + i) for i in range(16)]
    z = np.abs(np.array(quadrant_z(ia, ib)))
    assert z.max() < 4, z
    assert not np.array_equal(ia[0], camera(b, 300))   # the estimator did change


# The segment connection's line partner (the diagnostics' `segment_partner`, mis.py's third pair)

@pytest.fixture(scope="module")
def mis_module():
    mitsuba.set_mitsuba_variant("llvm_ad_rgb", refracted_nee.NAME)
    from harness.reference.refracted_nee import mis

    return mis


def _flight_and_segment(rng, n, h0_scale):
    """n random flights (origin, unit direction, length) and segments' lines (point, unit
    direction) whose closest approach is about h0_scale, some nearly parallel."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    e = rng.normal(size=(n, 3))
    e[: n // 4] = d[: n // 4] + 1e-3 * rng.normal(size=(n // 4, 3))   # nearly parallel lines
    e /= np.linalg.norm(e, axis=1)[:, None]
    T = rng.uniform(0.5, 8.0, n)
    t_c = rng.uniform(0.0, 1.0, n) * T
    off = np.cross(d, e)
    off /= np.maximum(np.linalg.norm(off, axis=1), 1e-12)[:, None]
    s_o = t_c[:, None] * d + h0_scale * off - rng.uniform(0.0, 3.0, n)[:, None] * e
    return np.zeros((n, 3)), d, T, s_o, e


def _v3(mi, a):
    return mi.Vector3f(*[mi.Float(a[:, i].astype(np.float32)) for i in range(3)])


def test_the_line_density_integrates_to_one_and_is_what_it_samples(mis_module):
    """On random flights against segment lines (a quarter nearly parallel): the density integrates
    to 1 over [0, T) (midpoint rule, 4,000 steps), and sampled distances fall in 8 bins as the
    density's integral over each says (within 5 standard errors)."""
    import mitsuba as mi

    rng = np.random.default_rng(3)
    o, d, T, s_o, e = _flight_and_segment(rng, 64, 0.05)
    view = mis_module.line_view(_v3(mi, o), _v3(mi, d), _v3(mi, s_o), _v3(mi, e), mi.Float(T.astype(np.float32)), 1e-5)
    for k in range(8):   # eight flights, each tested on its own
        i = k * 8
        one = tuple(type(a)(np.asarray(a)[i:i + 1]) if not isinstance(a, bool) else a for a in view)
        grid = (np.arange(4000) + 0.5) / 4000 * T[i]
        pdf = np.asarray(mis_module.line_pdf(mi.Float(grid.astype(np.float32)), one, mi.Float(float(T[i]))))
        assert abs(pdf.sum() * T[i] / 4000 - 1.0) < 2e-3, (i, pdf.sum() * T[i] / 4000)
        u = rng.random(40000).astype(np.float32)
        t = np.asarray(mis_module.line_sample(mi.Float(u), one, mi.Float(float(T[i]))))
        assert t.min() >= 0.0 and t.max() <= T[i] * (1 + 1e-6)
        edges = np.linspace(0.0, T[i], 9)
        counts = np.histogram(t, edges)[0]
        want = np.array([pdf[(grid >= a) & (grid < b)].sum() * T[i] / 4000 for a, b in zip(edges[:-1], edges[1:])])
        se = np.sqrt(want * (1 - want) * len(t))
        assert np.all(np.abs(counts - want * len(t)) < 5 * se + 2e-3 * len(t)), (i, counts / len(t), want)


def test_the_partner_tames_the_point_to_line_singularity(mis_module):
    """Where the flight passes a segment's line at distance h0 (at an angle theta), the collision's
    connection is E ~ 1 / h; weighted against the line partner it is at most ~ Z / sin(theta)
    (Z the density's normaliser, which grows like 2 ln(1 / h0)): as h0 goes from 0.1 to 1e-5 it
    grows by less than 10x (measured 6x) while 1 / h grows 10,000x, on skew and on nearly parallel
    lines (times sin theta there). A log singularity has finite variance; 1 / h has not."""
    import mitsuba as mi

    worst = []
    for h0 in (1e-1, 1e-3, 1e-5):
        rng = np.random.default_rng(5)
        o, d, T, s_o, e = _flight_and_segment(rng, 256, h0)
        view = mis_module.line_view(_v3(mi, o), _v3(mi, d), _v3(mi, s_o), _v3(mi, e), mi.Float(T.astype(np.float32)), 1e-7)
        t0 = np.clip(np.asarray(view[0]), 0.0, T)          # the closest approach, on the flight
        t = mi.Float(t0.astype(np.float32))
        p_line = np.asarray(mis_module.line_pdf(t, view, mi.Float(T.astype(np.float32))))
        d_ff = 1.0 * np.exp(-1.0 * t0)                      # a collision density, sigma_t = 1
        w = d_ff / (d_ff + p_line)
        sin = np.linalg.norm(np.cross(d, e), axis=1)
        worst.append(np.max(w / h0 * sin))                  # the weighted 1 / h term, times sin(theta)
    assert worst[-1] < 10.0 * worst[0], worst
