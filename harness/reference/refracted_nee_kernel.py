"""The refracted-NEE integrator's Dr.Jit code (see refracted_nee.py for what it models).

Kept apart so that importing the harness does not import Mitsuba; `@dr.syntax` functions resolve
`mi` and `dr` as this module's globals, and the class is made after the variant is set.
"""
from __future__ import annotations

import json

import drjit as dr
import mitsuba as mi
import numpy as np

from harness.reference.beam_cache import camera_grid_for, tables_for
from harness.reference.beams import PRUNE


def _F(a):
    return mi.Float(np.ascontiguousarray(a, np.float32).ravel())


def _U(a):
    return mi.UInt32(np.ascontiguousarray(a, np.uint32).ravel())


def _back_to_plane(x, w, p_plane, n_plane):
    """Distance L back along the beam direction w such that x - L w lies on the plane through
    p_plane with normal n_plane (each beam leg of the reflected and re-entry chains)."""
    return dr.dot(x - p_plane, n_plane) / dr.dot(w, n_plane)


def _segment_view(x, s_o, s_d, s_len):
    """How the segment (origin, unit direction, length) looks from x: (h / (theta_b - theta_a),
    h, (delta, theta_a, theta_b)), h the distance from x to the segment's line, delta the foot
    point's position along it and theta the angles of the segment's ends seen from the foot
    point (the equiangular parametrisation: dtheta = h ds / r^2)."""
    delta = dr.dot(x - s_o, s_d)
    h = dr.norm(x - (s_o + delta * s_d))
    ta = dr.atan2(-delta, h)
    tb = dr.atan2(s_len - delta, h)
    return h / dr.maximum(tb - ta, 1e-30), h, (delta, ta, tb)


def _flight_pdf(sig_t, q, d):
    """The free-flight collision density at distance d under the channel mixture q (a list)."""
    tr = dr.exp(-sig_t * d)
    return q[0] * sig_t.x * tr.x + q[1] * sig_t.y * tr.y + q[2] * sig_t.z * tr.z


def _walk_pair_density(pdf_y, pdf_z):
    """The light walk's density of its closing pair (y on the segment, then z) times r^2 = |z - y|^2:
    the flight density to y, an isotropic direction, the flight density to z. The MIS weights of
    both pairs read it, from the walk (`light_walk`) and from the camera (`connect`) alike."""
    return pdf_y * pdf_z * (1.0 / (4.0 * np.pi))


def _select_all(mask, new, old):
    """dr.select over two tuples of arrays, item by item."""
    return tuple(dr.select(mask, a, b) for a, b in zip(new, old))


def _camera_density(cam: dict, cz, r1, r2, cos1, cos2, eta: float):
    """The camera's density, per pixel sample and over the volume, of reaching the point at
    distance r1 past its refraction at distance r2 (cosines cos1 inside, cos2 outside; cz the
    direction's cosine to the view axis), free flight not included: (1 - F) p_pixel(w_o) /
    (dA_perp / dw_o), with the refracted bundle's cross-section per solid angle dA_perp / dw_o =
    (r2 + r1 / eta) (r2 cos1 / cos2 + r1 cos2 / (eta cos1)) (sagittal x tangential)."""
    a_px = (2.0 * cam["tan_half"] / cam["res"][1]) ** 2
    fr, _, _, _ = mi.fresnel(cos2, eta)
    jac = (r2 + r1 / eta) * (r2 * cos1 / cos2 + r1 * cos2 / (eta * cos1))
    return (1.0 - fr) / (a_px * cz * cz * cz * jac)


def _cell_of(x, origin, cell, dims):
    """Linear index of the uniform-grid cell (origin, cell size, dims: Python lists) holding x,
    clamped to the grid."""
    rel = (x - mi.Vector3f(origin[0], origin[1], origin[2])) / mi.Vector3f(cell[0], cell[1], cell[2])
    ix = dr.clip(mi.Int32(dr.floor(rel.x)), 0, dims[0] - 1)
    iy = dr.clip(mi.Int32(dr.floor(rel.y)), 0, dims[1] - 1)
    iz = dr.clip(mi.Int32(dr.floor(rel.z)), 0, dims[2] - 1)
    return mi.UInt32((ix * dims[1] + iy) * dims[2] + iz)


def _hits_plane(scene, plane_of_face, o, d, plane, ok):
    """(hit, ok): the first surface the ray (o, d) meets, and ok narrowed to lanes where that
    hit exists and lies on `plane` (plane ids of the mesh's faces in `plane_of_face`). This is
    how every beam leg beyond the direct one is verified: a face ray-cast, not a prism test."""
    si = scene.ray_intersect(mi.Ray3f(o, d), ok)
    ok = ok & si.is_valid()
    ok = ok & (dr.gather(mi.UInt32, plane_of_face, si.prim_index, ok) == plane)
    return si, ok


# A beam lookup is rouletted where its cell's bound is below NEE_TAU x the brightest entry's
# irradiance. Measured (BENCHMARKS.md): 1.0-1.6x to equal noise on the default scenes. The best
# threshold grows with what a lookup costs (efficiency-optimal roulette: tau ~ sqrt(cost of the
# rouletted work)): on a non-convex object each term needs ray casts, and tau 0.3 beat 0.1 by
# 1.12-1.24x on the u_block for Marble, Skin1 and Ketchup, while the convex sphere lost 0-6% at 0.3.
NEE_TAU = 0.1
NEE_TAU_NONCONVEX = 0.3
# the camera part's terms by strategy, for diagnosis (the config's `tally`): the tabled beams, and
# the light walk's segment connection at a vertex reached straight from a medium vertex (MIS pair
# 1), at the first vertex behind the entry refraction (pair 2), at any other vertex (after a
# surface event: the segment connection alone), and the closing vertex's connection
TALLIES = ("beams", "segment_medium", "segment_first", "segment_other", "vertex")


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


def _pinhole(cam: dict | None) -> dict | None:
    """The camera of the config (origin, target, up, fov, resolution) as the kernel's pinhole
    basis, or None."""
    if not cam:
        return None
    o, tgt, upv = (np.asarray(cam[k], float) for k in ("origin", "target", "up"))
    fw = (tgt - o) / np.linalg.norm(tgt - o)
    rt = np.cross(fw, upv)
    rt /= np.linalg.norm(rt)
    return {"origin": o.tolist(), "forward": fw.tolist(), "right": rt.tolist(),
            "up": np.cross(rt, fw).tolist(), "tan_half": float(np.tan(np.radians(cam["fov_deg"]) / 2)),
            "res": [int(cam["resolution"][0]), int(cam["resolution"][1])]}


class _HostOnly:
    """A plain holder of host-side data that Dr.Jit's traversal does not enter (no dataclass, no
    container, no Dr.Jit type)."""

    tables = None


