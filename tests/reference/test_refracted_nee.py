"""The smooth-dielectric reference (refracted next-event estimation) against truth.

Closed forms first: the adding-doubling oracle against Chandrasekhar's and published
values; internal Fresnel against the external one by reciprocity; the beam grid never misses a
face. Then the path tracer: a wide slab at eta 1.3 and 1.5 against adding-doubling (normal and,
by reciprocity, oblique light), eta = 1 against the index-matched (null boundary) reference, and
the grid search against the brute-force loop (same seeds, same image).
"""
import math

import numpy as np
import pytest

from harness.physics import optics, oracle
from harness.reference import beams, mitsuba
from harness.reference import refracted_nee as rn
from harness.scene import slabs, spec
from tests.conftest import ROOT, tiny_sphere

# ------------------------------------------------------------------ the oracle itself


def test_oracle_reproduces_chandrasekhar_at_eta_1():
    # total diffuse reflectance of an isotropic half-space, normal incidence (Chandrasekhar's H)
    assert oracle.reflectance_total(0.99, 1.0)["diffuse"] == pytest.approx(0.752721, abs=2e-4)
    assert oracle.reflectance_total(0.9, 1.0)["diffuse"] == pytest.approx(0.414947, abs=2e-4)


def test_oracle_matches_published_values_at_eta_1_3():
    # published UR1 and pi x BRDF at exit 0/30/60/75 degrees (an independent photon MC agrees)
    assert oracle.reflectance_total(0.99, 1.3)["total"] == pytest.approx(0.662431, abs=1e-5)
    assert oracle.reflectance_total(0.9, 1.3)["total"] == pytest.approx(0.302820, abs=1e-5)
    mu = np.cos(np.radians([0.0, 30.0, 60.0, 75.0]))
    np.testing.assert_allclose(oracle.pi_brdf(0.99, 1.3, mu), [0.6643, 0.6692, 0.6571, 0.5586], atol=3e-4)
    np.testing.assert_allclose(oracle.pi_brdf(0.9, 1.3, mu), [0.2852, 0.2914, 0.2962, 0.2558], atol=3e-4)


# ------------------------------------------------------------------ beam geometry


@pytest.mark.parametrize("eta", [1.0, 1.3, 1.5, 2.4])
def test_internal_fresnel_is_the_external_one_by_reciprocity(eta):
    ci = np.linspace(0.01, 1.0, 50)
    ct = np.sqrt(1.0 - (1.0 - ci ** 2) / eta ** 2)  # the refracted angle inside
    np.testing.assert_allclose(beams.fresnel_internal(eta, ct), optics.fresnel_dielectric(eta, ci), atol=1e-12)
    if eta > 1:
        crit = math.sqrt(1.0 - 1.0 / eta ** 2)
        assert beams.fresnel_internal(eta, crit * 0.999) == 1.0  # beyond the critical angle: total


def test_refracted_beam_obeys_snell_and_carries_the_entering_power():
    d = np.array([0.6, -0.8, 0.0])
    n = np.array([[0.0, 1.0, 0.0]])
    w, ci, ct = beams.refract_in(d, n, 1.3)
    assert np.linalg.norm(w) == pytest.approx(1.0)
    assert math.sqrt(1 - ct[0] ** 2) * 1.3 == pytest.approx(math.sqrt(1 - ci[0] ** 2))
    assert w[0, 1] < 0 and w[0, 0] > 0


def _sphere_tables(subdivisions=2, d=(0.7071, -0.7071, 0.0), eta=1.3, prune=True):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=5.0)
    return m, beams.build(m.vertices, m.faces, d, (1.0, 1.0, 1.0), eta, (0.3, 0.3, 0.3), prune=prune)


