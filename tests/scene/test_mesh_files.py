"""Mesh files as they come from real tools: any text encoding, a byte-order mark, any scale
float64 holds, non-finite vertices, hollow solids, devices and pipes. Each loads as the same
solid or is refused naming what it is; a hollow solid's path-traced reference is checked
against the stock integrator where both apply (eta = 1)."""
import os

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from harness.cli import main
from harness.core.errors import MeshError
from harness.scene import meshes, spec
from harness.scene import case as case_mod


def _obj_text(m: trimesh.Trimesh, scale: float = 1.0, offset: float = 0.0) -> str:
    lines = [f"v {float(x) * scale + offset!r} {float(y) * scale!r} {float(z) * scale!r}" for x, y, z in m.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in m.faces]
    return "\n".join(lines) + "\n"


BOX = trimesh.creation.box(extents=(1.0, 2.0, 3.0))


@pytest.mark.parametrize("what", ["utf-8", "latin-1 comment", "byte-order mark", "scale 1e-30", "scale 1e+30",
                                  "scale 3e-7", "offset 1e6 x its size"])
def test_a_box_loads_as_the_same_closed_box_from_any_file(tmp_path, what):
    scale = {"scale 1e-30": 1e-30, "scale 1e+30": 1e30, "scale 3e-7": 3e-7}.get(what, 1.0)
    text = _obj_text(BOX, scale, 1e6 * 3.0 if what.startswith("offset") else 0.0).encode()
    if what == "latin-1 comment":
        text = "# export\u00e9 par Blender, \u00a9 caf\u00e9\n".encode("latin-1") + text
    if what == "byte-order mark":
        text = b"\xef\xbb\xbf" + text
    p = tmp_path / "box.obj"
    p.write_bytes(text)
    m = meshes.load_file(p)
    rep = meshes.check(m)
    assert rep.closed_volume and rep.triangles == 12 and rep.bodies == 1, rep
    assert np.allclose(m.extents / m.extents.max(), [1 / 3, 2 / 3, 1.0], rtol=1e-9)
    back = meshes.in_file_units(m, m)
    assert np.allclose(back.extents, np.array([1.0, 2.0, 3.0]) * scale, rtol=1e-9)


@pytest.mark.parametrize("bad,named", [("nan", "non-finite"), ("inf", "non-finite"), ("-inf", "non-finite")])
def test_non_finite_vertices_are_named_as_such(tmp_path, bad, named):
    text = _obj_text(BOX).replace("v -0.5", f"v {bad}", 1)
    p = tmp_path / "b.obj"
    p.write_text(text)
    with pytest.raises(MeshError, match=named) as e:
        meshes.load_file(p)
    assert "not closed" not in str(e.value) and "b.obj" in str(e.value)


def test_a_mesh_far_from_its_origin_beyond_float_precision_is_named(tmp_path):
    p = tmp_path / "far.obj"
    p.write_text(_obj_text(BOX, 1.0, 1e13))
    with pytest.raises(MeshError, match="from its origin.*resolves"):
        meshes.load_file(p)


def _hollow(tmp_path, inner_shift=0.0, inner_radius=0.3):
    outer = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=inner_radius)
    inner.apply_translation((inner_shift, 0.0, 0.0))
    inner.invert()
    p = tmp_path / f"hollow{inner_shift}.ply"
    trimesh.util.concatenate([outer, inner]).export(p)
    return p


def test_a_hollow_solid_has_a_cavity_and_bounds_a_medium(tmp_path):
    rep = meshes.check(meshes.load_file(_hollow(tmp_path)))
    assert rep.closed_volume and rep.cavities == 1 and not rep.overlapping and rep.bodies == 2, rep
    r = CliRunner().invoke(main, ["mesh", "check", str(_hollow(tmp_path))])
    assert r.exit_code == 0 and "cavities=1" in r.output and "TSM" in r.output, r.output


