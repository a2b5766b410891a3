"""The smooth-dielectric reference is exact on concave and tessellated objects.

Closed forms first: the chain discovery on a slab under normal light, where every chain's source
is a geometric series. Then the two estimators of the same paths inside the integrator (the
tabled chains and the light walk) against each other, on the straight-link paths both reach.
Then the independent check: stock Mitsuba under a cone light against the mean of the directional
references over the cone (harness/reference/cone_check.py), at eta = 1 first.
"""

import numpy as np
import pytest

from harness.physics import optics
from harness.reference import beams, chains, cone_check, mitsuba
from harness.scene import spec


def _slab_discovery(sigma_t, eta, H=2.0):
    import trimesh

    m = trimesh.creation.box(extents=(40.0, H, 40.0))
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    pid, npl = beams.plane_ids(n, np.einsum("ij,ij->i", n, tri[:, 0]), 40.0)
    return chains.discover(v, f, (pid, npl), (0.0, -1.0, 0.0), (eta, sigma_t), max_events=4, per_face=50)


@pytest.mark.parametrize("eta", [1.3, 1.5])
def test_chain_discovery_reproduces_the_slab_geometric_series(eta):
    """Normal light on a slab of thickness H: the refracted power (1 - R0) enters; each traverse
    deposits (1 - a) of what is left (a = exp(-sigma_t H)) and a fraction R0 reflects back.
    Chain T: (1-R0)(1-a); TR: (1-R0) a R0 (1-a); TRR: (1-R0) a^2 R0^2 (1-a); TRRR likewise."""
    st = np.array([0.2, 0.5, 1.0])
    H = 2.0
    disc = _slab_discovery(st, eta, H)
    R0 = float(optics.fresnel_dielectric(eta, 1.0))
    a = np.exp(-st * H)
    by = {}
    for c in disc.chains.values():
        by[c["events"]] = by.get(c["events"], 0.0) + c["source"] / disc.incident
    # tolerance: each ray starts 1e-6 x the object's size (40 mm) off the surface, so a traverse
    # is H - 4e-5 mm long: a relative change of sigma_t x 4e-5 / (1 - a) < 1e-4 per event
    for k, ev in enumerate(["T", "TR", "TRR", "TRRR"]):
        want = (1 - R0) * a ** k * R0 ** k * (1 - a)
        np.testing.assert_allclose(by[ev], want, rtol=1e-4 * (k + 1), err_msg=ev)
    # what is left inside after the last event is the series' tail
    np.testing.assert_allclose(disc.beyond / disc.incident, (1 - R0) * a ** 4 * R0 ** 3, rtol=5e-4)


def test_chain_beam_irradiance_follows_the_refractions_and_reflections():
    """A chain's irradiance normal to the final beam is the product of its events' factors:
    T (1-F) cos_i / cos_t, R the internal Fresnel, O (1-F_int) cos_i / cos_t, X the external."""
    normals = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    d = np.array([0.6, -0.8, 0.0])
    dirs, f = chains.chain_beam(d, normals, (0, 1), "TR", 1.3)
    w, ci, ct = beams.refract_in(d, normals[:1], 1.3)
    T = 1 - optics.fresnel_dielectric(1.3, ci[0])
    R = beams.fresnel_internal(1.3, w[0] @ normals[1])
    assert f == pytest.approx(T * ci[0] / ct[0] * R)
    np.testing.assert_allclose(dirs[-1], w[0] - 2 * (w[0] @ normals[1]) * normals[1])
    # a plane met from the wrong side is no chain
    assert chains.chain_beam(d, normals, (1, 0), "TR", 1.3)[1] == 0.0


