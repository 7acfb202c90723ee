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

__all__ = ["view_cosine", "disparity_to_points", "disparity_to_rig", "rectified_coords_of_camera_pixels", "depth_on_camera_grid"]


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


def view_cosine(points, *, step: int = 3):
    """``|cos|`` of the angle between surface normal and line of sight, per pixel.

    Parameters
    ----------
    points : float [H, W, 3]
        A point map in a camera-centred frame (:func:`disparity_to_points`).
    step : int, keyword-only
        Half-width (pixels) of the differences: wider is steadier on noisy
        depth.

    Returns
    -------
    float32 [H, W]
        From the cross product of central differences; NaN where a
        neighbour is missing. Depth noise grows as ``1 / cos`` along the ray.
    """
    P = np.asarray(points, np.float32)
    dx = np.full_like(P, np.nan)
    dy = np.full_like(P, np.nan)
    k = int(step)
    dx[:, k:-k] = P[:, 2 * k:] - P[:, : -2 * k]
    dy[k:-k] = P[2 * k:] - P[: -2 * k]
    n = np.cross(dx, dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        ray = P / np.linalg.norm(P, axis=-1, keepdims=True)
        return np.abs(np.sum(n * ray, -1)).astype(np.float32)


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
    uv = cv2.undistortPoints(pts, rect.left.K, rect.left.dist, R=rect.R1, P=rect.P1, criteria=crit)
    out = uv.reshape(h, w, 2).astype(np.float32)
    if len(_COORD_CACHE) > 8:
        _COORD_CACHE.clear()
    _COORD_CACHE[key] = out
    return out


def depth_on_camera_grid(disparity, rect: Rectification, *, max_step: float = 3.0):
    """Depth (camera-frame z, mm) of the reference camera's own pixels.

    Parameters
    ----------
    disparity : float array [H, W]
        Rectified left-referenced disparity, NaN where unknown.
    rect : Rectification
    max_step : float, keyword-only
        Bilinear interpolation only among four neighbours within this many
        pixels of disparity of each other; elsewhere (depth edges, holes) the
        nearest rectified pixel's value, so foreground and background are
        never blended.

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
    fx, fy = x - x0, y - y0
    smooth = inside & np.all(np.isfinite(st), 0)
    with np.errstate(invalid="ignore"):
        smooth &= (st.max(0) - st.min(0)) <= max_step
    di = (n[0] * (1 - fx) + n[1] * fx) * (1 - fy) + (n[2] * (1 - fx) + n[3] * fx) * fy
    # across a depth edge: the nearest rectified pixel's disparity (never a blend)
    xn = np.clip(np.rint(x), 0, w - 1).astype(np.int64)
    yn = np.clip(np.rint(y), 0, h - 1).astype(np.int64)
    dn = d[yn, xn]
    di = np.where(smooth, di, dn)
    ok = inside & np.isfinite(di)
    Q = rect.Q
    W = Q[3, 2] * di + Q[3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        Xr = np.stack([(Q[0, 0] * x + Q[0, 3]) / W, (Q[1, 1] * y + Q[1, 3]) / W, Q[2, 3] / W], -1)
    z = Xr @ rect.R1[:, 2]  # z of R1.T @ X
    z = z.astype(np.float32)
    z[~ok | (W <= 0)] = np.nan
    return z
