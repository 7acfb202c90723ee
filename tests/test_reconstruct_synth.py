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


def test_grid_triangles_are_the_cells_whose_edges_are_short_against_an_array_reference():
    """capture.fuse._grid_triangles against the definition written with whole-grid arrays:
    a noisy point grid with holes and a depth step."""
    from capture.fuse import _grid_triangles

    rng = np.random.default_rng(5)
    h, w = 40, 50
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    z = np.where(xx < 25, 400.0, 430.0).astype(np.float32) + rng.normal(0, 0.3, (h, w)).astype(np.float32)
    S = np.stack([xx * z / 1500, yy * z / 1500, z], -1).astype(np.float32)
    S[rng.random((h, w)) < 0.08] = np.nan
    valid = np.all(np.isfinite(S), -1)
    index = np.full((h, w), -1, np.int64)
    index[valid] = np.arange(valid.sum())
    k = np.float32(5.0 * 1 / 1500 * 1.2)

    def ok(a, b):
        with np.errstate(invalid="ignore"):
            e = a - b
            lim = k * np.minimum(a[..., 2], b[..., 2])
            return e[..., 0] ** 2 + e[..., 1] ** 2 + e[..., 2] ** 2 <= lim * lim

    p00, p01, p10, p11 = S[:-1, :-1], S[:-1, 1:], S[1:, :-1], S[1:, 1:]
    i00, i01, i10, i11 = index[:-1, :-1], index[:-1, 1:], index[1:, :-1], index[1:, 1:]
    t1 = (i00 >= 0) & (i01 >= 0) & (i10 >= 0) & ok(p00, p01) & ok(p00, p10) & ok(p01, p10)
    t2 = (i01 >= 0) & (i10 >= 0) & (i11 >= 0) & ok(p01, p10) & ok(p01, p11) & ok(p10, p11)
    want = np.concatenate([np.stack([i00[t1], i10[t1], i01[t1]], -1), np.stack([i01[t2], i10[t2], i11[t2]], -1)])
    got = _grid_triangles(S, index, k)
    assert len(want) > 1000 and t1.sum() < t1.size * 0.9  # holes and the step cut some cells
    np.testing.assert_array_equal(got, want)
