"""External renderers: a user's own method, run as a command, measured like a TSM variant.

The protocol (version `tsmh-external/1`, README "Validate your own method"):

1. The harness writes a work folder with `scene.json` (the resolved scene, below) and `mesh.ply`
   (the object in world space, mm, outward counter-clockwise winding, per-vertex shading normals;
   vertices are split along sharp edges so a box's faces stay flat).
2. It runs the user's command, a template with placeholders `{scene_json}`, `{out_exr}`,
   `{out_json}`, `{workdir}` and `{python}` (this interpreter), split like a shell line
   (`shlex`) but never run through a shell. Working folder: where the command was declared (the
   suite file's folder, or the folder `tsmh` ran in). When the command exits (or times out), every
   process it started and left running is killed: its process group, and any descendant that
   carries its TSMH_RENDER_TOKEN environment variable (also after setsid).
3. It reads back `{out_exr}`: an OpenEXR file of linear float radiance, the camera's resolution,
   row 0 at the top, channels R, G, B and optionally A (the pixel's coverage of the object, 0..1),
   every value finite, >= 0 and at most 1000 x the light's irradiance. Its coverage (A, else its
   non-zero pixels) is compared with the scene's: a flipped or mirrored image is refused, a
   disagreement is said in the record; and
   an optional `{out_json}` sidecar: `frame_ms` (the method's own frame time, ms in (0, 1 day];
   without it, the process's wall time is used and said to be), `pass_ms` ({pass: ms}), `device`
   (a string), `settings` (an object). A field of the wrong type is an error naming it.

Radiance is in the harness's unit: the light's `irradiance` is the irradiance on a surface facing
it, and a white Lambertian surface facing the light would have radiance irradiance / pi.

In-process plugins are Python callables registered in the entry-point group `tsmh.renderers`:
`render(scene_doc: dict, workdir: Path) -> (image (H, W, 3|4) float array, sidecar dict)`, with
the same document and the same checks.
"""
from __future__ import annotations

import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.core import names
from harness.core.errors import HarnessError
from harness.methods.external_checks import (RendererError, _sidecar, check_coverage,  # noqa: F401  (the protocol's API)
                                             check_image, check_radiance, check_sidecar, read_output_image)
from harness.methods.external_process import TOKEN_VAR, _running, _start_failure, adopting_orphans, reap
from harness.methods.external_protocol import SceneDocument
from harness.physics import optics
from harness.scene import camera, camera as cammod, spec as spec_mod
from harness.scene.case import scene_geometry
from harness.scene import case as case_mod

PROTOCOL = "tsmh-external/1"
PLUGIN_GROUP = "tsmh.renderers"
PLACEHOLDERS = ("scene_json", "out_exr", "out_json", "workdir", "python")
DEFAULT_TIMEOUT_S = 600.0


# ------------------------------------------------------------------ the scene document


def derived_optics(m, eta: float) -> dict:
    """The quantities a diffusion method needs, per channel (R, G, B), from the material."""
    sp, sa = np.asarray(m.sigma_s_prime_per_mm, float), np.asarray(m.sigma_a_per_mm, float)
    A = float(optics.A_of_eta(eta))
    alb = optics.albedo_prime(sp, sa)
    return {
        "sigma_t_prime_per_mm": optics.sigma_t_prime(sp, sa).tolist(),
        "albedo_prime": alb.tolist(),
        "sigma_tr_per_mm": optics.sigma_tr(sp, sa).tolist(),
        "mean_free_path_mm": optics.mean_free_path_mm(sp, sa).tolist(),
        "z_r_mm": optics.z_r_mm(sp, sa).tolist(),
        "z_v_mm": optics.z_v_mm(sp, sa, eta).tolist(),
        "F_dr": float(optics.F_dr(eta)), "A": A,
        "rd_total": optics.rd_total(alb, A).tolist(),
        "schlick_F0": float(optics.schlick_F0(eta)),
        "notes": "classical dipole (Jensen et al. 2001): Rd(r) from z_r, z_v, sigma_tr, albedo_prime; "
                 "rd_total = its integral over the plane; Fresnel as Schlick with F0 (the harness's TSM and dipole)",
    }


