"""What the integrator's kernels read about one scene, built once per Mitsuba scene object: the
beam tables (host side) and their device copies, the medium and light constants, the bounding
sphere, the pinhole basis, the camera grid and the plane table.

`SceneData` is a plain class on purpose: Dr.Jit traverses the integrator (as part of the scene)
at every symbolic loop and conditional, element by element through dataclasses and containers,
and the host-side tables (numpy arrays, chain lists) cost 0.12 s per traversal on the bunny
(8.6 s of fixed cost in every 64 x 64 pass). A plain object's attributes are not traversed.
"""
from __future__ import annotations

import numpy as np

from harness.reference.beam_cache import camera_grid_for, tables_for
from harness.reference import clearance
from harness.reference.beams import PRUNE
from harness.reference.refracted_nee import guiding
from harness.reference.refracted_nee.config import Camera, IntegratorConfig
from harness.reference.refracted_nee.primitives import floats, uints


def cell_bounds(t, sigma_s, sigma_a) -> np.ndarray:
    """Per grid cell, an upper bound on any one beam term of its candidates (what one entry can
    add to beams_at anywhere in the cell): max over candidates of max irradiance x
    exp(-sigma_t,min s_lo), s_lo the least distance back along the beam over the cell's box
    (every later leg only attenuates). Zero for a cell with no candidates."""
    dims = np.asarray(t.grid_dims, np.int64)
    n_cells = int(dims.prod())
    counts = np.diff(t.cell_start.astype(np.int64))
    cell_of_pair = np.repeat(np.arange(n_cells), counts)
    iz = cell_of_pair % dims[2]
    iy = (cell_of_pair // dims[2]) % dims[1]
    ix = cell_of_pair // (dims[1] * dims[2])
    cell = np.asarray(t.grid_cell, float)
    centre = np.asarray(t.grid_origin, float) + (np.stack([ix, iy, iz], -1) + 0.5) * cell
    S = np.asarray(t.prism, float)[t.cell_faces.astype(np.int64), 0]
    s_lo = np.einsum("ij,ij->i", centre, S[:, :3]) - S[:, 3] - np.abs(S[:, :3]) @ (0.5 * cell)
    st_min = float(np.min(np.asarray(sigma_s, float) + np.asarray(sigma_a, float)))
    irr = np.asarray(t.irradiance, float)[t.cell_faces.astype(np.int64)].max(axis=1)
    out = np.zeros(n_cells)
    np.maximum.at(out, cell_of_pair, irr * np.exp(-st_min * np.maximum(s_lo, 0.0)))
    return out


def pinhole(cam: Camera | None) -> dict | None:
    """The config's camera as the kernel's pinhole basis (origin, forward, right, up, tan of the
    half vertical field of view, resolution), or None."""
    if cam is None:
        return None
    o, tgt, upv = (np.asarray(c, float) for c in (cam.origin, cam.target, cam.up))
    fw = (tgt - o) / np.linalg.norm(tgt - o)
    rt = np.cross(fw, upv)
    rt /= np.linalg.norm(rt)
    return {"origin": o.tolist(), "forward": fw.tolist(), "right": rt.tolist(),
            "up": np.cross(rt, fw).tolist(), "tan_half": float(np.tan(np.radians(cam.fov_deg) / 2)),
            "res": [int(cam.resolution[0]), int(cam.resolution[1])]}


class SceneData:
    """One scene's kernel inputs (see the module docstring); `SceneData.of(scene, config, grid)`."""

    @classmethod
    def of(cls, scene, cfg: IntegratorConfig, grid_dims=None) -> "SceneData":
        import mitsuba as mi

        shapes = scene.shapes()
        if len(shapes) != 1:
            raise ValueError(f"refracted_nee renders exactly one object, found {len(shapes)} shapes")
        params = mi.traverse(shapes[0])
        v = np.asarray(params["vertex_positions"], float).reshape(-1, 3)
        f = np.asarray(params["faces"], np.int64).reshape(-1, 3)
        data = cls()
        data.vertices, data.faces = v, f
        data.cv = None   # the control variates' fluence grid (ControlVariates.prepare_controls)
        data.tables = tables_for(v, f, cfg.beam_inputs(), grid_dims)
        data.cam = pinhole(cfg.camera)
        data._upload_tables(cfg)
        data._constants(cfg, v)
        data._upload_faces(cfg, v, f)
        data._upload_clearance(v, f)
        return data

    def _upload_clearance(self, v, f):
        """The clearance grid (`clearance.build`): `cl` its origin, cell and dims, the bounds on the device."""
        g = clearance.build(v, f)
        self.cl = {"origin": [float(c) for c in g.origin], "cell": [float(c) for c in g.cell],
                   "dims": [int(k) for k in g.dims]}
        self.dev["clearance"] = floats(g.bound)

    def _upload_tables(self, cfg: IntegratorConfig):
        """The beam tables (entries, grid, legs, tabled chain keys, cell bounds) as device arrays."""
        import mitsuba as mi

        t = self.tables
        lg = t.legs
        self.dev = {
            "prism": floats(t.prism), "n": floats(t.normal), "w": floats(t.w), "n1": floats(t.first_normal),
            "irr": floats(t.irradiance), "start": uints(t.cell_start), "faces": uints(t.cell_faces),
            "plane": uints(t.face_plane), "leg_start": uints(lg["start"]),
            "keys": mi.UInt64(np.ascontiguousarray(t.tabled_keys, np.uint64)),
        }
        self.has_legs = len(lg["dir"]) > 0
        self.dev["cell_bound"] = floats(cell_bounds(t, cfg.sigma_s, cfg.sigma_a))
        if cfg.path_classes:
            from harness.reference.refracted_nee.path_classes import entry_flags

            self.dev["entry_flags"] = uints(entry_flags(t.entry_chains))
        if self.has_legs:
            self.dev.update({"leg_dir": floats(lg["dir"]), "leg_off": floats(lg["off"]),
                             "leg_plane": uints(lg["plane"]), "leg_inside": floats(lg["inside"])})

    def _constants(self, cfg: IntegratorConfig, v):
        """The medium, the light, the pruning cut, the ray offset, the grid and the bounds."""
        t = self.tables
        self.ss = [float(c) for c in cfg.sigma_s]
        self.st = [float(c) for c in cfg.sigma_t]
        self.guide = guiding.channel_constants(self.ss, self.st)   # Dwivedi's nu and L per channel
        self.light = [float(c) for c in cfg.light_dir]
        self.irradiance = [float(c) for c in cfg.irradiance]
        self.eta = float(cfg.eta)
        self.cut = PRUNE * float(max(cfg.irradiance))
        self.eps = 1e-5 * float(np.ptp(v, axis=0).max() + np.abs(v).max() + 1.0)
        self.dims = [int(k) for k in t.grid_dims]
        self.g_origin = [float(c) for c in t.grid_origin]
        self.g_cell = [float(c) for c in t.grid_cell]
        self.convex = bool(t.convex)
        lo, hi = v.min(axis=0), v.max(axis=0)
        self.b_centre = [float(c) for c in 0.5 * (lo + hi)]
        self.b_radius = float(0.5 * np.linalg.norm(hi - lo) * 1.001 + self.eps)
        self.n_keys = int(len(t.tabled_keys))
        self.key_base = int(t.key_base)
        self.key_events = int(t.key_events)
        tab = cfg.diagnostics.tabled
        self.n_entries_max = int(len(t.v0)) if tab == "all" else int(t.n_direct) if tab == "direct" else 0
        self.irr_max = float(np.max(t.irradiance)) if len(t.irradiance) else 0.0

    def _upload_faces(self, cfg: IntegratorConfig, v, f):
        """Face normals and points, the camera grid (tessellated meshes), the plane table."""
        t = self.tables
        tri = v[f]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
        self.dev["face_n"], self.dev["face_p"] = floats(fn), floats(tri[:, 0])
        self.cg = None
        if self.cam is not None and not t.planar:
            cg = camera_grid_for(v, f, self.cam["origin"], float(cfg.eta))
            self.cg = {"origin": [float(c) for c in cg[0]], "cell": [float(c) for c in cg[1]],
                       "dims": [int(k) for k in cg[2]]}
            self.dev["cg_start"], self.dev["cg_faces"] = uints(cg[3]), uints(cg[4])
        pn, pp = np.zeros((t.n_planes, 3)), np.zeros((t.n_planes, 3))
        pn[t.face_plane], pp[t.face_plane] = fn, tri[:, 0]
        self.dev["pl_n"], self.dev["pl_p"] = floats(pn), floats(pp)