def test_an_inward_shell_outside_every_body_is_named_and_refused(tmp_path):
    rep = meshes.check(meshes.load_file(_hollow(tmp_path, inner_shift=2.0)))
    assert not rep.closed_volume and rep.stray_inward == 1 and rep.cavities == 0, rep
    assert any("inside no body" in p for p in rep.problems())


def test_two_separate_solids_are_still_a_closed_volume_and_overlapping_ones_are_not(tmp_path):
    a = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    b = a.copy()
    b.apply_translation((2.0, 0.0, 0.0))
    c = a.copy()
    c.apply_translation((0.5, 0.0, 0.0))
    trimesh.util.concatenate([a, b]).export(tmp_path / "apart.ply")
    trimesh.util.concatenate([a, c]).export(tmp_path / "overlap.ply")
    assert meshes.check(meshes.load_file(tmp_path / "apart.ply")).closed_volume
    assert meshes.check(meshes.load_file(tmp_path / "overlap.ply")).overlapping


def _scene(tmp_path, mesh: str) -> "Path":
    p = tmp_path / "s.toml"
    p.write_text(f'[camera]\norigin_mm = [0.0, 0.0, 40.0]\nresolution = [8, 8]\n[object]\nmesh = {mesh!r}\n'
                 'size_mm = 10.0\n[material]\npreset = "Marble"\n'.replace("'", '"'))
    return p


@pytest.mark.parametrize("kind", ["fifo", "device", "empty name"])
def test_pipes_devices_and_an_empty_name_are_refused_naming_the_key(tmp_path, kind):
    if kind == "fifo":
        os.mkfifo(tmp_path / "pipe.obj")
        name = "pipe.obj"
    else:
        name = "/dev/zero" if kind == "device" else ""
    r = CliRunner().invoke(main, ["render", str(_scene(tmp_path, name)), "--renderer", "tsm",
                                  "-o", str(tmp_path / "o.exr")])
    assert r.exit_code == 2 and "object.mesh" in r.output, r.output
    assert ("not a regular file" in r.output) if kind != "empty name" else ("empty" in r.output), r.output
    assert "Traceback" not in r.output and not (tmp_path / "o.exr").exists()


def test_every_mesh_error_of_a_scene_names_the_key(tmp_path):
    (tmp_path / "nan.obj").write_text(_obj_text(BOX).replace("v -0.5", "v nan", 1))
    with pytest.raises(MeshError, match=r"s\.toml: object\.mesh = 'nan\.obj': .*non-finite"):
        case_mod.scene_geometry(spec.load(_scene(tmp_path, "nan.obj")))


def test_repair_writes_in_the_files_own_units_and_refuses_an_unknown_extension(tmp_path):
    src = tmp_path / "tiny.obj"
    src.write_text(_obj_text(BOX, 1e-30))
    r = CliRunner().invoke(main, ["mesh", "repair", str(src), "-o", str(tmp_path / "afile")])
    assert r.exit_code == 2 and ".ply" in r.output and "Traceback" not in r.output, r.output
    r = CliRunner().invoke(main, ["mesh", "repair", str(src), "-o", str(tmp_path / "fixed.ply")])
    assert r.exit_code == 0, r.output
    out = trimesh.load(tmp_path / "fixed.ply", process=False)
    assert np.allclose(np.sort(out.extents), np.array([1.0, 2.0, 3.0]) * 1e-30, rtol=1e-6)


