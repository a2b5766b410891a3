"""External renderers: a user's own method, run as a command, measured like a TSM variant.

The protocol (version `tsmh-external/1`, README "Validate your own method"):

1. The harness writes a work folder with `scene.json` (the resolved scene, below) and `mesh.ply`
   (the object in world space, mm, outward counter-clockwise winding, per-vertex shading normals;
   vertices are split along sharp edges so a box's faces stay flat).
2. It runs the user's command, a template with placeholders `{scene_json}`, `{out_exr}`,
   `{out_json}`, `{workdir}` and `{python}` (this interpreter), split like a shell line
   (`shlex`) but never run through a shell. Working folder: where the command was declared (the
   suite file's folder, or the folder `tsmh` ran in). A timeout kills the whole process group.
3. It reads back `{out_exr}`: linear float radiance, the camera's resolution, row 0 at the top,
   RGB or RGBA (A = the pixel's coverage of the object, 0..1), every value finite and >= 0; and
   an optional `{out_json}` sidecar: `frame_ms` (the method's own frame time; without it, the
   process's wall time is used and said to be), `pass_ms` ({pass: ms}), `device`, `settings`.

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
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness import camera as cammod
from harness import optics
from harness.errors import HarnessError

PROTOCOL = "tsmh-external/1"
PLUGIN_GROUP = "tsmh.renderers"
PLACEHOLDERS = ("scene_json", "out_exr", "out_json", "workdir", "python")
DEFAULT_TIMEOUT_S = 600.0
STDERR_TAIL_LINES = 15


class RendererError(HarnessError):
    """An external renderer failed; the message names it and shows the tail of its stderr."""

    def __init__(self, renderer: str, what: str, stderr: str = ""):
        tail = "\n".join(stderr.strip().splitlines()[-STDERR_TAIL_LINES:])
        msg = f"renderer {renderer}: {what}"
        if tail:
            msg += "\n  --- last lines of its stderr ---\n  " + tail.replace("\n", "\n  ")
        super().__init__(msg)
        self.renderer, self.what, self.stderr_tail = renderer, what, tail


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

    from harness import spec as spec_mod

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
    return {
        "protocol": PROTOCOL,
        "units": {"length": "mm", "coefficients": "1/mm", "radiance": "relative to the light's irradiance "
                  "(a white Lambertian surface facing the light has radiance irradiance / pi)"},
        "scene": {"name": scene.name, "hash": spec_mod.content_hash(scene), "source": spec_mod.source_file(scene)},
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
    }


# ------------------------------------------------------------------ reading the output

def check_image(renderer: str, img, resolution, stderr: str = "", what: str = "its image") -> tuple:
    """(rgb (H, W, 3) float32, coverage (H, W) or None), or RendererError naming what is wrong."""
    W, H = resolution
    a = np.asarray(img, dtype=np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[:2] != (H, W):
        raise RendererError(renderer, f"{what} is {a.shape[1] if a.ndim >= 2 else '?'} x {a.shape[0]}"
                            f" pixels; the camera is {W} x {H} (scene.json camera.resolution)", stderr)
    if a.shape[2] not in (3, 4):
        raise RendererError(renderer, f"{what} has {a.shape[2]} channels; give RGB or RGBA (A = coverage)", stderr)
    bad = ~np.isfinite(a)
    if bad.any():
        raise RendererError(renderer, f"{what} has {int(bad.any(-1).sum())} pixels with NaN or inf", stderr)
    if (a < 0).any():
        raise RendererError(renderer, f"{what} has {int((a < 0).any(-1).sum())} pixels with negative values "
                            f"(min {float(a.min()):.3g}); radiance is >= 0", stderr)
    cov = None
    if a.shape[2] == 4:
        cov = a[..., 3]
        if (cov > 1.0 + 1e-4).any():
            raise RendererError(renderer, f"{what}: alpha (coverage) above 1 (max {float(cov.max()):.3g})", stderr)
    return np.ascontiguousarray(a[..., :3]), cov


def _sidecar(renderer: str, path: Path, stderr: str) -> dict:
    if not path.exists():
        return {}
    try:
        d = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RendererError(renderer, f"its sidecar {path.name} is not JSON ({e})", stderr) from None
    if not isinstance(d, dict):
        raise RendererError(renderer, f"its sidecar {path.name} must be a JSON object", stderr)
    fm = d.get("frame_ms")
    if fm is not None and not (isinstance(fm, (int, float)) and math.isfinite(fm) and fm > 0):
        raise RendererError(renderer, f"its sidecar's frame_ms must be a positive number (got {fm!r})", stderr)
    return d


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
        from harness import names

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
        from harness import images

        with tempfile.TemporaryDirectory(prefix=f"tsmh-{self.name}-") as tmp:
            wd = Path(tmp)
            doc = scene_document(scene, geom, wd)
            (wd / "scene.json").write_text(json.dumps(doc, indent=2))
            argv = self.argv(wd)
            t0 = time.perf_counter()
            try:
                proc = subprocess.Popen(argv, cwd=self.cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        text=True, start_new_session=True)
            except OSError as e:
                raise RendererError(self.name, f"cannot start {argv[0]!r} ({e.strerror or e}; working folder "
                                    f"{self.cwd})") from None
            try:
                _, err = proc.communicate(timeout=self.timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                _, err = proc.communicate()
                raise RendererError(self.name, f"timed out after {self.timeout_s:g} s (raise timeout_s, or make "
                                    "it faster)", err) from None
            wall_ms = (time.perf_counter() - t0) * 1e3
            if proc.returncode != 0:
                raise RendererError(self.name, f"exited with status {proc.returncode}: {shlex.join(argv)}", err)
            out = wd / "out.exr"
            if not out.exists():
                raise RendererError(self.name, f"exited 0 but wrote no image at {{out_exr}} ({out.name})", err)
            try:
                img = images.read_exr(out)
            except HarnessError as e:
                raise RendererError(self.name, f"its image is not a readable EXR ({e})", err) from None
            rgb, cov = check_image(self.name, img, scene.camera.resolution, err)
            sc = _sidecar(self.name, wd / "out.json", err)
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
        if not isinstance(sc, dict):
            raise RendererError(self.name, f"returned a sidecar of type {type(sc).__name__}; give a dict")
        return rgb, cov, _timed(sc, wall_ms)


def plugins() -> dict[str, PluginRenderer]:
    """Every installed in-process renderer, by entry-point name."""
    from importlib.metadata import entry_points

    from harness import names

    # a plugin whose entry-point name cannot name a file is not offered (it could not be written)
    return {e.name: PluginRenderer(e.name, e.value) for e in entry_points(group=PLUGIN_GROUP)
            if names.problem(e.name) is None}


def parse_cli(decl: str, cwd: str | None = None, timeout_s: float = DEFAULT_TIMEOUT_S) -> ExternalRenderer:
    """`NAME=command template` from `--renderer-cmd`."""
    name, sep, cmd = decl.partition("=")
    if not sep:
        raise HarnessError(f"--renderer-cmd {decl!r}: give NAME=\"command {{scene_json}} {{out_exr}}\"")
    return ExternalRenderer(name.strip(), cmd.strip(), timeout_s, cwd or os.getcwd())
