from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED_MESHES = ROOT.parent / "shared" / "meshes"


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    """Every test gets its own reference cache (committed references are still readable)."""
    monkeypatch.setenv("TSMH_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="session")
def gl_ctx():
    """The only place tests get a GL context (tsm_gl.context creates it once)."""
    from tsm_gl import context

    return context.get_context()


@pytest.fixture
def gl(gl_ctx):
    assert gl_ctx.error == "GL_NO_ERROR"
    yield gl_ctx
    assert gl_ctx.error == "GL_NO_ERROR"


@pytest.fixture
def shared_meshes():
    if not SHARED_MESHES.is_dir():
        pytest.skip(f"test meshes not present ({SHARED_MESHES}); they live in the project's shared folder")
    return SHARED_MESHES


def tiny_sphere(material="Skin1", res=16, boundary=None, light=(0.7071, -0.7071, 0.0)):
    """The one tiny test scene: a 10 mm sphere lit from the upper left, res x res pixels.
    `material`: a Jensen preset name or a material table; `boundary`: a boundary kind or None."""
    from harness import spec

    mat = {"preset": material} if isinstance(material, str) else material
    d = {"object": {"primitive": "sphere", "size_mm": 10.0}, "material": mat,
         "light": {"direction": list(light)},
         "camera": {"origin_mm": [0, 0, 40], "fov_deg": 18.0, "resolution": [res, res]}}
    if boundary:
        d["boundary"] = {"kind": boundary}
    return spec.parse(d)
