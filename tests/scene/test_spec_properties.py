"""Property-based: every spec the schema accepts renders finite and non-negative in all three
renderers (16 x 16, tiny budgets), or is refused with a HarnessError (exit 2 in the CLI).

The generator spans the primitives, sizes from 10 micrometres to 1 m, coefficients over five
decades, eta over the accepted range, every boundary kind, light and camera directions all round
(optical sizes are kept below 200 mean free paths so that a reference pass takes seconds)."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from harness.core.errors import HarnessError
from harness.scene import spec


def _unit(v):
    n = math.sqrt(sum(x * x for x in v))
    return [x / n for x in v] if n > 1e-3 else [0.0, -1.0, 0.0]


@st.composite
def scenes(draw):
    prim = draw(st.sampled_from(["sphere", "box", "torus", "u_block", "bowl"]))
    size = 10 ** draw(st.floats(-2, 3))
    sigma_t = 10 ** draw(st.floats(-1, 2)) / size * draw(st.floats(0.5, 2))          # 0.05..400 mfp across
    sigma_t = min(sigma_t, 200.0 / size)
    albedo = draw(st.floats(0.05, 0.999))
    kind = draw(st.sampled_from(["index_matched", "smooth_dielectric", "rough_dielectric"]))
    boundary = {"kind": kind}
    if kind == "rough_dielectric":
        boundary["roughness"] = draw(st.floats(0.05, 1.0))
    eta = draw(st.floats(1.0, 3.0))
    light = _unit([draw(st.floats(-1, 1)) for _ in range(3)])
    view = _unit([draw(st.floats(-1, 1)) for _ in range(3)])
    dist = size * draw(st.floats(2.0, 8.0))
    up = [0.0, 1.0, 0.0] if abs(view[1]) < 0.95 else [1.0, 0.0, 0.0]
    return {"object": {"primitive": prim, "size_mm": size},
            "material": {"sigma_s_prime_per_mm": [albedo * sigma_t] * 2 + [albedo * sigma_t * 0.7],
                         "sigma_a_per_mm": [(1 - albedo) * sigma_t] * 2 + [(1 - albedo * 0.7) * sigma_t],
                         "eta": eta},
            "boundary": boundary,
            "light": {"direction": light},
            "camera": {"origin_mm": [dist * c for c in view], "target_mm": [0.0, 0.0, 0.0], "up": up,
                       "fov_deg": 40.0, "resolution": [16, 16]}}


def _renders_or_refuses(data):
    try:
        sc = spec.parse(data)
        import tsm_gl.renderer as tsm
        from harness.reference import straight_path, mitsuba

        images = [tsm.render(sc, "paper", frames=1, warmup=0).image,
                  straight_path.render(sc, 300, progress=False).mean,
                  mitsuba.render(sc, mitsuba.Budget(spp=4, spp_per_pass=2), cache="off", progress=False).mean]
    except HarnessError:
        return "refused"
    for img in images:
        assert np.isfinite(img).all() and (img >= 0).all()
    return "rendered"


@pytest.mark.gl
# the default run is derandomized (the same examples on every CI run); the dense run in
# `make test-slow` explores new ones (it found eta = 1 + 2e-16 on a rough interface)
@settings(max_examples=2, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(scenes())
def test_accepted_specs_render_finite_nonnegative_or_are_refused(gl, data):
    _renders_or_refuses(data)


@pytest.mark.gl
@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(scenes())
def test_accepted_specs_render_finite_nonnegative_or_are_refused_dense(gl, data):
    _renders_or_refuses(data)
