"""The band search (``capture.match._band_match``) against a brute-force ZNCC over every window."""

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view

from capture.match import _band_match
from capture.subpixel import parabola_offset


def _brute_band(L, R, prior, band, radius):
    """Each pixel's best candidate ``rint(prior) + k``, ``|k| <= band``, by the ZNCC of the
    (2 radius + 1)^2 box windows of the left image and of the right image gathered at the candidate
    (0 beyond the image; windows mirrored at the image's edges, as OpenCV's BORDER_REFLECT)."""
    h, w = L.shape
    P = np.where(np.isfinite(prior), np.rint(prior), 0).astype(np.int64)
    win = lambda a: sliding_window_view(np.pad(a.astype(np.float64), radius, mode="symmetric"),
                                        (2 * radius + 1, 2 * radius + 1)).reshape(h, w, -1)
    WL = win(L)
    x = np.arange(w)[None, :]
    scores = []
    for k in range(-band, band + 1):
        xr = x - P - k
        inside = (xr >= 0) & (xr < w)
        Rk = np.where(inside, R[np.arange(h)[:, None], np.clip(xr, 0, w - 1)], 0.0)
        WR = win(Rk)
        cov = (WL * WR).mean(-1) - WL.mean(-1) * WR.mean(-1)
        den = np.sqrt(np.maximum(WL.var(-1), 0)) * np.sqrt(np.maximum(WR.var(-1), 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            scores.append(np.where((den > 1e-3) & inside, cov / den, -1.0))
    Z = np.stack(scores, -1)
    best = np.argmax(Z, -1)  # the first of equal scores, as the running winner keeps it
    zb = np.take_along_axis(Z, best[..., None], -1)[..., 0]
    zm = np.take_along_axis(Z, np.maximum(best - 1, 0)[..., None], -1)[..., 0]
    zp = np.take_along_axis(Z, np.minimum(best + 1, 2 * band)[..., None], -1)[..., 0]
    off = np.where((best == 0) | (best == 2 * band), 0.0, parabola_offset(1 - zm, 1 - zb, 1 - zp))
    d = np.where(np.isfinite(prior), P + best - band, np.nan)
    return d, zb, off


@pytest.mark.parametrize("band,radius", [(1, 1), (3, 3), (2, 4)])
def test_band_match_is_the_best_window_zncc(band, radius):
    rng = np.random.default_rng(band * 10 + radius)
    h, w = 23, 41
    R = rng.uniform(0, 255, (h, w)).astype(np.float32)
    true = 6
    L = np.zeros((h, w), np.float32)
    L[:, true:] = R[:, : w - true]  # left pixel x sees right pixel x - 6
    L += rng.normal(0, 8, (h, w)).astype(np.float32)
    L[:, :3] = 0  # no texture: the windows there have too little spread
    prior = (true + rng.normal(0, 1.2, (h, w))).astype(np.float32)
    prior[rng.random((h, w)) < 0.1] = np.nan
    prior[:, -4:] = 40  # candidates beyond the image's left edge
    # a non-contiguous view, as the matcher passes its crops
    big_L = np.zeros((h + 5, w + 7), np.float32)
    big_L[5:, 7:] = L
    d, zb, off = _band_match(big_L[5:, 7:], R, prior, band=band, radius=radius)
    d_ref, zb_ref, off_ref = _brute_band(L, R, prior, band, radius)
    known = np.isfinite(prior)
    assert np.array_equal(np.isfinite(d), known)
    # ties between candidates are rare in noise; where the scores differ by float rounding only,
    # either winner is right
    agree = d[known] == d_ref[known]
    assert agree.mean() > 0.995
    assert np.abs(zb[known] - zb_ref[known]).max() < 1e-4
    assert np.abs(off[known][agree] - off_ref[known][agree]).max() < 1e-3
    # with a smooth prior (each pixel's window is gathered at its neighbours' candidates too), the
    # planted disparity is found where the window has texture and lies inside both images
    flat = np.where(known, true + 0.6, np.nan).astype(np.float32)  # rounds to 7: the band must reach 6
    d, _, _ = _band_match(L, R, flat, band=band, radius=radius)
    cols = np.arange(w)[None, :]
    inner = known & (cols >= 3 + radius + true + band + 1) & (cols < w - radius)
    assert (d[inner] == true).mean() > 0.95


@pytest.mark.parametrize("d0", [-70, -3, 0, 5, 40])
def test_right_view_winner_is_the_first_least_cost_along_each_right_pixels_candidates(d0):
    """``capture.match._right_wta`` against a direct scan: for right pixel ``xr`` the left pixels
    ``xr + d0 + k`` that lie in the image, the first k of least cost (costs with many ties)."""
    from capture.match import _right_wta

    rng = np.random.default_rng(d0 + 100)
    H, W, D = 7, 45, 30
    S = rng.integers(0, 5, (H, W, D)).astype(np.float32)
    ref = np.full((H, W), -1, np.int32)
    for y in range(H):
        for xr in range(W):
            ks = [k for k in range(D) if 0 <= xr + d0 + k < W]
            if ks:
                costs = [S[y, xr + d0 + k, k] for k in ks]
                ref[y, xr] = ks[int(np.argmin(costs))]
    assert np.array_equal(_right_wta(S, d0), ref)