def test_beam_tables_are_cached_on_disk_and_reload_identically(tmp_path, monkeypatch):
    """Tables are built once per mesh and light (cache folder, checksummed); a reload equals the
    build array for array, and a corrupted entry is rebuilt, not trusted."""
    import trimesh

    from harness.core import cache
    from harness.reference import beam_cache

    monkeypatch.setenv("TSMH_CACHE", str(tmp_path / "c"))
    m = trimesh.creation.box(extents=(10.0, 6.0, 4.0))
    cfg = {"sigma_s": [0.5, 0.5, 0.5], "sigma_a": [0.1, 0.2, 0.3], "eta": 1.3, "light_dir": [0.6, -0.8, 0.0],
           "irradiance": [1.0, 1.0, 1.0]}
    a = beam_cache.tables_for(m.vertices, m.faces, cfg)
    beam_cache._TABLES.clear()
    files = sorted((cache.cache_root() / "beams").glob("*.npz"))
    assert len(files) == 1
    b = beam_cache.tables_for(m.vertices, m.faces, cfg)
    for name in ("prism", "irradiance", "w", "cell_start", "cell_faces", "tabled_keys", "first_normal"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.legs["dir"], b.legs["dir"])
    assert a.entry_chains == b.entry_chains and a.summary() == b.summary()
    files[0].write_bytes(files[0].read_bytes()[:-40])   # truncated: rebuilt, not trusted
    beam_cache._TABLES.clear()
    c = beam_cache.tables_for(m.vertices, m.faces, cfg)
    np.testing.assert_array_equal(a.prism, c.prism)


def test_camera_grid_is_cached_on_disk_and_reloads_identically(tmp_path, monkeypatch):
    """The camera grid (55 s for the bunny) is stored once per mesh, pinhole and eta, and a
    reload equals the build; a corrupted entry is rebuilt."""
    import trimesh

    from harness.core import cache
    from harness.reference import beam_cache, beams

    monkeypatch.setenv("TSMH_CACHE", str(tmp_path / "c"))
    m = trimesh.creation.icosphere(subdivisions=2, radius=5.0)
    a = beam_cache.camera_grid_for(m.vertices, m.faces, (0.0, 0.0, 40.0), 1.4)
    beam_cache._CAMERA_GRIDS.clear()
    files = sorted((cache.cache_root() / "camera_grids").glob("*.npz"))
    assert len(files) == 1
    b = beam_cache.camera_grid_for(m.vertices, m.faces, (0.0, 0.0, 40.0), 1.4)
    fresh = beams.camera_grid(m.vertices, m.faces, (0.0, 0.0, 40.0), 1.4)
    for x, y, z in zip(a, b, fresh):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        np.testing.assert_array_equal(np.asarray(x), np.asarray(z))
    files[0].write_bytes(files[0].read_bytes()[:-40])
    beam_cache._CAMERA_GRIDS.clear()
    c = beam_cache.camera_grid_for(m.vertices, m.faces, (0.0, 0.0, 40.0), 1.4)
    np.testing.assert_array_equal(np.asarray(a[4]), np.asarray(c[4]))


