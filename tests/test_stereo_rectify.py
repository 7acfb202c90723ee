"""Rectification and triangulation against projections through the calibrated cameras."""

from __future__ import annotations

import cv2
import numpy as np

from capture.rectify import disparity_range, stereo_rectify, working_volume
from capture.triangulate import depth_on_camera_grid, disparity_to_points, values_on_camera_grid
from scenes import small_rig


def _rect_coords(cam, R, P, X):
    uv = cam.project(X).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    return cv2.undistortPoints(uv, cam.K, cam.dist, R=R, P=P, criteria=crit).reshape(-1, 2)


def test_rectified_rows_align_and_disparity_triangulates_to_the_point():
    rig, _ = small_rig(640, 512)
    vol = working_volume(rig)
    rng = np.random.default_rng(0)
    X = rng.uniform(vol.min(0), vol.max(0), (300, 3))
    for a, b in rig.pairs:
        r = stereo_rectify(rig[a], rig[b])
        p1 = _rect_coords(r.left, r.R1, r.P1, X)
        p2 = _rect_coords(r.right, r.R2, r.P2, X)
        assert np.abs(p1[:, 1] - p2[:, 1]).max() < 1e-4  # same row, px
        d = p1[:, 0] - p2[:, 0]
        d0, n = disparity_range(r, vol)
        assert d.min() >= d0 and d.max() <= d0 + n - 1  # the working volume's range covers it
        # triangulate each point from (x, y, d) through a one-pixel disparity map
        for (x, y), di, Xi in zip(p1[:10], d[:10], X[:10]):
            grid = np.full((1, 1), di)
            P = disparity_to_points(grid, r)[0, 0]
            Q = r.Q @ np.array([x, y, di, 1.0])
            Xr = Q[:3] / Q[3]
            assert np.allclose(r.rect_to_rig(Xr), Xi, atol=1e-5)
            assert np.isfinite(P).all()


def test_depth_on_camera_grid_reproduces_a_plane():
    """A fronto-parallel plane z = 480 mm in the rectified frame, seen on the distorted grid."""
    rig, _ = small_rig(320, 256)
    r = stereo_rectify(rig["left_ir0"], rig["left_ir1"])
    w, h = r.size
    z_rect = 480.0
    d = np.full((h, w), r.disparity_from_depth(z_rect), np.float32)
    z = depth_on_camera_grid(d, r)
    # independent: the camera ray of each pixel meets the plane n.X = z_rect (n = rectified axis in camera frame)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    pts = np.stack([xx.ravel(), yy.ravel()], -1).reshape(-1, 1, 2)
    nrm = cv2.undistortPoints(pts, r.left.K, r.left.dist, criteria=(3, 50, 1e-12)).reshape(-1, 2)
    rays = np.concatenate([nrm, np.ones((len(nrm), 1))], 1)
    axis = r.R1[2]  # rectified z in camera coordinates
    t = z_rect / (rays @ axis)
    expect = t.reshape(h, w)  # ray z component is 1
    ok = np.isfinite(z)
    assert ok.mean() > 0.8  # alpha=0 rectification crops the corners
    assert np.abs(z[ok] - expect[ok]).max() < 1e-3


def test_values_on_camera_grid_are_the_rectified_map_at_each_camera_pixel():
    """A map of values in 0..1 (a confidence) keeps its values: not converted as if it were a disparity."""
    rig, _ = small_rig(320, 256)
    r = stereo_rectify(rig["left_ir0"], rig["left_ir1"])
    w, h = r.size
    # smooth in the rectified frame: 0.5 + 0.4 sin(x / 40) cos(y / 30), known everywhere
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    field = lambda x, y: 0.5 + 0.4 * np.sin(x / 40.0) * np.cos(y / 30.0)  # noqa: E731
    c = values_on_camera_grid(field(xx, yy).astype(np.float32), r)
    # independent: each camera pixel's rectified position by OpenCV's own undistortion into P1
    pts = np.stack([xx.ravel(), yy.ravel()], -1).reshape(-1, 1, 2)
    uv = cv2.undistortPoints(pts, r.left.K, r.left.dist, R=r.R1, P=r.P1, criteria=(3, 50, 1e-12)).reshape(h, w, 2)
    inside = (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1)
    ok = np.isfinite(c)
    assert (ok & inside).sum() > 0.8 * h * w
    assert np.nanmax(c) <= 0.9 + 1e-3 and np.nanmin(c) >= 0.1 - 1e-3
    assert np.abs(c[ok & inside] - field(uv[..., 0], uv[..., 1])[ok & inside]).max() < 2e-3