def test_grid_lists_every_face_whose_prism_contains_a_point():
    """Conservativeness: brute-force prism tests at random interior points find no entry the
    unpruned grid's cell leaves out; pruning only removes chain entries (whose legs miss a plane
    from the whole cell: `test_beam_pruning.py` checks that they add nothing), never a direct beam."""
    m, t = _sphere_tables(prune=False)
    _, tp = _sphere_tables(prune=True)
    assert t.grid_dims.prod() > 1
    for c in range(int(t.grid_dims.prod())):
        full = set(t.cell_faces[t.cell_start[c]:t.cell_start[c + 1]].tolist())
        kept = set(tp.cell_faces[tp.cell_start[c]:tp.cell_start[c + 1]].tolist())
        assert kept <= full and {e for e in full - kept if e < t.n_direct} == set()
    rng = np.random.default_rng(3)
    pts = rng.uniform(-5, 5, (4000, 3))
    pts = pts[np.linalg.norm(pts, axis=1) < 4.99]
    S, A, B = t.prism[:, 0], t.prism[:, 1], t.prism[:, 2]
    s = pts @ S[:, :3].T - S[:, 3]
    a = pts @ A[:, :3].T - A[:, 3]
    b = pts @ B[:, :3].T - B[:, 3]
    inside = (s > 0) & (a >= 0) & (b >= 0) & (a + b <= 1)
    assert inside.any(axis=1).mean() > 0.3  # the test is not vacuous: many points are lit
    ijk = np.clip(np.floor((pts - t.grid_origin) / t.grid_cell).astype(int), 0, t.grid_dims - 1)
    cid = (ijk[:, 0] * t.grid_dims[1] + ijk[:, 1]) * t.grid_dims[2] + ijk[:, 2]
    for k in range(len(pts)):
        listed = set(t.cell_faces[t.cell_start[cid[k]]:t.cell_start[cid[k] + 1]].tolist())
        assert set(np.nonzero(inside[k])[0].tolist()) <= listed


def test_box_chains_include_the_totally_reflected_beam():
    import trimesh

    m = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    d = np.array([math.sin(math.radians(45)), -math.cos(math.radians(45)), 0.0])
    t = beams.build(m.vertices, m.faces, d, (1, 1, 1), 1.3, (1.0, 1.0, 1.0))
    assert t.planar and t.convex and t.n_planes == 6
    first_entry = {}
    for k, (planes, events) in enumerate(t.entry_chains):
        first_entry.setdefault((planes, events), k)
    plane_n = {int(t.face_plane[f]): n for f, n in enumerate(np.cross(m.triangles[:, 1] - m.triangles[:, 0],
                                                                      m.triangles[:, 2] - m.triangles[:, 0]))}
    unit = {p: n / np.linalg.norm(n) for p, n in plane_n.items()}
    top = [p for p, n in unit.items() if np.allclose(n, [0, 1, 0])][0]
    side = [p for p, n in unit.items() if np.allclose(n, [1, 0, 0])][0]
    # top (+y) refracts to about 33 degrees; the +x side meets it at about 57 > 50.3 degrees: TIR
    k = first_entry[((top, side), "TR")]
    direct = [i for i in range(t.n_direct) if t.entry_chains[i][0] == (top,)][0]
    assert np.allclose(t.irradiance[k] / t.irradiance[direct], 1.0)


# ------------------------------------------------------------------ the path tracer


def slab_scene(albedo, eta, theta_deg):
    return slabs.oracle_slab(albedo, eta, theta_deg)


