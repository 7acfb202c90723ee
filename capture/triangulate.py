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
from scipy.interpolate import RectBivariateSpline

from capture.rectify import Rectification

__all__ = ["view_cosine", "disparity_to_points", "disparity_to_rig", "rectified_coords_of_camera_pixels",
           "depth_on_camera_grid", "values_on_camera_grid"]


def disparity_to_points(disparity, rect: Rectification, *, box=None):
    """Points [H, W, 3] float32 in the rectified left frame (mm); NaN where disparity is NaN.

    Float32 keeps 0.1 micrometre at 0.5 m, far below the matching noise.
    ``box=(y0, y1, x0, x1)`` gives the points of that part of the image only.
    """
    d = np.asarray(disparity, np.float32)
    y0, x0 = 0, 0
    if box is not None:
        y0, y1, x0, x1 = box
        d = d[y0:y1, x0:x1]
    h, w = d.shape
    Q = rect.Q.astype(np.float64)
    W = (Q[3, 2] * d + Q[3, 3]).astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(np.isfinite(d) & (W > 0), 1.0 / W, np.nan).astype(np.float32)
    P = np.empty((h, w, 3), np.float32)
    P[..., 0] = (Q[0, 0] * np.arange(x0, x0 + w, dtype=np.float32) + Q[0, 3])[None, :] * inv
    P[..., 1] = (Q[1, 1] * np.arange(y0, y0 + h, dtype=np.float32) + Q[1, 3])[:, None] * inv
    P[..., 2] = Q[2, 3] * inv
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
    k = int(step)
    h, w = P.shape[:2]
    out = np.full((h, w), np.nan, np.float32)
    if h <= 2 * k or w <= 2 * k:
        return out
    c = P[k:-k, k:-k]
    ax = P[k:-k, 2 * k:] - P[k:-k, : -2 * k]
    ay = P[2 * k:, k:-k] - P[: -2 * k, k:-k]
    nx = ax[..., 1] * ay[..., 2] - ax[..., 2] * ay[..., 1]
    ny = ax[..., 2] * ay[..., 0] - ax[..., 0] * ay[..., 2]
    nz = ax[..., 0] * ay[..., 1] - ax[..., 1] * ay[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        dot = nx * c[..., 0] + ny * c[..., 1] + nz * c[..., 2]
        nn = np.sqrt(nx * nx + ny * ny + nz * nz) * np.sqrt(np.sum(c * c, -1))
        out[k:-k, k:-k] = np.abs(dot / nn)
    return out


def disparity_to_rig(disparity, rect: Rectification):
    """Points [H, W, 3] in the rig frame (mm); NaN where disparity is NaN."""
    return rect.rect_to_rig(disparity_to_points(disparity, rect))


_COORD_CACHE: dict = {}


def rectified_coords_of_camera_pixels(rect: Rectification, *, step: int = 8):
    """Rectified left coordinates (x, y) of every pixel centre of the original left image.

    Parameters
    ----------
    rect : Rectification
    step : int, keyword-only
        Exact iterative undistortion (``cv2.undistortPoints``, 40 iterations
        to 1e-10) on every ``step``-th pixel, a bicubic spline between: the
        lens map is smooth, the interpolation error is far below 1e-3 px.

    Returns
    -------
    float32 [H, W, 2]
        Computed once per rectification and process.
    """
    key = (rect.left.name, rect.left.K.tobytes(), rect.left.dist.tobytes(), rect.R1.tobytes(), rect.P1.tobytes(), step)
    if key in _COORD_CACHE:
        return _COORD_CACHE[key]
    w, h = rect.left.size
    gx = np.arange(-step, w + 2 * step, step, dtype=np.float64)
    gy = np.arange(-step, h + 2 * step, step, dtype=np.float64)
    yy, xx = np.meshgrid(gy, gx, indexing="ij")
    pts = np.stack([xx.ravel(), yy.ravel()], -1).reshape(-1, 1, 2)
    uv = rect.left.undistort(pts, R=rect.R1, P=rect.P1, iterations=40, eps=1e-10)
    uv = uv.reshape(len(gy), len(gx), 2)
    # (cv2.remap quantises coordinates to 1/32 of a grid step: not used here)
    out = np.stack([RectBivariateSpline(gy, gx, uv[..., i].astype(np.float64), kx=3, ky=3)(
        np.arange(h, dtype=np.float64), np.arange(w, dtype=np.float64)) for i in range(2)], -1).astype(np.float32)
    if len(_COORD_CACHE) > 8:
        _COORD_CACHE.clear()
    _COORD_CACHE[key] = out
    return out


def _resample(values, x, y, *, max_step: float):
    """``values`` (rectified grid) at the camera pixels' rectified ``(x, y)``: bilinear where the four
    neighbours lie within ``max_step`` of each other, else the nearest pixel (see :func:`depth_on_camera_grid`)."""
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    d = np.ascontiguousarray(values, np.float32)
    nan = float("nan")
    lin = cv2.remap(d, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=nan)
    near = cv2.remap(d, x, y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=nan)
    if not np.isfinite(max_step):  # every spread passes: no need to measure it
        return np.where(np.isfinite(lin), lin, near)
    # spread of the 2x2 neighbourhood whose top-left pixel is (i, j)
    finite = np.isfinite(d)
    hi = cv2.dilate(np.where(finite, d, np.inf).astype(np.float32), np.ones((2, 2), np.uint8), anchor=(0, 0),
                    borderType=cv2.BORDER_REPLICATE)
    lo = cv2.erode(np.where(finite, d, -np.inf).astype(np.float32), np.ones((2, 2), np.uint8), anchor=(0, 0),
                   borderType=cv2.BORDER_REPLICATE)
    spread = cv2.remap(np.ascontiguousarray(hi - lo), np.floor(x), np.floor(y), cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=np.inf)
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(lin) & (spread <= max_step), lin, near)


def values_on_camera_grid(values, rect: Rectification):
    """Any per-pixel map of the rectified left image (a confidence) on the reference camera's own grid.

    Parameters
    ----------
    values : float array [H, W]
        On the rectified left grid.
    rect : Rectification

    Returns
    -------
    float32 [H, W]
        Bilinear where all four neighbours are finite, else the nearest
        rectified pixel's value; NaN outside the rectified image.
    """
    uv = rectified_coords_of_camera_pixels(rect)
    x, y = np.ascontiguousarray(uv[..., 0]), np.ascontiguousarray(uv[..., 1])
    return _resample(values, x, y, max_step=np.inf).astype(np.float32)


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
    x, y = np.ascontiguousarray(uv[..., 0]), np.ascontiguousarray(uv[..., 1])
    di = _resample(disparity, x, y, max_step=max_step)
    Q = rect.Q
    W = Q[3, 2] * di + Q[3, 3]
    r = rect.R1[:, 2]  # z of R1.T @ X
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (r[0] * (Q[0, 0] * x + Q[0, 3]) + r[1] * (Q[1, 1] * y + Q[1, 3]) + r[2] * Q[2, 3]) / W
    z = z.astype(np.float32)
    z[~np.isfinite(di) | ~(W > 0)] = np.nan
    return z
