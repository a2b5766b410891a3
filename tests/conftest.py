from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

def _benchmark_meshes():
    """The folder of the benchmark meshes: the first TSMH_MESH_PATH entry holding horse.ply (the
    Makefile points TSMH_MESH_PATH at the project's shared meshes when they sit beside it)."""
    from harness.core import settings

    for d in settings.mesh_path():
        if (d / "horse.ply").is_file():
            return d
    return None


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
    """The shared context, checked for GL errors before and after the test and reset after it
    (default state, no framebuffer of the test's left bound), so no test sees another's state."""
    from tsm_gl import context

    assert gl_ctx.error == "GL_NO_ERROR"
    yield gl_ctx
    err = gl_ctx.error
    context.idle_framebuffer().use()
    gl_ctx.disable(gl_ctx.DEPTH_TEST | gl_ctx.CULL_FACE | gl_ctx.BLEND)
    assert err == "GL_NO_ERROR"


@pytest.fixture
def shared_meshes():
    d = _benchmark_meshes()
    if d is None:
        pytest.skip("benchmark meshes (horse.ply, stanford-bunny.obj, ...) not on TSMH_MESH_PATH; `make test` sets it "
                    "to the project's shared meshes when they are beside the checkout")
    return d


def tiny_sphere(material="Skin1", res=16, boundary=None, light=(0.7071, -0.7071, 0.0)):
    """The one tiny test scene: a 10 mm sphere lit from the upper left, res x res pixels.
    `material`: a Jensen preset name or a material table; `boundary`: a boundary kind or None."""
    from harness.scene import spec

    mat = {"preset": material} if isinstance(material, str) else material
    d = {"object": {"primitive": "sphere", "size_mm": 10.0}, "material": mat,
         "light": {"direction": list(light)},
         "camera": {"origin_mm": [0, 0, 40], "fov_deg": 18.0, "resolution": [res, res]}}
    if boundary:
        d["boundary"] = {"kind": boundary}
    return spec.parse(d)
