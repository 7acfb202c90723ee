"""Sub-pixel disparity refinement that does not pixel-lock.

Fitting a parabola to the matching cost of three integer disparities biases
the estimate towards integers by 0.1-0.2 px ("pixel-locking",
Shimizu & Okutomi 2001). :func:`refine_disparity` instead solves for the
disparity by iterated, window-weighted Lucas-Kanade on the rectified right
image, with a per-window gain and offset so that the two cameras may differ
in exposure:

    L(x) = a * R(x - d(x) - delta) + c        (least squares over a Gaussian window)

Each iteration resamples ``R`` along its rows (bicubic, then Lanczos-4 for the
last steps: bicubic leaves a 0.01 px fraction-dependent bias on sharp speckle)
at the current disparity field,
linearises in ``delta`` with the resampled gradient of ``R`` and solves the
2x2 zero-mean normal equations for ``(a, a * delta)`` at every pixel at once,
all sums being Gaussian-weighted window sums computed with separable
filters (``cv2.GaussianBlur``). The zero-normalised cross-correlation of the
final window is returned as a per-pixel match confidence.

References
----------
Lucas, B. D., Kanade, T. (1981). An iterative image registration technique
with an application to stereo vision. IJCAI, 674-679.
Shimizu, M., Okutomi, M. (2001). Precise sub-pixel estimation on area-based
matching. ICCV, 90-97.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["refine_disparity", "refine_slanted", "row_gradient", "parabola_offset", "window_sums"]


def _blur(a, sigma):
    import cv2

    return cv2.GaussianBlur(a, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REPLICATE)


def window_sums(sigma: float):
    """A function computing Gaussian-window means with standard deviation ``sigma`` px."""
    return lambda a: _blur(np.ascontiguousarray(a, np.float32), sigma)


def parabola_offset(c_minus, c0, c_plus):
    """Vertex of the parabola through three costs at -1, 0, +1 (clipped to +-0.5), in float32.

    Notes
    -----
    Kept for the coarse levels only: it pixel-locks (see the module notes).
    """
    a, b, c = np.broadcast_arrays(*(np.asarray(v, np.float32) for v in (c_minus, c0, c_plus)))
    out = np.empty(a.shape, np.float32)
    _parabola_all(np.ascontiguousarray(a).ravel(), np.ascontiguousarray(b).ravel(), np.ascontiguousarray(c).ravel(),
                  out.reshape(-1))
    return out


@njit(cache=True, inline="always")
def _parabola_vertex(c_minus, c0, c_plus):
    """:func:`parabola_offset` of three float32 costs (0 where they do not curve upwards)."""
    den = c_minus - np.float32(2.0) * c0 + c_plus
    if not den > np.float32(1e-12):
        return np.float32(0.0)
    return min(max(np.float32(0.5) * (c_minus - c_plus) / den, np.float32(-0.5)), np.float32(0.5))


@njit(cache=True)
def _parabola_all(a, b, c, out):
    for i in range(len(out)):
        out[i] = _parabola_vertex(a[i], b[i], c[i])


@njit(cache=True, inline="always")
def _ifloor(x):
    """``int(floor(x))`` without numba's call to libm's ``floor`` (the resampling loops' largest cost)."""
    i = int(x)
    return i - 1 if x < i else i


@njit(cache=True, inline="always")
def _sincos_quarter(t):
    """``(sin t, cos t)`` for ``t`` in [0, pi/4] by their Taylor series (error below 1e-9).

    numba calls libm for ``np.sin``; the Lanczos taps need one angle per pixel."""
    t2 = t * t
    s = t * (1.0 - t2 / 6.0 * (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0 * (1.0 - t2 / 72.0 * (1.0 - t2 / 110.0)))))
    c = 1.0 - t2 / 2.0 * (1.0 - t2 / 12.0 * (1.0 - t2 / 30.0 * (1.0 - t2 / 56.0 * (1.0 - t2 / 90.0 * (1.0 - t2 / 132.0)))))
    return s, c


