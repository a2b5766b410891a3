"""Strategy 2's light side and strategy 3's light paths: the light walk (a mixin of the integrator).

One light subpath starts on a disk normal to the light that covers the object (flux E x disk
area), follows Fresnel-sampled reflections and refractions and free flights (channel-mixture
density), and keeps ONE eligible inside segment by weighted reservoir sampling: a segment of the
uncollided light whose chain (its key, `chains.key_push`) is not in the tables, or any segment
after a surface event since the walk's last medium vertex. A free flight that collides ends the
walk where the link from the previous vertex was straight or the chain was a table's (those paths
are the camera walk's). It also keeps the walk's *closing vertex* z: a straight collision after a
collision y on an eligible segment, the second strategy of the MIS pairs (`mis.py`).

Called by the camera walk (one walk per camera sample, no image) and by the light tracer (with an
image: every vertex the camera cannot reach is splatted to the pinhole, `light_tracer.py`).
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from harness.reference import chains
from harness.reference.refracted_nee import mis, path_classes
from harness.reference.refracted_nee.primitives import (channel_of, channel_value, color3, flight_pdf,
                                                        fresnel_direction, mixed, point3, segment_view, vec3)


@dataclass
class Segment:
    """What a camera path connects to: the light walk's chosen segment (origin, unit direction,
    length, flux per RGB channel; zero flux: none) and its closing vertex z (point, flux, the MIS
    terms g_z = h / (theta_b - theta_a) of z against y's segment and b_z = p(y) p(z | y) r^2;
    zero flux: none). With path classes: the light-side flags and medium vertices of the segment's
    path (before its scatterer) and of the closing vertex's (z included)."""

    origin: mi.Point3f
    direction: mi.Vector3f
    length: mi.Float
    flux: mi.Color3f
    z: mi.Point3f
    z_flux: mi.Color3f
    z_g: mi.Float
    z_b: mi.Float
    flags: mi.UInt32 | None = None
    n_light: mi.UInt32 | None = None
    z_flags: mi.UInt32 | None = None
    z_n: mi.UInt32 | None = None

    @classmethod
    def none(cls, classes: bool = False) -> "Segment":
        tally = (mi.UInt32(0), mi.UInt32(0), mi.UInt32(0), mi.UInt32(0)) if classes else (None,) * 4
        return cls(mi.Point3f(0.0), mi.Vector3f(0.0), mi.Float(0.0), mi.Color3f(0.0),
                   mi.Point3f(0.0), mi.Color3f(0.0), mi.Float(0.0), mi.Float(0.0), *tally)

    def gathered(self, k, active) -> "Segment":
        """Entry k of a batch of segments (one per path)."""
        return Segment(*(dr.gather(type(a), a, k, active) for a in self.parts()))

    def parts(self) -> tuple:
        return (self.origin, self.direction, self.length, self.flux, self.z, self.z_flux, self.z_g, self.z_b)



@dataclass
class Walk:
    """A light walk's loop state: its ray, whether it lives and is inside, its collisions so far
    (`stage`), surface events (`nev`), whether a surface event happened since its last collision,
    its flux, its chain key so far, the reservoir's weight sum W and chosen segment, and the last
    collision y on an eligible segment (its segment and free-flight density). `lead`: how far
    along the ray its origin lies past the surface point it was spawned at (as the camera
    walk's: segments and flights are measured from that point)."""

    ray: mi.Ray3f
    alive: mi.Bool
    inside: mi.Bool
    stage: mi.UInt32
    nev: mi.UInt32
    surf_since: mi.Bool
    flux: mi.Color3f
    key: mi.UInt64
    W: mi.Float
    seg: Segment
    y_o: mi.Point3f
    y_d: mi.Vector3f
    y_len: mi.Float
    y_pdf: mi.Float
    lead: mi.Float | None = None
    flags: mi.UInt32 | None = None   # path classes: the light side's flags so far
    steps: mi.UInt32 | None = None   # counted work: the walk's events so far
    tests: mi.UInt32 | None = None   # ... and the light tracer's candidate planes or faces tested


@dataclass
class Flight:
    """One free flight along the walk's current inside segment."""

    collide: mi.Bool      # the flight collides before the boundary
    go_on: mi.Bool        # ... and the walk continues from the collision
    closing: mi.Bool      # ... or the collision is the walk's closing vertex
    y: mi.Point3f         # the collision point
    pdf: mi.Float         # its free-flight density (channel mixture)


