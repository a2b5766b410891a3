"""Screen-space separable subsurface scattering, in the style of Jimenez et al. 2009 ("Screen-space
perceptual rendering of human skin") and Jimenez et al. 2015 ("Separable subsurface scattering"):
a second real-time method, measured by the harness through its external-renderer protocol.

A template for your own method: it reads only the protocol's `scene.json` and `mesh.ply`
(harness/methods/external.py documents both) and imports nothing from the harness.

    python -m harness.methods.examples.ssss_blur SCENE_JSON OUT_EXR [OUT_JSON]

The method:
1. G-buffer: per pixel centre, the first surface hit (position, interpolated shading normal,
   coverage) by ray casting (embree through trimesh; a GPU would rasterise).
2. Irradiance transmitted into the surface: E_t = Ft(n.l) (n.l) E, shadowed (shadow rays).
3. Two separable blurs of E_t (horizontal, then vertical) with a 1-D kernel per colour channel:
   the marginal k(x) = int Rd(sqrt(x^2 + y^2)) dy of the classical dipole profile, normalised.
   Taps are placed in mm and converted to pixels by each pixel's footprint (so the kernel
   follows distance); a tap far behind or before the centre in depth, or off the object, is
   pulled towards the centre's value (Jimenez 2015's depth test), which keeps energy.
4. Radiance L = Ft(n.v) / pi * Rd_total * blurred E_t, with Rd_total the profile's own integral
   over the plane (computed here numerically, independently of the harness's closed form).

What it approximates (what the harness measures): the product of two 1-D marginals for a
radial 2-D profile, a screen-space neighbourhood (nothing hidden from the camera scatters
light, so thin parts and back-lit objects get no transmitted light), the tangent plane for the
distance between points, and no surface reflection for rough boundaries.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

TAPS = 25                 # per pass and channel (Jimenez 2015 ships 11-25)
ENERGY_RADIUS = 0.995     # the kernel spans the radius holding this fraction of the marginal's energy


# ------------------------------------------------------------------ the diffusion profile

def dipole_rd(r_mm, d):
    """Classical dipole Rd(r) per channel (Jensen et al. 2001), r in mm: (..., 3) 1/mm^2."""
    r = np.asarray(r_mm, float)[..., None]
    s_tr = np.asarray(d["sigma_tr_per_mm"])
    zr, zv, alb = np.asarray(d["z_r_mm"]), np.asarray(d["z_v_mm"]), np.asarray(d["albedo_prime"])
    dr, dv = np.sqrt(r * r + zr * zr), np.sqrt(r * r + zv * zv)
    term = lambda z, dd: z * (s_tr * dd + 1.0) * np.exp(-s_tr * dd) / dd ** 3
    return alb / (4 * math.pi) * (term(zr, dr) + term(zv, dv))


def kernels(derived, taps=TAPS):
    """Per channel: tap offsets (taps, 3) mm, weights (taps, 3) summing to 1, Rd_total (3,)."""
    s_tr = np.asarray(derived["sigma_tr_per_mm"])
    mfp = np.asarray(derived["mean_free_path_mm"])
    length = np.maximum(1.0 / s_tr, mfp)                 # the profile's length scale per channel
    # Rd_total = int_0^inf 2 pi r Rd(r) dr, numerically (log-spaced r: the profile's peak and tail)
    r = np.concatenate([[0.0], np.geomspace(1e-6, 1.0, 4000)])[:, None] * (60.0 * length)[None]
    rd_total = np.array([np.trapezoid(2 * math.pi * r[:, c] * dipole_rd(r[:, c], derived)[:, c], r[:, c])
                         for c in range(3)])
    offsets, weights = np.zeros((taps, 3)), np.zeros((taps, 3))
    for c in range(3):
        x = np.linspace(0.0, 30.0 * length[c], 1500)
        y = np.concatenate([[0.0], np.geomspace(1e-6, 1.0, 800)]) * 30.0 * length[c]
        prof = dipole_rd(np.sqrt(x[:, None] ** 2 + y[None, :] ** 2), derived)[..., c]
        marginal = 2.0 * np.trapezoid(prof, y, axis=1)       # k(x), x >= 0
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (marginal[1:] + marginal[:-1]) * np.diff(x))])
        radius = float(np.interp(ENERGY_RADIUS, cum / cum[-1], x))
        # taps denser near the centre (u^2 spacing), each weighted by the marginal over its cell
        u = np.linspace(-1.0, 1.0, taps)
        off = np.sign(u) * u * u * radius
        edges = np.concatenate([[-radius * 1.0001], 0.5 * (off[1:] + off[:-1]), [radius * 1.0001]])
        cdf = lambda t: np.sign(t) * np.interp(np.abs(t), x, cum)
        w = cdf(edges[1:]) - cdf(edges[:-1])
        offsets[:, c], weights[:, c] = off, w / w.sum()
    return offsets, weights, rd_total


def schlick_ft(f0, cos):
    return 1.0 - (f0 + (1.0 - f0) * (1.0 - np.clip(cos, 0.0, 1.0)) ** 5)


# ------------------------------------------------------------------ the passes

def gbuffer(doc, mesh):
    """Per pixel: coverage (H, W) bool, position (H, W, 3), normal (H, W, 3), view dir (H, W, 3)."""
    import trimesh

    cam = doc["camera"]
    W, H = cam["resolution"]
    o = np.asarray(cam["origin_mm"], float)
    f = np.asarray(cam["target_mm"], float) - o
    f /= np.linalg.norm(f)
    r = np.cross(f, cam["up"])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    t = math.tan(math.radians(cam["fov_deg"]) / 2.0)
    xs = ((np.arange(W) + 0.5) / W * 2.0 - 1.0) * t * W / H
    ys = (1.0 - (np.arange(H) + 0.5) / H * 2.0) * t
    X, Y = np.meshgrid(xs, ys)
    d = X[..., None] * r + Y[..., None] * u + f
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    loc, ray, tri = mesh.ray.intersects_location(np.broadcast_to(o, (H * W, 3)), d.reshape(-1, 3),
                                                 multiple_hits=False)
    cover = np.zeros(H * W, bool)
    cover[ray] = True
    pos, nrm = np.zeros((H * W, 3)), np.zeros((H * W, 3))
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[tri], loc)
    n = np.einsum("ij,ijk->ik", bary, mesh.vertex_normals[mesh.faces[tri]])
    pos[ray], nrm[ray] = loc, n / np.linalg.norm(n, axis=1, keepdims=True)
    depth = ((pos - o) @ f).reshape(H, W)
    return cover.reshape(H, W), pos.reshape(H, W, 3), nrm.reshape(H, W, 3), d, depth, t


def transmitted_irradiance(doc, mesh, cover, pos, nrm):
    wl = -np.asarray(doc["light"]["direction"], float)
    wl /= np.linalg.norm(wl)
    cos = np.where(cover, nrm @ wl, 0.0)
    lit = cover & (cos > 0)
    eps = 1e-4 * float(np.linalg.norm(mesh.extents))
    origins = pos[lit] + (nrm[lit] + wl) * eps
    visible = np.zeros_like(lit)
    visible[lit] = ~mesh.ray.intersects_any(origins, np.broadcast_to(wl, origins.shape))
    f0 = doc["material"]["derived"]["schlick_F0"]
    e = np.where(visible, schlick_ft(f0, cos) * cos, 0.0)
    return e[..., None] * np.asarray(doc["light"]["irradiance"], float)


def blur_pass(img, cover, depth, mm_per_px, offsets, weights, axis):
    """One separable pass along `axis` (1: x, 0: y): per channel, taps in mm -> pixels."""
    H, W = cover.shape
    out = np.zeros_like(img)
    yy, xx = np.mgrid[0:H, 0:W]
    along = xx if axis == 1 else yy
    n = W if axis == 1 else H
    for c in range(3):
        acc = np.zeros((H, W))
        for off, w in zip(offsets[:, c], weights[:, c]):
            p = along + off / mm_per_px
            p0 = np.floor(p).astype(int)
            fr = p - p0
            val = np.zeros((H, W))
            for q, wq in ((p0, 1.0 - fr), (p0 + 1, fr)):
                ok = (q >= 0) & (q < n)
                qc = np.clip(q, 0, n - 1)
                iy, ix = (yy, qc) if axis == 1 else (qc, xx)
                ok &= cover[iy, ix]
                # Jimenez 2015: a tap off the object or at another depth falls back to the centre
                s = np.clip(np.abs(depth[iy, ix] - depth) / max(abs(off), 1e-9), 0.0, 1.0)
                s = np.where(ok, s, 1.0)
                v = (1.0 - s) * img[iy, ix, c] + s * img[..., c]
                val += wq * v
            acc += w * val
        out[..., c] = np.where(cover, acc, 0.0)
    return out


def render(doc: dict, workdir=None):
    """The plugin entry: (RGBA image, sidecar) for a protocol scene document."""
    import trimesh

    mesh = trimesh.load(doc["geometry"]["ply"], process=False, force="mesh")
    d = doc["material"]["derived"]
    offsets, weights, rd_total = kernels(d)
    t0 = time.perf_counter()
    cover, pos, nrm, view, depth, tan_half = gbuffer(doc, mesh)
    t1 = time.perf_counter()
    e_t = transmitted_irradiance(doc, mesh, cover, pos, nrm)
    t2 = time.perf_counter()
    H = cover.shape[0]
    mm_per_px = np.maximum(2.0 * depth * tan_half / H, 1e-9)
    b = blur_pass(e_t, cover, depth, mm_per_px, offsets, weights, axis=1)
    b = blur_pass(b, cover, depth, mm_per_px, offsets, weights, axis=0)
    t3 = time.perf_counter()
    cos_o = np.clip(-(nrm * view.reshape(nrm.shape)).sum(-1), 0.0, 1.0)
    L = schlick_ft(d["schlick_F0"], cos_o)[..., None] / math.pi * rd_total * b
    rgba = np.concatenate([np.where(cover[..., None], L, 0.0), cover[..., None].astype(float)], -1)
    t4 = time.perf_counter()
    ms = {"gbuffer": (t1 - t0) * 1e3, "irradiance": (t2 - t1) * 1e3, "blur": (t3 - t2) * 1e3,
          "compose": (t4 - t3) * 1e3}
    sidecar = {"frame_ms": sum(ms.values()), "pass_ms": ms,
               "device": "CPU (numpy + embree ray casting; not a GPU)",
               "settings": {"taps": TAPS, "energy_radius": ENERGY_RADIUS, "rd_total": rd_total.tolist()}}
    return rgba.astype(np.float32), sidecar


def write_exr(path, img):
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.FLOAT)
    spec.channelnames = ("R", "G", "B", "A")[: img.shape[2]]
    if out is None or not out.open(str(path), spec):
        raise SystemExit(f"cannot write {path}: {oiio.geterror()}")
    out.write_image(img)
    out.close()


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (2, 3):
        print(__doc__.split("\n\n")[2], file=sys.stderr)
        return 2
    doc = json.loads(Path(argv[0]).read_text())
    img, sidecar = render(doc)
    write_exr(argv[1], img)
    if len(argv) == 3:
        Path(argv[2]).write_text(json.dumps(sidecar, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
