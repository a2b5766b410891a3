"""Metrics on synthetic images with known answers; concavity flags on convex and concave shapes."""
import numpy as np
import pytest

from harness.core.errors import ImageError
from harness.evaluate import concavity, metrics
from harness.scene import spec
from harness.scene.case import scene_geometry
from tests.conftest import ROOT


def disc(n=48, value=1.0):
    y, x = np.mgrid[:n, :n]
    m = (x - n / 2 + 0.5) ** 2 + (y - n / 2 + 0.5) ** 2 < (0.4 * n) ** 2
    img = np.zeros((n, n, 3))
    img[m] = value
    return img * (0.5 + 0.5 * np.linspace(0, 1, n))[None, :, None]


def test_identical_images_are_perfect():
    a = disc()
    c = metrics.compare(a, a)
    assert c.ssim == pytest.approx(1.0) and c.flip == pytest.approx(0.0, abs=1e-6) and c.rmse == 0.0
    assert c.signed_rel_error == [0.0, 0.0, 0.0]


def test_known_offset_gives_known_rmse_and_signed_error():
    a = disc()
    b = a * 1.1
    c = metrics.compare(b, a)
    m = c.mask
    assert c.signed_rel_error == pytest.approx([0.1] * 3, rel=1e-9)
    assert c.rmse == pytest.approx(np.sqrt(((0.1 * a[m]) ** 2).mean()), rel=1e-9)
    assert c.flip > 0.0


def test_ssim_and_flip_agree_with_the_libraries_called_directly():
    import flip_evaluator
    from skimage.metrics import structural_similarity

    a = disc()
    b = a + 0.05 * np.random.default_rng(0).random(a.shape) * (a > 0)
    mask = np.ones(a.shape[:2], bool)
    s = metrics.ssim(b, a, mask)
    _, direct = structural_similarity(b / s["params"]["hdr_scale"], a / s["params"]["hdr_scale"], channel_axis=-1,
                                      gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1.0,
                                      full=True)
    # our summary is the mean of the full map over the mask (skimage's own mean crops the border)
    assert s["value"] == pytest.approx(direct.mean(), rel=1e-9)
    f = metrics.flip(b, a, mask)
    _, mean, _ = flip_evaluator.evaluate(a.astype(np.float32), b.astype(np.float32), "HDR", inputsRGB=False, applyMagma=False)
    assert f["value"] == pytest.approx(mean, rel=1e-5)


def test_noise_floor_of_two_noisy_halves_matches_their_variance():
    rng = np.random.default_rng(1)
    base = disc(64)
    sigma = 0.02
    m = base > 0
    h1 = np.where(m, base + rng.normal(0, sigma, base.shape), 0)
    h2 = np.where(m, base + rng.normal(0, sigma, base.shape), 0)
    fl = metrics.noise_floor(np.abs(h1), np.abs(h2))
    assert fl["rmse"] == pytest.approx(np.sqrt(2) * sigma, rel=0.1)  # difference of two noisy halves
    assert metrics.significant(0.5, fl["flip"]) and not metrics.significant(fl["flip"] / 2, fl["flip"])


@pytest.mark.parametrize("bad,msg", [(np.full((8, 8, 3), np.nan), "NaN"), (-np.ones((8, 8, 3)), "negative"),
                                     (np.ones((8, 9, 3)), "is")])
def test_bad_input_raises_naming_the_image(bad, msg):
    with pytest.raises(ImageError, match=msg):
        metrics.compare(bad, np.ones((8, 8, 3)), names=("tsm:paper", "mitsuba"))


def test_sphere_flags_nothing_and_concave_shapes_are_flagged():
    s = spec.load(ROOT / "scenes" / "sphere.toml")
    f = concavity.compute(s, scene_geometry(s))
    assert f.flag.sum() == 0 and f.segment_score.max() == 0.0
    u = spec.load(ROOT / "scenes" / "u_block.toml")
    fu = concavity.compute(u, scene_geometry(u))
    assert fu.flagged_fraction > 0.05
    # the flagged pixels lie on the slot side of the block: the lower half of the image, where
    # the slot's floor and inner walls are, not on the far outer sides
    ys, xs = np.nonzero(fu.flag)
    W = fu.flag.shape[1]
    assert abs(xs.mean() - W / 2) < W / 4
    torus = s.model_copy(update={"object": spec.ObjectSpec(primitive="torus", size_mm=10.0, rotation_deg=(60.0, 0.0, 0.0))})
    ft = concavity.compute(torus, scene_geometry(torus))
    assert ft.flag.sum() > 0
