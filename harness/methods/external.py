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

import contextlib
import functools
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

from harness.core import images, names
from harness.core.errors import HarnessError, MethodError
from harness.methods.external_protocol import SceneDocument
from harness.physics import optics
from harness.scene import camera, camera as cammod, spec as spec_mod
from harness.scene.meshes import scene_geometry

PROTOCOL = "tsmh-external/1"
PLUGIN_GROUP = "tsmh.renderers"
PLACEHOLDERS = ("scene_json", "out_exr", "out_json", "workdir", "python")
DEFAULT_TIMEOUT_S = 600.0
STDERR_TAIL_LINES = 15


def printable(text: str) -> str:
    """`text` with every control character escaped (ESC as \\x1b, CR as \\r, ...): a renderer's
    output reaches the user's terminal and page, where an escape sequence could rewrite what
    they see."""
    return "".join(c if c.isprintable() or c == "\t" else repr(c)[1:-1] for c in text)


class RendererError(MethodError):
    """An external renderer failed; the message names it and shows the tail of its stderr."""

    def __init__(self, renderer: str, what: str, stderr: str = ""):
        tail = "\n".join(printable(line) for line in stderr.strip().splitlines()[-STDERR_TAIL_LINES:])
        msg = f"renderer {renderer}: {what}"
        if tail:
            msg += "\n  --- last lines of its stderr ---\n  " + tail.replace("\n", "\n  ")
        HarnessError.__init__(self, msg)
        self.method = self.renderer = renderer
        self.what, self.stderr_tail = what, tail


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
    }).model_dump(mode="json")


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


# A frame or pass time above a day is not a measurement (1e308 was accepted, `true` read as 1 ms).
MAX_TIME_MS = 86_400_000.0


def _time_ms(value) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and 0.0 <= value <= MAX_TIME_MS)


def check_sidecar(renderer: str, d, where: str = "its sidecar", stderr: str = "") -> dict:
    """The sidecar's fields, or RendererError naming the field: `frame_ms` a number of ms in
    (0, 1 day], `pass_ms` {name: ms in [0, 1 day]}, `device` a string, `settings` an object.
    Booleans are not numbers here, and NaN never reaches a record (it would make --json invalid)."""
    if not isinstance(d, dict):
        raise RendererError(renderer, f"{where} must be a JSON object (got {type(d).__name__})", stderr)
    fm = d.get("frame_ms")
    if fm is not None and not (_time_ms(fm) and fm > 0):
        raise RendererError(renderer, f"{where}: frame_ms must be a number of milliseconds, > 0 and at most "
                            f"{MAX_TIME_MS:.0f} (got {fm!r})", stderr)
    pm = d.get("pass_ms")
    if pm is not None:
        if not isinstance(pm, dict):
            raise RendererError(renderer, f"{where}: pass_ms must be an object {{pass name: milliseconds}} "
                                f"(got {pm!r:.80})", stderr)
        for k, v in pm.items():
            if not _time_ms(v):
                raise RendererError(renderer, f"{where}: pass_ms[{k!r}] must be a number of milliseconds, >= 0 and "
                                    f"at most {MAX_TIME_MS:.0f} (got {v!r:.80})", stderr)
    if d.get("device") is not None and not isinstance(d["device"], str):
        raise RendererError(renderer, f"{where}: device must be a string (got {d['device']!r:.80})", stderr)
    if d.get("settings") is not None and not isinstance(d["settings"], dict):
        raise RendererError(renderer, f"{where}: settings must be an object (got {type(d['settings']).__name__})",
                            stderr)
    return d


