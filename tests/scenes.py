"""Synthetic scenes with exact truth for the capture tests.

Speckle: a jittered grid of Gaussian dots evaluated analytically at any
real-valued position, so a rectified pair's right image is the left texture
displaced by an exact sub-pixel disparity (no resampling of a pixel image);
the two images differ in gain, offset, blur and noise, as two real cameras do.

A small speckle take: two pods of two IR cameras (with lens distortion) and a
dot projector at each pod's centre look at a face-sized ellipsoid with a nose;
each camera pixel's ray is cast with Open3D, the speckle intensity is the
analytic dot texture at the hit's projector coordinates times a Lambertian
term, so both cameras of a pair see the same intensity at the same surface
point. Truth: camera-frame depth per pixel on the distorted grid and the mesh.

A slit pair: a plane with an opening a few rows high through which both cameras
see a surface far behind, as the lips' opening.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capture.options import MatchOptions
from lipcap.rigfile import Camera, Rig, write_rig

#: The matcher's single pass (no slanted-window growth, no row check) with the generic windows
#: these synthetic pairs were tuned for: the settings match_stereo had before its options were
#: those of lipcap reconstruct.
PLAIN = MatchOptions(max_coarse_disparities=48, coarse_radius=2, lr_band=None, grow=0, grow_sigma=4.0,
                     grow_max_residual=0.5, grow_side_zncc=0.6, row_zncc=None)

PAIR = ("left_ir0", "left_ir1")


class DotTexture:
    """Band-limited speckle: one Gaussian dot per ``cell`` x ``cell`` cell."""

    def __init__(self, *, cell=2.2, sigma=0.8, seed=0, extent=4096):
        rng = np.random.default_rng(seed)
        n = int(extent / cell) + 8
        self.cell, self.sigma, self.n = cell, sigma, n
        self.jx = rng.uniform(0, cell, (n, n))
        self.jy = rng.uniform(0, cell, (n, n))
        self.amp = rng.uniform(0.2, 1.0, (n, n)) * (rng.random((n, n)) < 0.7)
        self.off = 4  # cells of margin for negative coordinates

    def __call__(self, x, y):
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        c, s2 = self.cell, 2 * self.sigma**2
        cx = np.floor(x / c).astype(np.int64) + self.off
        cy = np.floor(y / c).astype(np.int64) + self.off
        out = np.zeros(np.broadcast(x, y).shape)
        reach = int(np.ceil(3.5 * self.sigma / c))
        for j in range(-reach, reach + 1):
            for i in range(-reach, reach + 1):
                gx = np.clip(cx + i, 0, self.n - 1)
                gy = np.clip(cy + j, 0, self.n - 1)
                px = (gx - self.off) * c + self.jx[gy, gx]
                py = (gy - self.off) * c + self.jy[gy, gx]
                out += self.amp[gy, gx] * np.exp(-((x - px) ** 2 + (y - py) ** 2) / s2)
        return out


def _camera(tex_values, *, gain, offset, blur, noise, rng):
    import cv2

    img = gain * tex_values + offset
    if blur > 0:
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), blur)
    img = img + rng.normal(0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def synthetic_pair(disparity, *, seed=0, gains=(180.0, 140.0), offsets=(10.0, 25.0), blurs=(0.0, 0.5),
                   noise=1.5, cell=2.2, sigma=0.8, order=1):
    """A rectified pair (uint8) whose true left-referenced disparity is ``disparity``.

    ``disparity`` is a float array [H, W]; the right image at ``(xr, y)`` shows
    the texture point ``x`` with ``x - d(x, y) = xr`` (solved by fixed-point
    iteration on the interpolated field, ``order`` 1 for smooth fields, 0 for
    piecewise-constant ones). Where two surface points land on one right pixel
    the nearer (larger disparity) one is seen: occlusion is exact.
    """
    from scipy.ndimage import map_coordinates

    d = np.asarray(disparity, np.float64)
    h, w = d.shape
    tex = DotTexture(cell=cell, sigma=sigma, seed=seed)
    rng = np.random.default_rng(seed + 1)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    left = tex(xx, yy)
    best = np.full((h, w), np.nan)
    for start in (d.min(), d.max()):
        x = xx + start
        for _ in range(40):
            x = xx + map_coordinates(d, [yy, x], order=order, mode="nearest")
        dx = map_coordinates(d, [yy, x], order=order, mode="nearest")
        ok = np.abs(x - dx - xx) < 1e-4
        take = ok & ~(best >= dx)
        best[take] = dx[take]
    best = np.where(np.isnan(best), d, best)
    right = tex(xx + best, yy)
    L = _camera(left, gain=gains[0], offset=offsets[0], blur=blurs[0], noise=noise, rng=rng)
    R = _camera(right, gain=gains[1], offset=offsets[1], blur=blurs[1], noise=noise, rng=rng)
    return L, R


def bump_disparity(h, w, *, base=40.0, height=12.0, tilt=0.03):
    """A smooth, face-like disparity field: a tilted plane plus a Gaussian bump."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    r2 = ((xx - w / 2) / (0.25 * w)) ** 2 + ((yy - h / 2) / (0.3 * h)) ** 2
    return base + tilt * (xx - w / 2) + height * np.exp(-r2)


