"""Occlusion-aware left-right checking and hole filling of disparity maps.

A pixel of the left image whose match in the right view maps back elsewhere
is either **occluded** (the right camera does not see it: no right pixel's
match lands on it, the band left of every foreground object) or a
**mismatch** (some right pixel does match it at another disparity; noise,
repeated texture). Hirschmüller (2008, section 3.4) tells the two apart this
way and fills them differently: an occluded pixel belongs to the surface
behind, so it takes the farther (smaller) disparity of its two neighbours
along the row; a mismatch takes the median of the nearest valid pixels in
eight directions. :func:`guided_median` then cleans the filled pixels with
a weighted median on the colour image, so that a fill follows the object
boundaries of the image rather than straight rows.

The classification, the two fills and the weighted median are numba loops
(no library does the first three on a disparity map; for the median see
:func:`guided_median`).

References
----------
Hirschmüller, H. (2008). Stereo processing by semiglobal matching and
mutual information. IEEE TPAMI 30(2), 328-341.
Ma, Z. et al. (2013). Constant time weighted median filtering for stereo
matching and beyond. ICCV (the weighted median's use in stereo refinement).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["left_right_check", "fill_background", "fill_median8", "guided_median"]


@njit(cache=True)
def _lr(k, kr, d0, tol):
    H, W = k.shape
    ok = np.zeros((H, W), np.bool_)
    occ = np.zeros((H, W), np.bool_)
    D = 0
    for y in range(H):
        for x in range(W):
            if kr[y, x] + 1 > D:
                D = kr[y, x] + 1
    for y in range(H):
        for x in range(W):
            xr = x - (d0 + k[y, x])
            if 0 <= xr < W and kr[y, xr] >= 0 and abs(kr[y, xr] - k[y, x]) <= tol:
                ok[y, x] = True
                continue
            # a mismatch if some right pixel's match lands on this one
            seen = False
            for kk in range(D):
                xr2 = x - (d0 + kk)
                if xr2 < 0:
                    break
                if xr2 < W and kr[y, xr2] == kk:
                    seen = True
                    break
            occ[y, x] = not seen
    return ok, occ


def left_right_check(k_left, k_right, *, min_disparity: int, tolerance: int = 1):
    """Left-right consistency of integer winners, with occluded pixels told from mismatches.

    Parameters
    ----------
    k_left : int [H, W]
        Left view's winner index (disparity ``min_disparity + k``).
    k_right : int [H, W]
        Right view's winner index at each right pixel (-1: none).
    min_disparity : int, keyword-only
    tolerance : int, keyword-only
        Largest difference of the two winners kept, in disparity steps.

    Returns
    -------
    consistent, occluded : bool [H, W]
        ``occluded``: inconsistent and matched by no right pixel at any
        disparity (the rest of the inconsistent pixels are mismatches).
    """
    kl = np.ascontiguousarray(k_left, np.int32)
    kr = np.ascontiguousarray(k_right, np.int32)
    if kl.shape != kr.shape or kl.ndim != 2:
        raise ValueError(f"k_left and k_right must be 2-D of one shape, got {kl.shape} and {kr.shape}")
    if tolerance < 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    return _lr(kl, kr, int(min_disparity), int(tolerance))


@njit(cache=True)
def _fill_bg(d, holes):
    H, W = d.shape
    out = d.copy()
    for y in range(H):
        x = 0
        while x < W:
            if not holes[y, x]:
                x += 1
                continue
            a = x - 1
            while a >= 0 and (holes[y, a] or np.isnan(d[y, a])):
                a -= 1
            b = x
            while b < W and holes[y, b]:
                b += 1
            e = b
            while e < W and np.isnan(d[y, e]):
                e += 1
            va = d[y, a] if a >= 0 else np.nan
            vb = d[y, e] if e < W else np.nan
            if np.isnan(va):
                v = vb
            elif np.isnan(vb):
                v = va
            else:
                v = min(va, vb)
            for j in range(x, b):
                out[y, j] = v
            x = b
    return out


def fill_background(disparity, holes):
    """Fill pixels from the background side: the smaller disparity of the nearest
    valid pixels left and right of them on their row.

    Parameters
    ----------
    disparity : float32 [H, W]
        NaN where unknown.
    holes : bool [H, W]
        Pixels to fill (their values are ignored).

    Returns
    -------
    float32 [H, W]
        A copy with the holes filled (NaN where the row has no valid pixel).
    """
    d = np.ascontiguousarray(disparity, np.float32)
    m = np.ascontiguousarray(holes, np.bool_)
    if d.shape != m.shape or d.ndim != 2:
        raise ValueError(f"disparity and holes must be 2-D of one shape, got {d.shape} and {m.shape}")
    return _fill_bg(d, m)


@njit(cache=True)
def _median8(d, holes, max_dist):
    H, W = d.shape
    out = d.copy()
    dys = (-1, -1, -1, 0, 0, 1, 1, 1)
    dxs = (-1, 0, 1, -1, 1, -1, 0, 1)
    for y in range(H):
        vals = np.empty(8, np.float32)
        for x in range(W):
            if not holes[y, x]:
                continue
            n = 0
            for j in range(8):
                yy, xx = y, x
                for _ in range(max_dist):
                    yy += dys[j]
                    xx += dxs[j]
                    if yy < 0 or yy >= H or xx < 0 or xx >= W:
                        break
                    if not holes[yy, xx] and not np.isnan(d[yy, xx]):
                        vals[n] = d[yy, xx]
                        n += 1
                        break
            if n:
                out[y, x] = np.median(vals[:n])
            else:
                out[y, x] = np.nan
    return out


def fill_median8(disparity, holes, *, max_distance: int = 64):
    """Fill pixels with the median of the nearest valid pixels in eight directions.

    Parameters
    ----------
    disparity : float32 [H, W]
    holes : bool [H, W]
    max_distance : int, keyword-only
        How far (px) each direction is searched.

    Returns
    -------
    float32 [H, W]
        NaN where no direction reached a valid pixel.
    """
    d = np.ascontiguousarray(disparity, np.float32)
    m = np.ascontiguousarray(holes, np.bool_)
    if d.shape != m.shape or d.ndim != 2:
        raise ValueError(f"disparity and holes must be 2-D of one shape, got {d.shape} and {m.shape}")
    if max_distance < 1:
        raise ValueError(f"max_distance must be >= 1, got {max_distance}")
    return _median8(d, m, int(max_distance))


@njit(cache=True, fastmath=True)
def _weighted_median(d, g, where, r, inv2s2):
    H, W = d.shape
    nc = g.shape[2]
    out = d.copy()
    n = (2 * r + 1) * (2 * r + 1)
    vals = np.empty(n, np.float32)
    wts = np.empty(n, np.float64)
    for y in range(H):
        for x in range(W):
            if not where[y, x]:
                continue
            m = 0
            total = 0.0
            for yy in range(max(0, y - r), min(H, y + r + 1)):
                for xx in range(max(0, x - r), min(W, x + r + 1)):
                    dist2 = 0.0
                    for c in range(nc):
                        t = g[yy, xx, c] - g[y, x, c]
                        dist2 += t * t
                    wt = np.exp(-dist2 * inv2s2)
                    vals[m] = d[yy, xx]
                    wts[m] = wt
                    total += wt
                    m += 1
            order = np.argsort(vals[:m], kind="mergesort")
            acc = 0.0
            for i in order:
                acc += wts[i]
                if acc >= 0.5 * total:
                    out[y, x] = vals[i]
                    break
    return out


def guided_median(disparity, guide, where, *, radius: int = 5, sigma: float = 25.0):
    """Weighted median of a complete disparity map, weights from a colour guide, at ``where``.

    Parameters
    ----------
    disparity : float32 [H, W]
        Without NaN.
    guide : array [H, W] or [H, W, C]
        Intensities (the same units as ``sigma``).
    where : bool [H, W]
        Pixels to replace by their weighted median (the others are kept).
    radius : int, keyword-only
        Window half-size, px.
    sigma : float, keyword-only
        Colour distance scale: a neighbour's weight is
        ``exp(-|g - g0|^2 / (2 sigma^2))`` over the guide's channels.

    Returns
    -------
    float32 [H, W]

    Notes
    -----
    The weights are those of OpenCV's ``cv2.ximgproc.weightedMedianFilter``
    (``WMF_EXP``), which would do the job but returns different results from
    one call to the next on the same float input (seen with OpenCV 5.1, with
    one thread too); this numba loop is exact and repeatable, and its median
    is taken over the disparities themselves rather than quantised bins.
    """
    if radius < 1 or sigma <= 0:
        raise ValueError(f"radius must be >= 1 and sigma > 0, got {radius} and {sigma}")
    d = np.ascontiguousarray(disparity, np.float32)
    if not np.isfinite(d).all():
        raise ValueError("disparity must be finite everywhere: fill it first")
    g = np.asarray(guide, np.float32)
    g = np.ascontiguousarray(g if g.ndim == 3 else g[..., None])
    m = np.ascontiguousarray(np.broadcast_to(np.asarray(where, bool), d.shape))
    if g.shape[:2] != d.shape:
        raise ValueError(f"guide shape {g.shape[:2]} differs from the disparity's {d.shape}")
    return _weighted_median(d, g, m, int(radius), 1.0 / (2.0 * float(sigma) ** 2))