def test_camera_grid_lists_every_face_that_shows_a_point():
    """Conservativeness of the camera grid: for random interior points of a faceted sphere, every
    face through which the pinhole sees the point (Snell's law solved on the face's plane, the
    solution inside the triangle: brute force over all faces) is listed in the point's cell."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2, radius=5.0)
    o, eta = np.array([3.0, 8.0, 30.0]), 1.3
    go, gc, gd, start, cf = beams.camera_grid(m.vertices, m.faces, o, eta)
    tri, n = m.vertices[m.faces], m.face_normals
    rng = np.random.default_rng(1)
    pts = rng.uniform(-5, 5, (3000, 3))
    pts = pts[np.linalg.norm(pts, axis=1) < 4.95][:300]

    def shows(y, k):
        h1, h2 = (tri[k, 0] - y) @ n[k], (o - tri[k, 0]) @ n[k]
        if h1 <= 0 or h2 <= 0:
            return False
        yp, op = y + h1 * n[k], o - h2 * n[k]
        D = np.linalg.norm(op - yp)
        lo, hi = 0.0, D
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if eta * mid / np.hypot(mid, h1) - (D - mid) / np.hypot(D - mid, h2) < 0:
                lo = mid
            else:
                hi = mid
        c = yp + 0.5 * (lo + hi) * (op - yp) / max(D, 1e-30)
        return bool(np.all(trimesh.triangles.points_to_barycentric(tri[k:k + 1], c[None])[0] >= -1e-9))

    found = 0
    for y in pts:
        ijk = np.clip(np.floor((y - go) / gc).astype(int), 0, gd - 1)
        cid = (ijk[0] * gd[1] + ijk[1]) * gd[2] + ijk[2]
        listed = set(cf[start[cid]:start[cid + 1]].tolist())
        for k in range(len(m.faces)):
            if shows(y, k):
                found += 1
                assert k in listed, (y, k)
    assert found > len(pts)   # not vacuous: points are seen through more than one face on average
    assert np.diff(start).mean() < 0.5 * len(m.faces)   # and the grid prunes


def _u_block(material, res, eta=None):
    mat = {"preset": material}
    if eta is not None:
        from harness.physics import materials

        m = materials.jensen2001()[material]
        mat = {"sigma_s_prime_per_mm": list(m.sigma_s_prime_per_mm), "sigma_a_per_mm": list(m.sigma_a_per_mm),
               "eta": float(eta)}
    return spec.parse({"object": {"primitive": "u_block", "size_mm": [12.0, 8.0, 6.0]},
                       "material": mat, "boundary": {"kind": "smooth_dielectric"},
                       "light": {"direction": [0.5, -0.866, 0.0]},
                       "camera": {"origin_mm": [0, 14, 40], "fov_deg": 24.0, "resolution": [res, res]}})


def _passes(scene, cfg_update, spp, passes, seed0, full=False):
    """Mean and variance of the mean over `passes` independent passes of the integrator with
    its config updated; the camera walk alone (mi.render) or the whole estimator (`full`: light
    tracing added)."""
    import mitsuba as mi

    from harness.reference import refracted_nee

    st = mitsuba.choose_settings(scene)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    d = mitsuba.scene_dict(scene, st)
    cfg = refracted_nee.config_with(d["integrator"]["config"], **cfg_update)
    sc = mitsuba._instantiate(dict(d, integrator=dict(d["integrator"], config=cfg)))

    def one(seed):
        if full:
            return refracted_nee.render_image(sc, spp, seed).astype(np.float64)
        return np.asarray(mi.render(sc, spp=spp, seed=seed), np.float64)[..., :3]
    imgs = np.stack([one(seed0 + k) for k in range(passes)])
    return imgs.mean(0), imgs.var(0, ddof=1) / passes


def test_light_walk_equals_the_tables_on_straight_link_paths():
    """Two estimators of the same paths: with the tables holding every found chain, the camera
    walk reaches a chain's light by next-event estimation at its last vertex; with the tables
    holding the direct beams only, the light walk carries every other chain and the camera
    connects to it. Restricted to paths with at least two medium vertices and straight links
    (where both reach every path), the images must agree within noise (chromatic medium,
    concave object, chains up to four events)."""
    sc = _u_block("Ketchup", 16)
    restrict = {"min_vertices": 2, "straight_links_only": True}
    a, va = _passes(sc, dict(restrict, tabled="all"), 512, 12, 10)
    b, vb = _passes(sc, dict(restrict, tabled="direct"), 512, 12, 500)
    m = a.max(-1) > 0
    A, B = a[m].sum(0), b[m].sum(0)
    sig = np.sqrt(va[m].sum(0) + vb[m].sum(0))
    assert np.all(A > 0)
    assert np.all(np.abs(B - A) < 4 * sig), (B / A, (B - A) / sig)
    assert np.all(np.abs(B / A - 1) < 0.05), B / A


def test_the_walks_closing_vertex_and_the_segment_connection_split_their_paths():
    """Two strategies for the paths (..., x, z, y, segment) whose camera link x -> z is a straight
    flight from a medium vertex: the segment connection at the camera vertex z and the light
    walk's closing vertex z connected to x, weighted by MIS. The two weighted halves, rendered
    apart, must add up to the segment connection alone (the weights sum to one on every path,
    and each half reaches what its weight gives it), region by region; and the closing vertex
    must carry a real share (not a vacuous split). No tables, so the walk carries every chain;
    paths of three medium vertices or more (x, z and the scatterer y), where the pair exists. The segment connection alone is
    heavy-tailed (its 1 / h singularity): at 48 passes its red mean still reads 1-4% low (240
    passes: 1.7%, z 1.9), hence the 5% tolerance beside the 4 sigma one."""
    sc = _u_block("Ketchup", 16)
    base = {"min_vertices": 3, "tabled": "none"}
    seg, vs = _passes(sc, dict(base, walk_mis=False), 512, 48, 10)
    a, va = _passes(sc, dict(base, walk_mis_half="segment"), 512, 48, 300)
    b, vb = _passes(sc, dict(base, walk_mis_half="vertex"), 512, 48, 600)
    lab, names = cone_check.region_labels(sc)
    for i, name in enumerate(["all"] + names):
        m = (lab >= 0) if i == 0 else (lab == i - 1)
        if m.sum() < 6:
            continue
        S, A, B = seg[m].sum(0), a[m].sum(0), b[m].sum(0)
        sig = np.sqrt(vs[m].sum(0) + va[m].sum(0) + vb[m].sum(0))
        assert np.all(S > 0), name
        assert np.all((np.abs(A + B - S) < 4 * sig) | (np.abs((A + B) / S - 1) < 0.05)), (name, (A + B) / S, (A + B - S) / sig)
        if i == 0:
            assert np.all(B > 10 * np.sqrt(vb[m].sum(0))) and np.all(B / (A + B) > 0.1), B / (A + B)


def test_the_light_traced_closing_vertex_and_the_first_vertex_connection_split_their_paths():
    """The paths (camera, z, y, segment) whose first camera vertex z lies behind the entry
    refraction have a second strategy where a pass light-traces: the walk's closing vertex z
    splatted to the pinhole through one refraction, weighted against the first vertex's segment
    connection by the balance heuristic with the pass's light paths per camera sample. Passes
    with and without it, at the same seeds (the weights draw no random numbers): what the camera
    part gives away must equal what the light-traced part gains, region by region, and the
    amount must be real (not a vacuous split). No tables, so the walk carries every chain."""
    import mitsuba as mi

    from harness.reference import refracted_nee

    sc = _u_block("Ketchup", 16)
    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    d = mitsuba.scene_dict(sc, st)
    out = {}
    n = 24
    for key, extra in (("mis", {}), ("alone", {"light_mis": False})):
        cfg = refracted_nee.config_with(d["integrator"]["config"], tabled="none", **extra)
        scene = mitsuba._instantiate(dict(d, integrator=dict(d["integrator"], config=cfg)))
        parts = [refracted_nee.render_parts(scene, 256, 50 + k) for k in range(n)]
        out[key] = (np.stack([p["camera"] for p in parts]), np.stack([p["light"] for p in parts]))
        assert scene.integrator().current_pass.light_paths_per_sample == 0.0   # reset after the pass: a camera pass alone stays whole
        assert np.isfinite(np.asarray(mi.render(scene, spp=4, seed=3), np.float64)).all()
    given = out["alone"][0] - out["mis"][0]              # the camera part's share given to light tracing
    gained = out["mis"][1] - out["alone"][1]             # the light-traced closing vertices
    lab, names = cone_check.region_labels(sc)
    for i, name in enumerate(["all"] + names):
        m = (lab >= 0) if i == 0 else (lab == i - 1)
        if m.sum() < 6:
            continue
        g, t = given[:, m].sum(1), gained[:, m].sum(1)
        z = (t - g).mean(0) / np.sqrt((t - g).var(0, ddof=1) / n)
        assert np.all(np.abs(z) < 4), (name, t.mean(0) / g.mean(0), z)
        if i == 0:
            assert np.all(g.mean(0) > 8 * np.sqrt(g.var(0, ddof=1) / n)), (g.mean(0), g.std(0))


def _torus(res):
    return spec.parse({"object": {"primitive": "torus", "size_mm": 10.0, "rotation_deg": [60.0, 0.0, 0.0]},
                       "material": {"preset": "Ketchup"}, "boundary": {"kind": "smooth_dielectric"},
                       "light": {"direction": [0.5, -0.866, 0.0]},
                       "camera": {"origin_mm": [0, 14, 40], "fov_deg": 20.0, "resolution": [res, res]}})


# the torus (a camera grid over 9,216 faces, 80-150 s) in `make test-slow`; the u_block (every plane) here
@pytest.mark.parametrize("make", [lambda: _u_block("Ketchup", 16), pytest.param(lambda: _torus(16), marks=pytest.mark.slow)],
                         ids=["u_block", "torus"])
def test_light_tracing_equals_the_tables_on_single_scattering(make):
    """Single scattering through a single entry refraction, two ways: next-event estimation of
    the tabled chains at the camera path's first vertex, and light tracing with no tables at all
    (every chain's first collision splatted to the pinhole through one refraction: every plane of
    the u_block, every candidate face of the torus's camera grid). Region by region."""
    sc = make()
    restrict = {"single_scattering_only": True, "camera_single_refraction": True}
    a, va = _passes(sc, dict(restrict, tabled="all"), 128, 12, 20, full=True)
    b, vb = _passes(sc, dict(restrict, tabled="none"), 128, 12, 900, full=True)
    lab, names = cone_check.region_labels(sc)
    for i, name in enumerate(["all"] + names):
        m = (lab >= 0) if i == 0 else (lab == i - 1)
        if m.sum() < 6:
            continue
        A, B = a[m].sum(0), b[m].sum(0)
        sig = np.sqrt(va[m].sum(0) + vb[m].sum(0))
        assert np.all(A > 0), name
        assert np.all((np.abs(B - A) < 4 * sig) | (np.abs(B / A - 1) < 0.01)), (name, B / A, (B - A) / sig)


def _check(scene, spp_stock, spp_dir, rel_all=0.02, rel_region=0.06, z=3.0):
    res = cone_check.run(scene, cone_check.ConeSetup(half_angle_deg=15.0, bands=3, azimuths=6, spp_directional=spp_dir,
                                                      spp_stock=spp_stock, spp_per_pass_stock=max(spp_stock // 16, 256),
                                                      spp_per_pass_directional=max(spp_dir // 4, 16)))
    assert res["setup"]["integrator"] == "refracted_nee"
    bad = []
    if not cone_check.agrees(res["all"], rel_all, z):
        bad.append(("all", res["all"]))
    for name, row in res["regions"].items():
        if not cone_check.agrees(row, rel_region, z):
            bad.append((name, row))
    assert not bad, bad
    return res


def test_cone_light_check_at_eta_1_on_the_u_block():
    """The control: at eta = 1 the boundary does nothing, so the check tests the cone quadrature,
    the albedo-0 subtraction and the re-entry through the slot."""
    _check(_u_block("Ketchup", 16, eta=1.0), 16384, 64)


def test_cone_light_check_on_the_u_block_slot_floor():
    """Jensen's eta: light reflected off the lit slot wall's outside enters the floor (measured
    15% dark before chains were tabled), and internally reflected chains in Ketchup's red."""
    res = _check(_u_block("Ketchup", 20), 32768, 96)
    floor = [r for name, r in res["regions"].items() if "n=(-0,+1,+0) n.x=-1.5" in name or
             "n=(+0,+1,+0) n.x=-1.5" in name]
    assert floor, list(res["regions"])


@pytest.mark.slow
@pytest.mark.parametrize("material", ["Ketchup", "Skin1", "Marble"])
def test_cone_light_check_u_block_dense(material):
    _check(_u_block(material, 32), 131072, 512)


@pytest.mark.slow
@pytest.mark.timeout(3600)   # 18 directions, each with its own beam tables (30-55 s each for the torus)
@pytest.mark.parametrize("primitive", ["sphere", "torus"])
def test_cone_light_check_tessellated(primitive):
    sc = spec.parse({"object": {"primitive": primitive, "size_mm": 10.0, "rotation_deg": [60.0, 0.0, 0.0]},
                     "material": {"preset": "Ketchup"}, "boundary": {"kind": "smooth_dielectric"},
                     "light": {"direction": [0.5, -0.866, 0.0]},
                     "camera": {"origin_mm": [0, 14, 40], "fov_deg": 20.0, "resolution": [32, 32]}})
    _check(sc, 131072, 256)


@pytest.mark.slow
@pytest.mark.xfail(reason="known limit (BENCHMARKS.md, 2026-12-15): a thin shell at eta 1.3 guides red's uncollided "
                          "light and its camera rays by total internal reflection; paths with an untabled chain, no "
                          "straight medium link and a camera side that reflects inside first are left out (measured "
                          "0.879 of red)", strict=False)
def test_cone_light_check_thin_shell_bowl():
    sc = spec.parse({"object": {"primitive": "bowl", "size_mm": 10.0, "rotation_deg": [60.0, 0.0, 0.0]},
                     "material": {"preset": "Ketchup"}, "boundary": {"kind": "smooth_dielectric"},
                     "light": {"direction": [0.5, -0.866, 0.0]},
                     "camera": {"origin_mm": [0, 14, 40], "fov_deg": 20.0, "resolution": [32, 32]}})
    _check(sc, 131072, 256)