def look_at(centre, target, up=(0.0, 1.0, 0.0)):
    """Rig -> camera (R, t): z towards the target, y down in the image."""
    c = np.asarray(centre, float)
    z = np.asarray(target, float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, -np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ c


def small_rig(width=320, height=256, *, baseline=140.0, standoff=500.0, azimuth=28.0):
    f = 1.48 * width
    rig = Rig()
    projectors = {}
    dists = {"ir0": [-0.05, 0.02, 0.0005, -0.0003, 0.0], "ir1": [-0.04, 0.015, -0.0004, 0.0002, 0.0]}
    for pod, sign in (("left", -1), ("right", 1)):
        a = np.deg2rad(sign * azimuth)
        fwd = np.array([np.sin(a), 0.0, np.cos(a)])
        centre = standoff * fwd
        right = np.cross([0.0, 1.0, 0.0], fwd)
        right /= np.linalg.norm(right)
        for k, s in (("ir0", 1), ("ir1", -1)):  # ir0 on the left of the image pair
            R, t = look_at(centre + s * right * baseline / 2, [0, 0, 0])
            K = np.array([[f, 0, width / 2 - 0.5 + 3 * s], [0, f, height / 2 - 0.5 - 2 * s], [0, 0, 1]])
            rig.cameras[f"{pod}_{k}"] = Camera(f"{pod}_{k}", K, dists[k], R, t, (width, height), "ir")
        R, t = look_at(centre, [0, 0, 0])
        projectors[pod] = (R, t, 0.9 * f, (width / 2, height / 2))
    rig.pairs = [("left_ir0", "left_ir1"), ("right_ir0", "right_ir1")]
    return rig, projectors


def face_mesh(frame=0):
    """An ellipsoid 150 x 200 x 110 mm with a nose and a frame-dependent mouth bulge."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=160)
    V = np.asarray(m.vertices).copy()
    V *= [75.0, 100.0, 55.0]
    nose = 28.0 * np.exp(-((V[:, 0] / 14) ** 2 + ((V[:, 1] - 5) / 25) ** 2)) * (V[:, 2] > 0)
    mouth = (3.0 + 2.0 * frame) * np.exp(-((V[:, 0] / 25) ** 2 + ((V[:, 1] + 45) / 8) ** 2)) * (V[:, 2] > 0)
    V[:, 2] += nose + mouth
    V[:, 2] -= 20.0
    return V, np.asarray(m.triangles).astype(np.int32)


def _rays(cam: Camera):
    import cv2

    w, h = cam.size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    pts = np.stack([xx.ravel(), yy.ravel()], -1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    n = cv2.undistortPoints(pts, cam.K, cam.dist, R=None, P=None, criteria=crit).reshape(-1, 2)
    d_cam = np.concatenate([n, np.ones((len(n), 1))], 1)
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    return d_cam


def render_ir(cam: Camera, V, F, projectors, *, tex, noise=1.5, rng=None):
    """Speckle image (uint8) and camera-frame depth (float32, NaN = no surface)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    d_cam = _rays(cam)
    d_rig = d_cam @ cam.R  # R.T @ d
    o = np.broadcast_to(cam.centre, d_rig.shape)
    rays = np.concatenate([o, d_rig], 1).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy().astype(np.float64)
    nrm = hit["primitive_normals"].numpy().astype(np.float64)
    ok = np.isfinite(t)
    X = cam.centre + d_rig * np.where(ok, t, 0)[:, None]
    img = np.zeros(len(t))
    for R, tp, fp, (cx, cy) in projectors.values():
        Xp = X @ R.T + tp
        u = fp * Xp[:, 0] / Xp[:, 2] + cx
        v = fp * Xp[:, 1] / Xp[:, 2] + cy
        to_p = -R.T @ tp - X
        to_p /= np.linalg.norm(to_p, axis=1, keepdims=True)
        lam = np.clip(np.sum(nrm * to_p, 1), 0, 1)
        img += np.where(ok, lam * tex(u, v), 0)
    rng = rng or np.random.default_rng(0)
    w, h = cam.size
    img = 170 * img.reshape(h, w) + 3 + rng.normal(0, noise, (h, w))
    depth = np.where(ok, t * d_cam[:, 2], np.nan).reshape(h, w).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), depth


