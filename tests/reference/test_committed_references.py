"""The committed references (scenes/references), data-driven: each against a short fresh render
by a per-block z-test with a Sidak correction over the blocks (Mitsuba's render check), every
shipped suite's case present at 2% noise, every profile integral of the default suite current."""
from pathlib import Path

import numpy as np
import pytest

from harness.core import cache, settings
from harness.reference import mitsuba
from harness.scene import spec
from tests.conftest import tiny_sphere

tiny_scene = tiny_sphere   # the reference tests' tiny Skin1 sphere


def _committed_cases():
    """Every scene x material of the shipped suites whose reference is committed: sphere/Skin1 in
    the default run, the others in `make test-slow` (each a minute or more on 2 cores)."""
    from harness.pipeline.suite import load_suite

    out = []
    for suite_name in ("default", "index_matched"):
        suite = load_suite(suite_name)
        for sp in suite.scenes:
            for m in suite.materials or [None]:
                fast = Path(sp).name == "sphere.toml" and m == "Skin1"
                out.append(pytest.param(sp, m, id=f"{suite_name}:{Path(sp).stem}/{m}",
                                        marks=() if fast else pytest.mark.slow))
    return out


@pytest.mark.parametrize("scene_path, material", _committed_cases())
def test_committed_reference_passes_a_z_test_against_a_fresh_render(tmp_path, scene_path, material):
    """Mitsuba's own render check (its test_renders.py), over every committed reference: a z-test
    with Sidak-corrected significance, at most 1% of the tests (and 2) beyond it, of the committed reference against
    a fresh 256 spp render at half its resolution with independent seeds (with a box pixel filter
    a pixel of the half-resolution image has the expectation of the 2 x 2 reference pixels it
    covers, so the reference is averaged 2 x 2: a quarter of the cost of a full-resolution render),
    and the object's sum per channel within 4 standard errors, over the pixels the object covers
    fully (the silhouette band excluded, as in every metric). The z-test runs on blocks of
    BLOCK x BLOCK half-resolution pixels: at 256 spp a high-albedo medium's pixel is skewed (Marble's
    median pixel reads 2% under its mean while the object's sums agree within 0.3%), and a sum of
    pixels is near normal where one pixel is not. On failure the fresh image, the reference and the
    p-values are written as EXRs (as Mitsuba's own RenderingRegressionTest does) and named.
    TSMH_ZTEST_SEED picks another seed for the fresh render (default 7)."""
    from scipy import stats

    from harness.core import images
    from harness.reference.store import DEFAULT as store

    BLOCK = 4
    sc = spec.load(scene_path)
    sc = sc.with_material(material) if material else sc
    ref = store.mitsuba(sc, None, render_missing=False)
    if ref is None:
        pytest.skip(f"committed reference for {sc.name}/{sc.medium.name} not present")
    W, H = sc.camera.resolution
    half = sc.model_copy(update={"camera": sc.camera.model_copy(update={"resolution": (W // 2, H // 2)})})
    fresh = mitsuba.render(half, mitsuba.Budget(spp=256, spp_per_pass=16, seed=int(__import__("os").environ.get("TSMH_ZTEST_SEED", 7))),
                           cache="off", progress=False)
    assert fresh.sidecar["settings"]["rfilter"] == "box"
    ref_mean = ref.mean.reshape(H // 2, 2, W // 2, 2, 3).mean((1, 3))
    ref_var = ref.variance.reshape(H // 2, 2, W // 2, 2, 3).sum((1, 3)) / 16.0
    # the pixels the object covers fully (the metrics' mask, from the geometry, not from either
    # render: selecting by a render's own samples biases the silhouette's half-covered pixels)
    from harness.scene.case import Case

    m = Case.of(half).coverage >= 0.999

    def blocks(img):   # sums over BLOCK x BLOCK pixels of the object
        h, w = (H // 2) // BLOCK * BLOCK, (W // 2) // BLOCK * BLOCK
        x = np.where(m[..., None], img, 0.0)[:h, :w]
        return x.reshape(h // BLOCK, BLOCK, w // BLOCK, BLOCK, 3).sum((1, 3))

    diff, var = blocks(fresh.mean) - blocks(ref_mean), blocks(fresh.variance) + blocks(ref_var)
    lit = var.max(-1) > 0
    z = diff[lit] / np.sqrt(np.maximum(var[lit], 1e-30))
    p = 2 * stats.norm.sf(np.abs(z))
    alpha = 1 - (1 - 0.01) ** (1 / p.size)  # Sidak
    z_sum = (fresh.mean[m].sum(0) - ref_mean[m].sum(0)) / np.sqrt(fresh.variance[m].sum(0) + ref_var[m].sum(0))
    # at most 1% of the blocks beyond the threshold, and never fewer than 2 allowed: a 64 x 64
    # reference has about 100 block tests, and Ketchup's heavy tails put 2 beyond it at one of
    # three seeds tried (7; 8 and 9 had none) while its sums agreed within 0.4 standard errors
    fails = int((p <= alpha).sum())
    ok = fails <= max(2, int(0.01 * p.size)) and np.all(np.abs(z_sum) < 4.0)
    if not ok:
        pmap = np.ones(ref_mean.shape, np.float32)
        zp = 2 * stats.norm.sf(np.abs(fresh.mean[m] - ref_mean[m]) / np.sqrt(np.maximum(fresh.variance[m] + ref_var[m], 1e-30)))
        pmap[m] = zp
        for name, img in (("fresh", fresh.mean), ("reference", ref_mean), ("p_value", pmap)):
            images.write_exr(tmp_path / f"ztest-{name}.exr", img)
    assert ok, (f"{sc.name}/{sc.medium.name}: z-test failed: {fails} of {p.size} block tests beyond the Sidak "
                f"threshold (at most {max(2, int(0.01 * p.size))}), "
                f"object sums' z {np.round(z_sum, 2).tolist()} (need |z| < 4); "
                f"see {tmp_path}/ztest-{{fresh,reference,p_value}}.exr")


@pytest.mark.parametrize("suite_name", ["default", "index_matched"])
def test_every_case_of_the_shipped_suites_has_a_committed_reference_at_two_percent(suite_name):
    """The README promises that the shipped suites wait for no path tracer: every scene x material
    of `default` and `index_matched` has a committed reference (looked up only in
    scenes/references, at the scene file's own resolution) with relative noise <= 2%. A scene
    file whose resolution or medium changes without `tsmh references build` fails here."""
    from harness.pipeline.suite import load_suite
    from harness.reference.store import ReferenceStore

    suite = load_suite(suite_name)
    committed = ReferenceStore(cache.COMMITTED_ROOT)
    missing = []
    for sp in suite.scenes:
        base = spec.load(sp)
        for m in suite.materials or [None]:
            sc = base.with_material(m) if m else base
            ref = committed.mitsuba(sc, None, render_missing=False)
            if ref is None or ref.sidecar["relative_noise"] > 0.02 or list(ref.mean.shape[:2]) != list(
                    sc.camera.resolution)[::-1]:
                missing.append(f"{sc.name}/{sc.medium.name}" + ("" if ref is None else
                               f" ({ref.sidecar['relative_noise']:.2%} noise, {ref.mean.shape[1]}x{ref.mean.shape[0]})"))
    assert not missing, (f"no committed reference at <= 2% for {missing}; run `tsmh references build --suite "
                         f"{suite_name} --into scenes/references --target-noise 0.02`")


def test_every_profile_integral_of_the_default_suite_is_committed_and_current():
    """The README promises that the default report renders no diffusion-profile integral: every
    scene x material x profile of the ladder has a committed entry under scenes/references, found
    by the very key the report asks the store for (`ReferenceStore.dipole_key`, which holds the
    integrator's RENDERER_VERSION and the scene's content hash). A change to the profile or
    dipole code that changes the key fails here, naming the cases to re-render and copy."""
    from harness.pipeline.compare import ladder_profiles
    from harness.pipeline.suite import load_suite
    from harness.reference.store import ReferenceStore

    suite = load_suite("default")
    missing = []
    for sp in suite.scenes:
        base = spec.load(sp)
        for m in suite.materials or [None]:
            sc = base.with_material(m) if m else base
            w, h = sc.camera.resolution
            for p in ladder_profiles(suite.profiles):
                key = ReferenceStore.dipole_key(sc, suite.dipole_samples, 0, p, None,
                                                None if suite.dipole_samples is not None else settings.DIPOLE_TARGET_NOISE)
                if cache.load(key, cache.COMMITTED_ROOT, shapes={k: (h, w, 3) for k in ("mean", "var", "h0", "h1")}) is None:
                    missing.append(f"{sc.name}/{sc.medium.name}/{p}")
    assert not missing, (f"no committed profile integral for {missing}: run `make report` with an empty "
                         "TSMH_CACHE, copy the new dipole entries from it into scenes/references and delete the stale ones")
