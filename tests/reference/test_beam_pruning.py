"""The beam grid's pruned pairs (`harness/reference/beam_pruning.py`) against the unpruned grid.

A pruned pair's term is 0 everywhere in its cell, so the tabled beams at any point, summed over
the candidates (no roulette), are bit-identical with and without pruning, on concave planar
meshes under lights, indices and poses the defaults do not use; and pruning must remove pairs
there, or it tests nothing. The full estimator's mean must not move either (a z-test per image
quadrant and channel, independent seeds).
"""
import numpy as np
import pytest
import trimesh

from harness.reference import mitsuba
from harness.scene import spec

pytestmark = pytest.mark.timeout(900)


def _scene(primitive, size, rotation, light, eta, material="Ketchup", res=16):
    from harness.physics import materials

    m = materials.jensen2001()[material]
    return spec.parse({"object": {"primitive": primitive, "size_mm": size, "rotation_deg": rotation},
                       "material": {"sigma_s_prime_per_mm": list(m.sigma_s_prime_per_mm),
                                    "sigma_a_per_mm": list(m.sigma_a_per_mm), "eta": eta},
                       "boundary": {"kind": "smooth_dielectric"}, "light": {"direction": light},
                       "camera": {"origin_mm": [4.0, 12.0, 38.0], "target_mm": [0.0, 0.0, 0.0], "fov_deg": 26.0,
                                  "resolution": [res, res]}})


CASES = {
    "u_block turned": lambda: _scene("u_block", [10.0, 7.0, 9.0], [15.0, 40.0, 0.0], [0.3, -0.9, 0.3], 1.45),
    "u_block from below": lambda: _scene("u_block", [12.0, 8.0, 6.0], [0.0, 0.0, 180.0], [-0.6, -0.7, 0.2], 1.3),
}


def _both(sc):
    from harness.pipeline.bench.measure import _with_config

    st = mitsuba.choose_settings(sc)
    mi = mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    d = mitsuba.scene_dict(sc, st)
    out = {}
    for prune in (False, True):
        scene = _with_config(d, prune_pairs=prune)
        integ = scene.integrator()
        integ.prepare(scene)
        out[prune] = (mi, scene, integ)
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_pruned_pairs_add_nothing_anywhere(name):
    both = _both(CASES[name]())
    mi, scene, integ = both[True]
    t_full, t_pruned = both[False][2].tables, integ.tables
    assert len(t_pruned.cell_faces) < 0.9 * len(t_full.cell_faces), "nothing pruned: the test would test nothing"
    v = np.asarray(mi.traverse(scene.shapes()[0])["vertex_positions"], float).reshape(-1, 3)
    f = np.asarray(mi.traverse(scene.shapes()[0])["faces"], np.int64).reshape(-1, 3)
    mesh = trimesh.Trimesh(v, f, process=False)
    rng = np.random.default_rng(3)
    pts = rng.uniform(v.min(0), v.max(0), (60000, 3))
    pts = pts[mesh.contains(pts)]
    x = mi.Point3f(*(mi.Float(pts[:, k].astype(np.float32)) for k in range(3)))
    sums = {}
    for prune, (_, sc_, integ_) in both.items():
        c = integ_.beams_at(sc_, x, mi.Bool(True))
        sums[prune] = np.stack([np.asarray(c.x), np.asarray(c.y), np.asarray(c.z)], -1)
    assert (sums[False] > 0).any(axis=1).mean() > 0.3
    np.testing.assert_array_equal(sums[True], sums[False])


@pytest.mark.slow
def test_pruning_leaves_the_mean_alone():
    from harness.pipeline.bench.guiding import quadrant_z
    from harness.reference import refracted_nee

    both = _both(CASES["u_block turned"]())
    imgs = {k: [] for k in both}
    for i in range(12):
        for prune, (_, scene, _) in both.items():
            p = refracted_nee.render_parts(scene, 128, 300 + 2 * i + prune, (0.8, 0.1, 0.1), 0.125)
            imgs[prune].append(p["camera"] + p["light"])
    assert np.abs(quadrant_z(imgs[False], imgs[True])).max() < 4.0


def test_a_ray_bundle_is_blocked_only_where_a_wall_covers_all_of_it():
    """The occlusion proof on a closed form: a 2 x 2 mm wall at z = 5, rays from 0.1 mm boxes along
    (1, 0, 1) / sqrt 2 cross z = 5 at x + 5: blocked for boxes whose crossings all fall inside the
    wall, not for one whose crossing straddles its edge, nor for one past it, nor (with a far plane
    before the wall) for any."""
    from harness.reference import beam_pruning as bp

    tris = np.array([[[-1, -1, 5], [1, -1, 5], [1, 1, 5]], [[-1, -1, 5], [1, 1, 5], [-1, 1, 5]]], float)
    n = np.array([0.0, 0.0, 1.0])
    pieces = [(n, np.array([0.0, 0.0, 5.0]), bp.convex_pieces(tris, n))]
    d = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)
    ctr = np.array([[-5.0, 0.0, 0.0], [-5.5, 0.3, 0.0], [-4.0, 0.0, 0.0], [-3.0, 0.0, 0.0], [-5.0, 0.0, 6.0]])
    half = np.full(3, 0.05)
    got = bp._blocked((np.eye(3), np.zeros(3), d, None), pieces, ctr, half, 1e-6)
    assert got.tolist() == [True, True, False, False, False]
    near = (np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 4.0]))   # the rays end at z = 4
    assert not bp._blocked((np.eye(3), np.zeros(3), d, near), pieces, ctr, half, 1e-6).any()
