"""The small speckle take of ``scenes.make_take``, used by the reconstruction tests: its renderer's geometry.

Two pods of two IR cameras (with lens distortion) and a dot projector at
each pod's centre look at a face-sized ellipsoid with a nose; each camera
pixel's ray is cast with Open3D, the speckle intensity is the analytic dot
texture at the hit's projector coordinates times a Lambertian term, so both
cameras of a pair see the same intensity at the same surface point. Truth:
camera-frame depth per pixel on the distorted grid and the mesh itself.
"""

from __future__ import annotations

import numpy as np

from scenes import make_take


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
