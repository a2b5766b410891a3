"""Single scattering under the TSM's model, integrated exactly (harness/reference/single_scattering.py)
against the closed form, and the TSM's own term (`paper_single`) against that integral."""
import math

import numpy as np
import pytest

from harness.reference import single_scattering
from harness.scene import slabs, spec
from tests.conftest import ROOT


def schlick_single(albedo, eta, light_deg, view_deg):
    """Hanrahan-Krueger single scattering with Schlick transmittances (the TSM's Fresnel)."""
    ti, to = math.radians(light_deg), math.radians(view_deg)
    f0 = ((eta - 1) / (eta + 1)) ** 2
    ft = [1 - (f0 + (1 - f0) * (1 - math.cos(t)) ** 5) for t in (ti, to)]
    ci, co = (math.sqrt(1 - math.sin(t) ** 2 / eta ** 2) for t in (ti, to))
    return albedo / (4 * math.pi) * math.cos(ti) * ft[0] * ft[1] / (eta ** 2 * (ci + co))


@pytest.mark.parametrize("albedo,eta,light_deg,view_deg", [(0.5, 1.4, 0.0, 0.0), (0.5, 1.4, 40.0, 25.0),
                                                          (0.8, 1.3, 65.0, 50.0), (0.3, 1.5, 30.0, 60.0)])
def test_the_straight_path_single_scattering_is_hanrahan_krueger_on_a_slab(albedo, eta, light_deg, view_deg):
    """Within 0.2%: the 16-node midpoint rule's error on a slab (the thickness, 20 mean free
    paths, adds e^-40)."""
    img = single_scattering.render(slabs.single_scattering_slab(albedo, eta, light_deg, view_deg, res=8))
    got = img[img.max(-1) > 0].mean(0)
    np.testing.assert_allclose(got, schlick_single(albedo, eta, light_deg, view_deg), rtol=2e-3)


@pytest.mark.gl
@pytest.mark.parametrize("albedo,eta,light_deg,view_deg", [(0.5, 1.4, 0.0, 0.0), (0.5, 1.4, 40.0, 25.0),
                                                          (0.8, 1.3, 65.0, 50.0), (0.3, 1.5, 30.0, 60.0)])
def test_paper_single_adds_hanrahan_krueger_on_a_thick_slab(gl, albedo, eta, light_deg, view_deg):
    """paper_single - paper is the single-scattering term: on a slab 20 mean free paths thick it
    equals the closed form within 0.5% (the 16-node midpoint rule: < 0.2%; float16 storage: 0.1%),
    at normal and oblique light and view, so the light's path from the TSM depth, the refraction
    of the view ray and the transmittances are right."""
    import tsm_gl.renderer as tsm

    sc = slabs.single_scattering_slab(albedo, eta, light_deg, view_deg, res=16)
    a, b = (tsm.render(sc, v).image[..., :3] for v in ("paper", "paper_single"))
    got = (b - a)[6:10, 6:10].reshape(-1, 3).mean(0)
    np.testing.assert_allclose(got, schlick_single(albedo, eta, light_deg, view_deg), rtol=5e-3)
    assert float(a[6:10, 6:10].mean()) > 0   # the multiple-scattering part is still there


@pytest.mark.gl
@pytest.mark.parametrize("scene_file,material", [("sphere.toml", "Ketchup"), ("u_block.toml", "Skin1")])
def test_paper_single_is_its_exact_integral_within_one_percent(gl, scene_file, material):
    """The TSM's single-scattering term (paper_single - paper) against single_scattering.render
    on a curved and a concave object, summed over the object: its light-space discretisation costs
    under 1% (0.04-0.12% measured at 64 x 64)."""
    import tsm_gl.renderer as tsm

    sc = spec.load(ROOT / "scenes" / scene_file).with_material(material)
    sc = sc.model_copy(update={"camera": sc.camera.model_copy(update={"resolution": (48, 48)})})
    exact = single_scattering.render(sc)
    a, b = (tsm.render(sc, v, frames=1, warmup=0).image[..., :3] for v in ("paper", "paper_single"))
    mask = exact.max(-1) > 0
    np.testing.assert_allclose((b - a)[mask].sum(0), exact[mask].sum(0), rtol=1e-2)


def test_single_scattering_option_is_the_straight_path_integrators(tmp_path):
    from click.testing import CliRunner

    from harness.cli import main

    r = CliRunner().invoke(main, ["render", str(ROOT / "scenes" / "sphere.toml"), "--renderer", "mitsuba",
                                  "--single-scattering", "-o", str(tmp_path / "x.exr")])
    assert r.exit_code == 2 and "--renderer dipole" in r.output
