"""The band search (``capture.match._band_match``) against a brute-force ZNCC over every window."""

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view

from capture.match import _band_match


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
    # the vertex of the parabola through the costs 1 - zncc at the winner and its two neighbours
    cm, c0, cp = 1 - zm, 1 - zb, 1 - zp
    den = cm - 2 * c0 + cp
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = np.clip(np.where(den > 1e-12, 0.5 * (cm - cp) / den, 0.0), -0.5, 0.5)
    off = np.where((best == 0) | (best == 2 * band), 0.0, vertex)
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
    # candidates on the right image's last columns and beyond them (disparity about 0)
    near_zero = np.where(known, rng.normal(0, 1.2, (h, w)), np.nan).astype(np.float32)
    d, zb, off = _band_match(L, R, near_zero, band=band, radius=radius)
    d_ref, zb_ref, _ = _brute_band(L, R, near_zero, band, radius)
    assert (d[known] == d_ref[known]).mean() > 0.995
    assert np.abs(zb[known] - zb_ref[known]).max() < 1e-4
    last = known[:, -2:]
    assert np.array_equal(d[:, -2:][last], d_ref[:, -2:][last])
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


def test_cost_volume_is_the_window_zncc_at_every_pixel_and_disparity():
    """``capture.match.zncc_cost_volume`` against its definition computed window by window in
    float64: the left window against the right image shifted by the disparity (0 beyond it), with
    the right window's own mean and spread; 1 where the right pixel lies beyond the image or the
    windows' spreads multiply to at most 1e-3 (here a strip of faint texture)."""
    from capture.match import zncc_cost_volume

    rng = np.random.default_rng(7)
    h, w, r = 15, 33, 2
    L = rng.uniform(0, 100, (h, w))
    R = np.roll(L, -4, axis=1) + rng.normal(0, 5, (h, w))
    L[:, :7] = rng.normal(0, 1e-5, (h, 7))  # faint texture: sL * sR below 1e-3, though not 0
    L, R = L.astype(np.float32), R.astype(np.float32)
    mean = lambda a: sliding_window_view(np.pad(a.astype(np.float64), r, mode="symmetric"),
                                         (2 * r + 1, 2 * r + 1)).mean((-1, -2))
    mL, mR = mean(L), mean(R)
    sL = np.sqrt(np.maximum(mean(L.astype(np.float64) ** 2) - mL**2, 0))
    sR = np.sqrt(np.maximum(mean(R.astype(np.float64) ** 2) - mR**2, 0))
    for d0, n in [(-6, 13), (2, 3), (30, 6)]:
        C = zncc_cost_volume(L, R, min_disparity=d0, num_disparities=n, radius=r)
        assert C.shape == (h, w, n)
        ref = np.ones((h, w, n))
        for k in range(n):
            d = d0 + k
            x = np.arange(w)
            xr = x - d
            inside = (xr >= 0) & (xr < w)
            Rs = np.where(inside[None, :], R[:, np.clip(xr, 0, w - 1)], 0.0)
            cross = mean(L.astype(np.float64) * Rs)
            mRs = np.where(inside[None, :], mR[:, np.clip(xr, 0, w - 1)], 0.0)
            den = sL * np.where(inside[None, :], sR[:, np.clip(xr, 0, w - 1)], 0.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.where(den > 1e-3, (cross - mL * mRs) / den, 0.0)
            ref[:, inside, k] = 1 - np.clip(z, -1, 1)[:, inside]
        assert np.abs(C - ref).max() < 2e-4
        assert (C[:, :5] == 1).all()  # the faint strip (its windows reach column 6 at most)
