"""Property-based, over the variant space: every variant that validates renders finite and
non-negative, and a switch that only refines a discretisation (sample count, window, TSM size,
LUT shape, exhaustive level) keeps the variant's energy on the half-space slab close to its base's.

The slab's centre under normal light has a closed form (harness.scene.slabs); before the point-value
normalisation (tsm_gl.lut.point_normalisation) `analytic_rd` with 13 samples read 1.42x its base
there, and with 5 samples 12.8x. Values outside tsm_gl.variants.LIMITS are refused, which the
bad-input matrix checks; here every drawn variant is inside them."""
import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from harness.core.errors import HarnessError
from harness.scene.slabs import centre_B_rgb, half_space_slab
from tests.conftest import tiny_sphere
from tsm_gl.variants import LIMITS, VARIANTS

pytestmark = pytest.mark.gl

# A lattice of normal bins with a bin on the light axis (odd k, or even k >= 10) keeps the slab
# within 5% of its base. The paper's own 8 x 8 lattice (even: no bin on the axis, so the slab's
# normal reads as tilted by 7 degrees) departs further: +5.7% at 9-13 samples, +6.4% with a 1 x 1
# window (Skin1, measured; the error falls as 1/k^2: 10 x 10 +3.6%, 16 x 16 +1.4%); it is allowed
# as the paper's choice and held to 8%. Lattices of fewer even bins are refused.
TOL_OF_BASE = 0.05
TOL_OF_BASE_PAPER_LATTICE = 0.08
# The per-vertex global response interpolates the slab box's 8 corner vertices, 60 mm apart, far
# beyond a diffusion length (per_vertex reads 0.29-0.50 of the closed form there): its slab energy
# measures the mesh, not the switch, so only its finiteness is checked on the slab.
NO_SLAB_ENERGY = {name for name, v in VARIANTS.items() if v.global_per == "vertex"}


@st.composite
def refinements(draw):
    """(base name, switches): discretisation-only changes to a built-in variant, inside LIMITS."""
    base_name = draw(st.sampled_from(sorted(VARIANTS)))
    base = VARIANTS[base_name]
    kw = {}
    if draw(st.booleans()):
        kw["samples"] = 1 + 4 * draw(st.integers(1, (LIMITS["samples_max"] - 1) // 4))
    if draw(st.booleans()):
        kw["local_size"] = 1 + 2 * draw(st.integers(0, (LIMITS["local_size_max"] - 1) // 2))
    if draw(st.booleans()):
        kw["tsm_resolution"] = 2 ** draw(st.integers(6, 11))  # >= 64: texel <= 2 mfp of Skin1's slab
    samples = kw.get("samples", base.samples)
    S, T, R = base.lut_shape
    if draw(st.booleans()):
        k = draw(st.integers(1, 17))
        S = (k if k % 2 or k >= LIMITS["lut_even_normal_bins_min"] else k + 1) ** 2
        T = draw(st.integers(2, 128))
    R = max(R, samples)
    if (S, T, R) != base.lut_shape:
        kw["lut_shape"] = (S, T, R)
    if base.filter == "exhaustive" and draw(st.booleans()):
        kw["exhaustive_tsm_max"] = 2 ** draw(st.integers(5, 7))
    return base_name, kw


def _slab_energy(variant, _cache={}):
    import tsm_gl.renderer as tsm

    if "slab" not in _cache:
        _cache["slab"] = half_space_slab("Skin1", 0)
    sc, expected, _ = _cache["slab"]
    return centre_B_rgb(tsm.render(sc, variant, frames=1, warmup=0).image) / expected


def _check(base_name, kw, base_energy={}):
    import tsm_gl.renderer as tsm

    try:
        v = dataclasses.replace(VARIANTS[base_name], name="drawn", **kw)
    except HarnessError as e:   # e.g. the exhaustive level's loop bound at a large TSM
        assert any(k in str(e) for k in ("exhaustive_tsm_max", "global_scale", "even lattice")), str(e)
        return
    img = tsm.render(tiny_sphere("Skin1", 16), v, frames=1, warmup=0).image
    assert np.isfinite(img).all() and (img >= 0).all() and img.max() > 0, (base_name, kw)
    if base_name in NO_SLAB_ENERGY:
        assert np.isfinite(_slab_energy(v)).all()
        return
    if base_name not in base_energy:
        base_energy[base_name] = _slab_energy(VARIANTS[base_name])
    ratio = _slab_energy(v) / base_energy[base_name]
    k = int(round(v.lut_shape[0] ** 0.5))
    tol = TOL_OF_BASE_PAPER_LATTICE if k % 2 == 0 and k < 10 else TOL_OF_BASE
    assert np.all(np.abs(ratio - 1.0) < tol), f"{base_name} + {kw}: slab energy {ratio} of its base's"


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(refinements())
def test_refinements_keep_the_base_energy_on_the_slab(case):
    _check(*case)


@pytest.mark.slow
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(refinements())
def test_refinements_keep_the_base_energy_on_the_slab_dense(case):
    _check(*case)


@pytest.mark.parametrize("samples", [5, 9, 13, 21, 45])
def test_point_rules_are_exact_on_the_slab_at_every_sample_count(gl, samples):
    """The cases the audit found: point values of Rd (analytic_rd, lut_point) at any sample count
    give the closed form on the slab (1.42x and 12.8x before the normalisation)."""
    for base in ("analytic_rd", "lut_point"):
        b = VARIANTS[base]
        v = dataclasses.replace(b, name="x", samples=samples,
                                lut_shape=(b.lut_shape[0], b.lut_shape[1], max(b.lut_shape[2], samples)))
        np.testing.assert_allclose(_slab_energy(v), 1.0, atol=0.01, err_msg=f"{base} samples={samples}")


@pytest.mark.parametrize("edge", [32, 64, 128])
def test_every_allowed_exhaustive_level_is_the_tsm_integral(gl, edge):
    """Each level the bounds allow at the paper's 512 TSM reads the slab's closed form: the loop
    bound is where llvmpipe's silent loop limiter would start to cut (256: 0.72, 512: 0.003)."""
    v = dataclasses.replace(VARIANTS["exhaustive"], name="x", exhaustive_tsm_max=edge)
    np.testing.assert_allclose(_slab_energy(v), 1.0, atol=0.015)