def check_against_oracle(albedo, eta, theta, spp):
    sc, tau = slab_scene(albedo, eta, theta)
    r = mitsuba.render(sc, mitsuba.Budget(spp=spp, spp_per_pass=spp // 4), cache="off", progress=False)
    assert r.sidecar["settings"]["integrator"] == "refracted_nee"
    v = r.mean[..., 0]
    mean = float(v.mean())
    sigma = float(np.sqrt(r.variance[..., 0].mean() / v.size))
    want = oracle.radiance_normal_view(albedo, eta, theta, tau)
    assert abs(mean - want) < 3 * sigma + 1e-4 * want, (mean, want, sigma)
    assert abs(mean / want - 1) < 0.005, (mean, want, sigma)
    return mean, want, sigma


@pytest.mark.parametrize("albedo,eta,theta", [(0.9, 1.3, 0.0), (0.99, 1.5, 50.0), (0.9, 1.5, 70.0)])
def test_slab_matches_adding_doubling(albedo, eta, theta):
    # 4096 spp: the relative sigma is ~0.1%, so the 0.5% bound is a 4-sigma one (at 512 spp it was 1.6 sigma)
    check_against_oracle(albedo, eta, theta, spp=4096)


@pytest.mark.slow
@pytest.mark.parametrize("albedo", [0.9, 0.99, 0.999])
@pytest.mark.parametrize("eta", [1.3, 1.5, 3.0])   # 3.0: measured 1.0045 at albedo 0.9 (the extremes' eta)
@pytest.mark.parametrize("theta", [0.0, 40.0, 75.0])
def test_slab_matches_adding_doubling_dense(albedo, eta, theta):
    check_against_oracle(albedo, eta, theta, spp=1024 if albedo < 0.999 else 512)


def _tiny_sphere(boundary, res=20, material=None):
    mat = material or {"sigma_s_prime_per_mm": [1.0, 1.0, 1.0], "sigma_a_per_mm": [0.05, 0.1, 0.4], "eta": 1.0}
    return tiny_sphere(mat, res, boundary)


def _tiny_u_block(boundary, res=20, material=None):
    return spec.parse({"object": {"primitive": "u_block", "size_mm": [12.0, 8.0, 6.0]},
                       "material": material or {"sigma_s_prime_per_mm": [0.3, 1.0, 1.0],
                                                "sigma_a_per_mm": [0.05, 0.1, 0.4], "eta": 1.0},
                       "boundary": {"kind": boundary}, "light": {"direction": [0.5, -0.866, 0.0]},
                       "camera": {"origin_mm": [0, 14, 40], "fov_deg": 24.0, "resolution": [res, res]}})


@pytest.mark.parametrize("make", [_tiny_sphere, _tiny_u_block], ids=["sphere", "u_block"])
def test_eta_1_equals_the_index_matched_reference(make):
    """At eta = 1 the smooth boundary is no boundary: the new integrator must agree with the
    stock volpath(mis) null-boundary reference within the noise of both (chromatic medium). On
    the concave u_block light leaves one prong and re-enters the other (measured 8% of the red
    image before re-entry beams existed): the re-entry beams must carry it."""
    a = mitsuba.render(make("smooth_dielectric"), mitsuba.Budget(spp=256, spp_per_pass=32),
                       cache="off", progress=False)
    b = mitsuba.render(make("index_matched"), mitsuba.Budget(spp=512, spp_per_pass=64),
                       cache="off", progress=False)
    assert a.sidecar["settings"]["integrator"] == "refracted_nee"
    assert b.sidecar["settings"]["integrator"] == "volpathmis"
    m = (a.mean.max(-1) > 0) & (b.mean.max(-1) > 0)
    assert m.sum() > 100
    da = a.mean[m].mean(0)
    db = b.mean[m].mean(0)
    sig = np.sqrt(a.variance[m].sum(0) + b.variance[m].sum(0)) / m.sum()
    assert np.all(np.abs(da - db) < 4 * sig + 1e-6), (da, db, sig)
    assert np.all(np.abs(da / db - 1) < 0.03)


@pytest.mark.parametrize("shape", ["icosphere", "u_block"])
def test_grid_search_equals_brute_force_loop(tmp_path, shape):
    """Same seeds, same image: the candidate grid changes the work, never the answer (a
    tessellated mesh's grid, and the fixed fine grid of a small planar one). The lookups'
    roulette is off: its probabilities come from the cells, so they differ by grid."""

    import mitsuba as mi
    import trimesh

    if shape == "icosphere":
        path = tmp_path / "ico2.ply"
        trimesh.creation.icosphere(subdivisions=2, radius=5.0).export(str(path))
        sc = spec.parse({"object": {"mesh": str(path), "size_mm": 10.0},
                         "material": {"preset": "Skin1"}, "boundary": {"kind": "smooth_dielectric"},
                         "light": {"direction": [0.3, -0.9, 0.3]},
                         "camera": {"origin_mm": [0, 0, 40], "fov_deg": 18.0, "resolution": [16, 16]}})
    else:
        sc = spec.load(ROOT / "scenes" / "u_block.toml").with_material("Ketchup")
        sc = sc.model_copy(update={"camera": sc.camera.model_copy(update={"resolution": (16, 16)})})
    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    d = mitsuba.scene_dict(sc, st)
    d["integrator"]["config"] = rn.config_with(d["integrator"]["config"], nee_tau=0.0)
    imgs = []
    for grid in ("", "1,1,1"):
        dd = dict(d, integrator=dict(d["integrator"], grid=grid)) if grid else d
        scene = mitsuba._instantiate(dd)
        imgs.append(np.asarray(mi.render(scene, spp=16, seed=5)))
        if not grid:
            assert scene.integrator().tables.grid_dims.prod() > 1
    assert imgs[0].max() > 0
    np.testing.assert_array_equal(imgs[0], imgs[1])


def test_smooth_dielectric_scenes_are_never_black():
    for prim in ("box", "u_block"):
        sc = spec.parse({"object": {"primitive": prim, "size_mm": [10.0, 8.0, 6.0]}, "material": {"preset": "Ketchup"},
                         "boundary": {"kind": "smooth_dielectric"}, "light": {"direction": [0.5, -0.866, 0.0]},
                         "camera": {"origin_mm": [0, 14, 40], "fov_deg": 24.0, "resolution": [16, 16]}})
        r = mitsuba.render(sc, mitsuba.Budget(spp=32, spp_per_pass=16), cache="off", progress=False)
        obj = r.mean.max(-1) > 0
        assert obj.mean() > 0.2 and np.isfinite(r.mean).all() and (r.mean >= 0).all()
        assert "refracted next-event" in r.sidecar["settings"]["why"]
        om = r.sidecar["beams"]["omitted"]["fraction"]
        assert len(om) == 3 and all(0 <= x < 1 for x in om)


def test_slab_closed_forms_put_the_dipole_beside_the_exact_value():
    """The report's slab table: the exact value (adding-doubling) and the dipole's, per material
    and regime. The dipole's own error there is what Jensen's model costs before any TSM
    discretisation: within a few percent at eta = 1 for high-albedo media (measured 3-5%), and
    up to about 20% either way at the materials' own eta (measured -10% Marble to +20% Ketchup
    blue); never a factor."""
    from harness.physics import materials

    rows = oracle.slab_closed_forms(list(materials.jensen2001()))
    assert len(rows) == 2 * 12
    for r in rows:
        ratio = np.asarray(r["dipole_over_exact"])
        assert np.all((ratio > 0.7) & (ratio < 1.3)), r
    marble = [r for r in rows if r["material"] == "Marble" and r["regime"] == "index_matched"][0]
    assert np.all(np.abs(np.asarray(marble["dipole_over_exact"]) - 1) < 0.05)
    # the exact half-space obeys the energy bound: total diffuse reflectance below the albedo
    for a in (0.5, 0.9, 0.99, 0.999):
        for eta in (1.0, 1.3, 1.5):
            assert 0 < oracle.reflectance_total(a, eta)["diffuse"] < a


# ------------------------------------------------------------------ the free-flight channel probabilities


def test_channel_pdf_follows_the_channel_std_dev_with_a_floor():
    from harness.reference import refracted_nee as rn

    q = rn.channel_pdf_from([4.0, 1.0, 1.0])               # std. dev. 2 : 1 : 1
    assert np.allclose(q, [0.5, 0.25, 0.25], atol=1e-4) and abs(sum(q) - 1) < 1e-9
    q = rn.channel_pdf_from([1.0, 1e-8, 0.0])              # one channel carries the variance
    assert np.allclose(q, [0.8, 0.1, 0.1], atol=1e-4) and min(q) >= rn.CHANNEL_PDF_FLOOR - 1e-9
    for bad in ([0.0, 0.0, 0.0], [np.nan, np.inf, 1.0]):  # no signal: nothing to prefer
        q = rn.channel_pdf_from(bad)
        assert min(q) >= rn.CHANNEL_PDF_FLOOR - 1e-9 and abs(sum(q) - 1) < 1e-9
    with pytest.raises(ValueError, match="three positive"):
        rn.render_image(None, 1, 1, (1.0, 0.0, 0.0))


def _tiny_torus(boundary, res=20):
    """A tessellated concave mesh (the torus primitive), chromatic."""
    return spec.parse({"object": {"primitive": "torus", "size_mm": 10.0, "rotation_deg": [60.0, 0.0, 0.0]},
                       "material": {"sigma_s_prime_per_mm": [0.3, 1.0, 1.0], "sigma_a_per_mm": [0.05, 0.1, 0.4],
                                    "eta": 1.0},
                       "boundary": {"kind": boundary}, "light": {"direction": [0.5, -0.866, 0.0]},
                       "camera": {"origin_mm": [0, 14, 40], "fov_deg": 20.0, "resolution": [res, res]}})


@pytest.mark.parametrize("make", [pytest.param(_tiny_sphere, marks=pytest.mark.slow), _tiny_u_block,
                                  pytest.param(_tiny_torus, marks=pytest.mark.slow)],
                         ids=["sphere", "u_block", "torus"])   # the sphere: 57 s (its tables)
def test_channel_pdf_leaves_the_mean_unchanged(make):
    """Unbiased for every q: the image with channel probabilities far from uniform (each channel
    in turn at 0.8) equals the uniform one within noise, per channel and per image half (left /
    right: the u_block's prongs), at eta 1.3 (every strategy of the estimator in play)."""
    from harness.reference import refracted_nee as rn

    sc = make("smooth_dielectric")
    sc = sc.model_copy(update={"material": sc.material.model_copy(update={"eta": 1.3})})
    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    scene = mitsuba._instantiate(mitsuba.scene_dict(sc, st))
    qs = [rn.UNIFORM_CHANNELS, (0.8, 0.1, 0.1), (0.1, 0.8, 0.1), (0.1, 0.1, 0.8)]
    passes = 24   # 27 z scores: with 12 passes (11 degrees of freedom) one in a few runs passed 3.5 by chance
    stacks = [np.stack([rn.render_image(scene, 16, 100 * k + i, q) for i in range(passes)]).astype(np.float64)
              for k, q in enumerate(qs)]
    obj = stacks[0].mean(0).max(-1) > 0
    w = obj.shape[1]
    for region in (obj, obj & (np.arange(w) < w // 2)[None, :], obj & (np.arange(w) >= w // 2)[None, :]):
        means = [s[:, region].mean(1) for s in stacks]                  # (passes, 3) per q
        base = means[0]
        for m in means[1:]:
            z = (m.mean(0) - base.mean(0)) / np.sqrt(m.var(0, ddof=1) / passes + base.var(0, ddof=1) / passes)
            assert np.all(np.abs(z) < 3.5), (z, m.mean(0), base.mean(0))


@pytest.mark.parametrize("make", [_tiny_u_block, pytest.param(_tiny_torus, marks=pytest.mark.slow)],
                         ids=["u_block", "torus"])
def test_beam_lookup_roulette_leaves_the_mean_unchanged(make):
    """The rouletted beam lookups (a lookup with probability min(1, B / tau), weighted 1 / p) and,
    on these non-convex objects, the rouletted ray casts of faint terms (each tested with
    probability min(1, c / tau)) are the same estimator: with tau far above the default, so that
    most lookups and tests are skipped, the image equals every lookup's and every test's within
    noise, per channel and per image half, at eta 1.3."""

    from harness.reference import refracted_nee as rn
    from harness.reference.refracted_nee import scene_data

    sc = make("smooth_dielectric")
    sc = sc.model_copy(update={"material": sc.material.model_copy(update={"eta": 1.3})})
    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    d = mitsuba.scene_dict(sc, st)
    scenes = []
    for tau in (0.0, 0.5):
        cfg = rn.config_with(d["integrator"]["config"], nee_tau=tau)
        scenes.append(mitsuba._instantiate(dict(d, integrator=dict(d["integrator"], config=cfg))))
    passes = 12
    stacks = [np.stack([rn.render_image(s, 16, 300 + i) for i in range(passes)]).astype(np.float64) for s in scenes]
    integ = scenes[1].integrator()
    assert integ.strategies.term_roulette and not integ.data.convex
    bound = scene_data.cell_bounds(integ.tables, integ.config.sigma_s, integ.config.sigma_a)
    assert 0.3 < np.mean(bound[bound > 0] < 0.5 * integ.tables.irradiance.max()), "the test must roulette most lookups"
    assert not np.array_equal(stacks[0], stacks[1])
    obj = stacks[0].mean(0).max(-1) > 0
    w = obj.shape[1]
    for region in (obj, obj & (np.arange(w) < w // 2)[None, :], obj & (np.arange(w) >= w // 2)[None, :]):
        full, rouletted = (s[:, region].mean(1) for s in stacks)
        z = (rouletted.mean(0) - full.mean(0)) / np.sqrt(rouletted.var(0, ddof=1) / passes
                                                        + full.var(0, ddof=1) / passes)
        assert np.all(np.abs(z) < 3.5), (z, rouletted.mean(0), full.mean(0))


def test_light_fraction_minimises_variance_times_cost():
    """r* = sqrt(V_l c_c / (V_c c_l)) for (V_c + V_l / r)(c_c + r c_l), to the nearest power of two
    in [1/256, 1]; 1 where a part cannot be measured."""
    from harness.reference import refracted_nee as rn

    assert rn.light_fraction_from(1.0, 1.0 / 16, 1.0, 1.0) == 0.25
    assert rn.light_fraction_from(1.0, 1.0, 4.0, 1.0) == 1.0          # r* = 2: at most one per sample
    assert rn.light_fraction_from(1.0, 1e-6, 4.0, 1.0) == 2.0 ** -8    # r* = 0.002: the floor
    assert rn.light_fraction_from(1.0, 0.0, 4.0, 1.0) == 2.0 ** -8     # the light paths carry nothing
    assert rn.light_fraction_from(1.0, 1.0 / 64, 1.0, 4.0) == 2.0 ** -4   # r* = 1/16
    assert rn.light_fraction_from(float("nan"), 1.0, 1.0, 1.0) == 1.0
    assert rn.light_fraction_from(1.0, 1.0, 1.0, 0.0) == 1.0
    for vl, cl in ((0.02, 0.3), (3e-4, 1.5), (0.5, 0.05)):             # the rounded r is within 2x of the best
        f = lambda r: (1.0 + vl / r) * (1.0 + r * cl)
        r = rn.light_fraction_from(1.0, vl, 1.0, cl)
        grid = np.geomspace(2.0 ** -8, 1.0, 400)
        assert f(r) <= 1.13 * f(grid).min()
    assert rn.light_paths_for(16, 100, 1 / 256) == 6 and rn.light_paths_for(1, 4, 2.0 ** -8) == 1
    with pytest.raises(ValueError, match="light_fraction"):
        rn.render_parts(None, 1, 1, rn.UNIFORM_CHANNELS, 0.0)


def test_fewer_light_paths_leave_the_mean_unchanged():
    """The light-traced part is the mean over its light paths, so one light path per 8 camera
    samples has the expectation of one per sample: equal within noise per channel and image
    half, on the u_block with no tables (the light tracer then carries every chain's first
    collision seen through one refraction), and with 8x its variance."""

    sc = _tiny_u_block("smooth_dielectric", res=16)
    sc = sc.model_copy(update={"material": sc.material.model_copy(update={"eta": 1.3})})
    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    d = mitsuba.scene_dict(sc, st)
    d["integrator"]["config"] = rn.config_with(d["integrator"]["config"], tabled="none")
    scene = mitsuba._instantiate(d)
    integ = scene.integrator()
    integ.prepare(scene)
    n, passes = 16 * 16 * 64, 32
    full = np.stack([integ.light_trace(scene, n, 40 + i) for i in range(passes)])
    few = np.stack([integ.light_trace(scene, n // 8, 4000 + i) for i in range(passes)])
    obj = full.mean(0).max(-1) > 0
    assert obj.sum() > 20
    w = obj.shape[1]
    for region in (obj, obj & (np.arange(w) < w // 2)[None, :], obj & (np.arange(w) >= w // 2)[None, :]):
        a, b = full[:, region].sum(1), few[:, region].sum(1)
        z = (b.mean(0) - a.mean(0)) / np.sqrt(a.var(0, ddof=1) / passes + b.var(0, ddof=1) / passes)
        assert np.all(np.abs(z) < 3.5), (z, b.mean(0), a.mean(0))
    ratio = few[:, obj].var(0, ddof=1).mean() / full[:, obj].var(0, ddof=1).mean()
    assert 4.0 < ratio < 16.0, ratio


def test_cell_bounds_hold_every_beam_term():
    """B(cell) >= every beam term that beams_at adds anywhere in the cell: sampled points of the
    sphere's tables, their beam terms computed on the host from the prism coefficients."""
    from harness.reference.refracted_nee import scene_data

    _, t = _sphere_tables()                               # radius 5, sigma_t 0.3
    st = np.array([0.3, 0.3, 0.3])
    bound = scene_data.cell_bounds(t, [0.25] * 3, [0.05] * 3)
    rng = np.random.default_rng(3)
    x = rng.uniform(-5, 5, (6000, 3))
    x = x[np.linalg.norm(x, axis=1) < 4.75]
    rel = (x - t.grid_origin) / t.grid_cell
    idx = np.clip(np.floor(rel).astype(int), 0, t.grid_dims - 1)
    cid = (idx[:, 0] * t.grid_dims[1] + idx[:, 1]) * t.grid_dims[2] + idx[:, 2]
    P = np.asarray(t.prism, float)
    s = x @ P[:, 0, :3].T - P[:, 0, 3]
    al = x @ P[:, 1, :3].T - P[:, 1, 3]
    be = x @ P[:, 2, :3].T - P[:, 2, 3]
    inside = (s > 0) & (al >= 0) & (be >= 0) & (al + be <= 1)
    listed = np.zeros_like(inside)   # beams_at adds only the entries its cell lists (the grid is pruned)
    for k, c in enumerate(cid):
        listed[k, t.cell_faces[t.cell_start[c]:t.cell_start[c + 1]]] = True
    inside &= listed
    term = (inside * t.irradiance.max(1)[None, :] * np.exp(-st.min() * np.maximum(s, 0))).max(1)
    assert (term > 0).mean() > 0.5
    assert np.all(term <= bound[cid] * (1 + 1e-9) + 1e-12)


def test_a_job_chooses_its_channels_after_the_pilot_and_says_so():
    chromatic = mitsuba.render(_tiny_u_block("smooth_dielectric", res=12), mitsuba.Budget(spp=96, spp_per_pass=8),
                               cache="off", progress=False)
    q = chromatic.sidecar["channel_pdf"]
    assert len(q) == 3 and abs(sum(q) - 1) < 1e-6 and not np.allclose(q, 1 / 3)
    from harness.reference import refracted_nee as rn
    assert chromatic.sidecar["light_fraction"] in rn.LIGHT_FRACTIONS
    grey = mitsuba.render(_tiny_u_block("smooth_dielectric", res=12, material={
        "sigma_s_prime_per_mm": [1.0] * 3, "sigma_a_per_mm": [0.1] * 3, "eta": 1.3}),
        mitsuba.Budget(spp=48, spp_per_pass=8), cache="off", progress=False)
    assert np.allclose(grey.sidecar["channel_pdf"], 1 / 3)


def test_speed_bench_compares_old_and_new_on_the_same_passes():
    """`tsmh bench --integrator --measure speed` (a tiny run): the old grid rule as it was, both
    rows with a time to each target, and the new row's z and speed-up."""
    from harness.pipeline.bench import integrator as bench

    assert bench.old_grid_dims(48) == [1, 1, 1] and bench.old_grid_dims(10238) == [44, 44, 44]
    rows = bench.speed(ROOT / "scenes" / "u_block.toml", "Ketchup", spp=4, resolution=12, passes=3, pilot=2,
                       new_spp=8, log=lambda m: None)
    old, new = rows
    assert new["spp_per_pass"] == 8 and old["spp_per_pass"] == 4
    assert old["integrator"] == "old" and np.allclose(old["channel_pdf"], 1 / 3)
    assert new["grid"][0] >= 32 and not np.allclose(new["channel_pdf"], 1 / 3)
    for r in rows:
        assert r["seconds_to_0.01"] == pytest.approx(4 * r["seconds_to_0.02"]) and r["seconds_to_0.02"] > 0
    assert len(new["z_vs_old"]) == 3 and new["speedup"] > 0


def test_path_regeneration_is_the_same_estimator_and_reproducible():
    """`regenerate: true` (several paths per lane, pixels far apart, summed on the host): the same
    seed gives the same image bit for bit, and its mean equals Mitsuba's loop within noise, per
    channel and per image half (left, right, top, bottom)."""

    import mitsuba as mi

    from harness.reference import refracted_nee as rn

    sc = _tiny_u_block("smooth_dielectric")
    sc = sc.model_copy(update={"material": sc.material.model_copy(update={"eta": 1.3})})
    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    d = mitsuba.scene_dict(sc, st)
    loops = {v: mitsuba._instantiate(dict(d, integrator=dict(d["integrator"],
                                                             config=rn.config_with(d["integrator"]["config"], regenerate=v))))
             for v in (False, True)}
    regen = loops[True]
    assert regen.integrator().pixel_stride(400) % 2 == 1 and np.gcd(regen.integrator().pixel_stride(400), 400) == 1
    a, b = (np.asarray(mi.render(regen, spp=12, seed=4)) for _ in range(2))
    np.testing.assert_array_equal(a, b)
    passes = 12
    stacks = {v: np.stack([rn.render_image(s, 16, 300 + 2 * i + v) for i in range(passes)]).astype(np.float64)
              for v, s in loops.items()}
    obj = stacks[False].mean(0).max(-1) > 0
    h, w = obj.shape
    left, top = (np.arange(w) < w // 2)[None, :], (np.arange(h) < h // 2)[:, None]
    for region in (obj, obj & left, obj & ~left, obj & top, obj & ~top):   # a flipped axis would show
        m0, m1 = (stacks[v][:, region].mean(1) for v in (False, True))
        z = (m1.mean(0) - m0.mean(0)) / np.sqrt(m0.var(0, ddof=1) / passes + m1.var(0, ddof=1) / passes)
        assert np.all(np.abs(z) < 3.5), z


def test_pass_size_follows_the_image_and_keeps_enough_passes():
    """About 2^20 samples per pass within 16-256 spp, a power of 2; a budget keeps at least
    MIN_PASSES passes; an explicit spp_per_pass wins."""
    from harness.core import settings

    assert [settings.spp_per_pass_for(n * n) for n in (16, 64, 128, 256, 1024)] == [256, 256, 64, 16, 16]
    assert mitsuba.Budget(spp=1 << 24).pass_spp(64 * 64) == 256
    assert mitsuba.Budget(spp=1024).pass_spp(64 * 64) == 1024 // mitsuba.MIN_PASSES
    assert mitsuba.Budget(spp=1024, spp_per_pass=32).pass_spp(64 * 64) == 32
    grey = {"sigma_s_prime_per_mm": [1.0] * 3, "sigma_a_per_mm": [0.1] * 3, "eta": 1.3}
    r = mitsuba.render(_tiny_sphere("index_matched", res=12, material=grey), mitsuba.Budget(spp=64),
                       cache="off", progress=False)
    assert r.sidecar["passes"] == mitsuba.MIN_PASSES and r.sidecar["spp"] == 64
    # a refracted-NEE reference's 4 pilot passes (uniform channel probabilities, one light path per
    # camera sample) are a quarter of a pass, on a grey medium (the light paths) as on a chromatic one
    pilot = mitsuba.PILOT_PASSES + (64 - mitsuba.PILOT_PASSES * 2) // 8
    for sc in (_tiny_u_block("smooth_dielectric", res=12, material=grey), _tiny_u_block("smooth_dielectric", res=12)):
        r = mitsuba.render(sc, mitsuba.Budget(spp=64), cache="off", progress=False)
        assert r.sidecar["spp"] == 64 and r.sidecar["passes"] == pilot
        assert r.sidecar["light_fraction"] in mitsuba.refracted_nee.LIGHT_FRACTIONS


def test_the_strategy_tallies_partition_the_camera_part():
    """The diagnostic tallies (`tally` in the config, `tsmh bench --integrator --measure
    strategies`): at one seed the camera part rendered once per strategy adds up to the camera
    part itself (nothing counted twice, nothing left out), and every strategy carries light on the
    u_block with only its direct beams tabled (the light walk carries every other chain, Fresnel
    at eta 1.3). An unknown strategy name is refused."""

    from harness.reference import refracted_nee as rn

    sc = _tiny_u_block("smooth_dielectric", res=12)
    sc = sc.model_copy(update={"material": sc.material.model_copy(update={"eta": 1.3})})
    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    from harness.reference.refracted_nee import TALLIES

    d = mitsuba.scene_dict(sc, st)

    def scene(**extra):
        return mitsuba._instantiate(dict(d, integrator=dict(d["integrator"], config=rn.config_with(
            d["integrator"]["config"], tabled="direct", **extra))))

    whole = sum(rn.render_parts(scene(), 64, 7 + k)["camera"] for k in range(3))
    tallies = {t: sum(rn.render_parts(scene(tally=[t]), 64, 7 + k)["camera"] for k in range(3)) for t in TALLIES}
    np.testing.assert_allclose(sum(tallies.values()), whole, rtol=1e-4, atol=1e-7)
    for t, img in tallies.items():
        assert img[..., 0].sum() > 1e-3 * whole[..., 0].sum(), t
    with pytest.raises(ValueError, match="tally"):
        rn.render_parts(scene(tally=["beams", "no such strategy"]), 4, 1)
    from harness.pipeline.bench import integrator as bench

    rows = bench.strategies(ROOT / "scenes" / "u_block.toml", "Ketchup", spp=8, resolution=12, passes=3,
                            log=lambda m: None)
    assert [r["strategy"] for r in rows] == [*TALLIES, "light tracing"]
    assert sum(r["variance_share"] for r in rows) == pytest.approx(1.0)
