"""Semi-global aggregation along eight paths, with penalties adapted to the image.

:func:`sgm8_aggregate` sums the SGM path costs of the four scan-line
directions (as :func:`capture.match.sgm_aggregate`) and the four diagonals:
on photographs the diagonal paths remove most of the streaks that four
paths leave along untextured regions. The large-jump penalty ``P2`` falls
where the guide image changes along the path (``P2 tau / (tau + |dI|)``,
Hirschmüller 2008, section 3.3 in a continuous form): depth edges mostly
lie on intensity edges, and elsewhere disparity jumps are expensive.

:func:`winners` takes the left view's winner with its sub-pixel parabola
and the second-best cost outside the winner's neighbours (the uniqueness
ratio); :func:`right_winners` the right view's winner from the same volume.

Numba kernels: OpenCV's StereoSGBM aggregates internally but exposes no
cost-volume interface, so the recursion is hand-written.

References
----------
Hirschmüller, H. (2008). Stereo processing by semiglobal matching and
mutual information. IEEE TPAMI 30(2), 328-341.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["sgm8_aggregate", "winners", "right_winners"]


@njit(cache=True, fastmath=True, inline="always")
def _step(c, prev, mprev, P1, P2, cur):
    """``cur = c + min(prev, prev[k +- 1] + P1, min(prev) + P2) - min(prev)``; returns ``min(cur)``."""
    D = c.shape[0]
    m = np.float32(np.inf)
    jump = mprev + P2
    for k in range(D):
        v = prev[k]
        if k > 0 and prev[k - 1] + P1 < v:
            v = prev[k - 1] + P1
        if k < D - 1 and prev[k + 1] + P1 < v:
            v = prev[k + 1] + P1
        if jump < v:
            v = jump
        t = c[k] + v - mprev
        cur[k] = t
        if t < m:
            m = t
    return m


@njit(cache=True, inline="always")
def _p2(G, y, x, yp, xp, P1, P2, tau):
    g = abs(G[y, x] - G[yp, xp])
    p = P2 * tau / (tau + g)
    return p if p > P1 else P1


@njit(cache=True, fastmath=True)
def _horizontal(C, G, P1, P2, tau, S):
    H, W, D = C.shape
    for y in range(H):
        prev = np.empty(D, np.float32)
        cur = np.empty(D, np.float32)
        for direction in range(2):
            m = np.float32(0.0)
            for i in range(W):
                x = i if direction == 0 else W - 1 - i
                if i == 0:
                    prev[:] = C[y, x]
                    m = prev.min()
                else:
                    xp = x - 1 if direction == 0 else x + 1
                    m = _step(C[y, x], prev, m, P1, _p2(G, y, x, y, xp, P1, P2, tau), cur)
                    prev, cur = cur, prev
                for k in range(D):
                    S[y, x, k] += prev[k]


@njit(cache=True, fastmath=True)
def _row_sweep(C, G, P1, P2, tau, S, Lp, Lc, mp, mc, i, y, dy):
    """One row of the three paths arriving from row ``y - dy`` (dx = -1, 0, 1)."""
    H, W, D = C.shape
    for x in range(W):
        for j in range(3):
            xp = x - (j - 1)
            if i == 0 or xp < 0 or xp >= W:
                m = np.float32(np.inf)
                for k in range(D):
                    v = C[y, x, k]
                    Lc[j, x, k] = v
                    if v < m:
                        m = v
                mc[j, x] = m
            else:
                mc[j, x] = _step(C[y, x], Lp[j, xp], mp[j, xp], P1, _p2(G, y, x, y - dy, xp, P1, P2, tau), Lc[j, x])
            for k in range(D):
                S[y, x, k] += Lc[j, x, k]


def sgm8_aggregate(cost, guide, *, p1: float, p2: float, tau: float):
    """Sum of the eight SGM path costs of a cost volume.

    Parameters
    ----------
    cost : float32 [H, W, D]
    guide : float [H, W]
        Grey image whose changes along a path lower ``P2``.
    p1, p2 : float, keyword-only
        Penalties for a one-step and a larger disparity change between
        neighbours on a path, in cost units; ``p2`` is lowered to
        ``p2 tau / (tau + |dI|)`` (never below ``p1``) across a guide
        change ``dI``.
    tau : float, keyword-only
        Guide change (intensity units) that halves ``p2``.

    Returns
    -------
    float32 [H, W, D]
    """
    if p1 < 0 or p2 < p1:
        raise ValueError(f"need 0 <= p1 <= p2, got p1={p1}, p2={p2}")
    if tau <= 0:
        raise ValueError(f"tau must be positive, got {tau}")
    C = np.ascontiguousarray(cost, np.float32)
    if C.ndim != 3:
        raise ValueError(f"cost must be [H, W, D], got shape {C.shape}")
    G = np.ascontiguousarray(guide, np.float32)
    if G.shape != C.shape[:2]:
        raise ValueError(f"guide shape {G.shape} differs from the cost's {C.shape[:2]}")
    H, W, D = C.shape
    S = np.zeros_like(C)
    P1, P2, T = np.float32(p1), np.float32(p2), np.float32(tau)
    _horizontal(C, G, P1, P2, T, S)
    for dy in (1, -1):
        Lp, Lc = np.zeros((3, W, D), np.float32), np.zeros((3, W, D), np.float32)
        mp, mc = np.zeros((3, W), np.float32), np.zeros((3, W), np.float32)
        for i in range(H):
            y = i if dy == 1 else H - 1 - i
            _row_sweep(C, G, P1, P2, T, S, Lp, Lc, mp, mc, i, y, dy)
            Lp, Lc, mp, mc = Lc, Lp, mc, mp
    return S


@njit(cache=True, fastmath=True)
def _winners(S):
    H, W, D = S.shape
    k_best = np.zeros((H, W), np.int32)
    off = np.zeros((H, W), np.float32)
    c_best = np.zeros((H, W), np.float32)
    c_second = np.zeros((H, W), np.float32)
    for y in range(H):
        for x in range(W):
            b = 0
            for k in range(1, D):
                if S[y, x, k] < S[y, x, b]:
                    b = k
            s2 = np.float32(np.inf)
            for k in range(D):
                if abs(k - b) > 1 and S[y, x, k] < s2:
                    s2 = S[y, x, k]
            o = np.float32(0.0)
            if 0 < b < D - 1:
                a, c0, c = S[y, x, b - 1], S[y, x, b], S[y, x, b + 1]
                den = a - 2 * c0 + c
                if den > 0:
                    o = np.float32(0.5) * (a - c) / den
                    o = max(np.float32(-0.5), min(np.float32(0.5), o))
            k_best[y, x] = b
            off[y, x] = o
            c_best[y, x] = S[y, x, b]
            c_second[y, x] = s2
    return k_best, off, c_best, c_second


def winners(aggregated):
    """Winner-takes-all on an aggregated volume.

    Parameters
    ----------
    aggregated : float32 [H, W, D]

    Returns
    -------
    k : int32 [H, W]
        Index of the lowest cost.
    offset : float32 [H, W]
        Vertex of the parabola through the costs at ``k - 1, k, k + 1``
        (in [-0.5, 0.5]; 0 at the ends of the range).
    best, second : float32 [H, W]
        The lowest cost and the lowest one more than one index away
        (``inf`` where there is none).
    """
    S = np.ascontiguousarray(aggregated, np.float32)
    if S.ndim != 3:
        raise ValueError(f"aggregated must be [H, W, D], got shape {S.shape}")
    return _winners(S)


@njit(cache=True)
def _right_wta(S, d0):
    H, W, D = S.shape
    out = np.full((H, W), -1, np.int32)
    for y in range(H):
        for xr in range(W):
            best = np.inf
            bk = -1
            for k in range(D):
                x = xr + d0 + k
                if x < 0:
                    continue
                if x >= W:
                    break
                if S[y, x, k] < best:
                    best = S[y, x, k]
                    bk = k
            out[y, xr] = bk
    return out


def right_winners(aggregated, *, min_disparity: int):
    """The right view's winner index from a left-referenced volume (``x_left = x_right + d0 + k``).

    Parameters
    ----------
    aggregated : float32 [H, W, D]
    min_disparity : int, keyword-only

    Returns
    -------
    int32 [H, W]
        Index ``k`` per right-image pixel, -1 where no candidate falls inside
        the left image.
    """
    S = np.ascontiguousarray(aggregated, np.float32)
    return _right_wta(S, int(min_disparity))
