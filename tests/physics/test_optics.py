"""Closed-form checks of the diffusion optics over the whole material table and beyond."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy import integrate

from harness.physics import materials, optics

MATS = list(materials.jensen2001().values())


@pytest.mark.parametrize("mat", MATS, ids=[m.name for m in MATS])
@pytest.mark.parametrize("eta", [1.0, 1.3, 1.5])
def test_integrated_radial_rd_equals_closed_form_total(mat, eta):
    for c in range(3):
        ss, sa = mat.sigma_s_prime_per_mm[c], mat.sigma_a_per_mm[c]
        f = lambda r: 2 * np.pi * r * optics.rd_radial(r, ss, sa, eta)  # noqa: E731
        zr = 1 / (ss + sa)
        # split at the source depth so quad resolves the peak; the tail is algebraic when sigma_a = 0
        parts = [integrate.quad(f, a, b, limit=400)[0] for a, b in [(0, zr), (zr, 100 * zr)]]
        tail = integrate.quad(f, 100 * zr, np.inf, limit=400)[0]
        total = sum(parts) + tail
        expected = float(optics.rd_total(optics.albedo_prime(ss, sa), optics.A_of_eta(eta)))
        assert total == pytest.approx(expected, rel=1e-3), (mat.name, c)


def test_eta_one_is_exactly_index_matched():
    assert optics.F_dr(1.0) == 0.0
    assert optics.A_of_eta(1.0) == 1.0
    assert np.all(optics.schlick_transmittance(1.0, np.linspace(0, 1, 11)) == 1.0)
    assert np.all(optics.fresnel_dielectric(1.0, np.linspace(0, 1, 11)) == 0.0)


def test_spectralon_sigma_a_zero_is_finite_and_conserves_energy():
    m = materials.preset("Spectralon")
    d = m.derived()
    assert d["sigma_tr_per_mm"] == [0.0, 0.0, 0.0]
    assert d["rd_total"] == pytest.approx([1.0, 1.0, 1.0])
    assert np.isfinite(optics.rd_radial(np.array([0.0, 1e-9, 1.0, 1e6]), 11.6, 0.0, 1.3)).all()


def test_fresnel_at_normal_incidence_matches_f0():
    eta = 1.5
    assert optics.fresnel_dielectric(eta, 1.0) == pytest.approx(optics.schlick_F0(eta), rel=1e-12)
    assert optics.fresnel_dielectric(eta, 0.0) == 1.0
    assert optics.schlick_reflectance(eta, 0.0) == pytest.approx(1.0)


coef = st.floats(1e-4, 1e3, allow_nan=False)
absorb = st.floats(0.0, 1e3, allow_nan=False)
etas = st.floats(1.0, 2.5)


@settings(max_examples=300, deadline=None)
@given(ss=coef, sa=absorb, eta=etas, r=st.floats(0.0, 1e4), cos=st.floats(0.0, 1.0))
def test_derived_quantities_are_finite_and_physical(ss, sa, eta, r, cos):
    alb = optics.albedo_prime(ss, sa)
    assert 0.0 <= alb <= 1.0
    assert np.isfinite(optics.sigma_tr(ss, sa)) and optics.sigma_tr(ss, sa) >= 0
    assert 0.0 <= optics.F_dr(eta) < 1.0
    A = optics.A_of_eta(eta)
    assert A >= 1.0
    assert optics.z_v_mm(ss, sa, eta) >= optics.z_r_mm(ss, sa) > 0
    rd = optics.rd_radial(r, ss, sa, eta)
    assert np.isfinite(rd) and rd >= 0
    assert 0.0 <= optics.rd_total(alb, A) <= 1.0
    ft = optics.schlick_transmittance(eta, cos)
    assert 0.0 <= ft <= 1.0
    assert 0.0 <= optics.fresnel_dielectric(eta, cos) <= 1.0


@settings(max_examples=200, deadline=None)
@given(a1=st.floats(0.0, 1.0), a2=st.floats(0.0, 1.0), eta=etas)
def test_total_reflectance_grows_with_albedo(a1, a2, eta):
    lo, hi = sorted([a1, a2])
    A = optics.A_of_eta(eta)
    assert optics.rd_total(lo, A) <= optics.rd_total(hi, A) + 1e-15


@settings(max_examples=200, deadline=None)
@given(ss=coef, sa=st.floats(1e-6, 1e3), r1=st.floats(0, 1e3), r2=st.floats(0, 1e3))
def test_radial_rd_decreases_with_distance(ss, sa, r1, r2):
    lo, hi = sorted([r1, r2])
    assert optics.rd_radial(lo, ss, sa, 1.3) >= optics.rd_radial(hi, ss, sa, 1.3) * (1 - 1e-12)


def test_oriented_rd_on_a_plane_equals_radial():
    r = np.linspace(0, 5, 7)
    x_out = np.stack([r, np.zeros_like(r), np.zeros_like(r)], -1)
    got = optics.rd_oriented(np.zeros(3), np.array([0, 0, 1.0]), x_out, (1.0,) * 3, (0.1,) * 3, 1.3)
    want = optics.rd_radial(r[:, None], (1.0,) * 3, (0.1,) * 3, 1.3)
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_ggx_lobe_is_zero_behind_the_surface_and_integrates_below_one():
    """The rough-boundary surface term both the TSM and the dipole use: no light from behind,
    and its directional albedo (integral of f cos_o over the hemisphere, normal light) is at most
    F0 + the Fresnel rise at the half vector, i.e. below 1 (energy bound)."""
    n = np.array([0.0, 0.0, 1.0])
    assert optics.ggx_reflection(n, np.array([0.0, 0.6, -0.8]), n, 0.3, 1.3) == 0.0
    # hemisphere quadrature of f(wi = n, wo) cos_o over wo
    t = np.linspace(0, np.pi / 2, 400)[1:]
    p = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    T, P = np.meshgrid(t, p, indexing="ij")
    wo = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1)
    for alpha in (0.1, 0.3, 0.7):
        f = optics.ggx_reflection(n, np.broadcast_to(n, wo.shape), wo, alpha, 1.5)
        albedo = (f * np.cos(T) * np.sin(T)).sum() * (t[1] - t[0]) * (2 * np.pi / 64)
        assert 0.0 < albedo < 1.0
        assert albedo == pytest.approx(optics.schlick_F0(1.5), rel=0.5)  # about F0 at normal light
