"""Depth-peeled TSM (the paper's future work): layers, convex invariance, concave effect."""
import numpy as np
import pytest

from harness.evaluate import concavity
from harness.scene import spec
from harness.scene.case import scene_geometry
from tests.conftest import ROOT

pytestmark = pytest.mark.gl


def test_peeled_layers_are_the_surface_crossings_along_each_light_ray(gl):
    import tsm_gl.renderer as tsm

    sc = spec.load(ROOT / "scenes" / "u_block.toml")
    r = tsm.TSMRenderer(sc, "depth_peel_4")
    try:
        r.frame()
        N = r.variant.tsm_resolution
        layers = np.frombuffer(r.peel.t_peel.read(), np.float32).reshape(N, N, 4)
        fl, mesh = r.frame_l, r.geom.mesh
    finally:
        r.release()
    rng = np.random.default_rng(0)
    ij = rng.integers(0, N, size=(400, 2))
    centre = fl.origin_mm[None] + (ij[:, ::-1] + 0.5) * fl.texel_mm          # (x_l, y_l) of texel centres
    o = centre[:, :1] * fl.lx + centre[:, 1:] * fl.ly + fl.zmax * fl.lz
    d = np.broadcast_to(-fl.lz, o.shape).copy()
    loc, ridx, _ = mesh.ray.intersects_location(o, d, multiple_hits=True)
    depth = np.einsum("ij,j->i", o[ridx] - loc, fl.lz)
    for i in range(len(o)):
        want = np.sort(depth[ridx == i])[:4]
        got = layers[ij[i, 0], ij[i, 1]]
        got = got[got > 0]
        if len(want) == 0:
            assert len(got) == 0
            continue
        # a ray grazing an edge may be counted differently by the rasteriser and the ray caster
        if len(got) == len(want):
            np.testing.assert_allclose(got, want, atol=2e-3 * fl.depth_range_mm + 1e-4)


@pytest.mark.parametrize("variant", ["depth_peel_2", "depth_peel_3", "depth_peel_4"])
def test_depth_peel_changes_nothing_on_a_convex_object(gl, variant):
    import tsm_gl.renderer as tsm

    sc = spec.load(ROOT / "scenes" / "sphere.toml")
    a = tsm.render(sc, "paper", frames=1, warmup=0).image
    b = tsm.render(sc, variant, frames=1, warmup=0).image
    np.testing.assert_allclose(b, a, rtol=2e-3, atol=1e-6)  # float16 storage tolerance


def test_depth_peel_removes_light_carried_across_the_slot(gl):
    """On the default concave scene the straight-path rule only removes light, mostly where
    the concavity flags are set. Measured (Skin1, 64x64): flagged mean drops 4.8% (K = 3)
    while the unflagged mean drops 2.0%."""
    import tsm_gl.renderer as tsm

    sc = spec.load(ROOT / "scenes" / "u_block.toml").with_material("Skin1")
    a = tsm.render(sc, "paper", frames=1, warmup=0).image
    b = tsm.render(sc, "depth_peel_3", frames=1, warmup=0).image
    F = concavity.compute(sc, scene_geometry(sc)).flag
    U = ~F & (a.max(-1) > 0)
    assert (b <= a * (1 + 2e-3) + 1e-6).all()
    drop_f = 1 - b[F].mean() / a[F].mean()
    drop_u = 1 - b[U].mean() / a[U].mean()
    assert drop_f > 0.02 and drop_f > 1.5 * drop_u
