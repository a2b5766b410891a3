"""The shared camera and light-space conventions: every renderer uses these, so that their images
line up pixel for pixel.

Right-handed world, +y up; look-at camera with vertical fov in degrees; image row 0 at the top;
pixel centres at half-integers. Every renderer derives its rays or matrices from here.
"""
from __future__ import annotations

import math

import numpy as np


def look_at_basis(origin, target, up):
    """(right, true_up, forward) unit vectors of a look-at camera, world space."""
    o, t, u = (np.asarray(v, float) for v in (origin, target, up))
    f = t - o
    f /= np.linalg.norm(f)
    r = np.cross(f, u)
    r /= np.linalg.norm(r)
    return r, np.cross(r, f), f


def view_matrix(cam) -> np.ndarray:
    r, u, f = look_at_basis(cam.origin_mm, cam.target_mm, cam.up)
    o = np.asarray(cam.origin_mm, float)
    M = np.eye(4)
    M[0, :3], M[1, :3], M[2, :3] = r, u, -f
    M[:3, 3] = -M[:3, :3] @ o
    return M


def projection_matrix(cam, near: float, far: float) -> np.ndarray:
    w, h = cam.resolution
    t = 1.0 / math.tan(math.radians(cam.fov_deg) / 2.0)
    P = np.zeros((4, 4))
    P[0, 0] = t * h / w
    P[1, 1] = t
    P[2, 2] = (far + near) / (near - far)
    P[2, 3] = 2 * far * near / (near - far)
    P[3, 2] = -1.0
    return P


def primary_rays(cam) -> tuple[np.ndarray, np.ndarray]:
    """Ray origins and unit directions through every pixel centre: (H, W, 3) each, row 0 top."""
    w, h = cam.resolution
    r, u, f = look_at_basis(cam.origin_mm, cam.target_mm, cam.up)
    t = math.tan(math.radians(cam.fov_deg) / 2.0)
    xs = ((np.arange(w) + 0.5) / w * 2.0 - 1.0) * t * w / h
    ys = (1.0 - (np.arange(h) + 0.5) / h * 2.0) * t
    X, Y = np.meshgrid(xs, ys)
    d = X[..., None] * r + Y[..., None] * u + f
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = np.broadcast_to(np.asarray(cam.origin_mm, float), d.shape).copy()
    return o, d


def light_basis(direction):
    """Orthonormal (x_l, y_l, z_l) with z_l = -direction (pointing towards the light)."""
    z = -np.asarray(direction, float)
    z /= np.linalg.norm(z)
    a = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return x, np.cross(z, x), z


COVERAGE_RAYS_PER_BLOCK = 1 << 22   # rays per block of image rows: memory stays flat at any resolution


COVERAGE_NOTICE_RAYS = 1 << 26   # above this many rays (about 20 s on 2 cores) a bar shows the tracing


def pixel_coverage(cam, mesh, sub: int = 4, notice: bool = False) -> np.ndarray:
    """Per pixel, the fraction of a sub x sub grid of camera rays that hit `mesh` (a trimesh in
    world mm): the object's coverage, the same for every renderer (the EXRs' alpha, the metrics'
    masks). (H, W) float32 in [0, 1]. Traced in blocks of image rows (COVERAGE_RAYS_PER_BLOCK
    rays each), so an 8192 x 8192 image needs a few hundred MiB, not tens of GiB. With `notice`,
    more than COVERAGE_NOTICE_RAYS rays say so on stderr, with a bar on a terminal."""
    import sys

    from rich.progress import Progress

    w, h = cam.resolution
    slow = notice and w * h * sub * sub > COVERAGE_NOTICE_RAYS
    if slow:
        print(f"tracing the object's pixel coverage: {w} x {h} pixels, {w * h * sub * sub:,} rays ...",
              file=sys.stderr, flush=True)
    r, u, f = look_at_basis(cam.origin_mm, cam.target_mm, cam.up)
    t = math.tan(math.radians(cam.fov_deg) / 2.0)
    offs = (np.arange(sub) + 0.5) / sub
    xs = ((np.arange(w)[:, None] + offs[None]).ravel() / w * 2.0 - 1.0) * t * w / h
    ys_all = (1.0 - (np.arange(h)[:, None] + offs[None]).ravel() / h * 2.0) * t
    rows = max(1, COVERAGE_RAYS_PER_BLOCK // (w * sub * sub))
    out = np.empty((h, w), np.float32)
    origin = np.asarray(cam.origin_mm, float)
    with Progress(transient=True, disable=not (slow and sys.stderr.isatty())) as bar:
        task = bar.add_task("pixel coverage", total=h)
        for y0 in range(0, h, rows):
            y1 = min(h, y0 + rows)
            X, Y = np.meshgrid(xs, ys_all[y0 * sub:y1 * sub])
            d = X[..., None] * r + Y[..., None] * u + f
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            o = np.broadcast_to(origin, (d.shape[0] * d.shape[1], 3))
            hit = mesh.ray.intersects_any(o, d.reshape(-1, 3)).reshape(y1 - y0, sub, w, sub)
            out[y0:y1] = hit.mean(axis=(1, 3))
            bar.advance(task, y1 - y0)
    return out


def interp_normals(geom, points, tri):
    """Shading normals at surface points of triangles `tri` (barycentric interpolation)."""
    import trimesh

    tris = geom.vertices_mm[geom.faces[tri]]
    bary = trimesh.triangles.points_to_barycentric(tris, points)
    n = np.einsum("ij,ijk->ik", bary, geom.normals[geom.faces[tri]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def camera_hits(scene, geom):
    """Per pixel centre: mask (H, W) and, for object pixels, positions and normals (M, 3)."""
    o, d = primary_rays(scene.camera)
    H, W = d.shape[:2]
    loc, ray_idx, tri = geom.shading_mesh.ray.intersects_location(o.reshape(-1, 3), d.reshape(-1, 3),
                                                          multiple_hits=False)
    mask = np.zeros(H * W, bool)
    mask[ray_idx] = True
    order = np.argsort(ray_idx)
    pos, tri = loc[order], tri[order]
    return mask.reshape(H, W), pos, interp_normals(geom, pos, tri), d.reshape(-1, 3)[np.sort(ray_idx)]
