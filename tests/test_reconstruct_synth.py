"""A small self-contained speckle take with exact truth, for the reconstruction tests.

Two pods of two IR cameras (with lens distortion) and a dot projector at
each pod's centre look at a face-sized ellipsoid with a nose; each camera
pixel's ray is cast with Open3D, the speckle intensity is the analytic dot
texture at the hit's projector coordinates times a Lambertian term, so both
cameras of a pair see the same intensity at the same surface point. Truth:
camera-frame depth per pixel on the distorted grid and the mesh itself.
The test in this file checks the renderer's geometry.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lipcap.rigfile import Camera, Rig, write_rig
from test_stereo_synth import DotTexture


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


def test_rendered_depth_is_consistent_between_cameras(tmp_path):
    """A truth pixel of one camera, back-projected, lands on the other camera's truth depth."""
    import cv2

    rig = make_take(tmp_path, frames=1, width=160, height=128, noise=0)
    a, b = rig["left_ir0"], rig["left_ir1"]
    za = np.load(tmp_path / "truth/depth/left_ir0/000000.npy")
    zb = np.load(tmp_path / "truth/depth/left_ir1/000000.npy")
    ys, xs = np.nonzero(np.isfinite(za))
    sel = np.random.default_rng(0).choice(len(xs), 200, replace=False)
    uv = np.stack([xs[sel], ys[sel]], -1).astype(np.float64).reshape(-1, 1, 2)
    n = cv2.undistortPoints(uv, a.K, a.dist, criteria=(3, 50, 1e-12)).reshape(-1, 2)
    Xc = np.concatenate([n, np.ones((len(n), 1))], 1) * za[ys[sel], xs[sel]][:, None]
    X = (Xc - a.t) @ a.R
    pb = b.project(X)
    zb_pred = (X @ b.R.T + b.t)[:, 2]
    ib = np.rint(pb).astype(int)
    inside = (ib[:, 0] >= 0) & (ib[:, 0] < 160) & (ib[:, 1] >= 0) & (ib[:, 1] < 128)
    diff = np.abs(zb[ib[inside, 1], ib[inside, 0]] - zb_pred[inside])
    assert np.nanmedian(diff) < 0.5  # nearest-pixel lookup on a curved surface
