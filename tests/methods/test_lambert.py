"""The Lambertian yardstick (`lambert`): on a wide slab it equals the dipole's straight-path
integral (an independent Monte Carlo integral of R_d over the lit surface, whose integral over
the plane is Rd_total), and a method worse than it beyond the noise floor is named."""
import numpy as np
import pytest

from harness.methods import registry
from harness.methods.lambert import LambertRenderer
from harness.evaluate import ranking
from harness.reference import straight_path
from harness.scene import spec
from harness.scene.case import scene_geometry
from tests.conftest import ROOT


def test_lambert_equals_the_dipole_integral_at_the_centre_of_a_wide_slab():
    sc = spec.load(ROOT / "scenes" / "slab.toml")
    geom = scene_geometry(sc)
    img, cov, side = LambertRenderer().render(sc, geom)
    assert cov is None and side["frame_ms"] > 0
    ref = straight_path.render(sc, progress=False, target_noise=0.01)
    h, w = img.shape[:2]
    c = (slice(h // 2 - 3, h // 2 + 3), slice(w // 2 - 3, w // 2 + 3))
    lam, dip = img[c].reshape(-1, 3).mean(0), ref.mean[c].reshape(-1, 3).mean(0)
    sigma = np.sqrt(ref.variance[c].reshape(-1, 3).mean(0) / 36)
    assert lam.min() > 0
    # the slab is 60 mm wide and 20 mm thick for a 2.1 mm diffusion length: a half-space to 1e-3
    np.testing.assert_array_less(np.abs(lam - dip), 3 * sigma + 0.02 * dip)


def test_lambert_is_a_method_by_name():
    m = registry.resolve("lambert")
    assert m.kind == "yardstick" and m.settings == {"yardstick": "lambert", "version": 1}
    with pytest.raises(Exception, match="yardstick"):
        registry.resolve("lambret")


def _rec(variant, kind, flip, signed, floor=0.01):
    return {"scene": "s", "material": "m", "variant": variant, "method_kind": kind, "flip": flip,
            "noise_floor_flip": floor, "signed": signed, "noise_floor_signed": floor, "rel_rmse": None}


def test_a_method_worse_than_the_yardstick_beyond_the_floor_is_named():
    recs = [_rec("lambert", "yardstick", 0.40, 0.18), _rec("paper", "tsm", 0.45, 0.33),
            _rec("close", "tsm", 0.405, 0.185), _rec("better", "tsm", 0.2, 0.05)]
    notes = ranking.yardstick_notes(recs)
    assert [n["method"] for n in notes] == ["paper"]
    assert set(notes[0]["worse_by"]) == {"flip", "signed"} and "lambert yardstick" in notes[0]["text"]
    assert ranking.yardstick_notes([r for r in recs if r["variant"] != "lambert"]) == []
