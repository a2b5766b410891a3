"""Strategy 3: light tracing through one refraction to the pinhole (a mixin of the integrator).

Separate light paths (r per camera sample) whose vertices the camera cannot reach (an untabled
chain, then specular links only) are splatted to the pinhole through one refraction: Snell's law
solved by bisection on every plane of a planar object, or on every candidate face of a
conservative camera grid (`beams.camera_grid`) of a tessellated one, each solution checked
exactly (on the face, seen by the camera, seeing the vertex), with the refracted pencil's exact
Jacobian (`primitives.camera_density`).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from harness.reference.refracted_nee import mis
from harness.reference.refracted_nee.primitives import camera_density, cell_of, color3, flight_pdf, point3, vec3

# Fixed-point splats: one unit is 2^-FIXED_BITS of the light's largest irradiance channel E (a
# rounding error of at most half a unit, 1.4e-14 E, per splat), so a pixel holds up to 2^(64 -
# FIXED_BITS) E = 65,536 E per pass before the 64-bit sum wraps. A splat of SPLAT_UNITS_MAX units
# or more (256 E) could take it there within a few hundred splats, so it sends the pass back to
# float32 atomics (which cannot wrap).
FIXED_BITS = 48
SPLAT_UNITS_MAX = 2.0 ** 56


class LightTracer:
    # kernel loop: a bisection loop on Snell's law in one symbolic scope
    @dr.syntax
    def _snell_point(self, y, n, p0, active):
        """The refraction point c on the plane (n outward, point p0) of the path from medium point
        y to the pinhole: Snell's law in the plane of incidence, solved by bisection (f(u) = eta
        sin t1 - sin t2 is monotone on [0, D]). Returns (c, ok: both on the right sides, r1 =
        |c - y|, r2 = |o - c|, cos1, cos2)."""
        D = self.data
        o = point3(D.cam["origin"])
        eta = D.eta
        h1 = dr.dot(p0 - y, n)
        h2 = dr.dot(o - p0, n)
        ok = active & (h1 > 0) & (h2 > 0)
        yp = y + h1 * n
        op = o - h2 * n
        dvec = op - yp
        dist = dr.norm(dvec)
        udir = dvec / dr.maximum(dist, 1e-30)
        lo = mi.Float(0.0)
        hi = mi.Float(dist)
        i = 0
        while i < 40:
            mid = 0.5 * (lo + hi)
            fm = eta * mid / dr.sqrt(mid * mid + h1 * h1) - (dist - mid) / dr.sqrt((dist - mid) * (dist - mid) + h2 * h2)
            lo = dr.select(fm < 0, mid, lo)
            hi = dr.select(fm < 0, hi, mid)
            i += 1
        u = 0.5 * (lo + hi)
        c = yp + u * udir
        r1 = dr.sqrt(u * u + h1 * h1)
        r2 = dr.sqrt((dist - u) * (dist - u) + h2 * h2)
        return c, ok, r1, r2, h1 / r1, h2 / r2

    def _through_plane(self, scene, y, plane, active, face=None):
        """The refracted connection from medium point y to the pinhole through the plane
        `plane` = (normal n outward, point p0, plane id): valid where the camera ray meets that
        plane (or `face`) first at the solution and y sees it from inside. Returns (ok, geometry
        factor G = T exp(-sigma_t r1) / (eta^2 dA_y/dw_o), pixel index, the camera's density of y
        (`camera_density`), r1)."""
        D = self.data
        cam = D.cam
        n, p0, plane_id = plane
        c, ok, r1, r2, cos1, cos2 = self._snell_point(y, n, p0, active)
        o = point3(cam["origin"])
        # the camera ray towards c must meet this plane first, at c
        wo = dr.normalize(c - o)
        si = scene.ray_intersect(mi.Ray3f(o, wo), ok)
        ok &= si.is_valid()
        if face is None:
            ok &= dr.gather(mi.UInt32, D.dev["plane"], si.prim_index, ok) == plane_id
        else:
            ok &= si.prim_index == face
        ok &= dr.norm(si.p - c) < 1e-3 * (r1 + r2) + 10.0 * D.eps
        # y must see c from inside the medium
        vis = mi.Ray3f(y, (c - y) / r1)
        vis.maxt = r1 * (1.0 - 1e-4) - D.eps
        ok &= ~scene.ray_test(vis, ok)
        cz, pix, ok = self._pixel_of(wo, ok)
        dens = camera_density(cam, cz, r1, r2, cos1, cos2, D.eta)
        g = dr.exp(-color3(D.st) * r1) * dens / (D.eta * D.eta)
        return ok, dr.select(ok, g, 0.0), pix, dens, r1

    def _pixel_of(self, wo, ok):
        """The pinhole's view of direction wo: (its cosine to the view axis, pixel index, ok
        narrowed to directions in front of the camera and inside the image)."""
        cam = self.data.cam
        cz = dr.dot(wo, vec3(cam["forward"]))
        ok &= cz > 0
        tanh = cam["tan_half"]
        W, H = cam["res"][0], cam["res"][1]
        px = (dr.dot(wo, vec3(cam["right"])) / cz / (tanh * W / H) + 1.0) * 0.5 * W
        py = (1.0 - dr.dot(wo, vec3(cam["up"])) / cz / tanh) * 0.5 * H
        ok &= (px >= 0) & (px < W) & (py >= 0) & (py < H)
        pix = mi.UInt32(dr.clip(mi.Int32(dr.floor(py)), 0, H - 1) * W + dr.clip(mi.Int32(dr.floor(px)), 0, W - 1))
        return cz, pix, ok

    def _splat(self, image, value, pix, ok):
        """Add value at pixel pix: in fixed point (FIXED_BITS below the light's irradiance, exact
        64-bit integer adds, so the sum does not depend on the lanes' order), or in float32 atomics
        (the order-dependent fallback). A splat that could overflow the fixed point sets the
        overflow flag."""
        ok = ok & (dr.max(value) > 0)
        if self._splat_unit is None:
            for c, v in enumerate((value.x, value.y, value.z)):
                dr.scatter_reduce(dr.ReduceOp.Add, image, v, pix * 3 + c, ok)
            return
        units = value * (1.0 / self._splat_unit)
        dr.scatter(self._splat_overflow, mi.UInt32(1), 0, ok & (dr.max(units) >= SPLAT_UNITS_MAX))
        for c, v in enumerate((units.x, units.y, units.z)):
            dr.scatter_reduce(dr.ReduceOp.Add, image, mi.UInt64(dr.round(v)), pix * 3 + c, ok)

    def _splat_all(self, image, by_class, value, pix, ok):
        """Splat into the image and, with path classes, into the class's image (by_class =
        (class image of 4 x the pixels, class index))."""
        self._splat(image, value, pix, ok)
        if by_class is not None:
            class_image, cls = by_class
            W, H = self.data.cam["res"]
            self._splat(class_image, value, cls * (W * H) + pix, ok)

    def _lt_weight(self, mis_terms, dens, r1):
        """The light-traced closing vertex's MIS weight (`mis.light_traced_weight`); 1 where
        mis_terms = (g_z, b_z, closing) is None and on the lanes that are not closing vertices."""
        if mis_terms is None:
            return 1.0
        g_z, b_z, closing = mis_terms
        w = mis.light_traced_weight(dens * flight_pdf(color3(self.data.st), self._channel_pdf(), r1), g_z, b_z,
                                    self._light_ratio())
        return dr.select(closing, w, 1.0)

    # kernel loop: one symbolic loop over the planes (planar object) or the camera grid cell's candidate faces
    @dr.syntax
    def connect_camera(self, scene, y, weight, image, active, mis_terms=None, by_class=None):
        """Splat weight x geometry factor into the image at every pixel that sees y through
        one refraction: through every plane of a planar object, else through every candidate
        face of y's cell in the camera grid (conservative); each is checked exactly.
        by_class: (class image, the path's class), to splat into that class's image too. Returns
        the candidates tested per lane (counted work)."""
        D = self.data
        d = D.dev
        tested = mi.UInt32(0)
        if D.tables.planar:
            k = mi.UInt32(0)
            while active & (k < D.tables.n_planes):
                plane = (dr.gather(mi.Vector3f, d["pl_n"], k), dr.gather(mi.Point3f, d["pl_p"], k), k)
                ok, gk, pk, dens, r1 = self._through_plane(scene, y, plane, active)
                self._splat_all(image, by_class, weight * gk * self._lt_weight(mis_terms, dens, r1), pk, ok)
                k += 1
            tested = k
        else:
            cg = D.cg
            cid = cell_of(y, cg["origin"], cg["cell"], cg["dims"])
            j = dr.gather(mi.UInt32, d["cg_start"], cid, active)
            end = dr.gather(mi.UInt32, d["cg_start"], cid + 1, active)
            tested = dr.select(active, end - j, 0)
            while active & (j < end):
                face = dr.gather(mi.UInt32, d["cg_faces"], j)
                plane = (dr.gather(mi.Vector3f, d["face_n"], face), dr.gather(mi.Point3f, d["face_p"], face), face)
                ok, gk, pk, dens, r1 = self._through_plane(scene, y, plane, active, face=face)
                self._splat_all(image, by_class, weight * gk * self._lt_weight(mis_terms, dens, r1), pk, ok)
                j += 1
        return tested

    def light_trace(self, scene, n_paths: int, seed: int, by_class: bool = False):
        """The light-traced part of the image: (H, W, 3) float64, the mean over n_paths light
        paths (each starts on the disk normal to the light over the object). by_class (with the
        config's path_classes): (that image, the part by class: (4, H, W, 3) float64).

        Deterministic: splats are summed in fixed point (`_splat`), so the same seed gives the
        same bytes whatever the threads' order. Should a splat reach the fixed point's range (one
        splat above 2^-8 of its capacity, SPLAT_UNITS_MAX), the pass is traced again with float32
        atomic adds and `last_splat` says so; that choice depends on the paths only."""
        self.prepare(scene)
        self.last_splat = "fixed"
        if not self.strategies.diagnostics.fixed_point_splats:
            self.last_splat = "float"
            return self._light_trace_once(scene, n_paths, seed, by_class, None)
        unit = max(float(max(self.data.irradiance)), 1e-30) * 2.0 ** -FIXED_BITS
        out = self._light_trace_once(scene, n_paths, seed, by_class, unit)
        if out is None:
            self.last_splat = "float (a splat beyond the fixed point's range)"
            out = self._light_trace_once(scene, n_paths, seed, by_class, None)
        return out

    def _light_trace_once(self, scene, n_paths: int, seed: int, by_class: bool, unit):
        """light_trace with splats in fixed point of `unit` (None: float32 atomics); None if the
        fixed point could have overflowed."""
        W, H = self.data.cam["res"]
        kind = mi.Float if unit is None else mi.UInt64
        image = dr.zeros(kind, W * H * 3)
        class_image = dr.zeros(kind, 4 * W * H * 3) if by_class else None
        self._splat_unit = unit
        self._splat_overflow = dr.zeros(mi.UInt32, 1)
        sampler = mi.load_dict({"type": "independent"})
        # seed and path count as opaque values: one kernel for every pass
        sampler.seed(dr.opaque(mi.UInt32, (int(seed) + 0x5EED) & 0xFFFFFFFF), int(n_paths))
        try:
            self.light_walk(scene, sampler, dr.full(mi.Bool, True, int(n_paths)), image=image,
                            n_paths=dr.opaque(mi.Float, float(n_paths)), class_image=class_image)
            dr.eval(image, class_image, self._splat_overflow)
        finally:
            self._splat_unit = None
        if unit is not None and int(np.asarray(self._splat_overflow)[0]):
            return None
        scale = 1.0 if unit is None else unit
        out = np.asarray(image).astype(np.float64).reshape(H, W, 3) * scale
        if by_class:
            return out, np.asarray(class_image).astype(np.float64).reshape(4, H, W, 3) * scale
        return out
