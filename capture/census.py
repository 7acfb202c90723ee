"""Census and AD-census matching costs for photographs.

The census transform (Zabih & Woodfill 1994) codes each pixel by which of
its neighbours in a window are darker than it; two pixels' cost is the
Hamming distance of their codes. It depends only on the order of the
intensities, so it is invariant to any monotonic change of exposure between
the cameras and robust near depth edges (one outlying neighbour flips one
bit). AD-census (Mei et al. 2011) adds the absolute colour difference, which
tells repeated and weakly textured regions apart where the census codes of
several candidates are alike; each term is mapped through ``1 - exp(-c /
lambda)`` so that neither dominates and outliers saturate.

OpenCV has census only inside its StereoSGBM (not exposed) and the contrib
``stereo`` module's census kernels do not return a cost volume, so the
transform and the volume are numba loops here.

References
----------
Zabih, R., Woodfill, J. (1994). Non-parametric local transforms for
computing visual correspondence. ECCV, 151-158.
Mei, X. et al. (2011). On building an accurate stereo matching system on
graphics hardware. ICCV Workshops, 467-474.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["census_transform", "adcensus_cost_volume"]

_M1 = np.uint64(0x5555555555555555)
_M2 = np.uint64(0x3333333333333333)
_M4 = np.uint64(0x0F0F0F0F0F0F0F0F)
_H01 = np.uint64(0x0101010101010101)


@njit(cache=True, inline="always")
def _popcount(x):
    """Bits set in a uint64 (SWAR: numba exposes no popcount instruction)."""
    x = x - ((x >> np.uint64(1)) & _M1)
    x = (x & _M2) + ((x >> np.uint64(2)) & _M2)
    x = (x + (x >> np.uint64(4))) & _M4
    return (x * _H01) >> np.uint64(56)


@njit(cache=True)
def _census(img, ry, rx):
    H, W = img.shape
    out = np.zeros((H, W), np.uint64)
    one = np.uint64(1)
    for y in range(H):
        for x in range(W):
            c = img[y, x]
            code = np.uint64(0)
            for v in range(-ry, ry + 1):
                yy = min(max(y + v, 0), H - 1)
                for u in range(-rx, rx + 1):
                    if u == 0 and v == 0:
                        continue
                    xx = min(max(x + u, 0), W - 1)
                    code = code << one
                    if img[yy, xx] < c:
                        code = code | one
            out[y, x] = code
    return out


def census_transform(image, *, radius_y: int = 3, radius_x: int = 4):
    """Census codes of a grey image.

    Parameters
    ----------
    image : array [H, W]
    radius_y, radius_x : int, keyword-only
        Window half-sizes; ``(2 radius_y + 1) (2 radius_x + 1) - 1`` must be
        at most 64 (the default 7 x 9 window gives 62 bits). The image is
        extended by replicating its border.

    Returns
    -------
    uint64 [H, W]
        Bit ``i`` set where the ``i``-th neighbour (row-major order) is darker
        than the centre.
    """
    if radius_y < 0 or radius_x < 0:
        raise ValueError(f"radius_y and radius_x must be >= 0, got {radius_y} and {radius_x}")
    if (2 * radius_y + 1) * (2 * radius_x + 1) - 1 > 64:
        raise ValueError(f"radius_y={radius_y}, radius_x={radius_x}: the census window "
                         f"{2 * radius_x + 1} x {2 * radius_y + 1} has more than 64 neighbours")
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"image must be 2-D, got shape {img.shape}")
    return _census(np.ascontiguousarray(img, np.float32), int(radius_y), int(radius_x))


@njit(cache=True, fastmath=True)
def _volume(cl, cr, Lc, Rc, d0, D, lam_census, lam_ad, border_cost, out):
    H, W = cl.shape
    nc = Lc.shape[2]
    for y in range(H):
        for x in range(W):
            for k in range(D):
                xr = x - (d0 + k)
                if xr < 0 or xr >= W:
                    out[y, x, k] = border_cost
                    continue
                hc = np.float32(_popcount(cl[y, x] ^ cr[y, xr]))
                ad = np.float32(0.0)
                for c in range(nc):
                    ad += abs(Lc[y, x, c] - Rc[y, xr, c])
                ad /= nc
                out[y, x, k] = (np.float32(2.0) - np.exp(-hc / lam_census) - np.exp(-ad / lam_ad))


def adcensus_cost_volume(left, right, *, min_disparity: int, num_disparities: int, radius_y: int = 3,
                         radius_x: int = 4, lambda_census: float = 30.0, lambda_ad: float = 10.0,
                         border_cost: float | None = None):
    """AD-census cost of every pixel of the left image at every integer disparity.

    Parameters
    ----------
    left, right : array [H, W] or [H, W, C]
        The rectified pair, intensities in 0..255 units (``lambda_ad`` is in
        those units); colour images give the colour AD term, their grey
        (channel mean) the census codes.
    min_disparity, num_disparities : int, keyword-only
        Candidates ``min_disparity .. min_disparity + num_disparities - 1``.
    radius_y, radius_x : int, keyword-only
        Census window half-sizes (see :func:`census_transform`).
    lambda_census, lambda_ad : float, keyword-only
        Scales of the two terms (Mei et al. 2011: 30 and 10).
    border_cost : float, optional
        Cost where the candidate leaves the right image (default 1, the
        middle of the range: no evidence either way, so the aggregation
        decides from the neighbours).

    Returns
    -------
    float32 [H, W, num_disparities]
        Cost in [0, 2], low for a good match.
    """
    if num_disparities < 1:
        raise ValueError(f"num_disparities must be at least 1, got {num_disparities}")
    if lambda_census <= 0 or lambda_ad <= 0:
        raise ValueError(f"lambda_census and lambda_ad must be positive, got {lambda_census} and {lambda_ad}")
    L = np.asarray(left, np.float32)
    R = np.asarray(right, np.float32)
    if L.shape != R.shape:
        raise ValueError(f"left and right differ in shape: {L.shape} and {R.shape}")
    Lc = L if L.ndim == 3 else L[..., None]
    Rc = R if R.ndim == 3 else R[..., None]
    cl = census_transform(Lc.mean(axis=2), radius_y=radius_y, radius_x=radius_x)
    cr = census_transform(Rc.mean(axis=2), radius_y=radius_y, radius_x=radius_x)
    h, w = cl.shape
    out = np.empty((h, w, int(num_disparities)), np.float32)
    _volume(cl, cr, np.ascontiguousarray(Lc), np.ascontiguousarray(Rc), int(min_disparity), int(num_disparities),
            np.float32(lambda_census), np.float32(lambda_ad), np.float32(1.0 if border_cost is None else border_cost),
            out)
    return out
