"""The clearance grid (lower bounds on the distance to the surface) against exact distances, and the
camera walk's skipped ray casts against the walk that casts every flight.

The bound must never exceed the true distance (trimesh's closest point, float64) anywhere, on
convex, concave, thin and coarsely tessellated meshes at scales and rotations the defaults do not
use; and it must be useful (deep inside, close to the true distance), or skipping saves nothing.
A skipped cast changes no decision, so the images are bit-identical with the skip on and off,
while the counted work shows that casts were skipped.
"""
import numpy as np
import pytest
import trimesh

from harness.reference import clearance, mitsuba
from harness.scene import meshes, spec
from tests.conftest import tiny_sphere


def _mesh(name: str, scale: float, rotation_deg, shift) -> trimesh.Trimesh:
    m = meshes.primitive(name).copy()
    m.apply_scale(scale)
    r = trimesh.transformations.euler_matrix(*np.radians(rotation_deg))
    m.apply_transform(r)
    m.apply_translation(shift)
    return m


def _thin_slab() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=[40.0, 0.3, 25.0])   # two big triangles per face, 0.3 mm thick


CASES = {
    "sphere": lambda: _mesh("sphere", 7.3, (10, 20, 30), (3.0, -2.0, 40.0)),
    "u_block": lambda: _mesh("u_block", 13.0, (0, 35, 0), (-5.0, 0.0, 0.0)),
    "torus": lambda: _mesh("torus", 4.0, (60, 0, 15), (0.0, 0.0, 0.0)),
    "bowl": lambda: _mesh("bowl", 9.0, (0, 0, 80), (1.0, 2.0, 3.0)),
    "thin slab": _thin_slab,
}


@pytest.mark.parametrize("name", list(CASES))
def test_clearance_never_exceeds_the_distance_to_the_surface(name):
    m = CASES[name]()
    g = clearance.build(m.vertices, m.faces, cells_along_longest=48)
    rng = np.random.default_rng(7)
    lo, hi = m.bounds
    pad = 0.1 * (hi - lo)
    pts = rng.uniform(lo - pad, hi + pad, (4000, 3))
    pts = np.concatenate([pts, m.vertices[:200] + rng.normal(0.0, 0.02 * np.ptp(m.vertices), (min(200, len(m.vertices)), 3))])
    _, dist, _ = trimesh.proximity.closest_point(m, pts)
    bound = g.at(pts)
    assert np.all(bound <= dist), f"{name}: bound above the distance at {int((bound > dist).sum())} points"
    in_grid = np.all((pts >= g.origin) & (pts < g.origin + g.dims * g.cell), axis=1)
    deep = in_grid & (dist > 4.0 * np.sqrt(3.0) * g.cell[0])
    if name == "thin slab":   # thinner than a cell: nothing is deep, and the bound must be 0 inside
        assert np.all(bound[np.abs(pts[:, 1]) < 0.15] == 0.0)
        return
    assert deep.any()
    # useful: deep points keep most of their distance (the bound loses a cell's diagonal and a half)
    assert np.median(bound[deep] / dist[deep]) > 0.5


def test_clearance_is_zero_on_the_surface_and_outside_the_grid():
    m = CASES["sphere"]()
    g = clearance.build(m.vertices, m.faces, cells_along_longest=32)
    assert np.all(g.at(m.triangles_center) == 0.0)
    assert np.all(g.at(np.array([[1e3, 0.0, 0.0], [0.0, -1e3, 40.0]])) == 0.0)


def _render_both(sc, spp: int):
    from harness.pipeline.bench.measure import _with_config
    from harness.reference import refracted_nee

    st = mitsuba.choose_settings(sc)
    mitsuba.set_mitsuba_variant(st.variant, st.integrator)
    d = mitsuba.scene_dict(sc, st)
    out = {}
    for on in (False, True):
        # forced lookups split each flight at the clearance, so only the collision estimator is unchanged
        out[on] = refracted_nee.render_parts(_with_config(d, skip_inner_casts=on, forced_nee=False), spp, 11,
                                             light_fraction=0.5)
    return out


@pytest.mark.parametrize("primitive,material", [("sphere", "Marble"), ("u_block", "Ketchup")])
def test_skipped_casts_leave_the_image_bit_identical(primitive, material):
    sc = spec.parse({"object": {"primitive": primitive, "size_mm": 9.0, "rotation_deg": [20.0, 30.0, 0.0]},
                     "material": {"preset": material}, "boundary": {"kind": "smooth_dielectric"},
                     "light": {"direction": [0.3, -0.9, 0.2]},
                     "camera": {"origin_mm": [5.0, 10.0, 35.0], "target_mm": [0.0, 0.0, 0.0], "fov_deg": 22.0,
                                "resolution": [12, 12]}})
    out = _render_both(sc, 8)
    assert np.array_equal(out[False]["camera"], out[True]["camera"])
    assert np.array_equal(out[False]["light"], out[True]["light"])
    assert out[False]["work"]["camera_casts_skipped"] == 0
    assert out[True]["work"]["camera_casts_skipped"] > 0.05 * out[True]["work"]["camera_vertices"]
    assert out[True]["camera"].max() > 0


def test_the_levers_bench_measures_the_skip_as_a_pure_speed_change(tmp_path):
    """`tsmh bench --integrator --measure levers` (a tiny run): the skipped casts' row has the
    baseline's image exactly (z 0 in every quadrant and channel), skips casts, and the other rows'
    means agree within noise."""
    from harness.pipeline.bench import levers

    path = tmp_path / "sphere.toml"
    path.write_text(spec.dump(tiny_sphere("Marble", res=8, boundary="smooth_dielectric")))
    rows = levers.levers(path, "Marble", resolution=8, passes=4, spp=16, log=lambda *a: None)
    base, control, skip, pruned, forced, partner, controls, guided = rows
    assert control["max_abs_z"] == 0.0 and control["noise_per_pass"] == base["noise_per_pass"]
    assert skip["max_abs_z"] == 0.0 and skip["noise_per_pass"] == base["noise_per_pass"]
    assert skip["skipped_share"] > 0.2 and base["skipped_share"] == 0.0
    assert all(r["max_abs_z"] < 5.0 for r in (pruned, forced, partner, controls, guided))
    assert forced["noise_per_pass"] != pruned["noise_per_pass"]   # the lookups moved
    assert controls["noise_per_pass"] != partner["noise_per_pass"]   # Marble's channels use the terms (off by default)