@njit(cache=True, inline="always")
def _keys(t):
    """Keys' cubic convolution kernel (a = -0.5)."""
    t = abs(t)
    if t < 1.0:
        return (1.5 * t - 2.5) * t * t + 1.0
    if t < 2.0:
        return ((-0.5 * t + 2.5) * t - 4.0) * t + 2.0
    return 0.0


@njit(cache=True, parallel=True, fastmath=True)
def _warp_rows(A, B, d, lanczos):
    """``A`` and ``B`` resampled along their rows at ``x - d(x)`` (clamped at the borders).

    Rows of a rectified pair stay rows, so the resampling is one-dimensional:
    Lanczos-4 (8 taps, exact fractional weights) or Keys' cubic (4 taps).
    Written by hand because ``cv2.remap`` filters in two dimensions (8 x 8 taps
    for Lanczos, all but one row weighted zero here) and quantises the
    coordinates to 1/32 px.
    """
    H, W = A.shape
    outA = np.empty((H, W), np.float32)
    outB = np.empty((H, W), np.float32)
    cq, sq = np.empty(8), np.empty(8)  # cos and sin of k pi / 4 for the taps k = -3..4
    for t in range(8):
        cq[t], sq[t] = np.cos((t - 3) * np.pi / 4.0), np.sin((t - 3) * np.pi / 4.0)
    for y in prange(H):
        wts = np.empty(8)
        for x in range(W):
            xr = x - d[y, x]
            i = _ifloor(xr)
            f = xr - i
            sa = 0.0
            sb = 0.0
            if lanczos:
                if f < 1e-6:
                    j = min(max(i, 0), W - 1)
                    outA[y, x] = A[y, j]
                    outB[y, x] = B[y, j]
                    continue
                sn, cs = _sincos_quarter(np.pi * f / 4.0)
                s1 = 4.0 * sn * cs * (cs * cs - sn * sn)  # sin(pi f) = sin(4 a4)
                tot = 0.0
                for t in range(8):
                    k = t - 3
                    u = f - k
                    # sin(pi u) = (-1)^k sin(pi f); sin(pi u / 4) = sin(a4 - k pi / 4)
                    sk = s1 if k % 2 == 0 else -s1
                    s4 = sn * cq[t] - cs * sq[t]
                    wv = 4.0 * sk * s4 / (np.pi * np.pi * u * u)
                    wts[t] = wv
                    tot += wv
                for t in range(8):
                    j = min(max(i + t - 3, 0), W - 1)
                    wv = wts[t] / tot
                    sa += A[y, j] * wv
                    sb += B[y, j] * wv
            else:
                for t in range(4):
                    k = t - 1
                    j = min(max(i + k, 0), W - 1)
                    wv = _keys(f - k)
                    sa += A[y, j] * wv
                    sb += B[y, j] * wv
            outA[y, x] = sa
            outB[y, x] = sb
    return outA, outB


@njit(cache=True, parallel=True, fastmath=True)
def _lk_products(L, Rw, Gw, A1, A2):
    """The images whose window sums the Lucas-Kanade step needs, packed four by four."""
    H, W = L.shape
    for y in prange(H):
        for x in range(W):
            r, g, lv = Rw[y, x], Gw[y, x], L[y, x]
            A1[y, x, 0] = r
            A1[y, x, 1] = g
            A1[y, x, 2] = r * r
            A1[y, x, 3] = g * g
            A2[y, x, 0] = r * g
            A2[y, x, 1] = lv * r
            A2[y, x, 2] = lv * g
            A2[y, x, 3] = 0.0


