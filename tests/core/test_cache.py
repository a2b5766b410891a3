"""The reference cache (harness/core/cache.py): entries reused and refined, corrupt or foreign
entries refused, an interrupted render, kill -9 and a full disk survived, and no entry claims
more than its arrays hold."""
import warnings

import numpy as np
import pytest

from harness.core import cache
from harness.reference import entries, mitsuba
from tests.conftest import tiny_sphere

tiny_scene = tiny_sphere   # the reference tests' tiny Skin1 sphere


def test_cache_reuse_refinement_and_corruption(tmp_path):
    sc = tiny_scene()
    root = tmp_path / "c"
    r1 = mitsuba.render(sc, mitsuba.Budget(spp=32, spp_per_pass=16), progress=False, cache_root=root)
    assert r1.sidecar["spp"] == 32 and r1.sidecar["passes"] == 2
    r2 = mitsuba.render(sc, mitsuba.Budget(spp=32, spp_per_pass=16), progress=False, cache_root=root)
    np.testing.assert_array_equal(r1.mean, r2.mean)  # reused, nothing rendered
    r3 = mitsuba.render(sc, mitsuba.Budget(spp=64, spp_per_pass=16), progress=False, cache_root=root)
    assert r3.sidecar["spp"] == 64 and r3.sidecar["passes"] == 4 and r3.sidecar["seeds"][:2] == r1.sidecar["seeds"]
    key = entries.mitsuba_key(sc, mitsuba.choose_settings(sc))
    npz = root / f"{key}.npz"
    npz.write_bytes(npz.read_bytes()[:-50])  # truncated, as by a crash of a non-atomic writer
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert cache.load(key, root) is None
    assert any("corrupt" in str(x.message) for x in w)
    r4 = mitsuba.render(sc, mitsuba.Budget(spp=16, spp_per_pass=16), progress=False, cache_root=root)
    assert r4.sidecar["spp"] == 16