def scene_document(scene, geom, workdir: Path) -> dict:
    """Write `mesh.ply` into `workdir` and return the resolved scene as the protocol's JSON."""
    import trimesh

    ply = workdir / "mesh.ply"
    mesh = trimesh.Trimesh(geom.vertices_mm, geom.faces, vertex_normals=geom.normals, process=False)
    ply.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="binary", vertex_normal=True))
    cam = scene.camera
    lo, hi = geom.mesh.bounds
    dist = [float(np.linalg.norm(np.asarray(cam.origin_mm) - c)) for c in
            (np.array([x, y, z]) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2]))]
    near, far = max(min(dist) * 0.5, 1e-3), max(dist) * 2.0
    eta = scene.eta_effective
    m = scene.medium

    # built through the protocol's model: what is written is what `tsmh external schema` says
    return SceneDocument.model_validate({
        "protocol": PROTOCOL,
        "units": {"length": "mm", "coefficients": "1/mm", "radiance": "relative to the light's irradiance "
                  "(a white Lambertian surface facing the light has radiance irradiance / pi)"},
        "scene": {"name": scene.name, "hash": case_mod.content_hash(scene), "source": spec_mod.source_file(scene)},
        "geometry": {"ply": str(ply), "vertex_count": int(len(geom.vertices_mm)), "face_count": int(len(geom.faces)),
                     "bounds_mm": [lo.tolist(), hi.tolist()], "source": geom.source,
                     "winding": "counter-clockwise seen from outside; per-vertex shading normals"},
        "camera": {"origin_mm": list(cam.origin_mm), "target_mm": list(cam.target_mm), "up": list(cam.up),
                   "fov_deg": cam.fov_deg, "fov_axis": "vertical", "resolution": list(cam.resolution),
                   "view_matrix": cammod.view_matrix(cam).tolist(),
                   "projection_matrix": cammod.projection_matrix(cam, near, far).tolist(),
                   "near_mm": near, "far_mm": far,
                   "conventions": "right-handed, +y up; matrices row-major, column vectors (OpenGL); "
                                  "image row 0 at the top, pixel centres at half-integers"},
        "light": {"type": "directional", "direction": list(scene.light.direction),
                  "direction_means": "the direction the light travels",
                  "irradiance": list(scene.light.irradiance)},
        "material": {"name": m.name, "sigma_s_prime_per_mm": list(m.sigma_s_prime_per_mm),
                     "sigma_a_per_mm": list(m.sigma_a_per_mm), "eta": m.eta, "eta_effective": eta,
                     "derived": derived_optics(m, eta)},
        "boundary": scene.boundary.model_dump(mode="json"),
    }).model_dump(mode="json")


# ------------------------------------------------------------------ reading the output


# ------------------------------------------------------------------ renderers