@njit(cache=True, parallel=True, fastmath=True)
def _lk_update(S1, S2, mL, d, eps):
    """One gain-offset Lucas-Kanade step from the window means, added to ``d`` (clipped to +-0.5 px).

    ``L' = a R' - e G'`` in zero-mean form: ``[sRR -sRG; -sRG sGG] [a e]^T = [sLR, -sLG]^T``.
    """
    H, W = d.shape
    for y in prange(H):
        for x in range(W):
            mR, mG = S1[y, x, 0], S1[y, x, 1]
            sRR = S1[y, x, 2] - mR * mR
            sGG = S1[y, x, 3] - mG * mG
            sRG = S2[y, x, 0] - mR * mG
            sLR = S2[y, x, 1] - mL[y, x] * mR
            sLG = S2[y, x, 2] - mL[y, x] * mG
            det = sRR * sGG - sRG * sRG
            if not det > eps * max(sRR * sGG, 1e-12):
                continue
            a = (sGG * sLR - sRG * sLG) / det
            e = (sRG * sLR - sRR * sLG) / det
            if not abs(a) > 1e-6:
                continue
            step = e / a
            if not np.isfinite(step):
                continue
            d[y, x] += min(max(step, -0.5), 0.5)


def refine_disparity(left, right, disparity, *, sigma: float = 2.0, iterations: int = 5,
                     max_step: float = 1.0, eps: float = 1e-6):
    """Refine a disparity map to sub-pixel precision by gain-offset Lucas-Kanade.

    Parameters
    ----------
    left, right : float32 arrays [H, W]
        The rectified pair.
    disparity : float array [H, W]
        Initial disparity (within about one pixel); NaN where unknown.
    sigma : float, keyword-only
        Standard deviation of the Gaussian matching window, pixels.
    iterations : int, keyword-only
    max_step : float, keyword-only
        Largest total change from the initial disparity; pixels that move
        further did not converge and come back NaN.

    Returns
    -------
    disparity : float32 array [H, W]
        Refined disparity, NaN where unknown or not converged.
    zncc : float32 array [H, W]
        Zero-normalised cross-correlation of the final windows (-1..1).

    Notes
    -----
    The window is a Gaussian over the left image; the right image is
    resampled at the per-pixel current disparity, so a slanted surface is
    followed across the window rather than assumed fronto-parallel. The
    update is the least-squares shift of the whole window, i.e. of the
    window-weighted disparity around the pixel.
    """
    L = np.ascontiguousarray(left, np.float32)
    R = np.ascontiguousarray(right, np.float32)
    d0 = np.asarray(disparity, np.float32)
    known = np.isfinite(d0)
    d = np.where(known, d0, 0.0).astype(np.float32)
    h, w = L.shape
    xs = np.broadcast_to(np.arange(w, dtype=np.float32), (h, w))
    Gx = row_gradient(R)  # gradient of R along x (of the image, then resampled)
    B = window_sums(sigma)
    mL = B(L)
    vL = np.maximum(B(L * L) - mL * mL, 0)
    A1 = np.empty((h, w, 4), np.float32)
    A2 = np.empty((h, w, 4), np.float32)
    for it in range(iterations):
        # bicubic while far from convergence, Lanczos for the last two steps
        Rw, Gw = _warp_rows(R, Gx, d, it >= iterations - 2)
        # the seven window sums, as two four-channel Gaussian blurs
        _lk_products(L, Rw, Gw, A1, A2)
        _lk_update(B(A1), B(A2), mL, d, float(eps))
    mapx = xs - d
    Rw, _ = _warp_rows(R, R, d, True)
    mR = B(Rw)
    vR = np.maximum(B(Rw * Rw) - mR * mR, 0)
    cLR = B(L * Rw) - mL * mR
    with np.errstate(divide="ignore", invalid="ignore"):
        zncc = np.where((vL > eps) & (vR > eps), cLR / np.sqrt(vL * vR + 1e-12), 0.0).astype(np.float32)
    bad = ~known | (np.abs(d - d0) > max_step) | (mapx < 0) | (mapx > w - 1)
    d[bad] = np.nan
    zncc[~known] = 0
    return d, zncc


# -- slanted-window Lucas-Kanade at chosen pixels (numba) -----------------------------------------
@njit(cache=True, inline="always")
def _keys4(f):
    """Keys' cubic weights (a = -0.5) of the taps at -1, 0, 1, 2 for a fraction ``f`` in [0, 1)."""
    return (((-0.5 * f + 1.0) * f - 0.5) * f, (1.5 * f - 2.5) * f * f + 1.0,
            ((-1.5 * f + 2.0) * f + 0.5) * f, (0.5 * f - 0.5) * f * f)