def test_interrupted_render_leaves_a_valid_cache(tmp_path, monkeypatch):
    sc = tiny_scene()
    root = tmp_path / "c"
    import mitsuba as mi

    calls = {"n": 0}
    real = mi.render

    def dying(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    mitsuba.set_mitsuba_variant(mitsuba.choose_mitsuba_variant())
    monkeypatch.setattr(mi, "render", dying)
    with pytest.raises(KeyboardInterrupt):
        mitsuba.render(sc, mitsuba.Budget(spp=64, spp_per_pass=16), progress=False, cache_root=root)
    monkeypatch.setattr(mi, "render", real)
    hit = cache.load(entries.mitsuba_key(sc, mitsuba.choose_settings(sc)), root)
    assert hit is not None and int(hit[0]["passes"]) == 2  # the two finished passes survived
    assert not list(root.glob(".*"))  # no temporary files left


def test_cache_never_hands_back_an_entry_of_another_shape_or_with_nan(tmp_path):
    sc = tiny_scene(res=16)
    root = tmp_path / "c"
    mitsuba.render(sc, mitsuba.Budget(spp=32, spp_per_pass=16), progress=False, cache_root=root)
    key = entries.mitsuba_key(sc, mitsuba.choose_settings(sc))
    arrays, meta = cache.load(key, root)
    big = sc.model_copy(update={"camera": sc.camera.model_copy(update={"resolution": (32, 32)})})
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert cache.load(key, root, shapes=entries.accumulator_shapes(big)) is None
    assert any("shape" in str(x.message) for x in w)
    arrays["s2"] = arrays["s2"].copy()
    arrays["s2"][0, 0, 0] = np.nan
    cache.store(key, arrays, meta, root)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert cache.load(key, root) is None
    assert any("NaN" in str(x.message) for x in w)


def test_kill_9_between_the_entry_and_its_metadata_copy_keeps_every_pass(tmp_path):
    """SIGKILL after an entry is written and before its readable .json copy: the entry is one
    file, so the rerun finds every checkpointed pass (with two files, the rerun called the entry
    corrupt and started from 0 spp)."""
    import os
    import subprocess
    import sys

    scene = tmp_path / "tiny.toml"
    from harness.scene import spec

    scene.write_text(spec.dump(tiny_scene()))
    cache_dir = tmp_path / "cache"
    env = dict(os.environ, TSMH_CACHE=str(cache_dir), TSMH_FAULT="cache-json-copy")
    cmd = [sys.executable, "-m", "harness", "render", str(scene), "--renderer", "mitsuba", "--spp", "32",
           "-o", str(tmp_path / "o.exr")]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == -9, p.stderr[-2000:]
    key = entries.mitsuba_key(tiny_scene(), mitsuba.choose_settings(tiny_scene()))
    hit = cache.load(key, cache_dir)
    assert hit is not None and int(hit[0]["passes"]) >= 1
    assert not (cache_dir / f"{key}.json").exists()          # the copy was never written
    env.pop("TSMH_FAULT")
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    assert int(cache.load(key, cache_dir)[0]["passes"]) >= 2 and (cache_dir / f"{key}.json").exists()


def test_an_entry_cannot_claim_more_than_it_holds(tmp_path):
    """A hand-edited metadata copy (spp 1e9, noise 1e-9) changes nothing: the metadata read is
    the one inside the entry, and what is reported (spp, passes, noise) comes from the arrays."""
    import json

    from harness.reference.store import ReferenceStore

    sc = tiny_scene()
    root = tmp_path / "c"
    r = mitsuba.render(sc, mitsuba.Budget(spp=32, spp_per_pass=16), progress=False, cache_root=root)
    key = entries.mitsuba_key(sc, mitsuba.choose_settings(sc))
    side = root / f"{key}.json"
    side.write_text(json.dumps(dict(json.loads(side.read_text()), spp=10**9, relative_noise=1e-9)))
    got = ReferenceStore(root).mitsuba(sc)
    assert got.sidecar["spp"] == 32 and got.sidecar["relative_noise"] == pytest.approx(r.sidecar["relative_noise"])
    # an entry of the older two-file format, its json edited: the arrays still decide
    arrays, meta = cache.load(key, root)
    import hashlib
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    (root / f"{key}.npz").write_bytes(buf.getvalue())
    side.write_text(json.dumps(dict(meta, spp=10**9, relative_noise=1e-9,
                                    npz_sha256=hashlib.sha256(buf.getvalue()).hexdigest())))
    got = ReferenceStore(root).mitsuba(sc)
    assert got.sidecar["spp"] == 32 and got.sidecar["relative_noise"] > 1e-3


@pytest.mark.parametrize("target", ["render", "report"])
def test_a_full_disk_is_named_and_leaves_no_partial_files(tmp_path, monkeypatch, target):
    """ENOSPC on every write (as on a full 2 MB tmpfs): exit 2 with a message naming the path and
    the fix, no traceback, no temporary files, and no image without its sidecar."""
    import errno
    import pathlib

    from click.testing import CliRunner

    from harness.cli import main
    from harness.scene import spec

    scene = tmp_path / "tiny.toml"
    scene.write_text(spec.dump(tiny_scene()))
    out = tmp_path / "out"
    out.mkdir()
    real_bytes, real_text = pathlib.Path.write_bytes, pathlib.Path.write_text

    def full(real):
        def write(self, *a, **k):
            if str(self).startswith(str(out)):
                raise OSError(errno.ENOSPC, "No space left on device", str(self))
            return real(self, *a, **k)
        return write

    monkeypatch.setattr(pathlib.Path, "write_bytes", full(real_bytes))
    monkeypatch.setattr(pathlib.Path, "write_text", full(real_text))
    monkeypatch.setenv("TSMH_CACHE", str(out / "cache"))
    if target == "render":
        args = ["render", str(scene), "--renderer", "dipole", "--samples", "200", "-o", str(out / "o.exr")]
    else:
        suite = tmp_path / "s.toml"
        suite.write_text('scenes = ["tiny.toml"]\nvariants = ["paper"]\nreference_spp = 8\ndipole_samples = 200\n')
        args = ["report", "--suite", str(suite), "--out", str(out / "rep"), "--history", str(tmp_path / "h.sqlite")]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "No space left on device" in r.output and "free space" in r.output and str(out) in r.output, r.output
    files = [q for q in out.rglob("*") if q.is_file()]
    assert not [q for q in files if q.name.startswith(".")], files
    assert not [q for q in files if q.suffix == ".exr" and not q.with_suffix(".json").exists()
                and not q.name.endswith((".var.exr", ".flip.exr"))], files
