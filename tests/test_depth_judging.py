"""The figures that judge a depth map in 3D, against analytic geometry and brute force."""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d
import pytest

from capture.reconstruct import near_depth_steps, pixel_surface_distances
from lipcap.rigfile import Camera


def _camera():
    # as wide as the rig's cameras (f = 1.48 widths) and a stronger lens: 9 px of distortion at the corners
    R = cv2.Rodrigues(np.array([0.05, np.deg2rad(10.0), -0.03]))[0]
    return Camera("c", [[237.0, 0, 81.3], [0, 238.0, 58.6], [0, 0, 1]], [-0.3, 0.1, 0.001, -0.0015, -0.02],
                  R, [4.0, -6.0, 20.0], (160, 120))


def _pixel_rays(cam):
    """Every pixel's line of sight in the world frame, by OpenCV's undistortion (checked by reprojection)."""
    w, h = cam.size
    ys, xs = np.mgrid[0:h, 0:w]
    uv = np.stack([xs.ravel(), ys.ravel()], -1).astype(np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    n = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist, criteria=crit).reshape(-1, 2)
    back, _ = cv2.projectPoints(np.c_[n, np.ones(len(n))], np.zeros(3), np.zeros(3), cam.K, cam.dist)
    assert np.abs(back.reshape(-1, 2) - uv).max() < 1e-6
    d_cam = np.c_[n, np.ones(len(n))]  # camera frame, z = 1: a point s * d_cam has depth s
    return -cam.R.T @ cam.t, d_cam @ cam.R  # origin, direction (not unit) in the world frame


def test_pixel_surface_distances_match_the_analytic_sphere():
    cam = _camera()
    origin, dirs = _pixel_rays(cam)
    centre, radius = origin + cam.R.T @ [-3.0, 5.0, 150.0], 52.0  # its rim near the image's corners
    # the nearer intersection of origin + s dirs with the sphere: s is the camera-frame depth
    oc = origin - centre
    a, b, c = np.sum(dirs**2, 1), 2 * dirs @ oc, oc @ oc - radius**2
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        s = (-b - np.sqrt(disc)) / (2 * a)
    w, h = cam.size
    depth = np.where(disc > 0, s, np.nan).reshape(h, w)
    assert 0.5 < np.isfinite(depth).mean() < 0.97  # the sphere and its silhouette are in view
    rng = np.random.default_rng(3)
    est = depth + np.where(rng.random(depth.shape) < 0.5, rng.uniform(-3.0, 3.0, depth.shape), 0.0)
    est[rng.random(depth.shape) < 0.1] = np.nan
    mask = np.ones(depth.shape, bool)
    mask[:, 70:80] = False
    sphere = o3d.geometry.TriangleMesh.create_sphere(radius, resolution=200)
    V = np.asarray(sphere.vertices) + centre

    got = pixel_surface_distances(est, cam, V, np.asarray(sphere.triangles), mask)

    judged = (mask & np.isfinite(est)).ravel()
    X = origin + est.ravel()[judged, None] * dirs[judged]
    want = np.abs(np.linalg.norm(X - centre, axis=1) - radius)
    assert got.shape == want.shape
    # the mesh's chords lie within r (1 - cos(pi / 200)) = 0.006 mm of the sphere
    assert np.abs(got - want).max() < 0.01
    moved = (est != depth).ravel()[judged]
    assert want[moved].mean() > 0.3 and want[~moved].max() < 1e-9  # the figure sees the moved pixels
    assert got[moved].mean() > 0.3 and got[~moved].max() < 0.01
    assert pixel_surface_distances(np.full(depth.shape, np.nan), cam, V, np.asarray(sphere.triangles)).size == 0
    with pytest.raises(ValueError, match="160 x 120"):
        pixel_surface_distances(depth.T, cam, V, np.asarray(sphere.triangles))


def test_pixel_figures_by_hand():
    from capture.bench import _pixel_figures

    errors = np.array([0.1, np.nan, -0.2, 3.0])  # the second pixel has no estimate
    got = _pixel_figures(errors, np.array([0.05, 0.1, 0.4]), np.array([False, False, True]))
    assert got["point_to_surface_rms_mm"] == pytest.approx(np.sqrt((0.05**2 + 0.1**2 + 0.4**2) / 3))
    assert got["point_to_surface_median_mm"] == pytest.approx(0.1)
    assert got["rms_depth_error_away_from_depth_steps_mm"] == pytest.approx(np.sqrt((0.01 + 0.04) / 2))
    assert got["squared_depth_error_share_near_depth_steps"] == pytest.approx(9.0 / 9.05)
    assert got["pixels_near_depth_steps_fraction"] == pytest.approx(1 / 3)
    for none in (_pixel_figures(errors, None, None), _pixel_figures(np.full(3, np.nan), np.zeros(0), np.zeros(0, bool))):
        assert set(none) == set(got) and all(v is None for v in none.values())
    with pytest.raises(ValueError, match="not the same pixels"):
        _pixel_figures(errors, np.array([0.05, 0.1]), np.array([False, True]))


def _brute_near_steps(z, step_mm, radius_px):
    h, w = z.shape
    seen = np.isfinite(z)
    far = np.where(seen, z, np.inf)
    steps = []
    for y in range(h):
        for x in range(w):
            if not seen[y, x]:
                continue
            nb = far[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2]
            if (nb - far[y, x]).max() > step_mm:
                steps.append((y, x))
    out = np.zeros((h, w), bool)
    if not steps:
        return out
    S = np.array(steps, np.float64)
    for y in range(h):
        for x in range(w):
            if seen[y, x]:
                out[y, x] = np.sqrt(((S - (y, x)) ** 2).sum(1)).min() <= radius_px
    return out


def test_near_depth_steps_matches_brute_force():
    h, w = 40, 56
    ys, xs = np.mgrid[0:h, 0:w]
    z = 500.0 + 0.4 * xs  # a slanted plane: 0.4 mm a pixel is no step
    z[10:22, 12:30] -= 20.0  # a box in front of it
    z[30:, 44:] = np.nan  # the surface ends there
    z[5, 50] = np.nan  # a one-pixel hole
    for step, radius in ((2.0, 4.0), (25.0, 2.5), (0.3, 1.0)):
        np.testing.assert_array_equal(near_depth_steps(z, step_mm=step, radius_px=radius),
                                      _brute_near_steps(z, step, radius))
    got = near_depth_steps(z)
    assert not got[30:, 44:].any()  # no surface, nothing judged
    assert got[16, 12] and got[16, 8] and not got[16, 7]  # the box's left edge, 4 px out (front side steps only)
    assert not near_depth_steps(500.0 + 0.4 * xs).any()