def _sidecar(renderer: str, path: Path, stderr: str) -> dict:
    if not path.exists():
        return {}
    try:
        d = json.loads(path.read_text(), parse_constant=lambda c: float("nan"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RendererError(renderer, f"its sidecar {path.name} is not JSON ({e})", stderr) from None
    return check_sidecar(renderer, d, f"its sidecar {path.name}", stderr)


def read_output_image(renderer: str, path: Path, stderr: str = "") -> np.ndarray:
    """{out_exr} as (H, W, 3 | 4) float32 R, G, B[, A], or RendererError: it must be an OpenEXR
    file (a PNG there is display-referred 8-bit, not radiance) whose channels are R, G, B and
    optionally A (XYZ or Y would be read as RGB)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise RendererError(renderer, f"its image is not a readable EXR ({oiio.geterror() or path.name})", stderr)
    try:
        fmt, names = inp.format_name(), list(inp.spec().channelnames)
    finally:
        inp.close()
    if fmt != "openexr":
        raise RendererError(renderer, f"{{out_exr}} holds a {fmt} image, not OpenEXR: write linear float radiance "
                            "as EXR (a PNG or JPEG is tonemapped 8-bit, not radiance)", stderr)
    upper = [n.upper() for n in names]
    want = ["R", "G", "B"] + (["A"] if "A" in upper else [])
    if not all(c in upper for c in ("R", "G", "B")) or len(upper) != len(want):
        raise RendererError(renderer, f"its EXR has channels {', '.join(names)}; the harness reads linear RGB: "
                            "channels R, G, B and optionally A (coverage). Convert other colour spaces (XYZ, Y) "
                            "to linear Rec.709 RGB first", stderr)

    return images.read_exr(path, tuple(names[upper.index(c)] for c in want))


# A pixel brighter than this many times the light's irradiance is not radiance from a lit object
# (a white Lambertian surface facing the light reads irradiance / pi); 3e38 was accepted.
MAX_RADIANCE_PER_IRRADIANCE = 1000.0


def check_radiance(renderer: str, rgb: np.ndarray, irradiance, stderr: str = "") -> None:
    cap = MAX_RADIANCE_PER_IRRADIANCE * max(float(max(irradiance)), 1e-30)
    if rgb.size and float(rgb.max()) > cap:
        n = int((rgb > cap).any(-1).sum())
        raise RendererError(renderer, f"its image has {n} pixels above {cap:.3g} (max {float(rgb.max()):.3g}): "
                            f"more than {MAX_RADIANCE_PER_IRRADIANCE:g} x the light's irradiance; radiance is in "
                            "the harness's unit (a white Lambertian surface facing the light reads irradiance / pi)",
                            stderr)


# The renderer's coverage (its alpha, or where its image is non-zero) and the scene's true one
# disagree on more than this fraction of the object's pixels: said in the record and the log.
COVERAGE_MISMATCH_WARN = 0.1


def check_coverage(renderer: str, rgb: np.ndarray, cov: np.ndarray | None, true_cov: np.ndarray) -> dict:
    """Compare the renderer's coverage with the scene's (ray-cast pixel coverage): a
    {source, mismatch} record, RendererError when a flipped or mirrored image matches far better
    (row 0 must be the top, column 0 the left). Symmetric views cannot show a flip; only where
    the silhouette is asymmetric is one caught."""
    t = np.asarray(true_cov, float)
    if cov is not None:
        c, source = np.clip(np.asarray(cov, float), 0.0, 1.0), "alpha"
    elif (rgb.max(-1) <= 0).any():
        c, source = (rgb.max(-1) > 0).astype(float), "non-zero pixels"
    else:
        return {"source": None, "mismatch": None, "note": "no alpha and no zero background: not checked"}
    area = max(float(t.sum()), 1.0)

    def mismatch(x):
        return float(np.abs(x - t).sum()) / area

    m0 = mismatch(c)
    if m0 > 2 * COVERAGE_MISMATCH_WARN:
        flips = {"upside down (row 0 must be the top of the image)": c[::-1],
                 "mirrored left to right": c[:, ::-1], "rotated by 180 degrees": c[::-1, ::-1]}
        if c.shape[0] == c.shape[1]:
            flips["transposed (rows and columns swapped)"] = c.T
        what, best = min(((k, mismatch(v)) for k, v in flips.items()), key=lambda kv: kv[1])
        if best < 0.5 * m0 and best < COVERAGE_MISMATCH_WARN:
            raise RendererError(renderer, f"its image is {what}: its {source} matches the object's silhouette on "
                                f"{1 - best:.0%} of the pixels that way round and on {1 - min(m0, 1):.0%} as given")
    rec = {"source": source, "mismatch": round(m0, 4)}
    if m0 > COVERAGE_MISMATCH_WARN:
        rec["note"] = (f"its {source} differs from the object's coverage on {m0:.0%} of the object's area "
                       "(camera, geometry or alpha convention?)")
    return rec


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


# Set in every external renderer's environment; descendants inherit it, even those that leave the
# process group with setsid, so that `reap` finds every process the command started.
TOKEN_VAR = "TSMH_RENDER_TOKEN"


_PR_SET_CHILD_SUBREAPER = 36   # linux/prctl.h
_running: set[int] = set()      # the commands this process started and has not yet waited for


@contextlib.contextmanager
def adopting_orphans():
    """While a command runs, make this process a child subreaper (Linux prctl): a descendant
    orphaned by the command's exit, even one in a new session with an empty environment, becomes
    this process's child instead of init's, so `reap` finds it. A no-op where prctl is missing."""
    libc = _libc()
    on = bool(libc) and libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    try:
        yield
    finally:
        if on:
            libc.prctl(_PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)


@functools.lru_cache(maxsize=1)
def _libc():
    import ctypes
    import ctypes.util

    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None


def _left_behind(pgid: int | None, token: str) -> set[int]:
    """The processes a command left (Linux /proc): those whose environment carries its token
    (descendants that left its group with setsid included), those in its process group (those
    that cleared their environment), and the children of this process in another session than
    its own (orphans it adopted as subreaper: those that did both; its own workers share its
    session, and the commands it is running are in `_running`)."""
    me, my_sid = os.getpid(), os.getsid(0)
    needle = f"{TOKEN_VAR}={token}".encode()
    out = set()
    for d in Path("/proc").iterdir() if Path("/proc").is_dir() else []:
        if not d.name.isdigit() or int(d.name) == me:
            continue
        pid = int(d.name)
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            ppid, pgrp, sid = int(fields[1]), int(fields[2]), int(fields[3])
            if (pgid is not None and pgrp == pgid) or (ppid == me and sid != my_sid and pid not in _running):
                out.add(pid)
            elif needle in (d / "environ").read_bytes().split(b"\0"):
                out.add(pid)
        except (OSError, IndexError, ValueError):
            continue
    return out


def reap(pgid: int | None, token: str) -> int:
    """Kill what a finished (or timed-out) command left behind (`_left_behind`), round after
    round until none is left (killing one orphans its children, which this process adopts), and
    collect the adopted ones (no zombie). Where /proc is missing, the process group is killed.
    The number of processes found."""
    found: set[int] = set()
    if not Path("/proc").is_dir():
        try:
            os.killpg(pgid, signal.SIGKILL)
            return 1
        except (OSError, TypeError):
            return 0
    for _ in range(16):
        pids = _left_behind(pgid, token)
        dead = _gone_or_zombie(pids)
        for pid in dead:   # an adopted zombie is this process's to collect
            _collect(pid, os.WNOHANG)
        live = pids - dead
        if not live:
            break
        for pid in live:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        for pid in live:   # adopted orphans are this process's children now: collect them
            _collect(pid, 0)
        found |= live
        time.sleep(0.02)
    return len(found)


def _collect(pid: int, flags: int) -> None:
    try:
        os.waitpid(pid, flags)
    except ChildProcessError:   # not this process's child: its own parent collects it
        pass


def _gone_or_zombie(pids: set[int]) -> set[int]:
    """Those of `pids` that are gone or zombies (a zombie of another parent goes when that
    parent does)."""
    out = set()
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            out.add(pid)
            continue
        if state in ("Z", "X"):
            out.add(pid)
    return out


def _start_failure(argv: list[str], cwd: str, e: OSError) -> str:
    """Why the command could not start, and the fix."""
    import errno

    prog = argv[0]
    here = Path(prog) if os.path.isabs(prog) else Path(cwd) / prog
    hint = f"start it through an interpreter: {{python}} {prog} ... ({{python}} is this harness's Python)"
    if here.is_file():
        if "/" not in prog and e.errno == errno.ENOENT:
            return (f"cannot start {prog!r}: a command without a '/' is looked up on PATH, and the file {here} in "
                    f"the working folder is not on it; write ./{prog} (if it is executable) or {hint}")
        if e.errno == errno.EACCES:
            return f"cannot start {prog!r}: the file {here} is not executable (chmod +x it) or {hint}"
        if e.errno == errno.ENOEXEC:
            return f"cannot start {prog!r}: the file {here} is not a program (no #! line); {hint}"
        if e.errno == errno.ENOENT:
            return f"cannot start {prog!r}: the interpreter on its #! line was not found; {hint}"
    return f"cannot start {prog!r} ({e.strerror or e}; working folder {cwd})"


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
