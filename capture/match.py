"""The speckle stereo matcher: coarse-to-fine ZNCC with semi-global aggregation.

:func:`match_stereo` computes a dense disparity map for a rectified pair; every
setting named below is a field of :class:`capture.options.MatchOptions`, whose
defaults are those of ``lipcap reconstruct``. Each step is its own function
(``_coarse_match``, ``_crop``, ``_fine_match``, ``_subpixel``, the ``_check_*``
functions, ``_grow_holes``, ``_check_rows``, ``_check_support``, ``_uncrop``):

1. **Pyramid.** Both images are reduced ``levels`` times with
   ``cv2.pyrDown`` (a coarse pixel ``i`` sits on fine pixel ``2 i``).
2. **Coarsest level: full range, semi-global.** A zero-normalised
   cross-correlation (ZNCC) cost volume over the whole disparity range of
   the working volume (box windows through ``cv2.boxFilter``), aggregated
   along four scan-line paths with the SGM recursion (numba kernel), winner
   takes all with a parabola, and a left-right check on the aggregated
   volume. Unmatched pixels between matched ones on a row are filled with
   the farther (background) neighbour, the usual occlusion fill, so the
   next level still searches there.
3. **Finer levels: a narrow band.** The disparity is upsampled (x2) and
   each pixel searches ``+-band`` integer disparities around it with a ZNCC
   window on the right image resampled at the prior, so windows follow a
   slanted surface.
4. **Sub-pixel.** Gain-offset Lucas-Kanade (:mod:`capture.subpixel`),
   which does not pixel-lock.
5. **Checks.** Left-right consistency at full resolution (the right view is
   matched in a band around the forward-warped left disparity), minimum
   window ZNCC, minimum texture, a 3x3 median-consistency test and removal
   of small isolated regions (``cv2.filterSpeckles``). Each rejected pixel
   keeps the name of the check that rejected it (:attr:`StereoResult.reason`).
6. **Growth into the holes** (``grow`` passes). Surfaces seen much more
   obliquely by one camera than by the other (a cheek at 70-80 degrees) have
   disparity slopes of 0.5 px/px and more: square windows and the
   coarse-to-fine prior fail there. Each hole pixel next to matched pixels
   gets a prior plane from a Gaussian-weighted least-squares fit to them
   (:func:`plane_prior`; none where they are far from a plane, at creases
   and depth steps) and is matched again with a *slanted* window, offset and
   both slopes solved by Lucas-Kanade with gain and offset
   (:func:`capture.subpixel.refine_slanted`, ``grow_iterations`` damped
   Gauss-Newton steps). A grown match is kept only when its last step moved
   the disparity by at most ``grow_max_step`` (a window still moving after
   its steps has not found a match; most of growth's gross errors were such
   windows), within ``grow_tolerance`` of its prior, with ZNCC >= ``min_zncc`` over the
   window *and* over its half away from the known surface (a window
   straddling a depth step otherwise matches the nearer surface beyond its
   edge), and when the same slanted window solved from the right view
   agrees within ``lr_tolerance``. Each pass starts from the pixels the last
   one added.
7. **Row check** (``row_zncc``, :func:`row_outliers`). Thin structures that
   run along the rows, the epipolar lines (the lips' opening, with the
   mouth's inside far behind), are matched at the depth of their two sides:
   the other rows of a square window dominate it and along the rows the
   match is ambiguous. Such a pixel's own row correlates poorly with the
   right image warped by the disparity map while its window does well, and
   it is dropped.
8. **Support check** (``grow_support``, ``_check_support``). A grown match,
   or with a prior a match where the prior had none, is dropped where fewer
   than ``grow_support`` of the ``grow_support_window`` square around it
   are matched (in the map the row check left): a surface extrapolated into
   a large hole (the band a nearer surface hides from the other camera, at
   an occluding profile of the nose, the lips or the face's outline) is
   carried past its edge there. With a prior it runs with growth off too.

**With a prior** (``prior=``, the previous frame's disparity, and
``temporal_band`` set), steps 2-3 are replaced by :func:`_temporal_match`:
each pixel searches ``+-temporal_band`` around the prior at full
resolution (beyond the prior's outline, around the nearest surface's
disparity), and the tiles where that band fails (low ZNCC, the best at the
band's edge) get the coarse-to-fine full search of steps 2-3; steps 4-7 are
unchanged, and step 8 also judges the matches where the prior had none (the
fully searched tiles' among them).

ZNCC is invariant to a gain and an offset between the cameras, and the
window-sum formulation costs the same whatever the window size.

References
----------
Hirschmüller, H. (2008). Stereo processing by semiglobal matching and
mutual information. IEEE TPAMI 30(2), 328-341.
Faugeras, O. et al. (1993). Real time correlation-based stereo: algorithm,
implementations and applications. INRIA RR-2013 (ZNCC with box sums).
Bleyer, M., Rhemann, C., Rother, C. (2011). PatchMatch stereo - stereo
matching with slanted support windows. BMVC (slanted windows, propagation
from neighbours' planes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numba import njit, prange

# OpenMP or numba's own workqueue; the TBB layer warns when the system TBB is old.
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

from capture.options import MatchOptions
from capture.subpixel import _ifloor, _parabola_vertex, parabola_offset, refine_disparity
from capture.triangulate import box_around
from lipcap.benchutil import step

__all__ = ["REASONS", "StereoResult", "match_stereo", "plane_prior", "row_outliers", "zncc_cost_volume", "sgm_aggregate", "choose_levels"]


@dataclass
class StereoResult:
    """Output of :func:`match_stereo`.

    Attributes
    ----------
    disparity : float32 [H, W]
        Left-referenced disparity ``x_left - x_right`` in pixels, NaN where
        no reliable match.
    confidence : float32 [H, W]
        0..1: the final window ZNCC, zero where rejected.
    rejected : dict of str to int
        How many pixels each check removed.
    reason : uint8 [H, W]
        Why each pixel has no disparity: an index into :data:`REASONS`
        (0, ``"matched"``, where it has one).
    candidate : float32 [H, W]
        The disparity each pixel had before the checks (NaN where none).
    temporal : dict
        ``prior`` (bool: whether a prior bounded the search); with a prior,
        ``tiles`` (tiles near the prior's matches) and ``tiles_searched_fully``.
    """

    disparity: np.ndarray
    confidence: np.ndarray
    rejected: dict
    reason: np.ndarray | None = None
    candidate: np.ndarray | None = None
    temporal: dict | None = None


#: Codes of :attr:`StereoResult.reason`, in the order the stages run.
REASONS = ("matched", "outside_crop", "no_prior", "not_converged", "outside_mask", "out_of_range", "no_texture",
           "low_zncc", "left_right", "median", "speckle", "grazing", "row", "unsupported")


# -- cost volume --------------------------------------------------------------------------
def _box(a, r):
    import cv2

    k = 2 * r + 1
    return cv2.boxFilter(a, cv2.CV_32F, (k, k), normalize=True, borderType=cv2.BORDER_REFLECT)


def zncc_cost_volume(left, right, *, min_disparity: int, num_disparities: int, radius: int = 2):
    """ZNCC matching cost ``1 - zncc`` for every pixel and integer disparity.

    Parameters
    ----------
    left, right : float32 [H, W]
    min_disparity, num_disparities : int, keyword-only
    radius : int, keyword-only
        Box window half-size.

    Returns
    -------
    float32 [H, W, D]
        Cost in [0, 2]; 1 (uninformative) where the window leaves the
        right image or has no texture.
    """
    import cv2

    L = np.ascontiguousarray(left, np.float32)
    R = np.ascontiguousarray(right, np.float32)
    h, w = L.shape
    mL, mR = _box(L, radius), _box(R, radius)
    sL = np.sqrt(np.maximum(_box(L * L, radius) - mL * mL, 0))
    sR = np.sqrt(np.maximum(_box(R * R, radius) - mR * mR, 0))
    C = np.ones((h, w, num_disparities), np.float32)
    k = 2 * radius + 1
    prod = np.empty((h, w, 4), np.float32)
    # four disparities at a time: a four-channel box filter costs about a third of four one-channel ones
    for j0 in range(0, num_disparities, 4):
        _shifted_products(L, R, min_disparity + j0, prod)
        cross = cv2.boxFilter(prod, cv2.CV_32F, (k, k), normalize=True, borderType=cv2.BORDER_REFLECT)
        _zncc_costs(cross, mL, sL, mR, sR, min_disparity, j0, C)
    return C


@njit(cache=True, parallel=True)
def _shifted_products(L, R, d, out):
    """``out[y, x, j] = L[y, x] R[y, x - d - j]`` for the four disparities ``d + j`` (0 where the
    right pixel lies beyond the image)."""
    H, W = L.shape
    for y in prange(H):
        for x in range(W):
            for j in range(4):
                xr = x - d - j
                out[y, x, j] = L[y, x] * R[y, xr] if xr >= 0 and xr < W else np.float32(0.0)


@njit(cache=True, parallel=True)
def _zncc_costs(cross, mL, sL, mR, sR, d0, j0, C):
    """``C[y, x, j0 + j] = 1 - zncc`` from the window means of the four products in ``cross``,
    written only where the right pixel lies in the image (1 elsewhere); float32 throughout, as
    the array expressions it replaces."""
    H, W = mL.shape
    n = C.shape[2]
    one, lim = np.float32(1.0), np.float32(1e-3)
    for y in prange(H):
        for x in range(W):
            for j in range(min(4, n - j0)):
                xr = x - (d0 + j0 + j)
                if xr < 0 or xr >= W:
                    continue
                den = sL[y, x] * sR[y, xr]
                z = np.float32(0.0)
                if den > lim:
                    z = (cross[y, x, j] - mL[y, x] * mR[y, xr]) / den
                C[y, x, j0 + j] = one - min(max(z, -one), one)


# -- semi-global aggregation (numba) ---------------------------------------------------------
@njit(cache=True, fastmath=True, inline="always")
def _path_step(c, prev, cur, P1, P2):
    """One SGM path step: ``cur = c + min(prev, prev[k +- 1] + P1, min(prev) + P2) - min(prev)``."""
    D = c.shape[0]
    m = prev[0]
    for k in range(1, D):
        if prev[k] < m:
            m = prev[k]
    for k in range(D):
        v = prev[k]
        if k > 0 and prev[k - 1] + P1 < v:
            v = prev[k - 1] + P1
        if k < D - 1 and prev[k + 1] + P1 < v:
            v = prev[k + 1] + P1
        if m + P2 < v:
            v = m + P2
        cur[k] = c[k] + v - m


@njit(cache=True, parallel=True, fastmath=True)
def _sgm_rows(C, P1, P2, S):
    """Add the two horizontal SGM path costs of C [H, W, D] to S."""
    H, W, D = C.shape
    for y in prange(H):
        prev = np.empty(D, np.float32)
        cur = np.empty(D, np.float32)
        for direction in range(2):
            for i in range(W):
                x = i if direction == 0 else W - 1 - i
                if i == 0:
                    prev[:] = C[y, x]
                else:
                    _path_step(C[y, x], prev, cur, P1, P2)
                    prev, cur = cur, prev
                for k in range(D):
                    S[y, x, k] += prev[k]


@njit(cache=True, parallel=True, fastmath=True)
def _sgm_cols(C, P1, P2, S):
    """Add the two vertical SGM path costs of C [H, W, D] to S."""
    H, W, D = C.shape
    for x in prange(W):
        prev = np.empty(D, np.float32)
        cur = np.empty(D, np.float32)
        for direction in range(2):
            for i in range(H):
                y = i if direction == 0 else H - 1 - i
                if i == 0:
                    prev[:] = C[y, x]
                else:
                    _path_step(C[y, x], prev, cur, P1, P2)
                    prev, cur = cur, prev
                for k in range(D):
                    S[y, x, k] += prev[k]


def sgm_aggregate(cost, *, p1: float = 0.1, p2: float = 0.6):
    """Semi-global aggregation of a cost volume along four scan-line paths.

    Parameters
    ----------
    cost : float32 [H, W, D]
    p1, p2 : float, keyword-only
        Penalties for a one-step and a larger disparity change between
        neighbouring pixels (in cost units, ``1 - zncc``).

    Returns
    -------
    float32 [H, W, D]
        Sum of the four path costs (Hirschmüller 2008, eq. 13).
    """
    C = np.ascontiguousarray(cost, np.float32)
    S = np.zeros_like(C)
    _sgm_rows(C, np.float32(p1), np.float32(p2), S)
    _sgm_cols(C, np.float32(p1), np.float32(p2), S)
    return S


@njit(cache=True, parallel=True)
def _right_wta(S, d0):
    """Right-view winner-takes-all on a left-referenced volume S[y, x, k] of disparities d0 + k.

    Each left pixel's costs are read in order (the right pixel of cost k is ``x - d0 - k``):
    a right pixel's candidates then arrive in increasing k, so the strict ``<`` keeps the first
    of equal costs, as a scan over k for each right pixel would."""
    H, W, D = S.shape
    out = np.full((H, W), -1, np.int32)
    for y in prange(H):
        best = np.full(W, np.inf, np.float32)
        for x in range(W):
            for k in range(D):
                xr = x - d0 - k
                if xr < 0:
                    break
                if xr < W and S[y, x, k] < best[xr]:
                    best[xr] = S[y, x, k]
                    out[y, xr] = k
    return out


def _coarse_sgm(L, R, d0, n, *, radius, p1, p2, min_zncc):
    h, w = L.shape
    with step("cost"):
        C = zncc_cost_volume(L, R, min_disparity=d0, num_disparities=n, radius=radius)
    with step("aggregation"):
        S = sgm_aggregate(C, p1=p1, p2=p2)
        k = np.argmin(S, axis=2).astype(np.int32)
    yy, xx = np.mgrid[0:h, 0:w]
    km, kp = np.clip(k - 1, 0, n - 1), np.clip(k + 1, 0, n - 1)
    off = parabola_offset(S[yy, xx, km], S[yy, xx, k], S[yy, xx, kp])
    off[(k == 0) | (k == n - 1)] = 0
    disp = (d0 + k + off).astype(np.float32)
    # Left-right check: the right-view winner, with x_left = x_right + d0 + k.
    with step("aggregation"):
        kr = _right_wta(S, int(d0))
    xr = np.clip(xx - (d0 + k), 0, w - 1)
    lr_bad = np.abs(kr[yy, xr] - k) > 1
    weak = (1.0 - C[yy, xx, k]) < min_zncc
    disp[lr_bad | weak | (xx - (d0 + k) < 0)] = np.nan
    return disp


@njit(cache=True, parallel=True)
def _fill_rows_background(d, max_gap, smooth_slope=1.0):
    """Fill NaN runs bounded on both sides: linearly where the two ends lie on
    one smooth surface (slope below ``smooth_slope`` px/px), else with the
    farther (smaller) disparity, the occlusion case."""
    H, W = d.shape
    out = d.copy()
    for y in prange(H):
        last = -1
        for x in range(W):
            if not np.isnan(d[y, x]):
                gap = x - last
                if last >= 0 and 1 < gap <= max_gap:
                    a = d[y, last]
                    b = d[y, x]
                    if abs(b - a) <= smooth_slope * gap:
                        for j in range(last + 1, x):
                            out[y, j] = a + (b - a) * (j - last) / gap
                    else:
                        v = min(a, b)
                        for j in range(last + 1, x):
                            out[y, j] = v
                last = x
    return out


# -- finer levels ------------------------------------------------------------------------------
def _upsample_disparity(d, shape):
    """x2 upsampling of a disparity map with pyrDown alignment (fine 2i = coarse i)."""
    import cv2

    h, w = shape
    mx = (np.arange(w, dtype=np.float32) / 2)[None, :].repeat(h, 0)
    my = (np.arange(h, dtype=np.float32) / 2)[:, None].repeat(w, 1)
    src = np.ascontiguousarray(d, np.float32)
    lin = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    near = cv2.remap(src, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
    out = np.where(np.isfinite(lin), lin, near)
    return (2.0 * out).astype(np.float32)


@njit(cache=True, parallel=True)
def _band_products(L, R, P, k, out):
    """The right image at each pixel's candidate ``x - P - k`` (0 beyond the image), its product with
    the left image and its square, as the three channels of ``out`` [H, W, 3]: one box filter of
    them gives the candidate's window sums (a three-channel ``cv2.boxFilter`` costs about a
    third of three one-channel ones)."""
    H, W = L.shape
    for y in prange(H):
        for x in range(W):
            xr = x - P[y, x] - k
            r = R[y, xr] if xr >= 0 and xr < W else np.float32(0.0)
            out[y, x, 0] = L[y, x] * r
            out[y, x, 1] = r
            out[y, x, 2] = r * r


@njit(cache=True, parallel=True, fastmath=True)
def _band_step(S, mL, sL, P, k, i, prev, best, zb, zm, zp):
    """Window ZNCC of candidate ``i`` (disparity ``P + k``; ``S``: its window sums of
    :func:`_band_products`) and the running winner (with its two neighbours' scores)."""
    H, W = mL.shape
    for y in prange(H):
        for x in range(W):
            m = S[y, x, 1]
            sr = S[y, x, 2] - m * m
            den = sL[y, x] * np.sqrt(sr if sr > 0 else 0.0)
            z = -1.0
            xr = x - P[y, x] - k
            if den > 1e-3 and xr >= 0 and xr <= W - 1:
                z = (S[y, x, 0] - mL[y, x] * m) / den
            if i == 0 or z > zb[y, x]:
                zm[y, x] = prev[y, x] if i > 0 else z
                zb[y, x] = z
                best[y, x] = i
                zp[y, x] = z
            elif best[y, x] == i - 1:
                zp[y, x] = z
            prev[y, x] = z


@njit(cache=True, parallel=True)
def _band_result(P, best, zb, zm, zp, band, known, d, off):
    """The winner's disparity (NaN without a prior) and its parabola offset (0 at the band's
    edges), as :func:`capture.subpixel.parabola_offset` of the costs ``1 - zncc``, in float32."""
    H, W = P.shape
    one = np.float32(1.0)
    for y in prange(H):
        for x in range(W):
            b = best[y, x]
            d[y, x] = np.float32(P[y, x] + b - band) if known[y, x] else np.float32(np.nan)
            o = np.float32(0.0)
            if b != 0 and b != 2 * band:
                o = _parabola_vertex(one - zm[y, x], one - zb[y, x], one - zp[y, x])
            off[y, x] = o


def _band_match(L, R, prior, *, band, radius):
    """Best integer disparity within +-band of the rounded prior, by ZNCC.

    Returns (disparity float32 with NaN, zncc of the winner, parabola offset).
    """
    h, w = L.shape
    known = np.isfinite(prior)
    P = np.where(known, np.rint(prior), 0).astype(np.int64)
    import cv2

    Lc = np.ascontiguousarray(L, np.float32)
    Rc = np.ascontiguousarray(R, np.float32)
    mL = _box(Lc, radius)
    sL = np.sqrt(np.maximum(_box(Lc * Lc, radius) - mL * mL, 0))
    prev = np.empty((h, w), np.float32)
    zb = np.empty((h, w), np.float32)
    zm = np.empty((h, w), np.float32)
    zp = np.empty((h, w), np.float32)
    best = np.zeros((h, w), np.int64)
    S = np.empty((h, w, 3), np.float32)
    n = 2 * radius + 1
    for i, k in enumerate(range(-band, band + 1)):
        _band_products(Lc, Rc, P, k, S)
        sums = cv2.boxFilter(S, cv2.CV_32F, (n, n), normalize=True, borderType=cv2.BORDER_REFLECT)
        _band_step(sums, mL, sL, P, k, i, prev, best, zb, zm, zp)
    d = np.empty((h, w), np.float32)
    off = np.empty((h, w), np.float32)
    _band_result(P, best, zb, zm, zp, band, known, d, off)
    return d, zb, off


@njit(cache=True)
def _forward_warp(d):
    """Right-view disparity by forward-warping the left one (nearer wins)."""
    H, W = d.shape
    out = np.full((H, W), np.nan, np.float32)
    for y in range(H):
        for x in range(W):
            v = d[y, x]
            if np.isnan(v):
                continue
            xr = _ifloor(x - v + 0.5)
            if 0 <= xr < W and (np.isnan(out[y, xr]) or v > out[y, xr]):
                out[y, xr] = v
    return out


def _speckle_filter(d, max_size, max_diff):
    import cv2

    if max_size <= 0:
        return np.zeros(d.shape, bool)
    bad = -32768
    q = np.where(np.isfinite(d), np.rint(d * 16), bad)
    q = np.clip(q, -32767, 32767).astype(np.int16)
    q[~np.isfinite(d)] = bad
    before = q != bad
    cv2.filterSpeckles(q, bad, int(max_size), int(max_diff * 16))
    return before & (q == bad)


def choose_levels(width: int, num_disparities: int, *, max_coarse_disparities: int = 48, min_coarse_width: int = 96) -> int:
    """Pyramid levels so the coarse search spans at most ``max_coarse_disparities``."""
    levels = 0
    while num_disparities / 2**levels > max_coarse_disparities and width / 2 ** (levels + 1) >= min_coarse_width:
        levels += 1
    return levels


def match_stereo(left, right, *, min_disparity: int, num_disparities: int, mask=None,
                 options: MatchOptions | None = None, prior=None) -> StereoResult:
    """Dense disparity of a rectified pair (see the module notes for the method).

    Parameters
    ----------
    left, right : array [H, W] (or [H, W, 3], converted to grey)
        Rectified images; any numeric dtype (intensities are used as given,
        so ``options.min_texture`` is in those units).
    min_disparity, num_disparities : int, keyword-only
        The search range ``min_disparity ... min_disparity + num_disparities - 1``
        (from :func:`capture.rectify.disparity_range` for a calibrated rig).
    mask : bool array [H, W], optional
        Pixels of the left image to match (e.g. the rectification's valid
        region); others are NaN.
    options : capture.options.MatchOptions, optional
        Every setting of the matcher (default: those of ``lipcap reconstruct``).
    prior : float array [H, W], optional
        A disparity map of the same pair a moment before (the previous frame's
        result, NaN where none): with ``options.temporal_band`` each pixel
        searches only that band around it, and the tiles where the band fails
        are searched fully (:func:`_temporal_match`). None, or
        ``temporal_band`` None: the full search everywhere.

    Returns
    -------
    StereoResult
        ``temporal`` records whether a prior was used and how much was
        searched fully.

    Raises
    ------
    ValueError
        Images of different sizes, ``num_disparities`` below 1 or a ``prior``
        of another size.
    TypeError
        ``options`` is not a ``MatchOptions``.
    """
    o = MatchOptions() if options is None else options
    if not isinstance(o, MatchOptions):
        raise TypeError(f"options must be a capture.options.MatchOptions, got {type(o).__name__}")
    L, R = _grey(left), _grey(right)
    if L.shape != R.shape:
        raise ValueError(f"left and right images differ in size: {L.shape[::-1]} and {R.shape[::-1]}")
    if num_disparities < 1:
        raise ValueError("num_disparities must be at least 1")
    full_shape = L.shape
    if prior is not None:
        prior = np.asarray(prior, np.float32)
        if prior.shape != full_shape:
            raise ValueError(f"prior is {prior.shape[1]}x{prior.shape[0]} but the images are "
                             f"{full_shape[1]}x{full_shape[0]}")
    use_prior = prior is not None and o.temporal_band is not None and bool(np.isfinite(prior).any())
    levels = o.levels
    if levels is None:
        levels = choose_levels(full_shape[1], num_disparities, max_coarse_disparities=o.max_coarse_disparities)
    with step("pyramid"):
        pyr = _pyramid(L, R, levels)
    s = 2**levels
    if use_prior:
        disp = _prior_region(prior, s, o.temporal_margin)
    else:
        disp = _coarse_match(pyr[-1], min_disparity, num_disparities, s, o)
    crop = _crop_window(disp, s, full_shape, o.band) if o.crop_to_matches else None
    if crop is not None:
        pyr, disp, mask = _crop(pyr, disp, mask, crop, s)
        min_disparity = min_disparity - crop[1]
        if use_prior:
            (y0, y1, x0, _, cw), shift = crop
            prior = prior[y0:y1, x0:x0 + cw] - np.float32(shift)
    temporal = None
    if use_prior:
        disp, zb, off, temporal = _temporal_match(pyr, prior, min_disparity, num_disparities, s, o)
    else:
        with step("band"):
            disp, zb, off = _fine_match(pyr, disp, o)
    L, R = pyr[0]
    lo, hi = min_disparity - 0.5, min_disparity + num_disparities - 0.5
    with step("subpixel"):
        m = _subpixel(L, R, disp, zb, off, o)
    with step("filters"):
        if mask is not None:
            m.reject("outside_mask", ~np.asarray(mask, bool))
        m.reject("out_of_range", (m.d < lo) | (m.d > hi))
        sL = _check_texture(m, L, o)
        _check_zncc(m, o)
        if o.lr_check:
            _check_left_right(m, L, R, o)
        if o.median_tolerance is not None:
            _check_median(m, o)
        _check_speckle(m, full_shape, o)
    before_growth = m.keep.copy()  # growth only adds matches: what it added is m.keep & ~before_growth
    if o.grow:
        with step("growth"):
            maskc = np.ones(L.shape, bool) if mask is None else np.asarray(mask, bool)
            _grow_holes(m, L, R, maskc, sL, lo, hi, o)
    if o.row_zncc is not None:
        with step("filters"):
            _check_rows(m, L, R, o)
    if o.grow_support is not None and (o.grow or use_prior):
        suspect = m.keep & ~before_growth
        if use_prior:  # matched where the prior had none: extrapolated from a neighbour too
            suspect |= ~np.isfinite(prior)
        with step("filters"):
            _check_support(m, suspect, o)
    result = StereoResult(disparity=m.d, confidence=np.where(m.keep, np.clip(m.zncc, 0, 1), 0).astype(np.float32),
                          rejected=m.rejected, reason=m.reason, candidate=m.candidate,
                          temporal=temporal or {"prior": False})
    return _uncrop(result, crop, full_shape) if crop is not None else result


# -- the steps of match_stereo -------------------------------------------------------------------
def _pyramid(L, R, levels):
    """The pair at full resolution and ``levels`` times reduced (``cv2.pyrDown``), finest first."""
    import cv2

    pyr = [(L, R)]
    for _ in range(levels):
        a, b = pyr[-1]
        pyr.append((cv2.pyrDown(a), cv2.pyrDown(b)))
    return pyr


def _coarse_match(coarse_pair, min_disparity, num_disparities, s, o, max_gap=None):
    """Step 2: full-range SGM at the coarsest level (step ``s``), holes filled with the background
    (runs up to ``max_gap`` coarse pixels; default an eighth of the width)."""
    Lc, Rc = coarse_pair
    c0 = int(np.floor(min_disparity / s))
    c1 = int(np.ceil((min_disparity + num_disparities - 1) / s))
    disp = _coarse_sgm(Lc, Rc, c0, c1 - c0 + 1, radius=o.coarse_radius, p1=o.p1, p2=o.p2, min_zncc=0.2)
    return _fill_rows_background(disp, max(4, Lc.shape[1] // 8) if max_gap is None else max_gap)


def _prior_region(prior, s, margin):
    """A coarse-grid (step ``s``) map that is finite where the prior, dilated by ``margin`` px, is,
    spanning the prior's disparity range: what :func:`_crop_window` needs to crop around it."""
    import cv2

    known = np.isfinite(prior)
    k = 2 * margin + 1
    near = cv2.dilate(known.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    out = np.where(near, np.nanmin(prior), np.nan).astype(np.float32)
    out[known] = prior[known]
    return out[::s, ::s] / np.float32(s)


def _temporal_match(pyr, prior, min_disparity, num_disparities, s, o):
    """Steps 2-3 given a prior: the band around the prior, the full search where it fails.

    Each pixel searches ``+-temporal_band`` around the prior (its holes
    bridged along the rows as between pyramid levels) at full resolution;
    within ``temporal_margin`` px beyond the prior's matches, around the
    nearest surface's disparity. A pixel the prior cannot explain -- best
    ZNCC below ``temporal_min_zncc``, or the best at the band's edge --
    fails, and those beyond the outline face the same test, so that only
    what the band cannot explain there is searched; tiles with more than
    ``temporal_tile_fraction`` failed pixels get the full search of the
    coarse-to-fine path (:func:`_full_search_tiles`). Nothing is kept from
    the prior but where the band finds it again.

    Returns (integer disparity, its ZNCC, parabola offset, record for :attr:`StereoResult.temporal`).
    """
    import cv2

    L, R = pyr[0]
    h, w = L.shape
    known = np.isfinite(prior)
    with step("temporal_band"):
        filled = _fill_rows_background(np.ascontiguousarray(prior, np.float32), max(4, w // 8))
        k = 2 * o.temporal_margin + 1
        near = cv2.dilate(known.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
        # beyond the prior's outline (the face's silhouette, where a surface may have grown):
        # the band around the nearest surface's disparity there (the grey dilation: the nearer
        # surface), so that only the pixels it cannot explain fail, not the whole outline
        edge = near & ~np.isfinite(filled)
        if edge.any():
            ext = cv2.dilate(np.where(np.isfinite(filled), filled, np.float32(-1e9)), np.ones((k, k), np.uint8))
            filled = np.where(edge, ext, filled).astype(np.float32)
        d, zb, off = _band_match(L, R, filled, band=o.temporal_band, radius=o.band_radius)
        centre = np.rint(np.nan_to_num(filled))
        with np.errstate(invalid="ignore"):
            fail = np.isfinite(filled) & ((zb < o.temporal_min_zncc) | (np.abs(d - centre) >= o.temporal_band))
        mL = _box(L, o.band_radius)
        fail &= np.sqrt(np.maximum(_box(L * L, o.band_radius) - mL * mL, 0)) >= o.min_texture
        T = int(np.ceil(o.temporal_tile / s) * s)  # tiles on the coarse grid
        ny, nx = -(-h // T), -(-w // T)
        pad = np.zeros((ny * T, nx * T), np.float32)
        pad[:h, :w] = fail
        counts = pad.reshape(ny, T, nx, T).sum(axis=(1, 3))
        padn = np.zeros_like(pad)
        padn[:h, :w] = near
        live = padn.reshape(ny, T, nx, T).any(axis=(1, 3))
        bad = (counts > o.temporal_tile_fraction * T * T) & (counts > 0)
    with step("temporal_full_search"):
        _full_search_tiles(pyr, bad, T, min_disparity, num_disparities, s, o, d, zb, off)
    return d, zb, off, {"prior": True, "tiles": int(live.sum()), "tiles_searched_fully": int(bad.sum())}


def _full_search_tiles(pyr, bad, T, min_disparity, num_disparities, s, o, d, zb, off):
    """The coarse-to-fine search (:func:`_coarse_match`, :func:`_fine_match`) where tiles (side ``T``)
    are ``bad``, written into ``d``, ``zb``, ``off`` there.

    Consecutive tile rows with bad tiles form one block, searched over the
    columns of its bad tiles (one cost volume per block: per-run volumes
    would each pay the margins below again). Each block is matched with a
    margin for the SGM paths and the widest disparity on the side its
    matches lie, so that they fall inside the slice (left and right images
    are sliced alike: disparities keep their meaning).
    """
    L = pyr[0][0]
    h, w = L.shape
    hc, wc = pyr[-1][0].shape
    M = 8  # coarse pixels of context around a block
    cmax = int(np.ceil((min_disparity + num_disparities - 1) / s))
    cmin = int(np.floor(min_disparity / s))
    gap = max(4, wc // 8)
    rows = np.flatnonzero(bad.any(axis=1))
    if not len(rows):
        return
    starts = np.r_[0, np.flatnonzero(np.diff(rows) > 1) + 1]
    ends = np.r_[starts[1:], len(rows)]
    for a, b in zip(starts, ends):
        i0, i1 = rows[a], rows[b - 1] + 1
        cols = np.flatnonzero(bad[i0:i1].any(axis=0))
        ty0, ty1, tx0, tx1 = i0 * T, min(h, i1 * T), cols[0] * T, min(w, (cols[-1] + 1) * T)
        cy0, cy1 = max(0, ty0 // s - M), min(hc, -(-ty1 // s) + M)
        cx0 = max(0, tx0 // s - M - max(cmax, 0))
        cx1 = min(wc, -(-tx1 // s) + M + max(-cmin, 0))
        sub = [(p[cy0 * s >> k: cy1 * s >> k, cx0 * s >> k: cx1 * s >> k],
                q[cy0 * s >> k: cy1 * s >> k, cx0 * s >> k: cx1 * s >> k]) for k, (p, q) in enumerate(pyr)]
        dc = _coarse_match(sub[-1], min_disparity, num_disparities, s, o, max_gap=gap)
        dd, zz, oo = _fine_match(sub, dc, o)
        y0, x0 = cy0 * s, cx0 * s
        where = np.repeat(np.repeat(bad[i0:i1], T, 0), T, 1)[: ty1 - ty0, tx0:tx1]
        win = (slice(ty0, ty1), slice(tx0, tx1))
        loc = (slice(ty0 - y0, ty1 - y0), slice(tx0 - x0, tx1 - x0))
        d[win] = np.where(where, dd[loc], d[win])
        zb[win] = np.where(where, zz[loc], zb[win])
        off[win] = np.where(where, oo[loc], off[win])


def _crop(pyr, disp, mask, crop, s):
    """Work on from here only where the coarse level found the scene: a crop of the
    left image around the matched pixels and the same-sized crop of the right image
    shifted by the largest disparity there (:func:`_crop_window`)."""
    (y0, y1, x0, xr0, cw), shift = crop
    pyr = [(a[y0 // 2**k: y1 // 2**k, x0 // 2**k: (x0 + cw) // 2**k],
            b[y0 // 2**k: y1 // 2**k, xr0 // 2**k: (xr0 + cw) // 2**k]) for k, (a, b) in enumerate(pyr)]
    disp = disp[y0 // s: y1 // s, x0 // s: (x0 + cw) // s] - shift / s
    if mask is not None:
        mask = np.asarray(mask, bool)[y0:y1, x0:x0 + cw]
    return pyr, disp, mask


def _fine_match(pyr, disp, o):
    """Step 3: band search level by level up to full resolution; (integer disparity, its ZNCC, parabola offset)."""
    zb = off = None
    for lev in range(len(pyr) - 2, -1, -1):
        Ll, Rl = pyr[lev]
        prior = _upsample_disparity(disp, Ll.shape)
        disp, zb, off = _band_match(Ll, Rl, prior, band=o.band, radius=o.band_radius)
        if lev:
            disp = _fill_rows_background(disp + off, max(4, Ll.shape[1] // 8))
    if zb is None:  # no pyramid: the SGM result is the integer estimate
        L, R = pyr[0]
        disp, zb, off = _band_match(L, R, disp, band=1, radius=o.band_radius)
    return disp, zb, off


@dataclass
class _Match:
    """The full-resolution match while the checks run: each rejected pixel keeps the check's name."""

    d: np.ndarray
    zncc: np.ndarray
    keep: np.ndarray
    reason: np.ndarray
    candidate: np.ndarray
    rejected: dict

    def reject(self, name, bad):
        bad = bad & self.keep
        self.rejected[name] = int(bad.sum())
        self.reason[bad] = REASONS.index(name)
        self.keep &= ~bad


def _subpixel(L, R, disp, zb, off, o) -> _Match:
    """Step 4: sub-pixel disparity (Lucas-Kanade, or the parabola without ``refine``)."""
    if o.refine:
        # Lucas-Kanade needs a start that is smooth at the window scale: a
        # per-pixel mix of two integer disparities would never converge.
        init = _smooth_start(disp + off, o.refine_sigma)
        d, zncc = refine_disparity(L, R, init, sigma=o.refine_sigma, iterations=o.refine_iterations)
    else:
        d, zncc = disp + off, zb
    d = d.astype(np.float32)
    keep = np.isfinite(d)
    reason = np.where(np.isfinite(disp), REASONS.index("not_converged"), REASONS.index("no_prior")).astype(np.uint8)
    reason[keep] = 0
    candidate = np.where(keep, d, disp + off).astype(np.float32)
    return _Match(d=d, zncc=zncc, keep=keep, reason=reason, candidate=candidate,
                  rejected={"unmatched": int((~keep).sum())})


def _check_texture(m: _Match, L, o):
    """Too little texture in the left window; returns the window standard deviation (also used by growth)."""
    mL = _box(L, o.band_radius)
    sL = np.sqrt(np.maximum(_box(L * L, o.band_radius) - mL * mL, 0))
    m.reject("no_texture", sL < o.min_texture)
    return sL


def _check_zncc(m: _Match, o):
    """A window ZNCC below ``min_zncc``."""
    m.reject("low_zncc", m.zncc < o.min_zncc)
    m.d[~m.keep] = np.nan


def _check_left_right(m: _Match, L, R, o):
    """The right view's match disagrees by more than ``lr_tolerance``."""
    back = _lr_back(L, R, m.d, band=o.band if o.lr_band is None else o.lr_band, radius=o.band_radius)
    m.reject("left_right", ~(np.abs(back - m.d) <= o.lr_tolerance))
    m.d[~m.keep] = np.nan


def _check_median(m: _Match, o):
    """Further than ``median_tolerance`` from the 3x3 median of at least five matched neighbours."""
    import cv2

    med = cv2.medianBlur(np.where(m.keep, m.d, 0).astype(np.float32), 3)
    cnt = cv2.boxFilter(m.keep.astype(np.float32), -1, (3, 3), normalize=False)
    m.reject("median", (cnt >= 5) & (np.abs(m.d - med) > o.median_tolerance))
    m.d[~m.keep] = np.nan


def _check_speckle(m: _Match, full_shape, o):
    """Small isolated regions (``cv2.filterSpeckles``); the default size scales with the full image."""
    size = o.speckle_size
    if size is None:
        size = max(4, (full_shape[0] * full_shape[1]) // 2000)
    m.reject("speckle", _speckle_filter(m.d, size, 1.0))
    m.d[~m.keep] = np.nan


def _grow_holes(m: _Match, L, R, mask, sL, lo, hi, o):
    """Step 6: up to ``grow`` passes of slanted-window growth, each from the pixels the last one added."""
    from capture.subpixel import row_gradient

    L, R = np.ascontiguousarray(L), np.ascontiguousarray(R)
    Lm, Rm = np.ascontiguousarray(L[:, ::-1]), np.ascontiguousarray(R[:, ::-1])
    views = (row_gradient(R), Rm, Lm, row_gradient(Lm))  # the pair and its mirror, for _grow
    # the holes growth may fill: dropped by a check it can overrule, with texture; a grown pixel
    # leaves them (computed once: a pixel's reason changes only when it is grown)
    recoverable = np.isin(m.reason, [REASONS.index(r) for r in _GROWABLE])
    open_ = ~m.keep & np.asarray(mask, bool) & recoverable & (sL >= o.min_texture)
    fresh = np.nonzero(m.keep)
    tries = None if o.grow_tries is None else np.zeros(open_.shape, np.uint8)
    for _ in range(o.grow):
        fresh = _grow(L, R, m.d, m.zncc, m.keep, m.reason, open_, views, fresh, lo=lo, hi=hi, sigma=o.grow_sigma,
                      refine_sigma=o.refine_sigma, min_zncc=o.min_zncc,
                      lr_check=o.lr_check, lr_tolerance=o.lr_tolerance, tolerance=o.grow_tolerance,
                      max_residual=o.grow_max_residual, side_zncc=o.grow_side_zncc, tries=tries,
                      max_tries=o.grow_tries, iterations=o.grow_iterations, max_step=o.grow_max_step)
        m.rejected["grown"] = m.rejected.get("grown", 0) + len(fresh[0])
        if not len(fresh[0]):
            break


def _check_support(m: _Match, suspect, o):
    """Step 8: the matches in ``suspect`` with fewer than ``grow_support`` of the
    ``grow_support_window`` square around them matched (outside the image counts as unmatched).

    Growth extrapolates its neighbours' plane, and the prior's band beyond
    its outline the nearest surface's disparity: into a large hole (the band
    a nearer surface hides from the other camera, the face's outline) either
    carries the nearer surface past its edge, a few pixels that are each
    millimetres off in depth.
    """
    import cv2

    k = o.grow_support_window
    support = cv2.blur(m.keep.astype(np.float32), (k, k), borderType=cv2.BORDER_CONSTANT)
    m.reject("unsupported", suspect & (support < o.grow_support))
    m.d[~m.keep] = np.nan


def _check_rows(m: _Match, L, R, o):
    """Step 7: the row check (:func:`row_outliers`)."""
    m.reject("row", row_outliers(L, R, np.where(m.keep, m.d, np.nan), length=o.row_length, row_zncc=o.row_zncc,
                                 window_zncc=o.row_window_zncc))
    m.d[~m.keep] = np.nan


def _uncrop(res: StereoResult, crop, full_shape) -> StereoResult:
    """The cropped result placed back into the full image (``outside_crop`` around it)."""
    (y0, y1, x0, xr0, cw), shift = crop
    D = np.full(full_shape, np.nan, np.float32)
    Cf = np.zeros(full_shape, np.float32)
    Rs = np.full(full_shape, REASONS.index("outside_crop"), np.uint8)
    Cd = np.full(full_shape, np.nan, np.float32)
    D[y0:y1, x0:x0 + cw] = res.disparity + shift
    Cf[y0:y1, x0:x0 + cw] = res.confidence
    Rs[y0:y1, x0:x0 + cw] = res.reason
    Cd[y0:y1, x0:x0 + cw] = res.candidate + shift
    rejected = dict(res.rejected, outside_crop=int(full_shape[0] * full_shape[1] - res.disparity.size))
    return StereoResult(disparity=D, confidence=Cf, rejected=rejected, reason=Rs, candidate=Cd, temporal=res.temporal)


def _lr_back(L, R, d, *, band, radius):
    """The right view's disparity at each left pixel's match: the right view is matched
    in a band around the forward-warped left disparity (mirrored pair)."""
    w = d.shape[1]
    fw = _fill_rows_background(_forward_warp(d), 8)
    dr, _, offr = _band_match(R[:, ::-1].copy(), L[:, ::-1].copy(), fw[:, ::-1].copy(), band=band, radius=radius)
    dr = (dr + offr)[:, ::-1]
    xr = np.clip(np.rint(np.arange(w)[None, :] - np.nan_to_num(d)).astype(np.int64), 0, w - 1)
    return np.take_along_axis(dr, xr, axis=1)


@njit(cache=True, parallel=True)
def _plane_fit_at(d, valid, ys, xs, sigma, radius, min_weight, max_residual):
    """Weighted plane fits around chosen pixels (see :func:`plane_prior`)."""
    H, W = d.shape
    n = ys.shape[0]
    out = np.full((n, 5), np.nan, np.float32)
    g = np.empty(2 * radius + 1)
    for k in range(2 * radius + 1):
        g[k] = np.exp(-((k - radius) ** 2) / (2.0 * sigma * sigma))
    full = 0.0
    for k in range(2 * radius + 1):
        for j in range(2 * radius + 1):
            full += g[k] * g[j]
    for i in prange(n):
        y0, x0 = ys[i], xs[i]
        s1 = sx = sy = sxx = sxy = syy = sd = sxd = syd = sdd = 0.0
        for v in range(-radius, radius + 1):
            y = y0 + v
            if y < 0 or y >= H:
                continue
            for u in range(-radius, radius + 1):
                x = x0 + u
                if x < 0 or x >= W or not valid[y, x]:
                    continue
                wt = g[v + radius] * g[u + radius]
                dv = d[y, x]
                s1 += wt
                sx += wt * u
                sy += wt * v
                sxx += wt * u * u
                sxy += wt * u * v
                syy += wt * v * v
                sd += wt * dv
                sxd += wt * u * dv
                syd += wt * v * dv
                sdd += wt * dv * dv
        if s1 < min_weight * full:
            continue
        cx, cy = sx / s1, sy / s1
        vxx, vyy, vxy = sxx / s1 - cx * cx, syy / s1 - cy * cy, sxy / s1 - cx * cy
        det = vxx * vyy - vxy * vxy
        if det <= (0.25 * sigma * sigma) ** 2:
            continue
        # centred normal equations for the slopes, then the offset at the centroid
        md = sd / s1
        cxd, cyd = sxd / s1 - cx * md, syd / s1 - cy * md
        bx = (vyy * cxd - vxy * cyd) / det
        by = (vxx * cyd - vxy * cxd) / det
        a = md - bx * cx - by * cy  # value at (u, v) = (0, 0)
        # weighted mean squared residual
        vdd = sdd / s1 - md * md
        res = vdd - bx * cxd - by * cyd
        if res > max_residual * max_residual:
            continue
        out[i, 0] = a
        out[i, 1] = bx
        out[i, 2] = by
        out[i, 3] = cx
        out[i, 4] = cy
    return out


def plane_prior(d, valid, *, sigma: float, at=None, min_weight: float = 0.2, max_residual: float | None = None,
                slopes: bool = False):
    """Disparity predicted at pixels by a weighted plane fit to their valid neighbours.

    Parameters
    ----------
    d : float32 [H, W]
    valid : bool [H, W]
    sigma : float, keyword-only
        Gaussian window of the fit, px (truncated at ``2 sigma``).
    at : bool [H, W], optional
        Where the prediction is wanted (default: everywhere).
    min_weight : float, keyword-only
        Least Gaussian weight of valid neighbours (relative to a full window).
    max_residual : float, optional
        Largest weighted RMS distance (px) of the neighbours from their plane:
        no prediction across creases and depth steps.
    slopes : bool, keyword-only
        Also return the fitted slopes and the offset of the neighbours' centroid.

    Returns
    -------
    float32 [H, W]
        NaN where not wanted, too little support, neighbours on a line
        (ill-conditioned) or too far from a plane.
    slope_x, slope_y, centroid_x, centroid_y : float32 [H, W]
        With ``slopes``: the plane's px/px slopes and where (relative to the
        pixel, px) its support lies (NaN likewise).

    Notes
    -----
    First-order normalised convolution (Knutsson & Westin 1993), evaluated
    only at the wanted pixels (a numba loop over each window: the wanted
    pixels are a thin band along the holes, where whole-image filters would
    do most of their work for nothing).

    References
    ----------
    Knutsson, H., Westin, C.-F. (1993). Normalized and differential
    convolution. CVPR, 515-523.
    """
    h, w = d.shape
    out = np.full((h, w), np.nan, np.float32)
    gx, gy, cx, cy = out.copy(), out.copy(), out.copy(), out.copy()
    at = np.ones((h, w), bool) if at is None else at
    ys, xs = np.nonzero(at)
    if len(ys) and np.any(valid):
        fit = _plane_fit_at(np.ascontiguousarray(np.nan_to_num(d), np.float32), np.ascontiguousarray(valid, np.bool_),
                            ys.astype(np.int64), xs.astype(np.int64), float(sigma), int(np.ceil(2 * sigma)),
                            float(min_weight), float(np.inf if max_residual is None else max_residual))
        out[ys, xs], gx[ys, xs], gy[ys, xs], cx[ys, xs], cy[ys, xs] = fit.T
    return (out, gx, gy, cx, cy) if slopes else out


_FRONTIER = 2  # px: how far each pass of _grow reaches beyond the pixels the last pass added
#: The reasons of the pixels growth may fill (the checks it repeats on its own matches).
_GROWABLE = ("not_converged", "low_zncc", "left_right", "median", "speckle", "no_prior")


@njit(cache=True)
def _near(open_, ys, xs, r):
    """The pixels of ``open_`` within ``r`` px (Chebyshev) of any of the pixels ``(ys, xs)``, row-major.

    The frontier of a growth pass: a numba loop over the last pass's few
    pixels instead of a dilation of the whole image."""
    H, W = open_.shape
    seen = np.zeros((H, W), np.bool_)
    out = np.empty(min(H * W, len(ys) * (2 * r + 1) ** 2), np.int64)
    c = 0
    for i in range(len(ys)):
        for yy in range(max(ys[i] - r, 0), min(ys[i] + r + 1, H)):
            for xx in range(max(xs[i] - r, 0), min(xs[i] + r + 1, W)):
                if open_[yy, xx] and not seen[yy, xx]:
                    seen[yy, xx] = True
                    out[c] = yy * W + xx
                    c += 1
    return np.sort(out[:c])


def _grow(L, R, d, zncc, keep, reason, open_, views, fresh, *, lo, hi, sigma, refine_sigma, min_zncc,
          lr_check, lr_tolerance, tolerance, max_residual, side_zncc, iterations, max_step, tries=None,
          max_tries=None):
    """One pass of hole growth (step 6 of the module notes), updating ``d``, ``zncc``,
    ``keep``, ``reason`` and ``open_`` (the holes still to fill) in place.

    ``fresh`` are the (rows, columns) the last pass added (the matches before the
    first); only the holes next to them are tried, the others having been tried
    with the same fit. ``views`` holds the right image's row gradient and the
    mirrored pair with its gradient (computed once for all passes). Returns the
    (rows, columns) this pass added. With ``tries`` (uint8 [H, W], updated), a hole
    pixel whose window failed ``max_tries`` times leaves ``open_``. ``iterations`` and
    ``max_step`` are :func:`capture.subpixel.refine_slanted`'s ``iterations`` and
    ``max_last_step``, for both views."""
    from capture.subpixel import refine_slanted

    w = L.shape[1]
    at = _near(open_, np.asarray(fresh[0], np.int64), np.asarray(fresh[1], np.int64), _FRONTIER)
    none = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    if not len(at):
        return none
    ys, xs = at // w, at % w
    # the neighbours' plane at each hole pixel (plane_prior, at these pixels only; d is finite where keep)
    most = float(np.inf if max_residual is None else max_residual)
    fit = _plane_fit_at(np.ascontiguousarray(d, np.float32), np.ascontiguousarray(keep, np.bool_), ys, xs,
                        float(sigma), int(np.ceil(2 * sigma)), 0.2, most)
    has = np.isfinite(fit[:, 0])
    if not has.any():
        return none
    ys, xs, fit = ys[has], xs[has], fit[has]
    p, bx, by = fit[:, 0], fit[:, 1], fit[:, 2]
    # the half window away from the matched neighbours must match too: a window
    # straddling a depth step matches the nearer surface beyond its edge otherwise
    side = (-fit[:, 3], -fit[:, 4])
    G, Rm, Lm, Gm = views
    d2, z2, bx2, zf = refine_slanted(L, R, ys, xs, p, bx, by, sigma=refine_sigma, iterations=iterations,
                                     side=side, gradient=G, max_last_step=max_step)
    with np.errstate(invalid="ignore"):
        ok = (np.isfinite(d2) & (np.abs(d2 - p) <= tolerance) & (z2 >= min_zncc) & (zf >= side_zncc)
              & (d2 >= lo) & (d2 <= hi) & (bx2 < 0.9))
    if lr_check and ok.any():
        # the same window solved from the right view (mirrored pair), centred on the
        # right pixel nearest to the match: its slope is b / (1 - b) there
        i = np.flatnonzero(ok)
        xr = xs[i] - d2[i]
        xri = np.rint(xr).astype(np.int64)
        br = bx2[i] / (1.0 - bx2[i])
        cr = by[i] / (1.0 - bx2[i])
        start = d2[i] + br * (xri - xr)
        # mirrored: column w-1-x; disparity stays x_left - x_right, slopes change sign in x
        dr, zr, _, _ = refine_slanted(Rm, Lm, ys[i], w - 1 - xri, start, -br, cr, sigma=refine_sigma,
                                      iterations=iterations, gradient=Gm, max_last_step=max_step)
        with np.errstate(invalid="ignore"):
            good = np.isfinite(dr) & (np.abs(dr - start) <= lr_tolerance) & (zr >= min_zncc)
        ok[i[~good]] = False
    if tries is not None:
        fy, fx = ys[~ok], xs[~ok]
        tries[fy, fx] += 1
        spent = tries[fy, fx] >= max_tries
        open_[fy[spent], fx[spent]] = False
    ys, xs = ys[ok], xs[ok]
    d[ys, xs] = d2[ok]
    zncc[ys, xs] = z2[ok]
    keep[ys, xs] = True
    reason[ys, xs] = 0
    open_[ys, xs] = False
    return ys, xs


def row_outliers(left, right, disparity, *, length: int = 9, row_zncc: float | None = 0.0,
                 window_zncc: float = 0.6, half_zncc: float | None = None):
    """Matches whose own row, or the upper or lower half of their window, disagrees with the window.

    Parameters
    ----------
    left, right : float32 [H, W]
        The rectified pair.
    disparity : float32 [H, W]
        Left-referenced disparity, NaN where none.
    length : int, keyword-only
        Window width (and height), px.
    row_zncc : float, optional
        A pixel is an outlier where the ZNCC over its own row (``length`` x 1)
        is below this while the square window (``length`` x ``length``)
        reaches ``window_zncc``; None: no row test.
    window_zncc : float, keyword-only
    half_zncc : float, optional
        Also an outlier where the window's upper or lower half (the pixel's
        row and the ``length // 2`` rows above, or below) correlates below
        this; None: no half-window test.

    Returns
    -------
    bool [H, W]
        The outliers (only among pixels with a disparity).

    Notes
    -----
    The right image is warped along its rows by the disparity map, so that a
    slanted surface is compared point to point, and correlated with the left
    image by box sums (``cv2.boxFilter``). A thin structure that runs along the
    rows, such as the lips' opening with the mouth's inside 10-40 mm behind,
    is matched at the depth of its two sides by square windows (their other
    rows dominate, and along the rows the match is ambiguous): its own rows,
    or the half of the window that lies in it, then correlate poorly while
    the window as a whole does well. Pixels without a disparity are compared
    at disparity 0, that is with unrelated texture: a window reaching into a
    hole has less support and is judged more strictly (such pixels border
    the unmatched inside of the opening). A hand-written test: no library
    checks a disparity map this way.
    """
    import cv2

    d = np.asarray(disparity, np.float32)
    keep = np.isfinite(d)
    bad = np.zeros(d.shape, bool)
    if not keep.any() or (row_zncc is None and half_zncc is None):
        return bad
    y0, y1, x0, x1 = box_around(keep, length)
    dc, kc = d[y0:y1, x0:x1], keep[y0:y1, x0:x1]
    h, w = dc.shape
    xs = (np.arange(x0, x0 + w, dtype=np.float32)[None, :] - np.where(kc, dc, 0)).astype(np.float32)
    ys = np.ascontiguousarray(np.broadcast_to(np.arange(y0, y0 + h, dtype=np.float32)[:, None], (h, w)))
    Rw = cv2.remap(np.ascontiguousarray(right, np.float32), np.ascontiguousarray(xs), ys, cv2.INTER_CUBIC,
                   borderMode=cv2.BORDER_REPLICATE)
    Lf = np.ascontiguousarray(np.asarray(left, np.float32)[y0:y1, x0:x1])

    # the four images whose window means each test needs as one four-channel image, and their
    # product: a four-channel box filter costs a fraction of four one-channel ones
    four = np.ascontiguousarray(np.stack([Lf, Rw, Lf * Lf, Rw * Rw], -1))
    cross = Lf * Rw

    def zncc(k, anchor=(-1, -1)):
        box = lambda a: cv2.boxFilter(a, cv2.CV_32F, k, anchor=anchor, normalize=True, borderType=cv2.BORDER_REFLECT)
        m = box(four)
        mL, mR = m[..., 0], m[..., 1]
        vL, vR = m[..., 2] - mL * mL, m[..., 3] - mR * mR
        den = np.sqrt(np.maximum(vL, 0) * np.maximum(vR, 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(den > 1e-3, (box(cross) - mL * mR) / den, 1.0)

    out = np.zeros((h, w), bool)
    if row_zncc is not None:
        out |= (zncc((length, 1)) < row_zncc) & (zncc((length, length)) >= window_zncc)
    if half_zncc is not None:
        r = length // 2
        up = zncc((length, r + 1), anchor=(r, r))
        down = zncc((length, r + 1), anchor=(r, 0))
        out |= np.minimum(up, down) < half_zncc
    bad[y0:y1, x0:x1] = out & kc
    return bad


def _crop_window(coarse, s, shape, band):
    """Crop (rows y0:y1, left cols x0:x0+cw, right cols xr0:xr0+cw) and disparity shift.

    All in full-resolution pixels and multiples of the coarse step ``s`` so
    every pyramid level crops exactly; None when nothing was matched or the
    crop would not save work.
    """
    h, w = shape
    ok = np.isfinite(coarse)
    if not ok.any():
        return None
    ys, xs = np.nonzero(ok)
    m = 3  # coarse pixels of margin
    y0 = max(0, (ys.min() - m) * s)
    y1 = min((h // s) * s, (ys.max() + 1 + m) * s)
    x0 = max(0, (xs.min() - m) * s)
    x1 = min((w // s) * s, (xs.max() + 1 + m) * s)
    dv = coarse[ok]
    dmin = (np.floor(dv.min()) - 2) * s - 2 * band
    dmax = (np.ceil(dv.max()) + 2) * s + 2 * band
    shift = int(np.floor(dmax / s) * s)
    xr0 = x0 - shift
    if xr0 < 0:
        shift += xr0
        xr0 = 0
    cw = int(min(x1 - x0 + (dmax - dmin), w - x0, w - xr0))
    cw = (cw // s) * s
    if y1 - y0 < 4 * s or cw < 4 * s:
        return None
    if (y1 - y0) * cw > 0.9 * h * w:
        return None
    return (int(y0), int(y1), int(x0), int(xr0), int(cw)), int(shift)


def _nan_median5(d):
    """5x5 median of a disparity map, NaN kept where the centre is NaN."""
    import cv2

    finite = np.isfinite(d)
    if not finite.any():
        return d
    fill = _fill_rows_background(d, d.shape[1])
    fill = np.where(np.isfinite(fill), fill, np.nanmin(d)).astype(np.float32)
    med = cv2.medianBlur(fill, 5)
    return np.where(finite, med, np.nan).astype(np.float32)


def _smooth_start(d, sigma):
    """Median then NaN-aware Gaussian smoothing of a start disparity,
    not applied where it would move a pixel by a pixel or more (edges)."""
    import cv2

    m = _nan_median5(d)
    finite = np.isfinite(m)
    w = finite.astype(np.float32)
    num = cv2.GaussianBlur(np.where(finite, m, 0).astype(np.float32), (0, 0), sigma)
    den = cv2.GaussianBlur(w, (0, 0), sigma)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = num / den
    return np.where(finite & (np.abs(s - m) < 1.0), s, m).astype(np.float32)


def _grey(img):
    import cv2

    a = np.asarray(img)
    if a.ndim == 3:
        a = cv2.cvtColor(a.astype(np.float32), cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    return np.ascontiguousarray(a, np.float32)
