"""From disparity to 3D: points in the rig frame and depth on a camera's own pixel grid.

A rectified left pixel ``(x, y)`` with disparity ``d`` is the homogeneous
point ``Q @ (x, y, d, 1)`` in the rectified left frame (OpenCV's ``Q`` from
``cv2.stereoRectify``), rotated back to the camera by ``R1.T`` and to the
rig by the camera's pose. :func:`depth_on_camera_grid` resamples a
disparity map onto the original, distorted image grid of the reference
camera, the grid of ``TAKE/truth/depth/<camera>/``: depth is the camera
frame's z in mm, NaN where unknown.
"""

from __future__ import annotations

import numpy as np

from capture.rectify import Rectification

__all__ = ["disparity_to_points", "disparity_to_rig", "rectified_coords_of_camera_pixels", "depth_on_camera_grid"]


def disparity_to_points(disparity, rect: Rectification):
    """Points [H, W, 3] in the rectified left frame (mm); NaN where disparity is NaN."""
    d = np.asarray(disparity, np.float64)
    h, w = d.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    Q = rect.Q
    X = Q[0, 0] * xx + Q[0, 3]
    Y = Q[1, 1] * yy + Q[1, 3]
    Z = np.full_like(d, Q[2, 3])
    W = Q[3, 2] * d + Q[3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        P = np.stack([X / W, Y / W, Z / W], -1)
    P[~np.isfinite(d) | (W <= 0)] = np.nan
    return P


def disparity_to_rig(disparity, rect: Rectification):
    """Points [H, W, 3] in the rig frame (mm); NaN where disparity is NaN."""
    return rect.rect_to_rig(disparity_to_points(disparity, rect))


_COORD_CACHE: dict = {}


def rectified_coords_of_camera_pixels(rect: Rectification):
    """Rectified left coordinates (x, y) of every pixel centre of the original left image.

    Returns
    -------
    float32 [H, W, 2]
        Computed once per rectification (iterative undistortion to 1e-10).
    """
    import cv2

    key = (rect.left.name, rect.left.K.tobytes(), rect.left.dist.tobytes(), rect.R1.tobytes(), rect.P1.tobytes())
    if key in _COORD_CACHE:
        return _COORD_CACHE[key]
    w, h = rect.left.size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    pts = np.stack([xx.ravel(), yy.ravel()], -1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
    uv = cv2.undistortPointsIter(pts, rect.left.K, rect.left.dist, rect.R1, rect.P1, crit)
    out = uv.reshape(h, w, 2).astype(np.float32)
    if len(_COORD_CACHE) > 8:
        _COORD_CACHE.clear()
    _COORD_CACHE[key] = out
    return out


def depth_on_camera_grid(disparity, rect: Rectification, *, max_step: float = 1.0):
    """Depth (camera-frame z, mm) of the reference camera's own pixels.

    Parameters
    ----------
    disparity : float array [H, W]
        Rectified left-referenced disparity, NaN where unknown.
    rect : Rectification
    max_step : float, keyword-only
        Bilinear interpolation only among four neighbours within this many
        pixels of disparity of each other (no bridging of depth edges);
        elsewhere NaN.

    Returns
    -------
    float32 [H, W]
        On the distorted image grid of ``rect.left``.
    """
    uv = rectified_coords_of_camera_pixels(rect)
    d = np.asarray(disparity, np.float32)
    h, w = d.shape
    x, y = uv[..., 0], uv[..., 1]
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    inside = (x0 >= 0) & (y0 >= 0) & (x0 < w - 1) & (y0 < h - 1)
    x0c, y0c = np.clip(x0, 0, w - 2), np.clip(y0, 0, h - 2)
    n = [d[y0c, x0c], d[y0c, x0c + 1], d[y0c + 1, x0c], d[y0c + 1, x0c + 1]]
    st = np.stack(n)
    ok = inside & np.all(np.isfinite(st), 0)
    with np.errstate(invalid="ignore"):
        ok &= (np.nanmax(st, 0) - np.nanmin(st, 0)) <= max_step
    fx, fy = x - x0, y - y0
    di = (n[0] * (1 - fx) + n[1] * fx) * (1 - fy) + (n[2] * (1 - fx) + n[3] * fx) * fy
    Q = rect.Q
    W = Q[3, 2] * di + Q[3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        Xr = np.stack([(Q[0, 0] * x + Q[0, 3]) / W, (Q[1, 1] * y + Q[1, 3]) / W, Q[2, 3] / W], -1)
    z = Xr @ rect.R1[:, 2]  # z of R1.T @ X
    z = z.astype(np.float32)
    z[~ok | (W <= 0)] = np.nan
    return z
