"""The TSM's precomputed filter data against closed forms: the LUT's depth axis, its cell
quadrature (the whole filter must integrate Rd to Rd_total on a flat surface facing the light),
and the normal bins."""
import math

import numpy as np
import pytest

from harness.physics import materials, optics
from tsm_gl import lut


def test_depth_axis_has_a_node_at_zero_and_inverts_exactly():
    for T in (16, 64, 65, 257):
        nodes = lut.dz_nodes(T, 12.0, 0.2)
        assert nodes[T // 2] == 0.0
        assert np.all(np.diff(nodes) > 0)
        assert nodes[0] == pytest.approx(-12.0) and nodes[-1] == pytest.approx(12.0)
        np.testing.assert_allclose(lut.t_of_dz(nodes, T, 12.0, 0.2), np.arange(T), atol=1e-9)
    # fine near 0 (where Rd is sharply convex in dz), coarse far away
    nodes = lut.dz_nodes(64, 12.0, 0.2)
    assert nodes[33] - nodes[32] < 0.05 < nodes[63] - nodes[62]


def test_shader_uses_the_same_depth_mapping():
    """response.glsl's lut_t and lut.t_of_dz are one formula (asinh, node T/2 at 0)."""
    from importlib import resources

    src = resources.files("tsm_gl").joinpath("shaders/response.glsl").read_text()
    assert "asinh(dz_mm / u_lut_dz_scale_mm) / asinh(u_lut_dz_mm / u_lut_dz_scale_mm)" in src
    assert "63" not in src.split("vec3 rd_lookup")[1].split("}")[0]   # T comes from a uniform


def _normal_bin_centres(nb):
    c = (np.arange(nb) + 0.5) / nb * 2.0 - 1.0
    return c


def test_odd_normal_bins_put_a_node_on_the_light_axis():
    assert 0.0 in _normal_bin_centres(9)
    assert 0.0 not in _normal_bin_centres(8)   # the paper's 64 = 8 x 8: none facing the light
    from tsm_gl.variants import get_variant

    nb = math.isqrt(get_variant("paper").lut_shape[0])
    assert nb % 2 == 1


@pytest.mark.parametrize("name", list(materials.jensen2001()))
@pytest.mark.parametrize("eta", [1.0, 1.3])
def test_filter_integrates_rd_to_rd_total_on_a_flat_surface(name, eta):
    """Local weights (the 7 x 7 window) + every ring cell's LUT entry x its area, for a surface
    facing the light at dz = 0, must equal the half-space Rd_total up to the tail beyond the
    pattern's reach, computed here in closed form from the radial dipole."""
    m = materials.preset(name)
    ss, sa = np.asarray(m.sigma_s_prime_per_mm), np.asarray(m.sigma_a_per_mm)
    reach = lut.reach_mm(m)
    if not math.isfinite(reach):
        pytest.skip(f"{name}: no absorption in some channel, Rd has no finite reach")
    N, local = 512, 7
    h = reach / (0.6 * N)                  # the reach fits in the map
    pat = lut.pattern(21, local, N, reach / h)
    cl = lut.cells(21, local, N, reach / h)
    table = lut.build_lut(m, eta, pat, h, lut.LutLayout(5.0, (81, 65, 32)), lut.LutCells(cl))
    s_axis = 4 * 9 + 4                       # bin (4, 4) of 9 x 9 is n = (0, 0, 1)
    t0 = 65 // 2                             # node 32 is dz = 0
    ring = sum(float(p[3]) * h * h * table[k, t0, s_axis] for k, p in enumerate(pat) if k > 0)
    window = lut.local_weights(m, eta, local, h).sum(axis=0)
    total = window + ring
    # the tail of the radial dipole beyond the outermost ring radius, by quadrature
    r_out = cl[-1][2] * h
    r = np.geomspace(r_out, r_out * 50.0, 4000)
    tail = np.trapezoid(2 * np.pi * r[:, None] * optics.rd_radial(r[:, None], ss, sa, eta), r, axis=0)
    want = optics.rd_total(optics.albedo_prime(ss, sa), optics.A_of_eta(eta)) - tail
    # the cells tile the plane exactly (the first ring excludes the window); what is left is the
    # quadrature and the float32 sums, bounded here at 0.2%
    np.testing.assert_allclose(total, want, rtol=2e-3)


@pytest.mark.parametrize("samples", [9, 13, 21])
@pytest.mark.parametrize("tsm_size", [128, 512, 1024])
def test_no_pattern_sample_reads_a_block_reaching_back_over_x_out(samples, tsm_size):
    """A ring sample at distance r stands for light from beyond the cells nearer to x_out; its
    mip block (2^lod texels wide) must not be wider than r, or it counts x_out's own
    neighbourhood (the local window) again. Before the cap the first ring read 16-texel blocks at
    8.9 texels and the outer ring the whole map's mean (the 1 x 1 level)."""
    import math

    from tsm_gl import lut

    p = lut.pattern(samples, 7, tsm_size, reach_texels=1e9)
    r = np.hypot(p[1:, 0], p[1:, 1])
    assert (2.0 ** p[1:, 2] <= r).all()
    assert p[:, 2].max() < math.log2(tsm_size)          # never the 1 x 1 level