def test_a_hollow_spheres_reference_agrees_with_the_stock_integrator_at_eta_1(tmp_path):
    """At eta = 1 the refracted-NEE integrator (used for a smooth boundary) and stock
    volpath(mis) (index-matched) must agree region by region on a hollow solid: the light
    leaves the medium at the cavity's wall and re-enters across it. The cavity is not
    negligible: the solid sphere differs from the hollow one by many standard errors."""
    from harness.reference import mitsuba

    inner = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    inner.apply_translation((0.08, 0.1, 0.0))
    inner.invert()
    trimesh.util.concatenate([trimesh.creation.icosphere(subdivisions=3, radius=0.5), inner]).export(tmp_path / "h.ply")
    trimesh.creation.icosphere(subdivisions=3, radius=0.5).export(tmp_path / "solid.ply")

    def scene(mesh, boundary):
        return spec.parse({"object": {"mesh": str(tmp_path / mesh), "size_mm": 10.0},
                           "material": {"sigma_s_prime_per_mm": [0.3, 0.6, 1.0], "sigma_a_per_mm": [0.02, 0.05, 0.1],
                                        "eta": 1.0},
                           "boundary": {"kind": boundary}, "light": {"direction": [0.5, -0.866, 0.0]},
                           "camera": {"origin_mm": [0, 0, 40], "fov_deg": 20.0, "resolution": [20, 20]}})

    a = mitsuba.render(scene("h.ply", "smooth_dielectric"), mitsuba.Budget(spp=384, spp_per_pass=64),
                       cache="off", progress=False)
    b = mitsuba.render(scene("h.ply", "index_matched"), mitsuba.Budget(spp=768, spp_per_pass=128),
                       cache="off", progress=False)
    c = mitsuba.render(scene("solid.ply", "index_matched"), mitsuba.Budget(spp=768, spp_per_pass=128),
                       cache="off", progress=False)
    assert a.sidecar["settings"]["integrator"] == "refracted_nee"
    m = (a.mean.max(-1) > 0) & (b.mean.max(-1) > 0) & (c.mean.max(-1) > 0)
    cols = np.arange(m.shape[1])[None, :]
    for region in (m & (cols < m.shape[1] // 2), m & (cols >= m.shape[1] // 2)):
        assert region.sum() > 40
        da, db = a.mean[region].mean(0), b.mean[region].mean(0)
        sig = np.sqrt(a.variance[region].sum(0) + b.variance[region].sum(0)) / region.sum()
        assert np.all(np.abs(da - db) < 4 * sig), (da, db, sig)
    db, dc = b.mean[m].mean(0), c.mean[m].mean(0)
    sig = np.sqrt(b.variance[m].sum(0) + c.variance[m].sum(0)) / m.sum()
    assert np.max(np.abs(db - dc) / sig) > 6, (db, dc, sig)


@pytest.mark.parametrize("extents", [(1.0, 1.0, 1.0), (6.0, 1.0, 1.0), (1.0, 5.0, 0.5)])
def test_scene_new_frames_any_shape_filling_the_view_without_cutting_it(tmp_path, extents):
    """The camera shows every pixel of the object (no coverage on the border) and its widest
    side fills most of the image (at least 55% of it), whatever the mesh's proportions."""
    from harness.scene import camera

    trimesh.creation.box(extents=extents).export(tmp_path / "m.ply")
    r = CliRunner().invoke(main, ["scene", "new", "--mesh", str(tmp_path / "m.ply"), "--resolution", "64",
                                  "-o", str(tmp_path / "s.toml")])
    assert r.exit_code == 0, r.output
    sc = spec.load(tmp_path / "s.toml")
    cov = camera.pixel_coverage(sc.camera, case_mod.scene_geometry(sc).mesh)
    assert cov[0].max() == 0 and cov[-1].max() == 0 and cov[:, 0].max() == 0 and cov[:, -1].max() == 0
    ys, xs = np.nonzero(cov > 0)
    assert max(xs.max() - xs.min() + 1, ys.max() - ys.min() + 1) >= 0.55 * 64


def test_mesh_check_of_an_open_mesh_names_the_repair(tmp_path):
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    trimesh.Trimesh(box.vertices, box.faces[:-1]).export(tmp_path / "open.ply")
    r = CliRunner().invoke(main, ["mesh", "check", str(tmp_path / "open.ply")])
    assert r.exit_code == 1 and "not closed" in r.output and "tsmh mesh repair" in r.output, r.output