class LightWalk:
    def _walk_start(self, sampler, active):
        """A light walk's first state: a point on the disk normal to the light over the object,
        the light's flux through the disk. Returns (walk, the flux scale for roulette)."""
        D = self.data
        light = vec3(D.light)
        frame = mi.Frame3f(light)
        R = D.b_radius
        ctr = point3(D.b_centre)
        E = D.irradiance
        area = float(np.pi) * R * R
        disk = mi.warp.square_to_uniform_disk_concentric(sampler.next_2d(active)) * R
        o = ctr - 2.0 * R * light + frame.s * disk.x + frame.t * disk.y
        walk = Walk(ray=mi.Ray3f(o, light), alive=mi.Bool(active), inside=mi.Bool(False), stage=mi.UInt32(0),
                    nev=mi.UInt32(0), surf_since=mi.Bool(False),
                    flux=mi.Color3f(E[0] * area, E[1] * area, E[2] * area), key=mi.UInt64(0), W=mi.Float(0.0),
                    seg=Segment.none(self.config.path_classes), y_o=mi.Point3f(0.0), y_d=mi.Vector3f(0.0),
                    y_len=mi.Float(0.0), y_pdf=mi.Float(0.0), lead=mi.Float(0.0),
                    flags=mi.UInt32(0) if self.config.path_classes else None, steps=mi.UInt32(0),
                    tests=mi.UInt32(0))
        return walk, float(max(E)) * area

    # kernel loop: one symbolic loop over a light subpath's events; each step is a named helper
    @dr.syntax
    def light_walk(self, scene, sampler, active, image=None, n_paths=None, class_image=None):
        """One light subpath per lane (see the module docstring). Returns its Segment (the chosen
        segment's flux rescaled by the reservoir: W / its weight). With an image, also splats
        every vertex the camera walk cannot reach to the pinhole (light tracing, weight 1 /
        n_paths) and, with MIS, the closing vertex against the first camera vertex's segment
        connection (one call: a second loop could not read the splatted image). class_image: with
        path classes, the light-traced part by class as well ((4, H, W, 3) flat)."""
        walk, ref = self._walk_start(sampler, active)
        qch = self._channel_pdf()
        while walk.alive:
            walk.steps += 1
            si = scene.ray_intersect(walk.ray, walk.alive)
            walk.alive &= si.is_valid()
            seg = walk.alive & walk.inside
            table = self._walk_reservoir(walk, si, seg, sampler)
            fl = self._walk_flight(walk, si, seg, table, sampler, qch)
            if image is not None:
                lt_mis = (walk.seg.z_g, walk.seg.z_b, fl.closing) if self._light_mis_on() else None
                by_class = None if class_image is None else (
                    class_image, path_classes.class_of(walk.flags, walk.stage + 1))
                walk.tests += self.connect_camera(scene, fl.y, walk.flux * (1.0 / (4.0 * np.pi * n_paths)), image,
                                    (fl.go_on & walk.alive) | (fl.closing if self._light_mis_on() else False),
                                    mis_terms=lt_mis, by_class=by_class)
            new_d = mi.warp.square_to_uniform_sphere(sampler.next_2d(fl.go_on))
            self._walk_surface(walk, si, fl, new_d, sampler)
            self._walk_roulette(walk, ref, sampler)
        self._count("camera_walk_steps" if image is None else "light_walk_steps", walk.steps, active)
        if image is not None:
            self._count("camera_tests", walk.tests, active)
        s = walk.seg
        s.flux = dr.select(walk.W > 0, s.flux * (walk.W / dr.maximum(dr.max(s.flux), 1e-30)), 0.0)
        return s

    def _walk_reservoir(self, walk: Walk, si, seg, sampler):
        """Whether the current inside segment's chain is tabled, and the reservoir step: an
        eligible segment (untabled chain before the first collision, or after a surface event
        since the last one) replaces the chosen one with probability its weight / W."""
        D = self.data
        tabled = self.strategies.diagnostics.tabled
        if tabled == "none":
            table = seg & False
        elif tabled == "direct":   # inside after one event from outside: the direct beam
            table = seg & (walk.nev == 1)
        else:
            table = self.tabled(walk.key + chains.KEY_OFFSET, seg & (walk.nev <= D.key_events))
        eligible = seg & dr.select(walk.stage == 0, ~table, walk.surf_since)
        wk = dr.max(walk.flux)
        walk.W += dr.select(eligible, wk, 0.0)
        take = eligible & (sampler.next_1d(seg) * walk.W < wk)
        walk.seg.origin = dr.select(take, walk.ray.o - walk.lead * walk.ray.d, walk.seg.origin)
        walk.seg.direction = dr.select(take, walk.ray.d, walk.seg.direction)
        walk.seg.length = dr.select(take, si.t + walk.lead, walk.seg.length)
        walk.seg.flux = dr.select(take, walk.flux, walk.seg.flux)
        if walk.flags is not None:
            walk.seg.flags = dr.select(take, walk.flags, walk.seg.flags)
            walk.seg.n_light = dr.select(take, walk.stage, walk.seg.n_light)
        return table

    def _walk_flight(self, walk: Walk, si, seg, table, sampler, qch) -> Flight:
        """A free flight along the segment (density: the mixture over channels, weights q): the
        flux weighted by the collision or pass-through probability; with MIS, the closing pair."""
        D = self.data
        dg = self.strategies.diagnostics
        sig_t, sig_s = color3(D.st), color3(D.ss)
        ch = channel_of(sampler.next_1d(seg), qch)
        sc = channel_value(ch, D.st)
        tf = -dr.log(1.0 - sampler.next_1d(seg)) / sc      # from the surface point (Walk.lead)
        t_surface = si.t + walk.lead
        collide = seg & (tf < t_surface)
        tr_c = dr.exp(-sig_t * tf)
        pdf_c = flight_pdf(sig_t, qch, tf)
        tr_p = dr.exp(-sig_t * t_surface)
        p_pass = mixed(qch, tr_p)
        # a collision continues the walk only after a specular link of a non-table chain
        go_on = collide & dr.select(walk.stage == 0, ~table, walk.surf_since)
        if dg.straight_links_only:
            go_on &= False
        if dg.single_scattering_only:
            go_on &= walk.stage == 0
        walk.alive &= ~(collide & ~go_on)
        walk.flux *= dr.select(collide, sig_s * tr_c / dr.maximum(pdf_c, 1e-30),
                               dr.select(seg, tr_p / dr.maximum(p_pass, 1e-30), 1.0))
        fl = Flight(collide, go_on, collide & ~go_on & (walk.stage > 0) & ~walk.surf_since,
                    walk.ray.o + (tf - walk.lead) * walk.ray.d, pdf_c)
        if self.strategies.walk_mis:
            self._walk_closing(walk, si, fl)
        return fl

    def _walk_closing(self, walk: Walk, si, fl: Flight) -> None:
        """The closing pair: at a closing collision z, its point, flux and MIS terms against the
        last eligible collision y's segment; at a continuing collision, y's segment and density."""
        g_z, _, _ = segment_view(fl.y, walk.y_o, walk.y_d, walk.y_len)
        s = walk.seg
        s.z = dr.select(fl.closing, fl.y, s.z)
        s.z_flux = dr.select(fl.closing, walk.flux, s.z_flux)
        s.z_g = dr.select(fl.closing, g_z, s.z_g)
        s.z_b = dr.select(fl.closing, mis.walk_pair_density(walk.y_pdf, fl.pdf), s.z_b)
        if walk.flags is not None:
            s.z_flags = dr.select(fl.closing, walk.flags, s.z_flags)
            s.z_n = dr.select(fl.closing, walk.stage + 1, s.z_n)
        walk.y_o = dr.select(fl.go_on, walk.ray.o - walk.lead * walk.ray.d, walk.y_o)
        walk.y_d = dr.select(fl.go_on, walk.ray.d, walk.y_d)
        walk.y_len = dr.select(fl.go_on, si.t + walk.lead, walk.y_len)
        walk.y_pdf = dr.select(fl.go_on, fl.pdf, walk.y_pdf)

    def _walk_surface(self, walk: Walk, si, fl: Flight, new_d, sampler) -> None:
        """A surface event where no collision happened (Fresnel-sampled reflection or refraction;
        before the first collision it extends the chain key), or the new direction after one."""
        D = self.data
        surf = walk.alive & ~fl.collide
        cos_i = dr.dot(-walk.ray.d, si.n)
        walk.alive &= fl.collide | (walk.inside == (cos_i < 0))
        surf &= walk.alive
        fr, cos_t, _, eta_ti = mi.fresnel(cos_i, D.eta)
        refl = sampler.next_1d(surf) < fr
        d_surf = fresnel_direction(walk.ray.d, si.n, cos_i, cos_t, eta_ti, refl)
        ev = dr.select(walk.inside, dr.select(refl, mi.UInt32(chains.EVENT_R), mi.UInt32(chains.EVENT_O)),
                       dr.select(refl, mi.UInt32(chains.EVENT_X), mi.UInt32(chains.EVENT_T)))
        first = surf & (walk.stage == 0)
        pl = dr.gather(mi.UInt32, D.dev["plane"], si.prim_index, first)
        walk.key = dr.select(first & (walk.nev < D.key_events),
                             chains.key_push(walk.key, mi.UInt64(chains.key_digit(pl, ev)), D.key_base), walk.key)
        walk.nev = dr.select(surf, walk.nev + 1, walk.nev)
        if walk.flags is not None:
            walk.flags = path_classes.after_event(walk.flags, walk.inside, refl, surf)
        walk.inside = dr.select(surf & ~refl, ~walk.inside, walk.inside)
        walk.surf_since = dr.select(fl.go_on, False, dr.select(surf, True, walk.surf_since))
        walk.stage = dr.select(fl.go_on, walk.stage + 1, walk.stage)
        walk.ray = dr.select(fl.go_on, mi.Ray3f(fl.y, new_d), si.spawn_ray(d_surf))
        walk.lead = dr.select(fl.go_on, 0.0, dr.dot(walk.ray.o - si.p, walk.ray.d))

    @staticmethod
    def _walk_roulette(walk: Walk, ref: float, sampler) -> None:
        """Russian roulette on the flux after two surface events (exact in expectation)."""
        q = dr.minimum(dr.max(walk.flux) / ref, 1.0)
        rr = walk.alive & (walk.nev > 2)
        survive = sampler.next_1d(rr) < q
        walk.alive &= ~rr | survive
        walk.flux = dr.select(rr & survive, walk.flux / q, walk.flux)
        walk.alive &= walk.nev < 100000