@njit(cache=True, inline="always")
def _sample_row(img, y, x):
    """Keys-cubic sample of row ``y`` of ``img`` at column ``x`` (clamped at the borders)."""
    w = img.shape[1]
    i = _ifloor(x)
    k0, k1, k2, k3 = _keys4(x - i)
    row = img[y]
    return (row[min(max(i - 1, 0), w - 1)] * k0 + row[min(max(i, 0), w - 1)] * k1
            + row[min(max(i + 1, 0), w - 1)] * k2 + row[min(max(i + 2, 0), w - 1)] * k3)


#: A slanted window whose step of the disparity falls below this (px) has settled and stops.
_SETTLED_PX = 1e-2


@njit(cache=True, parallel=True, fastmath=True)
def _slanted_lk(L, R, G, ys, xs, d0, bx, by, fx, fy, sigma, radius, iterations, max_slope, max_last_step):
    n = ys.shape[0]
    H, W = L.shape
    d_out = np.full(n, np.nan, np.float32)
    z_out = np.zeros(n, np.float32)
    zf_out = np.zeros(n, np.float32)
    sx_out = np.full(n, np.nan, np.float32)
    k = 2 * radius + 1
    wts = np.empty((k, k))
    for v in range(k):
        for u in range(k):
            wts[v, u] = np.exp(-((u - radius) ** 2 + (v - radius) ** 2) / (2.0 * sigma * sigma))
    chunk = 64
    for ci in prange((n + chunk - 1) // chunk):
        A = np.zeros((5, 5))
        rhs = np.zeros(5)
        row = np.zeros(5)
        sol = np.zeros(5)
        acc = np.zeros((2, 6))
        zz = np.zeros(2)
        for i in range(ci * chunk, min(n, (ci + 1) * chunk)):
            _slanted_one(L, R, G, ys[i], xs[i], d0[i], bx[i], by[i], fx[i], fy[i], wts, radius, iterations, max_slope,
                         max_last_step, A, rhs, row, sol, acc, zz, i, d_out, z_out, sx_out, zf_out)
    return d_out, z_out, sx_out, zf_out


@njit(cache=True, fastmath=True)
def _solve5(A, b, x):
    """Solve the symmetric positive definite 5 x 5 system ``A x = b`` by Cholesky (A is overwritten)."""
    n = 5
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if s <= 0.0:
            return False
        A[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= A[i, k] * A[j, k]
            A[i, j] = t / A[j, j]
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= A[i, k] * x[k]
        x[i] = t / A[i, i]
    for i in range(n - 1, -1, -1):
        t = x[i]
        for k in range(i + 1, n):
            t -= A[k, i] * x[k]
        x[i] = t / A[i, i]
    return True


@njit(cache=True, fastmath=True)
def _slanted_one(L, R, G, y, x, d0, bx, by, fxi, fyi, wts, radius, iterations, max_slope, max_last_step, A, rhs, row,
                 sol, acc, zz, i, d_out, z_out, sx_out, zf_out):
    """One window of :func:`_slanted_lk` (scratch arrays passed in; results written at ``i``).

    The normal equations of the unknowns ``(gain, offset, a * delta,
    a * slope_x, a * slope_y)``, rows ``(R, 1, -G, -u G, -v G)``, are
    accumulated in scalars (the hot loop: 81 samples times up to 6
    iterations per pixel). Within a window row ``v`` is constant, so the
    hot loop sums only the moments in ``u`` (twelve per sample); the terms
    in ``v`` are those row sums times ``v`` and ``v**2``, added once per row.
    The sums that depend on the left image alone are the same in every
    iteration and computed once.

    The steps are damped: each pass also gives the window's ZNCC at the
    current parameters, and a step after which it fell below the best so far
    is replaced by half of it, from the best parameters (each such pass uses
    one of the ``iterations``; once the halved step of the disparity is below
    0.01 px the best parameters are kept). The step taken last is not
    checked. Undamped, the step overshoots on steep surfaces and the window
    cycles between two solutions up to 0.5 px apart."""
    H, W = L.shape
    if y - radius < 0 or y + radius >= H or x - radius < 0 or x + radius >= W:
        return
    d, b, c = np.float64(d0), np.float64(bx), np.float64(by)
    # the sums of the weight and of the left image (a11, r1, sll) do not change with the warp
    a11 = 0.0
    r1 = 0.0
    sll = 0.0
    for v in range(-radius, radius + 1):
        for u in range(-radius, radius + 1):
            wgt = wts[v + radius, u + radius]
            a11 += wgt
            lv = L[y + v, x + u]
            r1 += wgt * lv
            sll += wgt * lv * lv
    vll = sll - r1 * r1 / a11
    ok = True
    z_best = -2.0
    d_best, b_best, c_best = d, b, c
    sd = sb = sc = 0.0
    for it in range(iterations):
        a00 = a01 = a02 = a03 = a04 = a12 = a13 = a14 = 0.0
        a22 = a23 = a24 = a33 = a34 = a44 = 0.0
        r0 = r2 = r3 = r4 = 0.0
        # xr is affine in (u, v): the window's samples all lie inside (and their taps
        # away from the borders) when its four corners do
        inner = True
        for cu in (-radius, radius):
            for cv_ in (-radius, radius):
                xc = x + cu - (d + b * cu + c * cv_)
                if not (xc >= 1.0 and xc < W - 3.0):
                    inner = False
        for v in range(-radius, radius + 1):
            Ry, Gy, Ly = R[y + v], G[y + v], L[y + v]
            s_rr = s_r = s_rg = s_rgu = s_g = s_gu = s_gg = s_ggu = s_gguu = s_rl = s_gl = s_glu = 0.0
            x0 = x - d - c * v  # xr = x0 + u (1 - b) along the row
            for u in range(-radius, radius + 1):
                wgt = wts[v + radius, u + radius]
                xr = x0 + u * (1.0 - b)
                if not inner and (xr < 0 or xr > W - 1):
                    ok = False
                    break
                # one set of cubic weights for the image and its gradient (xr >= 0: truncation is the floor)
                j0 = int(xr)
                k0, k1, k2, k3 = _keys4(xr - j0)
                if inner or (j0 >= 1 and j0 + 2 <= W - 1):
                    rv = Ry[j0 - 1] * k0 + Ry[j0] * k1 + Ry[j0 + 1] * k2 + Ry[j0 + 2] * k3
                    gv = Gy[j0 - 1] * k0 + Gy[j0] * k1 + Gy[j0 + 1] * k2 + Gy[j0 + 2] * k3
                else:
                    jm, jp, jq = max(j0 - 1, 0), min(j0 + 1, W - 1), min(j0 + 2, W - 1)
                    rv = Ry[jm] * k0 + Ry[j0] * k1 + Ry[jp] * k2 + Ry[jq] * k3
                    gv = Gy[jm] * k0 + Gy[j0] * k1 + Gy[jp] * k2 + Gy[jq] * k3
                lv = Ly[x + u]
                wr, wg = wgt * rv, wgt * gv
                wrg, wgg, wgl = wr * gv, wg * gv, wg * lv
                s_rr += wr * rv
                s_r += wr
                s_rg += wrg
                s_rgu += wrg * u
                s_g += wg
                s_gu += wg * u
                s_gg += wgg
                s_ggu += wgg * u
                s_gguu += wgg * (u * u)
                s_rl += wr * lv
                s_gl += wgl
                s_glu += wgl * u
            if not ok:
                break
            a00 += s_rr
            a01 += s_r
            a02 -= s_rg
            a03 -= s_rgu
            a04 -= s_rg * v
            a12 -= s_g
            a13 -= s_gu
            a14 -= s_g * v
            a22 += s_gg
            a23 += s_ggu
            a24 += s_gg * v
            a33 += s_gguu
            a34 += s_ggu * v
            a44 += s_gg * (v * v)
            r0 += s_rl
            r2 -= s_gl
            r3 -= s_glu
            r4 -= s_gl * v
        if not ok:
            break
        vrr = a00 - a01 * a01 / a11
        zc = (r0 - r1 * a01 / a11) / np.sqrt(max(vll * vrr, 1e-30))
        if it > 0 and zc < z_best:
            # the last step made the window's match worse: take half of it instead
            sd *= 0.5
            sb *= 0.5
            sc *= 0.5
            d, b, c = d_best + sd, b_best + sb, c_best + sc
            if abs(sd) < _SETTLED_PX:
                d, b, c = d_best, b_best, c_best
                break
            continue
        z_best = zc
        d_best, b_best, c_best = d, b, c
        A[0, 0], A[0, 1], A[0, 2], A[0, 3], A[0, 4] = a00, a01, a02, a03, a04
        A[1, 1], A[1, 2], A[1, 3], A[1, 4] = a11, a12, a13, a14
        A[2, 2], A[2, 3], A[2, 4] = a22, a23, a24
        A[3, 3], A[3, 4] = a33, a34
        A[4, 4] = a44
        rhs[0], rhs[1], rhs[2], rhs[3], rhs[4] = r0, r1, r2, r3, r4
        for p in range(5):
            for q in range(p):
                A[p, q] = A[q, p]
            A[p, p] += 1e-9 * (A[p, p] + 1.0)
        if not _solve5(A, rhs, sol):
            ok = False
            break
        a = sol[0]
        if abs(a) < 1e-6:
            ok = False
            break
        sd = min(max(sol[2] / a, -0.5), 0.5)
        sb = min(max(sol[3] / a, -0.2), 0.2)
        sc = min(max(sol[4] / a, -0.2), 0.2)
        d += sd
        b += sb
        c += sc
        if abs(b) > max_slope or abs(c) > max_slope:
            ok = False
            break
        if abs(sd) < _SETTLED_PX and it >= 1:
            break
    if not ok or abs(sd) > max_last_step:
        return
    # weighted ZNCC of the final windows: the whole window, and its half on the
    # side (fx, fy) (the side away from the known surface, for the caller)
    s0 = s1 = s2 = s3 = s4 = s5 = 0.0
    h0 = h1 = h2 = h3 = h4 = h5 = 0.0
    for v in range(-radius, radius + 1):
        for u in range(-radius, radius + 1):
            wgt = wts[v + radius, u + radius]
            xr = x + u - (d + b * u + c * v)
            if xr < 0 or xr > W - 1:
                ok = False
                break
            rw = _sample_row(R, y + v, xr)
            lv = L[y + v, x + u]
            wl, wrw = wgt * lv, wgt * rw
            s0 += wgt
            s1 += wl
            s2 += wrw
            s3 += wl * lv
            s4 += wrw * rw
            s5 += wl * rw
            if u * fxi + v * fyi >= 0:
                h0 += wgt
                h1 += wl
                h2 += wrw
                h3 += wl * lv
                h4 += wrw * rw
                h5 += wl * rw
        if not ok:
            break
    if not ok:
        return
    acc[0, 0], acc[0, 1], acc[0, 2], acc[0, 3], acc[0, 4], acc[0, 5] = s0, s1, s2, s3, s4, s5
    acc[1, 0], acc[1, 1], acc[1, 2], acc[1, 3], acc[1, 4], acc[1, 5] = h0, h1, h2, h3, h4, h5
    for h in range(2):
        sw = acc[h, 0]
        ml, mr = acc[h, 1] / sw, acc[h, 2] / sw
        vl, vr = acc[h, 3] / sw - ml * ml, acc[h, 4] / sw - mr * mr
        if vl <= 1e-9 or vr <= 1e-9:
            ok = False
            break
        zz[h] = (acc[h, 5] / sw - ml * mr) / np.sqrt(vl * vr)
    if not ok:
        return
    d_out[i] = d
    z_out[i] = zz[0]
    zf_out[i] = zz[1]
    sx_out[i] = b


def row_gradient(img):
    """Central differences along the rows (one-sided at the ends), float32."""
    R = np.ascontiguousarray(img, np.float32)
    G = np.empty_like(R)
    G[:, 1:-1] = 0.5 * (R[:, 2:] - R[:, :-2])
    G[:, 0] = G[:, 1]
    G[:, -1] = G[:, -2]
    return G


def refine_slanted(left, right, ys, xs, disparity, slope_x, slope_y, *, sigma: float = 2.0, iterations: int = 8,
                   max_slope: float = 2.0, side=None, gradient=None, max_last_step: float | None = None):
    """Refine the disparity at chosen pixels with a slanted (planar) window, by Lucas-Kanade.

    Parameters
    ----------
    left, right : float32 [H, W]
        The rectified pair.
    ys, xs : int arrays [N]
        The pixels to refine.
    disparity, slope_x, slope_y : float arrays [N]
        Start plane of each window: ``d(x + u, y + v) = disparity + slope_x u + slope_y v``.
    sigma : float, keyword-only
        Gaussian window, px (truncated at ``2 sigma``).
    iterations : int, keyword-only
    max_slope : float, keyword-only
        Windows whose slope leaves ``+-max_slope`` px/px did not converge.
    max_last_step : float, optional
        Windows whose last step moved the disparity by more than this (px)
        did not converge either (default: no such check). A window stops
        early once a step of the disparity, from the second on, is below
        0.01 px; the last step counts from the best parameters, so a limit
        below 0.01 px refuses nearly every window.
    side : (array [N], array [N]), optional
        A direction ``(dx, dy)`` per pixel: the ZNCC of the half window on that
        side is returned as well (default: the whole window again).
    gradient : float32 [H, W], optional
        :func:`row_gradient` of ``right``, when the caller has it already.

    Returns
    -------
    disparity, zncc, slope_x, zncc_side : float32 [N]
        NaN / 0 where the window left the image or did not converge.

    Notes
    -----
    The model ``L(x) = a R(x - d(x)) + c`` with a planar ``d`` over the window:
    offset and both slopes are solved with the gain and offset (a 5 x 5
    Gauss-Newton step per iteration), so a surface seen much more obliquely by
    one camera than by the other, whose speckle is compressed along the rows
    in that camera, is still compared point to point (the slanted support
    windows of Bleyer et al. 2011, solved by Lucas-Kanade rather than searched).
    A step that lowers the window's ZNCC is halved instead (a simple
    backtracking line search, without the sufficient-increase condition of
    Nocedal & Wright 2006, ch. 3): the undamped step overshoots
    where the slope is steep, and more iterations then made the error larger.
    The right image is resampled along its rows with Keys' cubic kernel,
    written by hand in a numba kernel because OpenCV resamples whole images
    only.

    References
    ----------
    Bleyer, M., Rhemann, C., Rother, C. (2011). PatchMatch stereo - stereo
    matching with slanted support windows. BMVC.
    Nocedal, J., Wright, S. J. (2006). Numerical Optimization, 2nd ed. Springer.
    """
    L = np.ascontiguousarray(left, np.float32)
    R = np.ascontiguousarray(right, np.float32)
    G = row_gradient(R) if gradient is None else gradient
    radius = int(np.ceil(2 * sigma))
    n = len(ys)
    fx, fy = (np.zeros(n), np.zeros(n)) if side is None else side
    return _slanted_lk(L, R, G, np.asarray(ys, np.int64), np.asarray(xs, np.int64),
                       np.asarray(disparity, np.float64), np.asarray(slope_x, np.float64),
                       np.asarray(slope_y, np.float64), np.asarray(fx, np.float64), np.asarray(fy, np.float64),
                       float(sigma), radius, int(iterations), float(max_slope),
                       float(1e300 if max_last_step is None else max_last_step))  # fastmath: no inf