def make_take(root, *, frames=2, width=320, height=256, noise=1.5, seed=0):
    """Write a take folder: rig.yaml, images/<camera>/, truth/depth/<camera>/, truth/mesh/ (rig frame)."""
    import cv2

    root = Path(root)
    rig, projectors = small_rig(width, height)
    write_rig(root / "rig.yaml", rig)
    tex = DotTexture(cell=2.4, sigma=0.9, seed=seed, extent=2 * width)
    rng = np.random.default_rng(seed)
    meshes = []
    for f in range(frames):
        V, F = face_mesh(f)
        meshes.append(V)
        for name, cam in rig.cameras.items():
            img, depth = render_ir(cam, V, F, projectors, tex=tex, noise=noise, rng=rng)
            (root / "images" / name).mkdir(parents=True, exist_ok=True)
            (root / "truth" / "depth" / name).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(root / "images" / name / f"{f:06d}.png"), img)
            np.save(root / "truth" / "depth" / name / f"{f:06d}.npy", depth)
    from lipcap.meshseq import write_mesh_sequence

    idx = np.arange(10)
    write_mesh_sequence(root / "truth" / "mesh", np.stack(meshes), F, {"lips": idx, "inner_lips": idx, "upper_face": idx})
    return rig


def pair_rig():
    """The first IR pair of the rendered rig at 640 x 512, as a rig of its own."""
    from sample_rigs.rig import default_rig

    full = default_rig(640, 512)[0]
    return Rig({n: full[n] for n in PAIR}, [PAIR])


def slit_pair(*, seed, height=2, deep=25.0):
    """A plane (disparity 40-45 px) with a slit ``height`` rows high along the rows through which
    both cameras see an independent surface far behind (disparity ``deep``), as the lips' opening."""
    h, w = 96, 260
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    truth = 40.0 + 0.02 * xx
    L, R = synthetic_pair(truth, seed=seed)
    L2, R2 = synthetic_pair(np.full((h, w), deep), seed=seed + 10)
    y0, x0, x1, k = 46, 70, 210, int(deep)
    L[y0:y0 + height, x0:x1] = L2[y0:y0 + height, x0:x1]
    R[y0:y0 + height, x0 - k:x1 - k] = R2[y0:y0 + height, x0 - k:x1 - k]
    slit = np.zeros((h, w), bool)
    slit[y0:y0 + height, x0:x1] = True
    away = (np.abs(yy - y0) > 8) & (xx > 20) & (xx < w - 20)
    return L, R, np.where(slit, deep, truth), slit, away
