"""Strategy 1's lookup: the tabled beams at a medium vertex (a mixin of the integrator class).

At a medium vertex x the camera walk adds, for every tabled chain whose beam reaches x, the
chain's irradiance x exp(-sigma_t x inside length). The candidates come from x's cell of a uniform
grid; each is tested exactly (the prism of its lit face, then on a non-convex object or for a
chain with legs: a visibility ray, one face ray-cast per leg, and a shadow ray towards the light).
Two roulettes make the long walks of a high-albedo medium cheap, both exact in expectation:
a lookup is made with probability min(1, B / tau) (B: its cell's bound, `cell_bounds`), and a
term of weighted value c below tau has its ray casts made with probability c / tau.

Reads `self.data` (SceneData) and `self.strategies`; the pass's tau through `self._inv_tau()`.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from harness.reference.refracted_nee import path_classes
from harness.reference.refracted_nee.primitives import cell_of, color3, hits_plane, vec3


class BeamTerms:
    # kernel loop: one symbolic loop over a grid cell's candidates (the candidate test and the chain's ray casts are helpers)
    @dr.syntax
    def beams_at(self, scene, x, active, sampler=None, weight=None, by_class=False):
        """Sum over the grid cell's entries whose prism holds x: irradiance x exp(-sigma_t
        inside length), where the back-traced chain meets its planes and sees the light.

        With a sampler and the lookup's weight w (1 / the lookup's probability), every term
        whose chain needs ray casts (a visibility test, its legs, a shadow ray) and whose
        weighted value w c is below tau is tested with probability w c / tau and weighted by
        its inverse: exact in expectation (the tests only multiply c by 0 or 1), and each term
        is tested with probability min(1, c / tau) overall, whatever its cell's roulette.

        by_class: also the sums of the terms whose chains internally reflect (and do not
        re-enter) and of those that re-enter (path_classes.chain_flags): (total, ir, reentry)."""
        D = self.data
        casts = (not D.convex) or D.has_legs
        rouletted = sampler is not None and self.strategies.term_roulette
        w_lookup = mi.Float(1.0) if weight is None else mi.Float(weight)
        cid = cell_of(x, D.g_origin, D.g_cell, D.dims)
        j = dr.gather(mi.UInt32, D.dev["start"], cid, active)
        end = dr.gather(mi.UInt32, D.dev["start"], cid + 1, active)
        tested = dr.select(active, end - j, 0)
        acc = mi.Color3f(0.0)
        acc_ir, acc_re = mi.Color3f(0.0), mi.Color3f(0.0)
        while active & (j < end):
            fi, s, c, ok = self._candidate(x, j)
            wt = mi.Float(1.0)   # 1 / the probability that this term's ray casts are made
            if casts:
                c, ok, wt = self._chain_casts(scene, sampler if rouletted else None, x, (fi, s, c, ok), w_lookup)
            acc += dr.select(ok, c * wt, 0.0)
            if by_class:
                lf = dr.gather(mi.UInt32, D.dev["entry_flags"], fi, ok)
                re = (lf & path_classes.REENTRY) != 0
                acc_re += dr.select(ok & re, c * wt, 0.0)
                acc_ir += dr.select(ok & ~re & ((lf & path_classes.IR) != 0), c * wt, 0.0)
            j += 1
        self._count("beam_candidates", tested, tested > 0)
        return (acc * w_lookup, acc_ir * w_lookup, acc_re * w_lookup) if by_class else acc * w_lookup

    def _candidate(self, x, j):
        """Candidate j of the cell: (entry, distance s back along its beam to its face, the term
        irradiance x exp(-sigma_t s), whether x lies in the entry's prism above the pruning cut)."""
        D = self.data
        d = D.dev
        fi = dr.gather(mi.UInt32, d["faces"], j)
        ps = dr.gather(mi.Vector4f, d["prism"], fi * 3)
        pa = dr.gather(mi.Vector4f, d["prism"], fi * 3 + 1)
        pb = dr.gather(mi.Vector4f, d["prism"], fi * 3 + 2)
        s = x.x * ps.x + x.y * ps.y + x.z * ps.z - ps.w
        al = x.x * pa.x + x.y * pa.y + x.z * pa.z - pa.w
        be = x.x * pb.x + x.y * pb.y + x.z * pb.z - pb.w
        ok = (s > 0) & (al >= 0) & (be >= 0) & (al + be <= 1) & (fi < D.n_entries_max)
        c = dr.gather(mi.Color3f, d["irr"], fi, ok) * dr.exp(-color3(D.st) * s)
        ok &= dr.max(c) > D.cut
        return fi, s, c, ok

    def _chain_casts(self, scene, sampler, x, cand, w_lookup):
        """The ray casts of candidate `cand` = (entry, s, term, ok) where its chain needs them (on a
        non-convex object, or a chain with legs): visibility back to its face, each leg's face
        ray-cast (attenuating the term inside), the shadow ray at the first face. With a sampler,
        rouletted by the term's weighted value (see beams_at). Returns (term, ok, weight)."""
        D = self.data
        d = D.dev
        fi, s, c, ok = cand
        wt = mi.Float(1.0)
        l0 = dr.gather(mi.UInt32, d["leg_start"], fi, ok)
        l1 = dr.gather(mi.UInt32, d["leg_start"], fi + 1, ok)
        check = ok & ((l1 > l0) | (not D.convex))
        if sampler is not None:
            pt = dr.minimum(dr.max(c) * w_lookup * self._inv_tau(), 1.0)
            keep = sampler.next_1d(check) < pt
            ok &= ~check | keep
            check &= keep
            wt = dr.select(check, dr.rcp(pt), wt)
        w = dr.gather(mi.Vector3f, d["w"], fi, check)
        vis = mi.Ray3f(x, -w)
        vis.maxt = s * (1.0 - 1e-5) - D.eps
        # a point closer to its face than the offset has nothing between them; and only the lanes
        # that test may lose the term (a masked lane's answer is not "unoccluded": a negative
        # maxt read as a hit, and dropped every term within D.eps of its face)
        tests = check & (vis.maxt > 0)
        ok &= ~(tests & scene.ray_test(vis, tests))
        check &= ok
        p = mi.Point3f(x - s * w)
        if D.has_legs:
            c, check, p = self._legs(scene, l0, l1, (c, check, p))
        n1 = dr.gather(mi.Vector3f, d["n1"], fi, check)
        sh = mi.Ray3f(p + n1 * D.eps, -vec3(D.light))
        check &= ~scene.ray_test(sh, check)
        ok = dr.select((l1 > l0) | (not D.convex), check, ok)
        return c, ok, wt

    # kernel loop: one symbolic loop over a chain's legs, walked back from the final beam to its first face
    @dr.syntax
    def _legs(self, scene, l0, l1, state):
        """Legs l0 .. l1 - 1 of a chain from point p: each a face ray-cast onto the leg's plane,
        the term attenuated along the legs inside. state = (term, check, p); returns it updated."""
        D = self.data
        d = D.dev
        c, check, p = state
        sig_t = color3(D.st)
        k = mi.UInt32(l0)
        while check & (k < l1):
            ld = dr.gather(mi.Vector3f, d["leg_dir"], k)
            lo_ = dr.gather(mi.Vector3f, d["leg_off"], k)
            si, check = hits_plane(scene, d["plane"], p + lo_ * D.eps, -ld, dr.gather(mi.UInt32, d["leg_plane"], k), check)
            ins = dr.gather(mi.Float, d["leg_inside"], k) > 0.5
            c *= dr.select(ins, dr.exp(-sig_t * si.t), 1.0)
            check &= dr.max(c) > D.cut
            p = si.p
            k += 1
        return c, check, p

    def beams_at_rouletted(self, scene, sampler, x, active, by_class=False):
        """beams_at(x), looked up with probability p = min(1, B / tau) and weighted 1 / p, where
        B bounds every beam term of x's cell (`cell_bounds`) and tau is nee_tau x the brightest
        entry's irradiance: exact in expectation for any p > 0, and the many vertices deep
        inside, whose beams are all faint, skip most lookups (nee_tau = 0: every lookup)."""
        D = self.data
        if self._tau() <= 0:
            return self.beams_at(scene, x, active, by_class=by_class)
        cid = cell_of(x, D.g_origin, D.g_cell, D.dims)
        bound = dr.gather(mi.Float, D.dev["cell_bound"], cid, active)
        p = dr.minimum(bound * self._inv_tau(), 1.0)
        active &= sampler.next_1d(active) < p
        # no sampler where the terms are not rouletted: it would be the candidate loop's state for nothing
        return self.beams_at(scene, x, active, sampler if self.strategies.term_roulette else None,
                             dr.select(p > 0, dr.rcp(p), 0.0), by_class)

    def tabled(self, key, valid):
        """Whether a chain key (UInt64) is among the tables' (binary search, unrolled)."""
        D = self.data
        n = D.n_keys
        lo = mi.UInt32(0)
        hi = mi.UInt32(n)
        for _ in range(max(1, int(np.ceil(np.log2(n + 1))) + 1)):
            open_ = lo < hi
            mid = (lo + hi) >> 1
            km = dr.gather(mi.UInt64, D.dev["keys"], mid, open_ & valid)
            right = km < key
            lo = dr.select(open_ & right, mid + 1, lo)
            hi = dr.select(open_ & ~right, mid, hi)
        found = valid & (lo < n)
        return found & (dr.gather(mi.UInt64, D.dev["keys"], lo, found) == key)
