"""Small Dr.Jit building blocks shared by the integrator's strategies: device uploads, the
uniform-grid cell of a point, a segment seen from a point, free-flight and camera densities, the
free-flight channel draw. Import after the Mitsuba variant is set (`mi` types resolve at call time).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


def floats(a):
    """A numpy array as a flat device Float array."""
    return mi.Float(np.ascontiguousarray(a, np.float32).ravel())


def uints(a):
    """A numpy array as a flat device UInt32 array."""
    return mi.UInt32(np.ascontiguousarray(a, np.uint32).ravel())


def vec3(c):
    """A Python triple as a Vector3f (literal)."""
    return mi.Vector3f(c[0], c[1], c[2])


def point3(c):
    return mi.Point3f(c[0], c[1], c[2])


def color3(c):
    return mi.Color3f(c[0], c[1], c[2])


def segment_view(x, s_o, s_d, s_len):
    """How the segment (origin, unit direction, length) looks from x: (h / (theta_b - theta_a),
    h, (delta, theta_a, theta_b)), h the distance from x to the segment's line, delta the foot
    point's position along it and theta the angles of the segment's ends seen from the foot
    point (the equiangular parametrisation: dtheta = h ds / r^2)."""
    delta = dr.dot(x - s_o, s_d)
    h = dr.norm(x - (s_o + delta * s_d))
    ta = dr.atan2(-delta, h)
    tb = dr.atan2(s_len - delta, h)
    return h / dr.maximum(tb - ta, 1e-30), h, (delta, ta, tb)


def flight_pdf(sig_t, q, d):
    """The free-flight collision density at distance d under the channel mixture q (a list)."""
    tr = dr.exp(-sig_t * d)
    return q[0] * sig_t.x * tr.x + q[1] * sig_t.y * tr.y + q[2] * sig_t.z * tr.z


def mixed(q, c):
    """A per-channel value under the channel mixture q: sum_c q_c c_c."""
    return q[0] * c.x + q[1] * c.y + q[2] * c.z


def select_all(mask, new, old):
    """dr.select over two tuples of arrays, item by item."""
    return tuple(dr.select(mask, a, b) for a, b in zip(new, old))


def camera_density(cam: dict, cz, r1, r2, cos1, cos2, eta: float):
    """The camera's density, per pixel sample and over the volume, of reaching the point at
    distance r1 past its refraction at distance r2 (cosines cos1 inside, cos2 outside; cz the
    direction's cosine to the view axis), free flight not included: (1 - F) p_pixel(w_o) /
    (dA_perp / dw_o), with the refracted bundle's cross-section per solid angle dA_perp / dw_o =
    (r2 + r1 / eta) (r2 cos1 / cos2 + r1 cos2 / (eta cos1)) (sagittal x tangential)."""
    a_px = (2.0 * cam["tan_half"] / cam["res"][1]) ** 2
    fr, _, _, _ = mi.fresnel(cos2, eta)
    jac = (r2 + r1 / eta) * (r2 * cos1 / cos2 + r1 * cos2 / (eta * cos1))
    return (1.0 - fr) / (a_px * cz * cz * cz * jac)


def cell_of(x, origin, cell, dims):
    """Linear index of the uniform-grid cell (origin, cell size, dims: Python lists) holding x,
    clamped to the grid."""
    rel = (x - mi.Vector3f(origin[0], origin[1], origin[2])) / mi.Vector3f(cell[0], cell[1], cell[2])
    ix = dr.clip(mi.Int32(dr.floor(rel.x)), 0, dims[0] - 1)
    iy = dr.clip(mi.Int32(dr.floor(rel.y)), 0, dims[1] - 1)
    iz = dr.clip(mi.Int32(dr.floor(rel.z)), 0, dims[2] - 1)
    return mi.UInt32((ix * dims[1] + iy) * dims[2] + iz)


def in_grid(x, origin, cell, dims):
    """Whether x lies in the uniform grid (origin, cell size, dims: Python lists)."""
    rel = (x - point3(origin)) / vec3(cell)
    return (rel.x >= 0) & (rel.y >= 0) & (rel.z >= 0) & (rel.x < dims[0]) & (rel.y < dims[1]) & (rel.z < dims[2])


def mirror(d, n):
    """The direction d reflected about the unit normal n."""
    return d - 2.0 * dr.dot(d, n) * n


def hits_plane(scene, plane_of_face, o, d, plane, ok):
    """(hit, ok): the first surface the ray (o, d) meets, and ok narrowed to lanes where that
    hit exists and lies on `plane` (plane ids of the mesh's faces in `plane_of_face`). This is
    how every beam leg beyond the direct one is verified: a face ray-cast, not a prism test."""
    si = scene.ray_intersect(mi.Ray3f(o, d), ok)
    ok = ok & si.is_valid()
    ok = ok & (dr.gather(mi.UInt32, plane_of_face, si.prim_index, ok) == plane)
    return si, ok


def channel_of(u, q):
    """The free-flight channel (0, 1, 2) drawn from the uniform number u with probabilities q."""
    return dr.select(u < q[0], mi.UInt32(0), dr.select(u < q[0] + q[1], mi.UInt32(1), mi.UInt32(2)))


def channel_value(ch, values):
    """values[ch] for a channel index array ch (values: a Python triple)."""
    return dr.select(ch == 0, values[0], dr.select(ch == 1, values[1], values[2]))


def fresnel_direction(ray_d, n, cos_i, cos_t, eta_ti, refl):
    """The direction after a smooth-dielectric event at normal n (cos_i = dot(-ray_d, n); cos_t
    and eta_ti from mi.fresnel): the mirror direction where `refl`, else the refracted one."""
    d_refl = mirror(ray_d, n)
    d_refr = -eta_ti * (-ray_d) + (eta_ti * cos_i + cos_t) * n
    return dr.normalize(dr.select(refl, d_refl, d_refr))
