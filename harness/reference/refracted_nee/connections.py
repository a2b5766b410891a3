"""Strategy 2's camera side: a camera medium vertex connected to the light walk (a mixin of the
integrator): to one point of the walk's segment (equiangular sampling, isotropic scattering there,
a straight link) and to the walk's closing vertex, each with its MIS weight (`mis.py`).
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from harness.reference.refracted_nee import mis, path_classes
from harness.reference.refracted_nee.config import TALLIES
from harness.reference.refracted_nee.light_walk import Segment
from harness.reference.refracted_nee.primitives import color3, mixed, segment_view


@dataclass
class CameraVertex:
    """A camera path's medium vertex x, as the connections see it."""

    x: mi.Point3f
    prev: mi.Point3f        # the path's vertex before x (the camera ray's origin)
    from_medium: mi.Bool    # x was reached by a straight flight from a medium vertex (MIS pair 1)
    first_entry: mi.Bool    # x is the first vertex behind the entry refraction at prev (pair 2)
    n_scat: mi.UInt32       # the path's medium vertices so far, x included
    flags: mi.UInt32 | None = None   # path classes: the camera side's flags (path_classes)


class Connections:
    # kernel loop: one symbolic conditional, so that a SIMD packet with no walk segment skips it
    @dr.syntax
    def walk_terms(self, scene, u, v: CameraVertex, seg: Segment, active, q, w_other=None):
        """The light walk's terms at camera medium vertex v.x: the segment connection and the
        closing vertex's. 99% of the bunny's walks have neither, so they are computed under one
        conditional: a packet of lanes none of which has one skips the arithmetic and the shadow
        rays. min_vertices (diagnostics) counts the path's medium vertices: x and the segment's
        scatterer for the segment connection, x, z and z's scatterer for the closing vertex.
        With path classes (v.flags set): (the sum, the sum by class). w_other: the segment
        connection's weight against its line partner (`segment_partner`) where it has one."""
        # plain Python values only inside the conditional (its state is every variable it reads)
        S = self.strategies
        min_v = S.diagnostics.min_vertices
        segment_half, vertex_half = S.mis_half != "vertex", S.walk_mis and S.mis_half != "segment"
        tallied = S.diagnostics.tally is not None
        keep_med, keep_first, keep_other, keep_vertex = (S.keep(t) for t in TALLIES[1:])
        classes = v.flags is not None
        e = mi.Color3f(0.0)
        parts = path_classes.no_parts() if classes else ()
        has = active & ((dr.max(seg.flux) > 0) | (dr.max(seg.z_flux) > 0))
        if has:
            if segment_half:
                es = self.connect_segment(scene, u, v, seg, has & (v.n_scat + 1 >= min_v), q)
                if w_other is not None:
                    es *= w_other
                if tallied:
                    es *= dr.select(v.from_medium, keep_med, dr.select(v.first_entry, keep_first, keep_other))
                e += es
                if classes:
                    parts = path_classes.routed(es, path_classes.class_of(v.flags | seg.flags,
                                                                          v.n_scat + seg.n_light + 1), parts)
            if vertex_half:
                ev = self.connect_vertex(scene, v.x, seg, has & (v.n_scat + 2 >= min_v), q)
                ev = ev * keep_vertex if tallied else ev
                e += ev
                if classes:
                    parts = path_classes.routed(ev, path_classes.class_of(v.flags | seg.z_flags, v.n_scat + seg.z_n),
                                                parts)
        return (e, parts) if classes else e

    def connect_segment(self, scene, u, v: CameraVertex, seg: Segment, active, q):
        """Irradiance at camera vertex x from the first-collision source on the light-walk
        segment: equiangular sampling of one point y on the segment (pdf proportional to
        1 / |x - y|^2, from the uniform number u), isotropic scattering at y, a straight link
        inside the medium (a shadow ray). E = phi sigma_s/(4 pi) e^(-sigma_t (s + r))
        (theta_b - theta_a) / h, times the MIS weight against the closing vertex where x was
        reached by a straight flight from a medium vertex, or against the light-traced closing
        vertex where x is the first camera vertex behind the entry refraction (with light tracing
        in the pass)."""
        D, S = self.data, self.strategies
        x = v.x
        sig_t, sig_s = color3(D.st), color3(D.ss)
        ok = active & (dr.max(seg.flux) > 0)
        g_x, h, (delta, ta, tb) = segment_view(x, seg.origin, seg.direction, seg.length)
        h = dr.maximum(h, D.eps * 1e-3)
        th = dr.lerp(ta, tb, u)
        t = h * dr.tan(th)
        s = dr.clip(delta + t, 0.0, seg.length)
        y = seg.origin + s * seg.direction
        to_y = y - x
        dist = dr.norm(to_y)
        ok &= dist > 0
        if S.link_tests:   # inside a convex object every straight link stays in the medium
            vis = mi.Ray3f(x, to_y / dr.maximum(dist, 1e-30))
            vis.maxt = dist * (1.0 - 1e-4)
            ok &= ~scene.ray_test(vis, ok)
        e = seg.flux * sig_s * dr.exp(-sig_t * (s + dist)) * ((tb - ta) / h * (1.0 / (4.0 * np.pi)))
        if S.walk_mis:
            w, b = mis.segment_weight(sig_t, q, g_x, dr.norm(x - v.prev), s, dist)
            e *= dr.select(v.from_medium, w, 1.0)
            if self._light_mis_on():
                a_c = mis.first_vertex_density(D.cam, D.eta, sig_t, x, v.prev, q) * g_x
                e *= dr.select(v.first_entry, mis.balance(a_c, self._light_ratio() * b), 1.0)
        return dr.select(ok, e, 0.0)

    def connect_vertex(self, scene, x, seg: Segment, active, q):
        """Irradiance at camera medium vertex x from the light walk's closing vertex z (flux
        phi_z, isotropic): phi_z e^(-sigma_t d) / (4 pi d^2) through a straight link inside the
        medium, times its MIS weight against the segment connection at z."""
        D = self.data
        sig_t = color3(D.st)
        ok = active & (dr.max(seg.z_flux) > 0)
        to_z = seg.z - x
        d = dr.norm(to_z)
        ok &= d > 0
        if self.strategies.link_tests:
            vis = mi.Ray3f(x, to_z / dr.maximum(d, 1e-30))
            vis.maxt = d * (1.0 - 1e-4)
            ok &= ~scene.ray_test(vis, ok)
        w = mis.vertex_weight(sig_t, q, d, seg.z_g, seg.z_b)
        e = seg.z_flux * dr.exp(-sig_t * d) * (w / (4.0 * np.pi * dr.maximum(d * d, 1e-30)))
        return dr.select(ok, e, 0.0)

    def partner_lanes(self, ray, si, path, before, seg: Segment):
        """The flights whose segment connection gets the line partner (mis.py, the third pair): a
        flight inside that starts at a surface event (not the entry refraction where a
        light-traced partner weighs it) and passes within a mean free path of a light-walk
        segment's line. Returns (lanes, flight start, direction, length T)."""
        S = self.strategies
        _, _, n0, inside = before
        lanes = inside & ~path.from_medium & si.is_valid() & (dr.max(seg.flux) > 0)
        if self._light_mis_on():
            lanes &= ~((path.depth == 1) & (n0 == 0))
        lanes &= n0 + 2 >= S.diagnostics.min_vertices
        o, T = ray.o - path.lead * ray.d, dr.maximum(si.t + path.lead, 0.0)
        # only flights that pass within a mean free path (the least attenuated channel's) of the
        # line: farther, the collision's 1 / h is at most that mfp's inverse, a finite variance
        near = 1.0 / float(min(self.data.st))
        lanes &= mis.line_distance(o, ray.d, seg.origin, seg.direction, T) < near
        return lanes, o, mi.Vector3f(ray.d), T

    # kernel loop: one symbolic conditional, so that a SIMD packet with no partner lane skips it
    @dr.syntax
    def segment_partner(self, scene, flight, before, v: CameraVertex, seg: Segment, q, t_z):
        """The line partner on the lanes of `flight` (partner_lanes' tuple and two uniforms u): its
        own sample, a point z' of the flight drawn from the line density and connected to the segment
        (equiangular, as the collision's connection), and the collision's balance weight at its
        distance t_z; both weighted by the balance heuristic over the two techniques' full-path
        densities. v: the collision's vertex (flags, previous point). Returns (the collision's
        weight, 1 off the lanes; the sample's contribution f x term; its class index or None)."""
        lanes, o, d, T, u = flight
        f0, p0, n0, _ = before
        w_other = mi.Float(1.0)
        add = mi.Color3f(0.0)
        if lanes:
            view = mis.line_view(o, d, seg.origin, seg.direction, T, self.data.eps * 1e-3)
            d_ff, d_line = self._partner_densities(p0, view, T, t_z, q)
            w_other = dr.select(t_z < T, mis.balance(d_ff, d_line), 1.0)
            t = mis.line_sample(u.x, view, T)
            z = CameraVertex(o + t * d, v.prev, mi.Bool(False), mi.Bool(False), n0 + 1, v.flags)
            e = self.connect_segment(scene, u.y, z, seg, lanes, q)
            d_ff, d_line = self._partner_densities(p0, view, T, t, q)
            st, ss = color3(self.data.st), color3(self.data.ss)
            add = e * f0 * ss * dr.exp(-st * t) * (self.strategies.keep("segment_other") / (4.0 * np.pi)) / dr.maximum(
                d_ff + d_line, 1e-30)
        cls = None if v.flags is None else path_classes.class_of(v.flags | seg.flags, n0 + 1 + seg.n_light + 1)
        return w_other, add, cls

    def _partner_densities(self, p0, view, T, t, q):
        """(classical collision density, line partner's density) of distance t, times the prefix's
        densities p0 under the channel mixture q (the two techniques' full-path densities)."""
        st = color3(self.data.st)
        tr = dr.exp(-st * t)
        return mixed(q, p0 * st * tr), mixed(q, p0) * mis.line_pdf(t, view, T)
