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
from numba import njit, prange
from scipy.interpolate import RectBivariateSpline

from capture.rectify import Rectification

__all__ = ["box_around", "view_cosine", "disparity_to_points", "disparity_to_rig", "rectified_coords_of_camera_pixels",
           "depth_on_camera_grid", "values_on_camera_grid", "depth_and_values_on_camera_grid"]


def box_around(mask, margin: int = 0):
    """``(y0, y1, x0, x1)`` of the rows and columns holding ``mask``'s pixels, widened by
    ``margin`` px and clipped to the image; None where it has none.

    The matched pixels of a pair (the face) fill a part of the rectified image: the work that
    only they need is done within this box."""
    rows, cols = np.flatnonzero(np.any(mask, 1)), np.flatnonzero(np.any(mask, 0))
    if not len(rows):
        return None
    h, w = np.shape(mask)
    return (max(int(rows[0]) - margin, 0), min(int(rows[-1]) + margin + 1, h),
            max(int(cols[0]) - margin, 0), min(int(cols[-1]) + margin + 1, w))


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
    P = np.ascontiguousarray(points, np.float32)
    k = int(step)
    if k < 1:
        raise ValueError(f"step must be a whole number of at least 1, not {step!r}")
    h, w = P.shape[:2]
    out = np.full((h, w), np.nan, np.float32)
    if h <= 2 * k or w <= 2 * k:
        return out
    _view_cosine(P, k, out)
    return out


@njit(cache=True, parallel=True, error_model="numpy")
def _view_cosine(P, k, out):
    """:func:`view_cosine` in one pass, in float32 and in the order of the array expressions it
    replaces (those made a dozen temporaries of the image's size)."""
    h, w = out.shape
    for y in prange(k, h - k):
        for x in range(k, w - k):
            c0, c1, c2 = P[y, x, 0], P[y, x, 1], P[y, x, 2]
            ax0, ax1, ax2 = P[y, x + k, 0] - P[y, x - k, 0], P[y, x + k, 1] - P[y, x - k, 1], P[y, x + k, 2] - P[y, x - k, 2]
            ay0, ay1, ay2 = P[y + k, x, 0] - P[y - k, x, 0], P[y + k, x, 1] - P[y - k, x, 1], P[y + k, x, 2] - P[y - k, x, 2]
            nx = ax1 * ay2 - ax2 * ay1
            ny = ax2 * ay0 - ax0 * ay2
            nz = ax0 * ay1 - ax1 * ay0
            dot = nx * c0 + ny * c1 + nz * c2
            nn = np.sqrt(nx * nx + ny * ny + nz * nz) * np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
            out[y, x] = abs(dot / nn)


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


@njit(cache=True, parallel=True)
def _camera_grid(d, c, uv, max_step, coef, z_out, c_out):
    """Depth from ``d`` and the values of ``c`` (both on the rectified grid) at the camera pixels'
    rectified ``uv`` [h, w, 2], in one pass (see :func:`depth_and_values_on_camera_grid`).

    Written here: OpenCV's ``remap`` interpolates one map per call, and
    the spread test, the nearest-pixel fallback and the depth took a dozen
    passes over the image more; one loop does it all.
    """
    H, W = d.shape
    h, w = uv.shape[:2]
    ax, bx, ay, by, cz, qw, qd = coef
    for i in prange(h):
        for j in range(w):
            xf = np.float64(uv[i, j, 0])
            yf = np.float64(uv[i, j, 1])
            z_out[i, j] = np.nan
            c_out[i, j] = np.nan
            if not (xf > -1.0 and xf < W and yf > -1.0 and yf < H):  # NaN fails too
                continue
            di = np.nan
            ci = np.nan
            ix = int(np.floor(xf))
            iy = int(np.floor(yf))
            if ix >= 0 and iy >= 0 and ix + 1 < W and iy + 1 < H:
                fx = xf - ix
                fy = yf - iy
                w00, w01, w10, w11 = (1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy
                v00, v01, v10, v11 = d[iy, ix], d[iy, ix + 1], d[iy + 1, ix], d[iy + 1, ix + 1]
                if np.isfinite(v00) and np.isfinite(v01) and np.isfinite(v10) and np.isfinite(v11):
                    lo = min(min(v00, v01), min(v10, v11))
                    hi = max(max(v00, v01), max(v10, v11))
                    if hi - lo <= max_step:
                        di = w00 * v00 + w01 * v01 + w10 * v10 + w11 * v11
                ci = w00 * c[iy, ix] + w01 * c[iy, ix + 1] + w10 * c[iy + 1, ix] + w11 * c[iy + 1, ix + 1]
            nx = int(np.rint(xf))
            ny = int(np.rint(yf))
            inside = nx >= 0 and ny >= 0 and nx < W and ny < H
            if inside and not np.isfinite(ci):
                ci = c[ny, nx]
            c_out[i, j] = ci
            if inside and not np.isfinite(di):
                di = d[ny, nx]
            if np.isfinite(di):
                den = qd * di + qw
                if den > 0:
                    z_out[i, j] = (ax * xf + bx + ay * yf + by + cz) / den


def depth_and_values_on_camera_grid(disparity, values, rect: Rectification, *, max_step: float = 3.0):
    """:func:`depth_on_camera_grid` of ``disparity`` and :func:`values_on_camera_grid` of ``values``, together.

    Parameters
    ----------
    disparity, values : float arrays [H, W]
        On the rectified left grid.
    rect : Rectification
    max_step : float, keyword-only
        As :func:`depth_on_camera_grid`.

    Returns
    -------
    depth, values : float32 [H, W]
        On the distorted image grid of ``rect.left``.
    """
    d = np.ascontiguousarray(disparity, np.float32)
    c = np.ascontiguousarray(values, np.float32)
    if d.shape != c.shape or d.ndim != 2:
        raise ValueError(f"disparity {d.shape} and values {c.shape} must be one 2-D shape")
    uv = rectified_coords_of_camera_pixels(rect)  # cached; read in place, not split into planes
    Q = rect.Q.astype(np.float64)
    r = rect.R1[:, 2].astype(np.float64)  # z of R1.T @ X
    # z = r . (Q[0,0] x + Q[0,3], Q[1,1] y + Q[1,3], Q[2,3]) / (Q[3,2] d + Q[3,3])
    coef = (r[0] * Q[0, 0], r[0] * Q[0, 3], r[1] * Q[1, 1], r[1] * Q[1, 3], r[2] * Q[2, 3], Q[3, 3], Q[3, 2])
    z = np.empty(uv.shape[:2], np.float32)
    v = np.empty(uv.shape[:2], np.float32)
    _camera_grid(d, c, uv, float(max_step), coef, z, v)
    return z, v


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
    return depth_and_values_on_camera_grid(values, values, rect, max_step=np.inf)[1]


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
    return depth_and_values_on_camera_grid(disparity, disparity, rect, max_step=max_step)[0]