# kernel loop: the integrator class, defined once the Mitsuba variant is set; its methods are checked one by one
def make_class(NAME: str):  # noqa: C901 - one integrator, kept in one place (the variant must be set)
    class RefractedNEE(mi.SamplingIntegrator):
        def __init__(self, props):
            super().__init__(props)
            self.cfg = json.loads(props.get("config", "{}"))
            grid = props.get("grid", "")
            self.grid_dims = [int(x) for x in grid.split(",")] if grid else None
            self._key = None
            self._host = _HostOnly()

        # The host-side tables (numpy arrays, chain lists) are kept out of the integrator's
        # attributes: Dr.Jit traverses the integrator (as part of the scene) at every symbolic
        # loop and conditional, element by element through such containers, which cost 0.12 s per
        # traversal on the bunny: 8.6 s of fixed cost in every 64 x 64 pass, 54% of a 256-spp one
        # (BENCHMARKS.md, 2026-12-20 fourth session).
        @property
        def tables(self):
            return self._host.tables

        # ------------------------------------------------------------------ beam tables
        def prepare(self, scene):
            """Build the beam tables from the scene's (only) mesh; cached per scene object."""
            if self._key == id(scene):
                return
            shapes = scene.shapes()
            if len(shapes) != 1:
                raise ValueError(f"{NAME} renders exactly one object, found {len(shapes)} shapes")
            params = mi.traverse(shapes[0])
            v = np.asarray(params["vertex_positions"], float).reshape(-1, 3)
            f = np.asarray(params["faces"], np.int64).reshape(-1, 3)
            t = tables_for(v, f, self.cfg, self.grid_dims)
            self._host.tables = t
            self._upload_tables(t)
            self._constants(v, t)
            self.cam = _pinhole(self.cfg.get("camera"))
            self._upload_faces(v, f, t)
            self._test_switches()
            self._key = id(scene)

        def _upload_tables(self, t):
            """The beam tables (entries, grid, legs, tabled chain keys) as device arrays."""
            lg = t.legs
            self.dev = {
                "prism": _F(t.prism), "n": _F(t.normal), "w": _F(t.w), "n1": _F(t.first_normal),
                "irr": _F(t.irradiance), "start": _U(t.cell_start), "faces": _U(t.cell_faces),
                "plane": _U(t.face_plane), "leg_start": _U(lg["start"]),
                "keys": mi.UInt64(np.ascontiguousarray(t.tabled_keys, np.uint64)),
            }
            self.has_legs = len(lg["dir"]) > 0
            self.dev["cell_bound"] = _F(cell_bounds(t, self.cfg["sigma_s"], self.cfg["sigma_a"]))
            if self.has_legs:
                self.dev.update({"leg_dir": _F(lg["dir"]), "leg_off": _F(lg["off"]),
                                 "leg_plane": _U(lg["plane"]), "leg_inside": _F(lg["inside"])})

        def _constants(self, v, t):
            """The medium, the light, the pruning cut, the ray offset, the grid and the bounds."""
            cfg = self.cfg
            self.ss = [float(v) for v in cfg["sigma_s"]]
            self.st = [float(a) + float(b) for a, b in zip(cfg["sigma_s"], cfg["sigma_a"])]
            self.light = [float(c) for c in cfg["light_dir"]]
            self.cut = PRUNE * float(max(cfg["irradiance"]))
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
            tab = self.cfg.get("tabled", "all")
            self.n_entries_max = int(len(t.v0)) if tab == "all" else int(t.n_direct) if tab == "direct" else 0
            self.walk = bool(self.cfg.get("light_walk", True))
            # the light walk's closing vertex as a second strategy for the paths whose camera
            # vertex before the segment's scatterer is a medium vertex (see `connect_vertex`);
            # `walk_mis: false` is the segment connection alone (for `tsmh bench`)
            self.mis = self.walk and bool(self.cfg.get("walk_mis", True))
            # the old integrator's way, for `tsmh bench --integrator --measure speed`: shadow rays
            # on every link of the light walk's connections, even inside a convex object
            self.link_tests = (not self.convex) or bool(self.cfg.get("convex_link_tests", False))
            irr_max = float(np.max(t.irradiance)) if len(t.irradiance) else 0.0
            self.irr_max = irr_max
            self.set_nee_tau(float(self.cfg.get("nee_tau", NEE_TAU if self.convex else NEE_TAU_NONCONVEX)))
            # the ray casts of faint terms rouletted too (beams_at), on objects whose direct beams
            # need them (not convex). Measured (BENCHMARKS.md): 1.3-1.8x to equal noise on the
            # u_block; 0.87-0.98x on the convex sphere, where only the rare legged chains test rays
            self.term_roulette = bool(self.cfg.get("term_roulette", not self.convex))

        def _upload_faces(self, v, f, t):
            """Face normals and points, the camera grid (tessellated meshes), the plane table."""
            tri = v[f]
            fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
            self.dev["face_n"], self.dev["face_p"] = _F(fn), _F(tri[:, 0])
            if self.cam is not None and not t.planar:
                cg = camera_grid_for(v, f, self.cam["origin"], float(self.cfg["eta"]))
                self.cg = {"origin": [float(c) for c in cg[0]], "cell": [float(c) for c in cg[1]],
                           "dims": [int(k) for k in cg[2]]}
                self.dev["cg_start"], self.dev["cg_faces"] = _U(cg[3]), _U(cg[4])
            pn, pp = np.zeros((t.n_planes, 3)), np.zeros((t.n_planes, 3))
            pn[t.face_plane], pp[t.face_plane] = fn, tri[:, 0]
            self.dev["pl_n"], self.dev["pl_p"] = _F(pn), _F(pp)

        def _test_switches(self):
            self.min_vertices = int(self.cfg.get("min_vertices", 1))
            # for tests: single scattering alone (camera NEE at the first vertex, light tracing at
            # the first collision), and camera paths whose only surface event is the entry
            self.single_only = int(self.cfg.get("max_vertices", 0)) == 1
            self.cam_single = bool(self.cfg.get("camera_single_refraction", False))
            # for tests: no surface events after the camera path's first scattering, and a light
            # walk that ends at its first collision (the straight-link paths alone)
            self.straight_only = bool(self.cfg.get("straight_links_only", False))
            # the test modes cut the walk's continuation, so its closing vertex has no partner there
            self.mis = self.mis and not (self.straight_only or self.single_only)
            # a depth cap would cut the two strategies' paths at different lengths
            self.mis = self.mis and int(self.cfg["max_depth"]) <= 0
            # light tracing of the closing vertex against the first camera vertex's segment
            # connection: on where a pass light-traces (render_parts sets lt_ratio, the light paths
            # per camera sample of one pixel); `light_mis: false` leaves it off
            self.lt_mis_allowed = (self.mis and bool(self.cfg.get("light_mis", True)) and self.cam is not None
                                   and bool(self.cfg.get("light_trace", True)) and self.min_vertices <= 2)
            # for tests: one MIS-weighted strategy of the pair alone ("segment" or "vertex"; "both")
            self.mis_half = str(self.cfg.get("walk_mis_half", "both")) if self.mis else "both"
            # for diagnosis (`tsmh bench --integrator --measure strategies`): the camera part's
            # terms to keep, by strategy (TALLIES); None: all. The paths and their random numbers
            # do not depend on it, so at one seed the tallies of a pass add up to the pass
            tally = self.cfg.get("tally")
            self.tally = None if tally is None else frozenset(tally)
            if self.tally is not None and not self.tally <= set(TALLIES):
                raise ValueError(f"tally must name strategies among {TALLIES}, got {sorted(self.tally)}")

        lt_ratio = 0.0

        @property
        def lt_mis(self) -> bool:
            return self.lt_mis_allowed and self.lt_ratio > 0

        def set_light_ratio(self, light_paths: int, spp: int) -> None:
            """The light paths of a pass per camera sample of one pixel (n_light / spp), for the MIS
            weights between the light-traced closing vertex and the first camera vertex's segment
            connection; 0: no light tracing in this pass (the camera walk keeps those paths whole).
            The camera pass and the light-traced pass must be rendered with the same value."""
            self.lt_ratio = float(light_paths) / float(spp) if light_paths > 0 else 0.0

        def _lt_weight(self, mis, dens, r1):
            """The light-traced closing vertex's MIS weight, n_l p_l / (n_c p_c + n_l p_l), with p_c
            the camera's density of z (`_camera_density` x its flight to z) x the equiangular
            density of y and p_l the walk's (b_z), both times r^2; 1 where mis is None and on the
            lanes that are not closing vertices."""
            if mis is None:
                return 1.0
            g_z, b_z, closing = mis
            sig_t = mi.Color3f(self.st[0], self.st[1], self.st[2])
            a = dens * _flight_pdf(sig_t, self._channel_pdf(), r1) * g_z
            lb = dr.opaque(mi.Float, self.lt_ratio) * b_z
            return dr.select(closing, lb / dr.maximum(a + lb, 1e-30), 1.0)

        def set_nee_tau(self, relative: float) -> None:
            """The roulette threshold tau = relative x the brightest entry's irradiance (0: no
            roulette). Any tau > 0 has the same expectation; a pass reads it as an opaque value,
            so passes at different tau share one compiled kernel."""
            self.nee_tau_relative = float(relative)
            self.nee_tau = self.nee_tau_relative * self.irr_max

        def _inv_tau(self):
            return dr.opaque(mi.Float, 1.0 / self.nee_tau) if self.nee_tau > 0 else None

        def summary(self) -> dict:
            return self.tables.summary() if self.tables is not None else {}

        # ------------------------------------------------------------------ the free-flight channel
        # Chromatic media: each path draws the channel whose sigma_t samples its free flights with
        # probability q_c and is weighted by the mixture density sum_c q_c p_c (the balance
        # heuristic, one sample): unbiased for every q with all q_c > 0. Uniform q is volpathmis';
        # a q that favours the channels carrying the image's variance lowers the noise per sample
        # (`channel_pdf_from`, chosen by the job after its pilot passes).
        channel_pdf = (1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0)

        def _channel_pdf(self):
            """q as opaque kernel parameters (one compiled kernel whatever q a pass uses)."""
            return [dr.opaque(mi.Float, float(c)) for c in self.channel_pdf]

        @staticmethod
        def _channel(u, q):
            return dr.select(u < q[0], mi.UInt32(0), dr.select(u < q[0] + q[1], mi.UInt32(1), mi.UInt32(2)))

        # ------------------------------------------------------------------ the beams at x
        # kernel loop: one symbolic loop over a grid cell's candidates (prism test, roulette, a chain's ray casts)
        @dr.syntax
        def beams_at(self, scene, x, active, sampler=None, weight=None):
            """Sum over the grid cell's entries whose prism holds x: irradiance x exp(-sigma_t
            inside length), where the back-traced chain meets its planes and sees the light.

            With a sampler and the lookup's weight w (1 / the lookup's probability), every term
            whose chain needs ray casts (a visibility test, its legs, a shadow ray) and whose
            weighted value w c is below tau is tested with probability w c / tau and weighted by
            its inverse: exact in expectation (the tests only multiply c by 0 or 1), and each term
            is tested with probability min(1, c / tau) overall, whatever its cell's roulette."""
            d = self.dev
            term_roulette = sampler is not None and self.term_roulette
            inv_tau = self.inv_tau
            w_lookup = mi.Float(1.0) if weight is None else mi.Float(weight)
            sig_t = mi.Color3f(self.st[0], self.st[1], self.st[2])
            light = mi.Vector3f(self.light[0], self.light[1], self.light[2])
            cut = self.cut
            eps = self.eps
            cid = _cell_of(x, self.g_origin, self.g_cell, self.dims)
            j = dr.gather(mi.UInt32, d["start"], cid, active)
            end = dr.gather(mi.UInt32, d["start"], cid + 1, active)
            acc = mi.Color3f(0.0)
            convex = self.convex
            has_legs = self.has_legs
            n_max = self.n_entries_max
            while active & (j < end):
                fi = dr.gather(mi.UInt32, d["faces"], j)
                ps = dr.gather(mi.Vector4f, d["prism"], fi * 3)
                pa = dr.gather(mi.Vector4f, d["prism"], fi * 3 + 1)
                pb = dr.gather(mi.Vector4f, d["prism"], fi * 3 + 2)
                s = x.x * ps.x + x.y * ps.y + x.z * ps.z - ps.w
                al = x.x * pa.x + x.y * pa.y + x.z * pa.z - pa.w
                be = x.x * pb.x + x.y * pb.y + x.z * pb.z - pb.w
                ok = (s > 0) & (al >= 0) & (be >= 0) & (al + be <= 1) & (fi < n_max)
                c = dr.gather(mi.Color3f, d["irr"], fi, ok) * dr.exp(-sig_t * s)
                ok &= dr.max(c) > cut
                wt = mi.Float(1.0)   # 1 / the probability that this term's ray casts are made
                if (not convex) or has_legs:
                    l0 = dr.gather(mi.UInt32, d["leg_start"], fi, ok)
                    l1 = dr.gather(mi.UInt32, d["leg_start"], fi + 1, ok)
                    check = ok & ((l1 > l0) | (not convex))
                    if term_roulette:
                        pt = dr.minimum(dr.max(c) * w_lookup * inv_tau, 1.0)
                        keep = sampler.next_1d(check) < pt
                        ok &= ~check | keep
                        check &= keep
                        wt = dr.select(check, dr.rcp(pt), wt)
                    w = dr.gather(mi.Vector3f, d["w"], fi, check)
                    vis = mi.Ray3f(x, -w)
                    vis.maxt = s * (1.0 - 1e-5) - eps
                    ok &= ~scene.ray_test(vis, check)
                    check &= ok
                    p = mi.Point3f(x - s * w)
                    if has_legs:
                        k = mi.UInt32(l0)
                        while check & (k < l1):
                            ld = dr.gather(mi.Vector3f, d["leg_dir"], k)
                            lo_ = dr.gather(mi.Vector3f, d["leg_off"], k)
                            si, check = _hits_plane(scene, d["plane"], p + lo_ * eps, -ld,
                                                    dr.gather(mi.UInt32, d["leg_plane"], k), check)
                            ins = dr.gather(mi.Float, d["leg_inside"], k) > 0.5
                            c *= dr.select(ins, dr.exp(-sig_t * si.t), 1.0)
                            check &= dr.max(c) > cut
                            p = si.p
                            k += 1
                    n1 = dr.gather(mi.Vector3f, d["n1"], fi, check)
                    sh = mi.Ray3f(p + n1 * eps, -light)
                    check &= ~scene.ray_test(sh, check)
                    ok = dr.select((l1 > l0) | (not convex), check, ok)
                acc += dr.select(ok, c * wt, 0.0)
                j += 1
            return acc * w_lookup

        def beams_at_rouletted(self, scene, sampler, x, active):
            """beams_at(x), looked up with probability p = min(1, B / tau) and weighted 1 / p, where
            B bounds every beam term of x's cell (`cell_bounds`) and tau is nee_tau x the brightest
            entry's irradiance: exact in expectation for any p > 0, and the many vertices deep
            inside, whose beams are all faint, skip most lookups (nee_tau = 0: every lookup)."""
            if self.nee_tau <= 0:
                return self.beams_at(scene, x, active)
            cid = _cell_of(x, self.g_origin, self.g_cell, self.dims)
            bound = dr.gather(mi.Float, self.dev["cell_bound"], cid, active)
            p = dr.minimum(bound * self.inv_tau, 1.0)
            active &= sampler.next_1d(active) < p
            # no sampler where the terms are not rouletted: it would be the candidate loop's state for nothing
            return self.beams_at(scene, x, active, sampler if self.term_roulette else None,
                                 dr.select(p > 0, dr.rcp(p), 0.0))

        @dr.syntax
        def tabled(self, key, valid):
            """Whether a chain key (UInt64) is among the tables' (binary search)."""
            n = self.n_keys
            lo = mi.UInt32(0)
            hi = mi.UInt32(n)
            steps = max(1, int(np.ceil(np.log2(n + 1))) + 1)
            i = 0
            while i < steps:
                open_ = lo < hi
                mid = (lo + hi) >> 1
                km = dr.gather(mi.UInt64, self.dev["keys"], mid, open_ & valid)
                right = km < key
                lo = dr.select(open_ & right, mid + 1, lo)
                hi = dr.select(open_ & ~right, mid, hi)
                i += 1
            found = valid & (lo < n)
            return found & (dr.gather(mi.UInt64, self.dev["keys"], lo, found) == key)

        # ------------------------------------------------------------------ the light walk
        # kernel loop: one symbolic loop over a light subpath's events (Fresnel splits, free flights, splats)
        @dr.syntax
        def light_walk(self, scene, sampler, active, image=None, n_paths=None):
            """One light subpath per camera sample, for the light that the tables do not hold.

            Starts on a disk normal to the light that covers the object (flux E x disk area),
            follows Fresnel-sampled reflections and refractions and free flights (channel-mixture
            density), and keeps ONE eligible inside segment by weighted reservoir sampling:
            a segment of the uncollided light whose chain (event signature) is not in the tables,
            or any segment after a surface event since the walk's last medium vertex. A free
            flight that collides ends the walk where the link from the previous vertex was
            straight or the chain was a table's (those paths are the camera walk's). Returns the
            segment (origin, direction, length, flux per RGB channel; zero flux: none), then the
            walk's closing vertex z (a straight collision after a collision y on an eligible
            segment: point, flux, and the MIS terms G_z = h / (theta_b - theta_a) of z against
            y's segment and b_z = p(y) p(z | y) r^2, zero flux: none; `connect_vertex`)."""
            eta = float(self.cfg["eta"])
            st, ss = self.st, self.ss
            sig_t = mi.Color3f(st[0], st[1], st[2])
            sig_s = mi.Color3f(ss[0], ss[1], ss[2])
            light = mi.Vector3f(self.light[0], self.light[1], self.light[2])
            frame = mi.Frame3f(light)
            R = self.b_radius
            ctr = mi.Point3f(self.b_centre[0], self.b_centre[1], self.b_centre[2])
            E = [float(c) for c in self.cfg["irradiance"]]
            area = float(np.pi) * R * R
            flux = mi.Color3f(E[0] * area, E[1] * area, E[2] * area)
            ref = float(max(E)) * area
            disk = mi.warp.square_to_uniform_disk_concentric(sampler.next_2d(active)) * R
            o = ctr - 2.0 * R * light + frame.s * disk.x + frame.t * disk.y
            ray = mi.Ray3f(o, light)
            alive = mi.Bool(active)
            inside = mi.Bool(False)
            stage = mi.UInt32(0)
            sig = mi.UInt32(0)
            nev = mi.UInt32(0)
            surf_since = mi.Bool(False)
            W = mi.Float(0.0)
            s_o = mi.Point3f(0.0)
            s_d = mi.Vector3f(0.0)
            s_len = mi.Float(0.0)
            s_phi = mi.Color3f(0.0)
            key = mi.UInt64(0)
            # the walk's closing pair: the last collision y on an eligible segment (that segment,
            # y's free-flight density) and the straight collision z after it (its flux, the MIS terms)
            y_o, y_d, y_len, y_pdf = mi.Point3f(0.0), mi.Vector3f(0.0), mi.Float(0.0), mi.Float(0.0)
            z_p, z_phi, z_g, z_b = mi.Point3f(0.0), mi.Color3f(0.0), mi.Float(0.0), mi.Float(0.0)
            base = self.key_base
            kmax = self.key_events
            qch = self._channel_pdf()
            only_direct = self.cfg.get("tabled", "all") == "direct"
            no_tables = self.cfg.get("tabled", "all") == "none"
            while alive:
                si = scene.ray_intersect(ray, alive)
                alive &= si.is_valid()
                seg = alive & inside
                if no_tables:
                    table = seg & False
                elif only_direct:
                    table = seg & (nev == 1) & (sig == 1)
                else:
                    table = self.tabled(key + 1, seg & (nev <= kmax))
                eligible = seg & dr.select(stage == 0, ~table, surf_since)
                wk = dr.max(flux)
                W += dr.select(eligible, wk, 0.0)
                take = eligible & (sampler.next_1d(seg) * W < wk)
                s_o = dr.select(take, ray.o, s_o)
                s_d = dr.select(take, ray.d, s_d)
                s_len = dr.select(take, si.t, s_len)
                s_phi = dr.select(take, flux, s_phi)
                # free flight along the segment (density: the mixture over channels, weights q)
                ch = self._channel(sampler.next_1d(seg), qch)
                sc = dr.select(ch == 0, st[0], dr.select(ch == 1, st[1], st[2]))
                tf = -dr.log(1.0 - sampler.next_1d(seg)) / sc
                collide = seg & (tf < si.t)
                tr_c = dr.exp(-sig_t * tf)
                pdf_c = _flight_pdf(sig_t, qch, tf)
                tr_p = dr.exp(-sig_t * si.t)
                p_pass = qch[0] * tr_p.x + qch[1] * tr_p.y + qch[2] * tr_p.z
                # a collision continues the walk only after a specular link of a non-table chain
                go_on = collide & dr.select(stage == 0, ~table, surf_since)
                if self.straight_only:
                    go_on &= False
                if self.single_only:
                    go_on &= stage == 0
                alive &= ~(collide & ~go_on)
                flux *= dr.select(collide, sig_s * tr_c / dr.maximum(pdf_c, 1e-30),
                                  dr.select(seg, tr_p / dr.maximum(p_pass, 1e-30), 1.0))
                y = ray.o + tf * ray.d
                closing = collide & ~go_on & (stage > 0) & ~surf_since
                if self.mis:
                    g_z, _, _ = _segment_view(y, y_o, y_d, y_len)
                    z_p = dr.select(closing, y, z_p)
                    z_phi = dr.select(closing, flux, z_phi)
                    z_g = dr.select(closing, g_z, z_g)
                    z_b = dr.select(closing, _walk_pair_density(y_pdf, pdf_c), z_b)
                    y_o = dr.select(go_on, ray.o, y_o)
                    y_d = dr.select(go_on, ray.d, y_d)
                    y_len = dr.select(go_on, si.t, y_len)
                    y_pdf = dr.select(go_on, pdf_c, y_pdf)
                if image is not None:
                    # light tracing: every vertex the camera walk cannot reach (a chain the tables do
                    # not hold, specular links only) connects to the pinhole through one refraction
                    # and, with MIS, the closing vertex against the first camera vertex's segment
                    # connection (`_lt_weight`; one call: a second loop could not read the splatted image)
                    lt_mis = (z_g, z_b, closing) if self.lt_mis else None
                    self.connect_camera(scene, y, flux * (1.0 / (4.0 * np.pi * n_paths)), image,
                                        (go_on & alive) | (closing if self.lt_mis else False), mis=lt_mis)
                new_d = mi.warp.square_to_uniform_sphere(sampler.next_2d(go_on))
                # surface event where no collision happened
                surf = alive & ~collide
                cos_i = dr.dot(-ray.d, si.n)
                alive &= collide | (inside == (cos_i < 0))
                surf &= alive
                fr, cos_t, eta_it, eta_ti = mi.fresnel(cos_i, eta)
                refl = sampler.next_1d(surf) < fr
                d_refl = ray.d - 2.0 * dr.dot(ray.d, si.n) * si.n
                d_refr = -eta_ti * (-ray.d) + (eta_ti * cos_i + cos_t) * si.n
                d_surf = dr.normalize(dr.select(refl, d_refl, d_refr))
                ev = dr.select(inside, dr.select(refl, mi.UInt32(2), mi.UInt32(3)), dr.select(refl, mi.UInt32(4), mi.UInt32(1)))
                sig = dr.select(surf & (stage == 0), dr.select(nev < 4, sig * 5 + ev, 99999), sig)
                pl = dr.gather(mi.UInt32, self.dev["plane"], si.prim_index, surf & (stage == 0))
                key = dr.select(surf & (stage == 0) & (nev < kmax),
                                key * base + mi.UInt64(pl * 4 + (ev - 1)), key)
                nev = dr.select(surf, nev + 1, nev)
                inside = dr.select(surf & ~refl, ~inside, inside)
                surf_since = dr.select(go_on, False, dr.select(surf, True, surf_since))
                stage = dr.select(go_on, stage + 1, stage)
                ray = dr.select(go_on, mi.Ray3f(y, new_d), si.spawn_ray(d_surf))
                # Russian roulette on the flux (exact in expectation)
                q = dr.minimum(dr.max(flux) / ref, 1.0)
                rr = alive & (nev > 2)
                survive = sampler.next_1d(rr) < q
                alive &= ~rr | survive
                flux = dr.select(rr & survive, flux / q, flux)
                alive &= nev < 100000
            phi = dr.select(W > 0, s_phi * (W / dr.maximum(dr.max(s_phi), 1e-30)), 0.0)
            return s_o, s_d, s_len, phi, z_p, z_phi, z_g, z_b

        # The paths (..., x, z, y, segment) whose camera link x -> z is a straight flight from a
        # medium vertex x have two strategies: the segment connection at the camera vertex z
        # (z drawn by the camera walk, y by equiangular sampling on the segment; density
        # p_cam(z | x) h / ((theta_b - theta_a) r^2)) and the walk's closing vertex z connected
        # to x (y drawn by the walk's free flight on the segment, z by its next flight; density
        # p(y) p(z | y) / r^2). The first has a 1 / h singularity where z nears the segment (the
        # point-to-line singularity of photon beams: the bunny's fireflies), the second a 1 / d^2
        # one where z nears x; each is weighted by the balance heuristic over the two densities
        # (nominal densities under the channel mixture q, the same function of the path on both
        # sides, so the weights sum to 1 on every path). Paths whose link into z is not such a
        # flight keep the segment connection alone.
        def _mis_cam(self, q, d):
            """p_cam(z | x) over the volume: an isotropic direction and the flight density at the
            distance d, p(d) / (4 pi d^2)."""
            sig_t = mi.Color3f(self.st[0], self.st[1], self.st[2])
            return _flight_pdf(sig_t, q, d) / (4.0 * np.pi * dr.maximum(d * d, 1e-30))

        @dr.syntax
        def connect(self, scene, u, x, seg, active, x_prev=None, from_medium=None, q=None, first_entry=None):
            """Irradiance at camera vertex x from the first-collision source on the light-walk
            segment (o, d, length, flux): equiangular sampling of one point y on the segment
            (pdf proportional to 1 / |x - y|^2, from the uniform number u), isotropic scattering at y, a straight link
            inside the medium (a shadow ray). E = phi sigma_s/(4 pi) e^(-sigma_t (s + r))
            (theta_b - theta_a) / h, times the MIS weight against `connect_vertex` where x was
            reached by a straight flight from the medium vertex x_prev, or against the light-traced
            closing vertex where x is the first camera vertex behind the entry refraction at x_prev
            (`first_entry`, with light tracing in the pass)."""
            s_o, s_d, s_len, phi = seg[0], seg[1], seg[2], seg[3]
            st, ss = self.st, self.ss
            sig_t = mi.Color3f(st[0], st[1], st[2])
            sig_s = mi.Color3f(ss[0], ss[1], ss[2])
            ok = active & (dr.max(phi) > 0)
            g_x, h, (delta, ta, tb) = _segment_view(x, s_o, s_d, s_len)
            h = dr.maximum(h, self.eps * 1e-3)
            th = dr.lerp(ta, tb, u)
            t = h * dr.tan(th)
            s = dr.clip(delta + t, 0.0, s_len)
            y = s_o + s * s_d
            to_y = y - x
            dist = dr.norm(to_y)
            ok &= dist > 0
            if self.link_tests:   # inside a convex object every straight link stays in the medium
                vis = mi.Ray3f(x, to_y / dr.maximum(dist, 1e-30))
                vis.maxt = dist * (1.0 - 1e-4)
                ok &= ~scene.ray_test(vis, ok)
            e = phi * sig_s * dr.exp(-sig_t * (s + dist)) * ((tb - ta) / h * (1.0 / (4.0 * np.pi)))
            if self.mis:
                a = self._mis_cam(q, dr.norm(x - x_prev)) * g_x
                b = _walk_pair_density(_flight_pdf(sig_t, q, s), _flight_pdf(sig_t, q, dist))
                e *= dr.select(from_medium, a / dr.maximum(a + b, 1e-30), 1.0)
                if self.lt_mis:
                    a_c = self._first_vertex_density(x, x_prev, q) * g_x
                    lb = dr.opaque(mi.Float, self.lt_ratio) * b
                    e *= dr.select(first_entry, a_c / dr.maximum(a_c + lb, 1e-30), 1.0)
            return dr.select(ok, e, 0.0)

        def _first_vertex_density(self, x, c, q):
            """The camera's density of its first vertex x behind the entry refraction at c (the
            same function as the light tracer's `_camera_density`, times the flight c -> x)."""
            cam = self.cam
            eta = float(self.cfg["eta"])
            o = mi.Point3f(cam["origin"][0], cam["origin"][1], cam["origin"][2])
            fw = mi.Vector3f(cam["forward"][0], cam["forward"][1], cam["forward"][2])
            to_c = c - o
            r2 = dr.norm(to_c)
            wo = to_c / dr.maximum(r2, 1e-30)
            to_x = x - c
            r1 = dr.norm(to_x)
            wt = to_x / dr.maximum(r1, 1e-30)
            nv = wo - eta * wt                       # Snell: parallel to the normal
            nl = dr.norm(nv)
            nn = nv / dr.maximum(nl, 1e-30)
            flat = nl < 1e-6                         # eta = 1: no bending, the cosines cancel
            cos2 = dr.select(flat, 1.0, dr.abs(dr.dot(wo, nn)))
            cos1 = dr.select(flat, 1.0, dr.abs(dr.dot(wt, nn)))
            sig_t = mi.Color3f(self.st[0], self.st[1], self.st[2])
            return _camera_density(cam, dr.dot(wo, fw), r1, r2, cos1, cos2, eta) * _flight_pdf(sig_t, q, r1)

        def connect_vertex(self, scene, x, seg, active, q):
            """Irradiance at camera medium vertex x from the light walk's closing vertex z (flux
            phi_z, isotropic): phi_z e^(-sigma_t d) / (4 pi d^2) through a straight link inside the
            medium, times its MIS weight against the segment connection at z (see above)."""
            z, phi_z, g_z, b_z = seg[4], seg[5], seg[6], seg[7]
            sig_t = mi.Color3f(self.st[0], self.st[1], self.st[2])
            ok = active & (dr.max(phi_z) > 0)
            to_z = z - x
            d = dr.norm(to_z)
            ok &= d > 0
            if self.link_tests:
                vis = mi.Ray3f(x, to_z / dr.maximum(d, 1e-30))
                vis.maxt = d * (1.0 - 1e-4)
                ok &= ~scene.ray_test(vis, ok)
            a = self._mis_cam(q, d) * g_z
            w = b_z / dr.maximum(a + b_z, 1e-30)
            e = phi_z * dr.exp(-sig_t * d) * (w / (4.0 * np.pi * dr.maximum(d * d, 1e-30)))
            return dr.select(ok, e, 0.0)

        # ------------------------------------------------------------------ light tracing
        # kernel loop: a bisection loop on Snell's law in one symbolic scope
        @dr.syntax
        def _through_plane(self, scene, y, n, p0, plane, active, face=None):
            """The refracted connection from medium point y to the pinhole through the plane
            (n outward, point p0) with id `plane`: Snell's law in the plane of incidence, solved by
            bisection (f(u) = eta sin t1 - sin t2 is monotone on [0, D]); valid where the camera
            ray meets that plane first at the solution and y sees it from inside. Returns (c, ok,
            geometry factor G = T exp(-sigma_t r1) / (eta^2 dA_y/dw_o), pixel index, the camera's
            density of y (`_camera_density`), r1)."""
            cam = self.cam
            o = mi.Point3f(cam["origin"][0], cam["origin"][1], cam["origin"][2])
            eta = float(self.cfg["eta"])
            h1 = dr.dot(p0 - y, n)
            h2 = dr.dot(o - p0, n)
            ok = active & (h1 > 0) & (h2 > 0)
            yp = y + h1 * n
            op = o - h2 * n
            dvec = op - yp
            D = dr.norm(dvec)
            udir = dvec / dr.maximum(D, 1e-30)
            lo = mi.Float(0.0)
            hi = mi.Float(D)
            i = 0
            while i < 40:
                mid = 0.5 * (lo + hi)
                fm = eta * mid / dr.sqrt(mid * mid + h1 * h1) - (D - mid) / dr.sqrt((D - mid) * (D - mid) + h2 * h2)
                lo = dr.select(fm < 0, mid, lo)
                hi = dr.select(fm < 0, hi, mid)
                i += 1
            u = 0.5 * (lo + hi)
            c = yp + u * udir
            r1 = dr.sqrt(u * u + h1 * h1)
            r2 = dr.sqrt((D - u) * (D - u) + h2 * h2)
            cos1 = h1 / r1
            cos2 = h2 / r2
            # the camera ray towards c must meet this plane first, at c
            to_c = c - o
            wo = dr.normalize(to_c)
            si = scene.ray_intersect(mi.Ray3f(o, wo), ok)
            ok &= si.is_valid()
            if face is None:
                ok &= dr.gather(mi.UInt32, self.dev["plane"], si.prim_index, ok) == plane
            else:
                ok &= si.prim_index == face
            ok &= dr.norm(si.p - c) < 1e-3 * (r1 + r2) + 10.0 * self.eps
            # y must see c from inside the medium
            vis = mi.Ray3f(y, (c - y) / r1)
            vis.maxt = r1 * (1.0 - 1e-4) - self.eps
            ok &= ~scene.ray_test(vis, ok)
            # pixel and importance of the direction wo
            f_ = mi.Vector3f(cam["forward"][0], cam["forward"][1], cam["forward"][2])
            rt = mi.Vector3f(cam["right"][0], cam["right"][1], cam["right"][2])
            up = mi.Vector3f(cam["up"][0], cam["up"][1], cam["up"][2])
            cz = dr.dot(wo, f_)
            ok &= cz > 0
            tanh = cam["tan_half"]
            W, H = cam["res"][0], cam["res"][1]
            px = (dr.dot(wo, rt) / cz / (tanh * W / H) + 1.0) * 0.5 * W
            py = (1.0 - dr.dot(wo, up) / cz / tanh) * 0.5 * H
            ok &= (px >= 0) & (px < W) & (py >= 0) & (py < H)
            pix = mi.UInt32(dr.clip(mi.Int32(dr.floor(py)), 0, H - 1) * W + dr.clip(mi.Int32(dr.floor(px)), 0, W - 1))
            dens = _camera_density(cam, cz, r1, r2, cos1, cos2, eta)
            sig_t = mi.Color3f(self.st[0], self.st[1], self.st[2])
            g = dr.exp(-sig_t * r1) * dens / (eta * eta)
            return c, ok, dr.select(ok, g, 0.0), pix, dens, r1

        def _splat(self, image, value, pix, ok):
            ok = ok & (dr.max(value) > 0)
            dr.scatter_reduce(dr.ReduceOp.Add, image, value.x, pix * 3, ok)
            dr.scatter_reduce(dr.ReduceOp.Add, image, value.y, pix * 3 + 1, ok)
            dr.scatter_reduce(dr.ReduceOp.Add, image, value.z, pix * 3 + 2, ok)

        @dr.syntax
        def connect_camera(self, scene, y, weight, image, active, mis=None):
            """Splat weight x geometry factor into the image at every pixel that sees y through
            one refraction: through every plane of a planar object, else through every candidate
            face of y's cell in the camera grid (`beams.camera_grid`, conservative); each is
            checked exactly (Snell's solution on the face, seen by the camera, seeing y)."""
            d = self.dev
            cam = self.cam
            o = mi.Point3f(cam["origin"][0], cam["origin"][1], cam["origin"][2])
            if self.tables.planar:
                k = mi.UInt32(0)
                while active & (k < self.tables.n_planes):
                    n = dr.gather(mi.Vector3f, d["pl_n"], k)
                    p0 = dr.gather(mi.Point3f, d["pl_p"], k)
                    c, ok, gk, pk, dens, r1 = self._through_plane(scene, y, n, p0, k, active)
                    self._splat(image, weight * gk * self._lt_weight(mis, dens, r1), pk, ok)
                    k += 1
            else:
                cg = self.cg
                cid = _cell_of(y, cg["origin"], cg["cell"], cg["dims"])
                j = dr.gather(mi.UInt32, d["cg_start"], cid, active)
                end = dr.gather(mi.UInt32, d["cg_start"], cid + 1, active)
                while active & (j < end):
                    face = dr.gather(mi.UInt32, d["cg_faces"], j)
                    n = dr.gather(mi.Vector3f, d["face_n"], face)
                    p0 = dr.gather(mi.Point3f, d["face_p"], face)
                    c, ok, gk, pk, dens, r1 = self._through_plane(scene, y, n, p0, face, active, face=face)
                    self._splat(image, weight * gk * self._lt_weight(mis, dens, r1), pk, ok)
                    j += 1

        def light_trace(self, scene, n_paths: int, seed: int) -> np.ndarray:
            """The light-traced part of the image: (H, W, 3) float64, the mean over n_paths light
            paths (each starts on the disk normal to the light over the object)."""
            self.prepare(scene)
            W, H = self.cam["res"]
            image = dr.zeros(mi.Float, W * H * 3)
            sampler = mi.load_dict({"type": "independent"})
            # seed and path count as opaque values: one kernel for every pass
            sampler.seed(dr.opaque(mi.UInt32, (int(seed) + 0x5EED) & 0xFFFFFFFF), int(n_paths))
            self.light_walk(scene, sampler, dr.full(mi.Bool, True, int(n_paths)), image=image,
                            n_paths=dr.opaque(mi.Float, float(n_paths)))
            return np.asarray(image, np.float64).reshape(H, W, 3)

        # ------------------------------------------------------------------ camera paths
        def _medium(self):
            ss, st = self.ss, self.st
            return mi.Color3f(ss[0], ss[1], ss[2]), mi.Color3f(st[0], st[1], st[2])

        def _path_start(self, sampler, active, qch):
            """A camera path's initial state: (L, f, p, inside, depth, n_scat, sig_c, from_medium),
            with its free-flight channel drawn with probabilities qch (from_medium: whether the
            current ray leaves a medium vertex)."""
            st = self.st
            ch = self._channel(sampler.next_1d(active), qch)
            sig_c = dr.select(ch == 0, st[0], dr.select(ch == 1, st[1], st[2]))
            return (mi.Color3f(0.0), mi.Color3f(1.0), mi.Color3f(1.0), mi.Bool(False), mi.UInt32(0),
                    mi.UInt32(0), mi.Float(sig_c), mi.Bool(False))

        # kernel loop: the body of both camera loops (one vertex), kept whole so that they share it
        def _path_step(self, scene, sampler, ray, active, L, f, p, inside, depth, n_scat, sig_c, from_medium, seg, qch):
            """One vertex of a camera path (a free flight or a surface event), as straight-line
            code on masks (so that both loops below share it): the refracted beams and the light
            walk's segment at a medium vertex, Fresnel reflection or refraction at the surface,
            Russian roulette from rr_depth. f is the contribution per channel and p the density
            under each channel's free-flight strategy, normalised together."""
            cfg = self.cfg
            eta = float(cfg["eta"])
            rr_depth = int(cfg["rr_depth"])
            max_depth = int(cfg["max_depth"]) if int(cfg["max_depth"]) > 0 else 2 ** 31 - 1
            sig_s, sig_t = self._medium()
            inv4pi = 1.0 / (4.0 * np.pi)
            si = scene.ray_intersect(ray, active)
            hit = si.is_valid()
            u = sampler.next_1d(active)
            t_free = dr.select(inside, -dr.log(1.0 - u) / sig_c, dr.inf)
            scatter = active & inside & (t_free < si.t)
            surface = active & ~scatter & hit
            active = active & (scatter | surface)
            tt = dr.select(scatter, t_free, si.t)
            tr = dr.exp(-sig_t * dr.select(inside & active, tt, 0.0))
            f = f * dr.select(scatter, sig_s * tr, tr)
            p = p * dr.select(scatter, sig_t * tr, tr)
            m = dr.maximum(dr.maximum(p.x, p.y), p.z)
            good = m > 0
            active &= good
            scale = dr.select(good, 1.0 / m, 0.0)
            f = f * scale
            p = p * scale
            pmean = qch[0] * p.x + qch[1] * p.y + qch[2] * p.z

            # --- medium vertex: the refracted beams, then a new isotropic direction
            x = ray.o + tt * ray.d
            n_scat = n_scat + dr.select(scatter & active, 1, 0)
            first_only = self.single_only
            nee = self.beams_at_rouletted(scene, sampler, x, scatter & active & (n_scat >= self.min_vertices) &
                                          ((n_scat == 1) | (not first_only)))
            if self.tally is not None:
                nee *= self._tally_keep("beams")
            if self.walk and not first_only:
                u_seg = sampler.next_1d(scatter & active)
                nee += self._walk_terms(scene, u_seg, x, seg, scatter & active, ray.o, from_medium, qch,
                                        (n_scat == 1) & (depth == 1) & inside, n_scat)
            L = L + dr.select(scatter & active, f * nee * (inv4pi / dr.maximum(pmean, 1e-30)), 0.0)
            wo_phase = mi.warp.square_to_uniform_sphere(sampler.next_2d(active))

            # --- surface vertex: Fresnel reflection or refraction (TIR included)
            wi = -ray.d
            cos_i = dr.dot(wi, si.n)
            consistent = inside == (cos_i < 0)
            active &= scatter | consistent
            if self.straight_only:
                active &= scatter | (n_scat == 0)
            if self.single_only:
                active &= n_scat == 0
            r, cos_t, eta_it, eta_ti = mi.fresnel(cos_i, eta)
            refl = sampler.next_1d(active) < r
            if self.cam_single:
                active &= ~(surface & (n_scat == 0) & (refl | inside))
            d_refl = ray.d - 2.0 * dr.dot(ray.d, si.n) * si.n
            d_refr = -eta_ti * wi + (eta_ti * cos_i + cos_t) * si.n
            d_surf = dr.normalize(dr.select(refl, d_refl, d_refr))
            f = f * dr.select(surface & ~refl, eta_ti * eta_ti, 1.0)
            inside = dr.select(surface & ~refl, ~inside, inside)
            ray = dr.select(scatter, mi.Ray3f(x, wo_phase), si.spawn_ray(d_surf))
            from_medium = mi.Bool(scatter)

            depth = depth + 1
            active &= depth < max_depth
            rr = active & (depth > rr_depth)
            q = dr.minimum(dr.maximum(dr.maximum(f.x, f.y), f.z) / dr.maximum(pmean, 1e-30), 0.95)
            survive = sampler.next_1d(rr) < q
            active &= ~rr | survive
            f = dr.select(rr, f * dr.select(survive, 1.0 / q, 0.0), f)
            return ray, active, L, f, p, inside, depth, n_scat, from_medium

        # kernel loop: one symbolic conditional, so that a SIMD packet with no walk segment skips it
        @dr.syntax
        def _walk_terms(self, scene, u, x, seg, active, x_prev, from_medium, q, first_entry, n_scat):
            """The light walk's terms at camera medium vertex x: the segment connection and the
            closing vertex's. 99% of the bunny's walks have neither (BENCHMARKS.md), so they are
            computed under one conditional: a packet of lanes none of which has one skips the
            arithmetic and the shadow rays. min_vertices (tests) counts the path's medium
            vertices: x and the segment's scatterer for the segment connection, x, z and z's
            scatterer for the closing vertex."""
            e = mi.Color3f(0.0)
            has = active & ((dr.max(seg[3]) > 0) | (dr.max(seg[5]) > 0))
            if has:
                if self.mis_half != "vertex":
                    es = self.connect(scene, u, x, seg, has & (n_scat + 1 >= self.min_vertices),
                                      x_prev, from_medium, q, first_entry)
                    if self.tally is not None:
                        es *= dr.select(from_medium, self._tally_keep("segment_medium"),
                                        dr.select(first_entry, self._tally_keep("segment_first"),
                                                  self._tally_keep("segment_other")))
                    e += es
                if self.mis and self.mis_half != "segment":
                    ev = self.connect_vertex(scene, x, seg, has & (n_scat + 2 >= self.min_vertices), q)
                    e += ev if self.tally is None else ev * self._tally_keep("vertex")
            return e

        def _tally_keep(self, name: str) -> float:
            return 1.0 if self.tally is None or name in self.tally else 0.0

        def _no_segment(self):
            """What the light walk returns (`light_walk`), for no walk."""
            return (mi.Point3f(0.0), mi.Vector3f(0.0), mi.Float(0.0), mi.Color3f(0.0),
                    mi.Point3f(0.0), mi.Color3f(0.0), mi.Float(0.0), mi.Float(0.0))

        @dr.syntax
        def sample(self, scene, sampler, ray, medium=None, active=True):
            """One camera path per lane (Mitsuba's render loop; `regenerate: false`, the old way)."""
            self.prepare(scene)
            qch = self._channel_pdf()
            self.inv_tau = self._inv_tau()
            ray = mi.Ray3f(ray)
            active = mi.Bool(active)
            L, f, p, inside, depth, n_scat, sig_c, from_medium = self._path_start(sampler, active, qch)
            seg = self._no_segment()
            if self.walk:
                seg = self.light_walk(scene, sampler, active)
            while active:
                ray, active, L, f, p, inside, depth, n_scat, from_medium = self._path_step(
                    scene, sampler, ray, active, L, f, p, inside, depth, n_scat, sig_c, from_medium, seg, qch)
            return mi.Spectrum(L), mi.Bool(True), []

        # ------------------------------------------------------------------ path regeneration
        # Mitsuba's loop runs one path per lane until the longest path of a SIMD packet ends (lane
        # use 13-19% measured on the u_block: background rays end at once, deep paths run hundreds
        # of vertices). Here each lane renders PATHS_PER_LANE paths in turn, of pixels far apart
        # (path g is pixel g x stride mod P, stride coprime to P), so a packet waits only for the
        # longest SUM of mixed path lengths. The light walk's segments are traced first, one per
        # path, in their own loop. Each path's radiance is written to its own slot and the pixels
        # are summed on the host: the same task gives the same image, bit for bit. Same
        # estimator, same expectation; other random numbers than Mitsuba's loop.
        # Off by default: on the LLVM backend (2 cores) lane use rose from 0.13 to 0.56-0.66 but a
        # pass got only 1.03x faster (BENCHMARKS.md); `regenerate: true` in the config turns it
        # on, for measuring it on a GPU (`tsmh bench --integrator ... --measure lanes`).
        PATHS_PER_LANE = 32

        def render(self, scene, sensor=None, seed=0, spp=0, develop=True, evaluate=True):
            if not self.cfg.get("regenerate", False):
                return mi.SamplingIntegrator.render(self, scene, sensor if sensor is not None else 0,
                                                    seed, spp, develop, evaluate)
            self.prepare(scene)
            img, _ = self.render_regenerating(scene, sensor, int(seed), int(spp))
            return img

        @staticmethod
        def pixel_stride(P: int) -> int:
            """An odd stride near P / golden ratio, coprime to P: consecutive paths, far-apart pixels."""
            s = max(1, int(P * 0.6180339887)) | 1
            while np.gcd(s, P) != 1:
                s += 2
            return s % P if P > 1 else 0

        def render_regenerating(self, scene, sensor, seed: int, spp: int):
            """(the image as an (H, W, 3) tensor, numpy array of loop iterations per lane)."""
            if sensor is None or isinstance(sensor, int):
                sensor = scene.sensors()[int(sensor or 0)]
            spp = spp or sensor.sampler().sample_count()
            W, H = (int(c) for c in sensor.film().crop_size())
            P = W * H
            T = P * spp                                           # paths of the pass
            k = max(1, min(int(self.PATHS_PER_LANE), spp))
            n = -(-T // k)                                        # lanes
            lane = dr.arange(mi.UInt32, n)
            g0 = lane * k
            n_paths = dr.minimum(T - g0, k)
            segs = self._no_segment()
            if self.walk:
                ls = mi.load_dict({"type": "independent"})
                ls.seed(dr.opaque(mi.UInt32, (seed + 0x1A7E) & 0xFFFFFFFF), T)
                segs = self.light_walk(scene, ls, dr.full(mi.Bool, True, T))
                dr.eval(segs)
            sampler = sensor.sampler().clone()
            sampler.seed(dr.opaque(mi.UInt32, seed & 0xFFFFFFFF), n)
            out = dr.zeros(mi.Float, T * 3)
            steps = self._regenerating_loop(scene, sensor, sampler, g0, n_paths, (P, W, H, self.pixel_stride(P)),
                                            segs, out)
            per_path = np.asarray(out, np.float64).reshape(T, 3)
            pix = (np.arange(T, dtype=np.int64) * self.pixel_stride(P)) % P
            image = np.stack([np.bincount(pix, per_path[:, c], minlength=P) for c in range(3)], -1) / spp
            return mi.TensorXf(image.astype(np.float32).reshape(H, W, 3)), np.asarray(steps)

        def _camera_ray(self, sensor, sampler, g, dims, active):
            """Path g's camera ray: pixel g x stride mod P, uniform within the pixel (box filter)."""
            P, W, H, stride = dims
            pix = (g * stride) % P
            px = mi.Float(pix % W)
            py = mi.Float(pix // W)
            pos = (mi.Point2f(px, py) + sampler.next_2d(active)) / mi.ScalarPoint2f(W, H)
            ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5), active)
            return mi.Ray3f(ray)

        # kernel loop: one symbolic loop over every path of a lane (regeneration at each path's end)
        @dr.syntax
        def _regenerating_loop(self, scene, sensor, sampler, g0, n_paths, dims, segs, out):
            qch = self._channel_pdf()
            self.inv_tau = self._inv_tau()
            live = n_paths > 0
            done = mi.UInt32(0)
            steps = mi.UInt32(0)
            ray = self._camera_ray(sensor, sampler, g0, dims, live)
            active = mi.Bool(live)
            L, f, p, inside, depth, n_scat, sig_c, from_medium = self._path_start(sampler, active, qch)
            seg = self._segment(segs, g0, active)
            while live:
                ray, active, L, f, p, inside, depth, n_scat, from_medium = self._path_step(
                    scene, sampler, ray, active, L, f, p, inside, depth, n_scat, sig_c, from_medium, seg, qch)
                steps += 1
                ended = live & ~active
                g = g0 + done
                dr.scatter(out, L.x, g * 3, ended)
                dr.scatter(out, L.y, g * 3 + 1, ended)
                dr.scatter(out, L.z, g * 3 + 2, ended)
                done += dr.select(ended, 1, 0)
                live &= done < n_paths
                again = ended & live
                g = g0 + done
                ray = dr.select(again, self._camera_ray(sensor, sampler, g, dims, again), ray)
                L0, f0, p0, in0, d0, ns0, sc0, fm0 = self._path_start(sampler, again, qch)
                L = dr.select(again, L0, L)
                f = dr.select(again, f0, f)
                p = dr.select(again, p0, p)
                inside = dr.select(again, in0, inside)
                depth = dr.select(again, d0, depth)
                n_scat = dr.select(again, ns0, n_scat)
                sig_c = dr.select(again, sc0, sig_c)
                from_medium = dr.select(again, fm0, from_medium)
                seg = _select_all(again, self._segment(segs, g, again), seg)
                active = again | active
            return steps

        def _segment(self, segs, k, active):
            """The light walk's segment and closing vertex of path number k (none where the walk is off)."""
            if not self.walk:
                return self._no_segment()
            return tuple(dr.gather(type(a), a, k, active) for a in segs)

        def aov_names(self):
            return []

        def to_string(self):
            return f"RefractedNEE[{self.cfg}]"

    return RefractedNEE


def loop_draw_correlation(sampler: str, spp: int = 16, lanes: int = 16_000) -> dict:
    """The correlation of one lane's next_1d() draws in consecutive iterations of a Python
    symbolic loop (the kernel's loops draw the same dimensions in every iteration), with its
    standard error 1 / sqrt(lanes): a sampler whose draws correlate across iterations breaks the
    estimator's assumption that a path's random numbers are independent."""
    @dr.syntax
    def draws(s):
        i = mi.UInt32(0)
        a, b = mi.Float(0.0), mi.Float(0.0)
        active = mi.Bool(True)
        while active:
            u = s.next_1d(active)
            a = dr.select(i == 0, u, a)
            b = dr.select(i == 1, u, b)
            i += 1
            active &= i < 2
        return a, b

    smp = mi.load_dict({"type": sampler, "sample_count": spp})
    smp.seed(1, spp * (lanes // spp))
    a, b = (np.asarray(x, np.float64) for x in draws(smp))
    return {"corr": float(np.corrcoef(a, b)[0, 1]), "stderr": float(1.0 / np.sqrt(len(a)))}