def test_camera_grid_never_blends_across_a_depth_step_or_a_hole():
    """Disparity steps of 2, 4 and 12 px and a hole: bilinear (SciPy's ``map_coordinates``) within blocks
    that span at most ``max_step`` (3 px), the nearest rectified pixel elsewhere, NaN where that pixel
    is a hole or outside; the confidence bilinear where its block is finite, else its nearest pixel."""
    import dataclasses

    from scipy.ndimage import map_coordinates

    from capture.triangulate import depth_and_values_on_camera_grid, rectified_coords_of_camera_pixels

    rig, _ = small_rig(320, 256)
    a, b = rig["left_ir0"], rig["left_ir1"]
    # the second camera 4 mm higher: the rectification turns about x, so every term of the depth counts
    b = dataclasses.replace(b, t=b.t - b.R @ np.array([0.0, -4.0, 0.0]))
    r = stereo_rectify(a, b)
    assert abs(r.R1[1, 2]) > 1e-3
    w, h = r.size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    d0 = r.disparity_from_depth(480.0)
    steps = np.where(xx > w / 4, 2.0, 0.0) + np.where(xx > w / 2, 4.0, 0.0) + np.where(xx > 3 * w / 4, 12.0, 0.0)
    d = (d0 + 0.01 * xx + steps).astype(np.float32)
    d[100:120, 60:90] = np.nan
    conf = (0.5 + 0.3 * np.cos(yy / 20.0)).astype(np.float32)
    conf[30:40, 200:230] = np.nan
    z, c = depth_and_values_on_camera_grid(d, conf, r)
    assert np.array_equal(z, depth_on_camera_grid(d, r), equal_nan=True)
    assert np.array_equal(c, values_on_camera_grid(conf, r), equal_nan=True)
    uv = rectified_coords_of_camera_pixels(r).astype(np.float64)
    x, y = uv[..., 0], uv[..., 1]
    # the four neighbours of (x, y), clipped (blocks reaching outside are not bilinear: ``inner``)
    ix, iy = np.floor(x).astype(int), np.floor(y).astype(int)
    inner = (ix >= 0) & (iy >= 0) & (ix + 1 <= w - 1) & (iy + 1 <= h - 1)
    cx, cy = np.clip(ix, 0, w - 2), np.clip(iy, 0, h - 2)
    block = np.stack([d[cy, cx], d[cy, cx + 1], d[cy + 1, cx], d[cy + 1, cx + 1]])
    cblock = np.stack([conf[cy, cx], conf[cy, cx + 1], conf[cy + 1, cx], conf[cy + 1, cx + 1]])
    with np.errstate(invalid="ignore"):
        smooth = inner & np.isfinite(block).all(0) & (np.ptp(block, axis=0) <= 3.0)
    nx, ny = np.rint(x).astype(int), np.rint(y).astype(int)
    seen = (nx >= 0) & (ny >= 0) & (nx <= w - 1) & (ny <= h - 1)
    near = np.where(seen, d[np.clip(ny, 0, h - 1), np.clip(nx, 0, w - 1)], np.nan)
    lin = map_coordinates(d.astype(np.float64), [y, x], order=1, mode="nearest")
    expect_d = np.where(smooth, lin, near)
    # depth of a rectified (x, y, d) as the module's docstring states it: Q, then the camera's z through R1.T
    Q = r.Q
    X = np.stack([Q[0, 0] * x + Q[0, 3], Q[1, 1] * y + Q[1, 3], np.full_like(x, Q[2, 3])], -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        expect_z = (X @ r.R1)[..., 2] / (Q[3, 2] * expect_d + Q[3, 3])
    ok = np.isfinite(expect_z)
    assert (ok & ~smooth).sum() > 300 and (ok & smooth).sum() > 0.5 * h * w  # both rules are exercised
    assert (~inner & seen).sum() > 0  # and camera pixels whose block reaches outside the rectified image
    assert np.array_equal(np.isfinite(z), ok)
    assert np.abs(z[ok] - expect_z[ok]).max() < 1e-3
    # across the 4 and 12 px steps each camera pixel takes one side's depth, never one in between;
    # across the 2 px step it is interpolated
    step = ok & ~smooth & np.isfinite(block).all(0)
    zb = np.stack([(X @ r.R1)[..., 2] / (Q[3, 2] * v + Q[3, 3]) for v in block])
    assert step.sum() > 100 and (np.abs(zb - z[None]).min(0)[step] < 1e-3).all()
    blended = smooth & (np.ptp(block, axis=0) > 1.5)
    assert blended.sum() > 100 and (np.abs(zb - z[None]).min(0)[blended] > 1e-3).any()
    # the confidence: bilinear where its block is finite, else the nearest pixel (NaN: the hole, outside)
    with np.errstate(invalid="ignore"):
        cfin = inner & np.isfinite(cblock).all(0)
    cnear = np.where(seen, conf[np.clip(ny, 0, h - 1), np.clip(nx, 0, w - 1)], np.nan)
    expect_c = np.where(cfin, map_coordinates(conf.astype(np.float64), [y, x], order=1, mode="nearest"), cnear)
    assert (~cfin & np.isfinite(expect_c) & inner).sum() > 0  # the nearest fallback next to the NaN patch
    assert np.array_equal(np.isfinite(c), np.isfinite(expect_c))
    fin = np.isfinite(c)
    assert np.abs(c[fin] - expect_c[fin]).max() < 1e-5


def test_pod_surface_drops_small_regions_and_keeps_the_points_of_the_rest():
    """``capture.fuse.pod_surface`` at stride 1: the vertices are the points of the pixels in
    8-connected regions of at least ``min_component_pixels`` (SciPy's ``ndimage.label``), each
    triangulated through ``Q`` and the rectification's rotation, independently of the others."""
    from scipy import ndimage

    from capture.fuse import pod_surface
    from capture.options import FuseOptions

    rig, _ = small_rig(640, 512)
    a, b = rig.pairs[0]
    r = stereo_rectify(rig[a], rig[b])
    d0, n = disparity_range(r, working_volume(rig))
    h, w = r.valid_left.shape
    rng = np.random.default_rng(4)
    disp = np.full((h, w), np.nan, np.float32)
    disp[200:300, 250:400] = d0 + n / 2 + rng.normal(0, 0.3, (100, 150))  # the face
    disp[100:104, 100:104] = d0 + n / 2  # 16 px
    disp[104, 104] = d0 + n / 2  # joins them by a corner (8-connected): 17 px, kept
    disp[100:104, 150:154] = d0 + n / 2  # 16 px: too small
    disp[400:410, 500:510] = d0 + n / 2  # 100 px: kept
    disp[150, 600] = d0 + n / 2  # one pixel
    lab, count = ndimage.label(np.isfinite(disp), structure=np.ones((3, 3)))
    sizes = ndimage.sum(np.ones_like(lab), lab, index=np.arange(1, count + 1))
    keep = np.isin(lab, 1 + np.flatnonzero(sizes >= 17))
    surf = pod_surface(disp, r, options=FuseOptions(stride=1, min_component_pixels=17))
    assert keep[104, 104] and not keep[100, 150] and not keep[150, 600]
    ys, xs = np.nonzero(keep)
    assert len(surf.vertices) == keep.sum()
    assert np.array_equal(surf.pixels, np.stack([xs, ys], -1))
    X = np.stack([xs, ys, disp[ys, xs], np.ones(len(xs))], -1) @ r.Q.T
    assert np.allclose(surf.vertices, r.rect_to_rig(X[:, :3] / X[:, 3:]), atol=1e-3)
    # the points map keeps the dropped pixels' points out and is NaN beyond the regions
    assert np.array_equal(np.isfinite(surf.points_rect).all(-1), keep)


def test_box_around_is_the_masks_extent_widened_and_clipped():
    from capture.triangulate import box_around

    m = np.zeros((20, 30), bool)
    assert box_around(m) is None
    m[5, 7] = m[12, 3] = m[8, 25] = True
    assert box_around(m) == (5, 13, 3, 26)
    assert box_around(m, 4) == (1, 17, 0, 30)  # clipped at the left and right edges
    assert box_around(m, 2) == (3, 15, 1, 28)