@dataclass(frozen=True)
class ExternalRenderer:
    """A user command that renders a scene document to an EXR (the module docstring)."""

    name: str
    command: str
    timeout_s: float = DEFAULT_TIMEOUT_S
    cwd: str = field(default_factory=os.getcwd)
    declared_in: str = "--renderer-cmd"

    def __post_init__(self):
        names.check(self.name, f"{self.declared_in}: renderer name")
        try:
            parts = shlex.split(self.command)
        except ValueError as e:
            raise HarnessError(f"{self.declared_in}: renderer {self.name}: command {self.command!r}: {e}") from None
        if not parts:
            raise HarnessError(f"{self.declared_in}: renderer {self.name}: empty command")
        for p in parts:
            try:
                p.format(**{k: "" for k in PLACEHOLDERS})
            except (KeyError, IndexError, ValueError) as e:
                raise HarnessError(f"{self.declared_in}: renderer {self.name}: command part {p!r}: unknown placeholder "
                                   f"{e}; known: {', '.join('{' + k + '}' for k in PLACEHOLDERS)}") from None
        if "{out_exr}" not in self.command:
            raise HarnessError(f"{self.declared_in}: renderer {self.name}: the command must contain {{out_exr}} "
                               "(where it writes its image) and should contain {scene_json}")
        if not (self.timeout_s > 0 and math.isfinite(self.timeout_s)):
            raise HarnessError(f"{self.declared_in}: renderer {self.name}: timeout_s must be > 0")

    def settings(self) -> dict:
        return {"command": self.command, "timeout_s": self.timeout_s}

    def argv(self, workdir: Path) -> list[str]:
        vals = {"scene_json": str(workdir / "scene.json"), "out_exr": str(workdir / "out.exr"),
                "out_json": str(workdir / "out.json"), "workdir": str(workdir), "python": sys.executable}
        return [p.format(**vals) for p in shlex.split(self.command)]

    def render(self, scene, geom) -> tuple[np.ndarray, np.ndarray | None, dict]:
        """(rgb, coverage, sidecar) of one scene, or RendererError."""
        with tempfile.TemporaryDirectory(prefix=f"tsmh-{self.name}-") as tmp:
            wd = Path(tmp)
            doc = scene_document(scene, geom, wd)
            (wd / "scene.json").write_text(json.dumps(doc, indent=2))
            argv = self.argv(wd)
            t0 = time.perf_counter()
            token = f"{os.getpid()}-{time.monotonic_ns()}-{self.name}"
            err_path = wd / "stderr.txt"
            # output to files, not pipes: a child the command leaves behind (in its group, or
            # escaped by setsid) would hold a pipe open and keep the harness waiting on it
            with open(wd / "stdout.txt", "wb") as fo, open(err_path, "wb") as fe, adopting_orphans():
                proc, timed_out = None, False
                try:   # guarded from before the start: a signal during Popen still reaps what it started
                    proc = subprocess.Popen(argv, cwd=self.cwd, stdout=fo, stderr=fe, stdin=subprocess.DEVNULL,
                                            start_new_session=True, env={**os.environ, TOKEN_VAR: token})
                    _running.add(proc.pid)
                    proc.wait(timeout=self.timeout_s)
                except OSError as e:
                    raise RendererError(self.name, _start_failure(argv, self.cwd, e)) from None
                except subprocess.TimeoutExpired:
                    timed_out = True
                except BaseException:   # an interrupt or SIGTERM: the command's whole tree goes with us
                    reap(proc.pid if proc else None, token)
                    if proc:
                        proc.wait()
                        _running.discard(proc.pid)
                    raise
                wall_ms = (time.perf_counter() - t0) * 1e3
                left = reap(proc.pid, token)
                proc.wait()
                _running.discard(proc.pid)
            err = err_path.read_text(errors="replace")
            if left:
                err += f"\n(tsmh: killed {left} process(es) the command left running)"
            out = wd / "out.exr"
            if timed_out and not out.exists():
                raise RendererError(self.name, f"timed out after {self.timeout_s:g} s (raise timeout_s, or make "
                                    "it faster)", err) from None
            if timed_out:
                raise RendererError(self.name, f"did not exit within {self.timeout_s:g} s although its image was "
                                    "written: end the command when its image is done", err)
            if proc.returncode != 0:
                raise RendererError(self.name, f"exited with status {proc.returncode}: {shlex.join(argv)}", err)
            if not out.exists():
                raise RendererError(self.name, f"exited 0 but wrote no image at {{out_exr}} ({out.name})", err)
            img = read_output_image(self.name, out, err)
            rgb, cov = check_image(self.name, img, scene.camera.resolution, err)
            check_radiance(self.name, rgb, scene.light.irradiance, err)
            sc = _sidecar(self.name, wd / "out.json", err)
            if left:
                sc = {**sc, "processes_left_running": left}
        return rgb, cov, _timed(sc, wall_ms)


def _timed(sc: dict, wall_ms: float) -> dict:
    sc = dict(sc)
    if sc.get("frame_ms") is None:
        sc["frame_ms"] = wall_ms
        sc["frame_ms_source"] = "process wall time (start-up and I/O included; no frame_ms in its sidecar)"
    else:
        sc.setdefault("frame_ms_source", "the renderer's own sidecar")
    return sc


