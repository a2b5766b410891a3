"""Strategy 1's walk: camera paths through the smooth boundary and the medium (a mixin of the
integrator).

Camera paths are traced as usual: the smooth dielectric reflects or refracts (Fresnel and total
internal reflection included; radiance x eta^2 on crossing), free flights and isotropic
scattering inside. At each medium vertex the path adds the light walk's terms
(`connections.py`), and on each inside flight the tabled beams (`beam_terms.py`): at its
collision where the flight was shorter than its clearance, else at a forced collision on it
(`_forced_point`: a flight that leaves still gathers). A flight from a surface event toward a
light-walk segment also draws the segment connection's line partner
(`connections.segment_partner`; mis.py's third pair). Chromatic media: the free-flight channel
is drawn once per path with probabilities q, and the path is weighted by the mixture density
sum_c q_c p_c (the balance heuristic, one sample: unbiased for every q with all q_c > 0).
Russian roulette from rr_depth on. A flight out of a surface event starts at the surface point,
not at the spawned ray's origin a few micrometres past it (`CameraPath.lead`): measured from the
origin, every crossing skipped that layer and read e^(-sigma_t x offset) low.

One vertex is `_path_step`, straight-line code on masks, so that Mitsuba's loop (`sample`) and the
regenerating loop (`regeneration.py`) share it.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from harness.reference.refracted_nee import guiding, path_classes
from harness.reference.refracted_nee.connections import CameraVertex
from harness.reference.refracted_nee.light_walk import Segment
from harness.reference.refracted_nee.primitives import (cell_of, channel_of, channel_value, color3, fresnel_direction,
                                                        in_grid, mixed, vec3)

NO_DEPTH_CAP = 2 ** 31 - 1


@dataclass
class CameraPath:
    """A camera path's state between vertices: radiance L, contribution f per channel and density
    p under each channel's free-flight strategy (normalised together), whether the ray is inside,
    its depth, its medium vertices, its free-flight coefficient sig_c (the drawn channel's
    sigma_t), whether the current ray leaves a medium vertex, and `lead`: how far along the
    current ray its origin lies past the surface point it left (a ray spawned at the surface
    starts a few micrometres off it, (1 + |p|) x Mitsuba's RayEpsilon along the normal; the
    medium segment is measured from the surface point, so that no layer of that thickness is
    skipped), and how many of its flights needed no ray cast (`_clearance`). With path classes: the camera side's flags (path_classes) and L by class (a
    tuple of four; empty without)."""

    L: mi.Color3f
    f: mi.Color3f
    p: mi.Color3f
    inside: mi.Bool
    depth: mi.UInt32
    n_scat: mi.UInt32
    sig_c: mi.Float
    from_medium: mi.Bool
    lead: mi.Float
    skipped: mi.UInt32
    flags: mi.UInt32 | None = None
    L_classes: tuple = ()
    guide: "Guide | None" = None


@dataclass
class Guide:
    """A guided camera path's state (`guiding.py`): the outward normal at its last entry point,
    the current flight's cosines to the entry and light guides, the technique the path was drawn
    with (for all its vertices), the drawn channel's Dwivedi constants nu and L, and the path's
    density per channel under the two guided techniques (CameraPath.p is the classical one's;
    all three are normalised together)."""

    entry: mi.Vector3f
    mu_entry: mi.Float
    mu_light: mi.Float
    technique: mi.UInt32
    nu: mi.Float
    L: mi.Float
    p_entry: mi.Color3f
    p_light: mi.Color3f


class CameraWalk:
    def _path_start(self, sampler, active, qch) -> CameraPath:
        """A camera path's initial state, its free-flight channel drawn with probabilities qch."""
        ch = channel_of(sampler.next_1d(active), qch)
        sig_c = channel_value(ch, self.data.st)
        classes = self.config.path_classes
        guide = None
        if self.config.guiding:
            u = sampler.next_1d(active)
            w0, w1, _ = guiding.GUIDE_MIX
            tech = dr.select(u < w0, mi.UInt32(0), dr.select(u < w0 + w1, mi.UInt32(1), mi.UInt32(2)))
            guide = Guide(mi.Vector3f(0.0, 0.0, 1.0), mi.Float(0.0), mi.Float(0.0), tech,
                          mi.Float(channel_value(ch, self.data.guide["nu"])), mi.Float(channel_value(ch, self.data.guide["L"])),
                          mi.Color3f(1.0), mi.Color3f(1.0))
        return CameraPath(mi.Color3f(0.0), mi.Color3f(1.0), mi.Color3f(1.0), mi.Bool(False), mi.UInt32(0),
                          mi.UInt32(0), mi.Float(sig_c), mi.Bool(False), mi.Float(0.0), mi.UInt32(0),
                          mi.UInt32(0) if classes else None,
                          path_classes.no_parts() if classes else (), guide)

    def _path_step(self, scene, sampler, ray, active, path: CameraPath, seg: Segment, qch):
        """One vertex of a camera path (a free flight or a surface event), as straight-line code on
        masks: the beams and the light walk's terms at a medium vertex, Fresnel reflection or
        refraction at the surface, Russian roulette. Updates `path`; returns (ray, active)."""
        u_free = sampler.next_1d(active)
        t_free = dr.select(path.inside, -dr.log(1.0 - u_free) / self._flight_coefficient(path), dr.inf)
        clear = self._clearance(ray.o, active & path.inside & path.from_medium)
        if self._controls_on(path):   # the flight's control variate (control_variates.py)
            self._subtract_control(path, self.flight_control(ray, t_free, path, active & path.inside & path.from_medium, qch))
        skip = active & (t_free < clear)
        path.skipped = path.skipped + dr.select(skip, 1, 0)
        si = scene.ray_intersect(ray, active & ~skip)
        before = (path.f, path.p, path.n_scat, active & path.inside)
        scatter, surface, active, tt, pmean = self._flight(si, ray, active, path, qch, t_free)
        x = ray.o + (tt - path.lead) * ray.d
        path.n_scat = path.n_scat + dr.select(scatter & active, 1, 0)
        v = CameraVertex(x, ray.o - path.lead * ray.d, path.from_medium, (path.n_scat == 1) & (path.depth == 1) & path.inside, path.n_scat,
                         path.flags)
        lit = scatter & active
        k = (1.0 / (4.0 * np.pi)) / dr.maximum(pmean, 1e-30)

        w_other, extra = None, None
        if self._partner_on(path):   # the segment connection's line partner (mis.py, the third pair)
            flight = self.partner_lanes(ray, si, path, before, seg)
            flight += (sampler.next_2d(flight[0]),)
            w_other, add, cls = self.segment_partner(scene, flight, before, v, seg, qch, tt)
            extra = (flight[0], add if cls is None else (add, path_classes.routed(add, cls, path_classes.no_parts())))
        if self._forced_nee_on(path):   # one lookup per flight: at the collision before C, else forced
            vb, lanes, fb, kb = self._forced_point(sampler, (ray, si, skip, clear), path, before, qch, (v, lit, k))
            self._add_vertex_terms(path, self._beam_sum(scene, sampler, vb, lanes), lanes, kb, fb)
            if self._walks_gather():
                self._add_vertex_terms(path, self._walk_sum(scene, sampler, v, lit, seg, qch, w_other), lit, k)
        else:
            self._add_vertex_terms(path, self._vertex_terms(scene, sampler, v, lit, seg, qch, w_other), lit, k)
        if extra is not None:
            self._add_vertex_terms(path, extra[1], extra[0], 1.0, 1.0)
        wo_phase = self._scatter_direction(sampler, path, scatter & active)
        d_surf, active = self._surface_event(sampler, si, ray, active, (scatter, surface), path)
        ray = dr.select(scatter, mi.Ray3f(x, wo_phase), si.spawn_ray(d_surf))
        path.lead = dr.select(scatter, 0.0, dr.dot(ray.o - si.p, ray.d))
        path.from_medium = mi.Bool(scatter)
        active = self._roulette(sampler, active, path, pmean)
        return ray, active

    @staticmethod
    def _add_vertex_terms(path: CameraPath, nee, lanes, k, f=None):
        """path.L (and its classes) += f x the vertex terms x k on `lanes` (f: the path's own)."""
        f = path.f if f is None else f
        if path.flags is not None:
            nee, parts = nee
            path.L_classes = tuple(Lc + dr.select(lanes, f * c * k, 0.0) for Lc, c in zip(path.L_classes, parts))
        path.L = path.L + dr.select(lanes, f * nee * k, 0.0)

    def _subtract_control(self, path: CameraPath, term):
        """path.L -= a control variate's term (control_variates.py). Its conditional mean is 0, so
        it may go with any strategy and class chosen from the path so far: with the beams' tally
        (the expected future it is weighed against is mostly theirs) and, with path classes, the
        class of the path as it stands."""
        term = term * self.strategies.keep("beams")
        if path.flags is not None:
            path.L_classes = path_classes.routed(-term, path_classes.class_of(path.flags, path.n_scat), path.L_classes)
        path.L = path.L - term

    def _forced_nee_on(self, path: CameraPath) -> bool:
        """Whether the beams are looked up at a forced collision (`_forced_point`): the diagnostics'
        switch, on classical (unguided) walks."""
        return self.strategies.diagnostics.forced_nee and path.guide is None

    def _forced_point(self, sampler, flight, path: CameraPath, before, qch, at_collision):
        """Where the beams of this flight are looked up, and with what weight. A flight shorter
        than its clearance C (no cast) looks them up at its collision, as ever. A ray-cast inside
        flight looks them up at a forced collision instead: a point drawn between C and the
        surface t_s from the drawn channel's free-flight density truncated to [C, t_s), whose
        density per channel is sigma_t e^(-sigma_t t) / (1 - e^(-sigma_t (t_s - C))) (the flight's
        chance of passing C times the truncated density), weighted by the channels' mixture like
        every vertex. The two estimate the flight's part before C and after it apart: exact, and
        a flight that leaves the medium still gathers the beams it crossed.
        flight = (ray, si, skip, C); before = the path's (f, p, n_scat, inside lanes) before the
        flight; at_collision = (vertex, lanes, weight k) of the collision's lookup.
        Returns (vertex, lanes, f, k) of the one lookup."""
        ray, si, skip, clear = flight
        f0, p0, n0, inside = before
        v, lit, k = at_collision
        span = dr.maximum(si.t + path.lead - clear, 0.0)
        eligible = inside & ~skip & si.is_valid()
        lanes = mi.Bool(eligible)
        sig = path.sig_c
        u = sampler.next_1d(lanes)
        t = dr.minimum(clear - dr.log(1.0 - u * (1.0 - dr.exp(-sig * span))) / sig, clear + span)
        sig_s, sig_t = color3(self.data.ss), color3(self.data.st)
        a = dr.exp(-sig_t * t)
        p = p0 * sig_t * a / dr.maximum(1.0 - dr.exp(-sig_t * span), 1e-30)
        pmix = mixed(qch, p)
        lanes &= (span > 0) & (pmix > 0)
        y = ray.o + (t - path.lead) * ray.d
        vb = CameraVertex(dr.select(lanes, y, v.x), v.prev, v.from_medium, v.first_entry,
                          dr.select(lanes, n0 + 1, v.n_scat), v.flags)
        kb = dr.select(lanes, (1.0 / (4.0 * np.pi)) / dr.maximum(pmix, 1e-30), k)
        return vb, lanes | (lit & ~eligible), dr.select(lanes, f0 * sig_s * a, path.f), kb

    def _scatter_direction(self, sampler, path: CameraPath, scatter):
        """The direction out of a scattering vertex: isotropic, or (guiding) drawn by the path's
        technique, whose cosines to both guides the next flight's densities need."""
        if path.guide is None:
            return mi.warp.square_to_uniform_sphere(sampler.next_2d(scatter))
        g = path.guide
        u_dir = sampler.next_2d(scatter)
        to_light = -vec3(self.data.light)
        axis = dr.select(g.technique == 1, g.entry, to_light)
        guided = guiding.direction_about(axis, guiding.sample_cosine(u_dir.x, g.nu, g.L), u_dir.y)
        wo = dr.select(g.technique == 0, mi.warp.square_to_uniform_sphere(u_dir), guided)
        g.mu_entry = dr.select(scatter, dr.dot(wo, g.entry), g.mu_entry)
        g.mu_light = dr.select(scatter, dr.dot(wo, to_light), g.mu_light)
        return wo

    def _flight_coefficient(self, path: CameraPath):
        """The drawn channel's free-flight coefficient for the current flight: sigma_t, or (a
        guided path's flight out of a scattering vertex) Dwivedi's sigma_t (1 - mu / nu)."""
        g = path.guide
        if g is None:
            return path.sig_c
        mu = dr.select(g.technique == 1, g.mu_entry, g.mu_light)
        stretch = dr.select(path.from_medium & (g.technique != 0), 1.0 - mu / g.nu, 1.0)
        return path.sig_c * stretch

    def _guided_densities(self, path: CameraPath, scatter, tt_inside, plain):
        """The flight's density per channel under the two guided techniques (per unit length at a
        collision, a probability at the surface), relative to an isotropic direction; `plain`
        (the classical density) where the flight does not leave a scattering vertex."""
        g = path.guide
        sig_t = color3(self.data.st)
        nu, L = color3(self.data.guide["nu"]), color3(self.data.guide["L"])
        out = []
        for mu in (g.mu_entry, g.mu_light):
            s = sig_t * (1.0 - mu / nu)
            e = dr.exp(-s * tt_inside)
            d = guiding.relative_pdf(mu, nu, L) * dr.select(scatter, s * e, e)
            out.append(dr.select(path.from_medium, d, plain))
        return out

    def _clearance(self, o, candidates):
        """The clearance of o's cell (`harness.reference.clearance`: a lower bound on the distance to
        the surface) on the lanes `candidates` with o inside that grid, else 0. A flight from o
        shorter than it cannot reach the surface, so its ray cast can be skipped (the cast would find
        the surface farther away; on or off, the same image). 0 everywhere with skip_inner_casts off."""
        D = self.data
        if not self.strategies.diagnostics.skip_inner_casts:
            return mi.Float(0.0)
        g = D.cl
        ok = candidates & in_grid(o, g["origin"], g["cell"], g["dims"])
        bound = dr.gather(mi.Float, D.dev["clearance"], cell_of(o, g["origin"], g["cell"], g["dims"]), ok)
        return dr.select(ok, dr.maximum(bound, 0.0), 0.0)

    def _flight(self, si, ray, active, path: CameraPath, qch, t_free):
        """The free flight inside (channel sig_c, length t_free drawn) against the surface hit (si:
        none where the cast was skipped, `_clearance`): which happens, the contribution and
        densities per channel attenuated and renormalised. The flight starts at the surface point
        the ray left (`CameraPath.lead` before its origin). Returns (scatter, surface, active,
        distance from that point, the mixture density of the path so far)."""
        sig_s, sig_t = color3(self.data.ss), color3(self.data.st)
        hit = si.is_valid()
        t_surface = dr.select(hit, si.t + path.lead, dr.inf)   # a skipped lane's si holds no hit
        scatter = active & path.inside & (t_free < t_surface)
        surface = active & ~scatter & hit
        active = active & (scatter | surface)
        tt = dr.select(scatter, t_free, t_surface)
        tt_inside = dr.select(path.inside & active, tt, 0.0)
        tr = dr.exp(-sig_t * tt_inside)
        f = path.f * dr.select(scatter, sig_s * tr, tr)
        plain = dr.select(scatter, sig_t * tr, tr)
        p = path.p * plain
        g = path.guide
        m = dr.maximum(dr.maximum(p.x, p.y), p.z)
        if g is not None:
            d_entry, d_light = self._guided_densities(path, scatter, tt_inside, plain)
            pe, pl = g.p_entry * d_entry, g.p_light * d_light
            m = dr.maximum(m, dr.maximum(dr.max(pe), dr.max(pl)))
        good = m > 0
        active &= good
        scale = dr.select(good, 1.0 / m, 0.0)
        path.f = f * scale
        path.p = p * scale

        pmean = mixed(qch, path.p)
        if g is not None:   # one-sample MIS over the techniques, per path (weights GUIDE_MIX)
            g.p_entry, g.p_light = pe * scale, pl * scale
            w0, w1, w2 = guiding.GUIDE_MIX
            pmean = w0 * pmean + w1 * mixed(qch, g.p_entry) + w2 * mixed(qch, g.p_light)
        return scatter, surface, active, tt, pmean

    def _vertex_terms(self, scene, sampler, v: CameraVertex, lit, seg: Segment, qch, w_other=None):
        """What medium vertex v receives (on the lanes `lit`): the tabled beams (rouletted), and
        the light walk's segment and closing-vertex terms. With path classes: (the sum, the sum by
        class)."""
        nee = self._beam_sum(scene, sampler, v, lit)
        if not self._walks_gather():
            return nee
        walk = self._walk_sum(scene, sampler, v, lit, seg, qch, w_other)
        if v.flags is None:
            return nee + walk
        return nee[0] + walk[0], tuple(a + b for a, b in zip(nee[1], walk[1]))

    def _walks_gather(self) -> bool:
        """Whether camera vertices gather the light walk's terms."""
        S = self.strategies
        return S.light_walk and not S.diagnostics.single_scattering_only

    def _walk_sum(self, scene, sampler, v: CameraVertex, lit, seg: Segment, qch, w_other=None):
        """The light walk's segment and closing-vertex terms at medium vertex v (`connections.py`;
        w_other: the segment connection's weight against its line partner)."""
        return self.walk_terms(scene, sampler.next_1d(lit), v, seg, lit, qch, w_other)

    def _partner_on(self, path: CameraPath) -> bool:
        """Whether surface-started flights get the segment connection's line partner (the
        diagnostics' switch; camera vertices gather the light walk's segments; classical walks)."""
        S = self.strategies
        return (S.diagnostics.segment_partner and self._walks_gather() and S.mis_half != "vertex"
                and path.guide is None)

    def _beam_sum(self, scene, sampler, v: CameraVertex, lit):
        """The tabled beams (rouletted) at medium vertex v on the lanes `lit`, within the
        diagnostics' path restrictions. With path classes: (the sum, the sum by class)."""
        S = self.strategies
        first_only = S.diagnostics.single_scattering_only
        classes = v.flags is not None
        nee = self.beams_at_rouletted(scene, sampler, v.x, lit & (v.n_scat >= S.diagnostics.min_vertices) &
                                      ((v.n_scat == 1) | (not first_only)), by_class=classes)
        parts = ()
        if classes:
            nee, parts = self._beam_classes(v, nee)
        if S.diagnostics.tally is not None:
            nee *= S.keep("beams")
            parts = tuple(p * S.keep("beams") for p in parts)
        return (nee, parts) if classes else nee

    @staticmethod
    def _beam_classes(v: CameraVertex, sums):
        """The beam terms (total, internally reflected, re-entering chains) by path class, seen from
        camera vertex v: (total, parts)."""
        total, ir, re = sums
        parts = path_classes.routed(total - ir - re, path_classes.class_of(v.flags, v.n_scat), path_classes.no_parts())
        parts = path_classes.routed(ir, path_classes.class_of(v.flags | path_classes.IR, v.n_scat), parts)
        parts = path_classes.routed(re, mi.UInt32(path_classes.REENTRY_CLASS), parts)
        return total, parts

    def _surface_event(self, sampler, si, ray, active, kinds, path: CameraPath):
        """Fresnel reflection or refraction (TIR included) where the ray met the surface (kinds =
        (scatter, surface) masks); the diagnostics' path restrictions. Returns (the new direction,
        active); updates the path's contribution (eta^2 on crossing) and side."""
        dg = self.strategies.diagnostics
        scatter, surface = kinds
        wi = -ray.d
        cos_i = dr.dot(wi, si.n)
        consistent = path.inside == (cos_i < 0)
        active &= scatter | consistent
        if dg.straight_links_only:
            active &= scatter | (path.n_scat == 0)
        if dg.single_scattering_only:
            active &= path.n_scat == 0
        r, cos_t, _, eta_ti = mi.fresnel(cos_i, self.data.eta)
        refl = sampler.next_1d(active) < r
        if self._controls_on(path):   # the Fresnel choice's control variate (control_variates.py)
            self._subtract_control(path, self.fresnel_control(si, ray, path, refl, r, surface & active & path.inside,
                                                              self._channel_pdf()))
        if dg.camera_single_refraction:
            active &= ~(surface & (path.n_scat == 0) & (refl | path.inside))
        d_surf = fresnel_direction(ray.d, si.n, cos_i, cos_t, eta_ti, refl)
        path.f = path.f * dr.select(surface & ~refl, eta_ti * eta_ti, 1.0)
        if path.guide is not None:   # the entry guide: the outward normal where the path last came in
            path.guide.entry = dr.select(surface & active & ~refl & ~path.inside, si.n, path.guide.entry)
        if path.flags is not None:
            path.flags = path_classes.after_event(path.flags, path.inside, refl, surface & active)
        path.inside = dr.select(surface & ~refl, ~path.inside, path.inside)
        return d_surf, active

    def _roulette(self, sampler, active, path: CameraPath, pmean):
        """The depth cap, then Russian roulette from rr_depth on (survival at most 0.95)."""
        cfg = self.config
        path.depth = path.depth + 1
        active &= path.depth < (cfg.max_depth if cfg.max_depth > 0 else NO_DEPTH_CAP)
        rr = active & (path.depth > cfg.rr_depth)
        f = path.f
        q = dr.minimum(dr.maximum(dr.maximum(f.x, f.y), f.z) / dr.maximum(pmean, 1e-30), 0.95)
        survive = sampler.next_1d(rr) < q
        active &= ~rr | survive
        path.f = dr.select(rr, f * dr.select(survive, 1.0 / q, 0.0), f)
        return active

    # kernel loop: Mitsuba's render loop, one camera path per lane; the vertex is `_path_step`
    @dr.syntax
    def sample(self, scene, sampler, ray, medium=None, active=True):
        """One camera path per lane (Mitsuba's render loop)."""
        self.prepare(scene)
        qch = self._channel_pdf()
        ray = mi.Ray3f(ray)
        active = mi.Bool(active)
        path = self._path_start(sampler, active, qch)
        seg = Segment.none(self.config.path_classes)
        if self.strategies.light_walk:
            seg = self.light_walk(scene, sampler, active)
        while active:
            ray, active = self._path_step(scene, sampler, ray, active, path, seg, qch)
        self._count("camera_vertices", path.depth, True)
        self._count("camera_casts_skipped", path.skipped, True)
        return mi.Spectrum(path.L), mi.Bool(True), [c for Lc in path.L_classes for c in (Lc.x, Lc.y, Lc.z)]
