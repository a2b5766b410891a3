"""The MIS weights of the two strategy pairs, and the densities they read.

The paths (..., x, z, y, segment) whose camera link x -> z is a straight flight from a medium
vertex x have two strategies: the segment connection at the camera vertex z (z drawn by the camera
walk, y by equiangular sampling on the segment; density p_cam(z | x) h / ((theta_b - theta_a)
r^2)) and the walk's closing vertex z connected to x (y drawn by the walk's free flight on the
segment, z by its next flight; density p(y) p(z | y) / r^2). The first has a 1 / h singularity
where z nears the segment (the point-to-line singularity of photon beams: the bunny's
fireflies), the second a 1 / d^2 one where z nears x; each is weighted by the balance heuristic
over the two densities (nominal densities under the channel mixture q, the same function of the
path on both sides, so the weights sum to 1 on every path). Paths whose link into z is not such a
flight keep the segment connection alone.

The second pair: where z is the camera's first vertex behind the entry refraction, the closing
vertex is light-traced to the pinhole instead, against the first camera vertex's segment
connection, with the pass's light paths per camera sample n_l in the light tracer's density.

Both sides of each pair call the functions here: they must be the same functions.
"""
from __future__ import annotations

import drjit as dr
import numpy as np

from harness.reference.refracted_nee.primitives import camera_density, flight_pdf, point3, vec3


def walk_pair_density(pdf_y, pdf_z):
    """The light walk's density of its closing pair (y on the segment, then z) times r^2 = |z - y|^2:
    the flight density to y, an isotropic direction, the flight density to z."""
    return pdf_y * pdf_z * (1.0 / (4.0 * np.pi))


def camera_link_density(sig_t, q, d):
    """p_cam(z | x) over the volume: an isotropic direction and the flight density at the
    distance d, p(d) / (4 pi d^2)."""
    return flight_pdf(sig_t, q, d) / (4.0 * np.pi * dr.maximum(d * d, 1e-30))


def balance(a, b):
    """The balance heuristic's weight of the strategy with density a against one with density b."""
    return a / dr.maximum(a + b, 1e-30)


def first_vertex_density(cam: dict, eta: float, sig_t, x, c, q):
    """The camera's density of its first vertex x behind the entry refraction at c (the same
    function as the light tracer's `camera_density`, times the flight c -> x)."""
    o = point3(cam["origin"])
    fw = vec3(cam["forward"])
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
    return camera_density(cam, dr.dot(wo, fw), r1, r2, cos1, cos2, eta) * flight_pdf(sig_t, q, r1)


def segment_weight(sig_t, q, g_x, d_prev, s, dist):
    """The segment connection's weight against the closing vertex (pair 1): camera density
    p_cam(x | x_prev) g_x against the walk's pair density at y (distance s along the segment)
    and x (distance dist from y)."""
    a = camera_link_density(sig_t, q, d_prev) * g_x
    b = walk_pair_density(flight_pdf(sig_t, q, s), flight_pdf(sig_t, q, dist))
    return balance(a, b), b


def vertex_weight(sig_t, q, d, g_z, b_z):
    """The closing vertex's weight against the segment connection at z (pair 1)."""
    return balance(b_z, camera_link_density(sig_t, q, d) * g_z)


def light_traced_weight(dens_flight, g_z, b_z, light_ratio):
    """The light-traced closing vertex's weight n_l p_l / (n_c p_c + n_l p_l) (pair 2), with
    p_c = the camera's density of z x the equiangular density of y (dens_flight x g_z) and
    p_l = b_z, both times r^2."""
    a = dens_flight * g_z
    lb = light_ratio * b_z
    return lb / dr.maximum(a + lb, 1e-30)


# The third pair: a camera flight that starts at a surface event (an internal reflection, or the
# entry refraction where no light-traced partner weighs it) ends at a vertex z whose segment
# connection has no partner on the light side (the closing vertex would have to reach the camera
# path through the specular event), so its 1 / h singularity as z nears the segment's line would
# be unweighted: infinite variance. Its partner samples z on the same flight from a density
# proportional to 1 / h(t) (the distance from the flight's point at t to the segment's line):
# h(t)^2 = h0^2 + A (t - t0)^2 with A = sin^2 of the angle between the lines, so the density is
# 1 / (Z sqrt((t - t0)^2 + b^2)), b = h0 / sqrt(A), Z = asinh((T - t0) / b) - asinh(-t0 / b) on
# [0, T) (uniform where the lines are parallel). Both techniques draw y on the segment by
# equiangular sampling from z, so their balance weights are over the densities of t alone.

def _across(o, d, s_o, s_d):
    """The flight's origin and direction across the segment's line (their parts normal to s_d),
    sin^2 of the lines' angle A, whether they are parallel, and the closest approach's t0."""
    w0 = o - s_o
    w_perp = w0 - dr.dot(w0, s_d) * s_d
    d_perp = d - dr.dot(d, s_d) * s_d
    A = dr.squared_norm(d_perp)
    parallel = A < 1e-8
    t0 = dr.select(parallel, 0.0, -dr.dot(w_perp, d_perp) / dr.maximum(A, 1e-30))
    return w_perp, d_perp, A, parallel, t0


def line_distance(o, d, s_o, s_d, T):
    """The least distance from the flight o + t d, t in [0, T], to the segment's line."""
    w_perp, d_perp, _, _, t0 = _across(o, d, s_o, s_d)
    return dr.norm(w_perp + dr.clip(t0, 0.0, T) * d_perp)


def line_view(o, d, s_o, s_d, T, h_min):
    """The flight o + t d, t in [0, T), seen from the segment's line (s_o, unit s_d): (t0, b, Z,
    parallel) of its density proportional to 1 / h(t); h0 at least h_min."""
    w_perp, d_perp, A, parallel, t0 = _across(o, d, s_o, s_d)
    h0 = dr.maximum(dr.norm(w_perp + t0 * d_perp), h_min)
    b = h0 / dr.sqrt(dr.maximum(A, 1e-30))
    Z = dr.asinh((T - t0) / b) - dr.asinh(-t0 / b)
    return t0, b, Z, parallel | ~(Z > 0)


def line_sample(u, view, T):
    """A distance t in [0, T) from the line density of `view` (line_view)."""
    t0, b, Z, parallel = view
    t = t0 + b * dr.sinh(dr.asinh(-t0 / b) + u * Z)
    return dr.clip(dr.select(parallel, u * T, t), 0.0, T)


def line_pdf(t, view, T):
    """The line density of `view` at distance t (per unit length)."""
    t0, b, Z, parallel = view
    return dr.select(parallel, 1.0 / dr.maximum(T, 1e-30),
                     1.0 / dr.maximum(Z * dr.sqrt(dr.square(t - t0) + b * b), 1e-30))