@dataclass(frozen=True)
class PluginRenderer:
    """An in-process renderer from the `tsmh.renderers` entry-point group."""

    name: str
    target: str          # "module:function", for the record

    def settings(self) -> dict:
        return {"entry_point": self.target}

    def render(self, scene, geom):
        from importlib.metadata import entry_points

        eps = {e.name: e for e in entry_points(group=PLUGIN_GROUP)}
        try:
            fn = eps[self.name].load()
        except Exception as e:   # a broken plugin is the user's to fix: name it
            raise RendererError(self.name, f"cannot load entry point {self.target} ({type(e).__name__}: {e})") from None
        with tempfile.TemporaryDirectory(prefix=f"tsmh-{self.name}-") as tmp:
            wd = Path(tmp)
            doc = scene_document(scene, geom, wd)
            t0 = time.perf_counter()
            try:
                out = fn(doc, wd)
                img, sc = out
            except Exception as e:
                import traceback

                raise RendererError(self.name, f"raised {type(e).__name__}: {e}", traceback.format_exc()) from None
            wall_ms = (time.perf_counter() - t0) * 1e3
        rgb, cov = check_image(self.name, img, scene.camera.resolution)
        check_radiance(self.name, rgb, scene.light.irradiance)
        if not isinstance(sc, dict):
            raise RendererError(self.name, f"returned a sidecar of type {type(sc).__name__}; give a dict")
        return rgb, cov, _timed(check_sidecar(self.name, sc, "its sidecar"), wall_ms)


def plugins() -> dict[str, PluginRenderer]:
    """Every installed in-process renderer, by entry-point name."""
    from importlib.metadata import entry_points

    # a plugin whose entry-point name cannot name a file is not offered (it could not be written)
    return {e.name: PluginRenderer(e.name, e.value) for e in entry_points(group=PLUGIN_GROUP)
            if names.problem(e.name) is None}


def parse_cli(decl: str, cwd: str | None = None, timeout_s: float = DEFAULT_TIMEOUT_S) -> ExternalRenderer:
    """`NAME=command template` from `--renderer-cmd`."""
    name, sep, cmd = decl.partition("=")
    if not sep:
        raise HarnessError(f"--renderer-cmd {decl!r}: give NAME=\"command {{scene_json}} {{out_exr}}\"")
    return ExternalRenderer(name.strip(), cmd.strip(), timeout_s, cwd or os.getcwd())


def check_renderer(command: str, timeout_s: float = 120.0, cwd: str | None = None, resolution: int = 24) -> dict:
    """`tsmh external check`: run a renderer command once on a small off-centre sphere (its
    silhouette is asymmetric, so a flipped or mirrored image shows) and say what the harness
    makes of it: image size and channels, radiance range, coverage agreement and orientation,
    timing. RendererError when the image would be refused in a comparison."""
    sc = spec_mod.parse({"name": "external_check", "object": {"primitive": "sphere", "size_mm": 10.0},
                         "material": {"preset": "Skin1"}, "boundary": {"kind": "smooth_dielectric"},
                         "light": {"direction": [0.7071, -0.7071, 0.0]},
                         "camera": {"origin_mm": [0.0, 0.0, 40.0], "target_mm": [4.0, 3.0, 0.0], "fov_deg": 18.0,
                                    "resolution": [resolution, resolution]}})
    geom = scene_geometry(sc)
    r = ExternalRenderer("check", command, timeout_s, cwd or os.getcwd(), "external check")
    t0 = time.perf_counter()
    rgb, cov, side = r.render(sc, geom)
    wall = time.perf_counter() - t0
    truth = camera.pixel_coverage(sc.camera, geom.mesh)
    c = check_coverage("check", rgb, cov, truth)
    obj = truth >= 0.5
    return {"resolution": [int(rgb.shape[1]), int(rgb.shape[0])], "alpha": cov is not None,
            "radiance_max": float(rgb.max()), "radiance_mean_on_object": float(rgb[obj].mean()) if obj.any() else None,
            "background_max": float(rgb[truth == 0].max()) if (truth == 0).any() else None,
            "coverage": c, "wall_s": wall, "frame_ms": side.get("frame_ms"),
            "frame_ms_source": side.get("frame_ms_source"), "processes_left_running": side.get("processes_left_running", 0)}
