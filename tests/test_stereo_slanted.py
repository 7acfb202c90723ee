"""Slanted windows and hole growth, against exact synthetic truth and independent least squares."""

from __future__ import annotations

import numpy as np

from capture.match import REASONS, match_stereo, plane_prior
from capture.subpixel import _SETTLED_PX, refine_slanted
from scenes import PLAIN, slit_pair, synthetic_pair


def _hinge(h, w, *, slope, x0=110, bend=40):
    """Flat, then bending smoothly into a surface whose disparity grows ``slope`` px per px
    (seen obliquely by the right camera: its image of the surface is compressed 1 / (1 - slope) times)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    u = xx - x0
    ramp = np.where(u < bend, slope * u**2 / (2 * bend), slope * bend / 2 + slope * (u - bend))
    return 40.0 + np.where(u < 0, 0.0, ramp), xx


def test_plane_prior_equals_weighted_least_squares_fit():
    rng = np.random.default_rng(0)
    h, w = 40, 50
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    d = (12.0 + 0.3 * xx - 0.2 * yy + 0.05 * rng.standard_normal((h, w))).astype(np.float32)
    valid = rng.random((h, w)) < 0.6
    sigma = 3.0
    pred, sx, sy, _, _ = plane_prior(d, valid, sigma=sigma, slopes=True)
    r = int(np.ceil(2 * sigma))
    for y, x in [(20, 25), (10, 12), (30, 40)]:
        ys, xs = np.mgrid[y - r: y + r + 1, x - r: x + r + 1]
        m = valid[ys, xs]
        u, v = (xs - x)[m], (ys - y)[m]
        wgt = np.sqrt(np.exp(-(u**2 + v**2) / (2 * sigma**2)))
        A = np.stack([np.ones_like(u), u, v], -1) * wgt[:, None]
        coef = np.linalg.lstsq(A, d[ys, xs][m] * wgt, rcond=None)[0]
        assert abs(pred[y, x] - coef[0]) < 1e-3
        assert abs(sx[y, x] - coef[1]) < 1e-4 and abs(sy[y, x] - coef[2]) < 1e-4


def test_plane_prior_does_not_extrapolate_across_a_depth_step():
    h, w = 40, 60
    d = np.where(np.arange(w)[None, :] < 30, 10.0, 25.0).repeat(h, 0).astype(np.float32)
    valid = np.ones((h, w), bool)
    valid[:, 28:33] = False  # a gap on the step
    pred = plane_prior(d, valid, sigma=3.0, max_residual=0.5)
    assert np.isnan(pred[:, 29:32]).all()
    assert np.isfinite(pred[:, 10:20]).all()  # flat neighbourhoods still fit


def test_slanted_window_recovers_a_steep_surface_and_its_slope():
    """Slope 0.5 px/px: the right image of the surface is compressed twofold."""
    h, w = 80, 240
    truth, xx = _hinge(h, w, slope=0.5, x0=20, bend=10)
    L, R = synthetic_pair(truth, seed=2, noise=1.5)
    ys, xs = np.mgrid[20:60:3, 80:220:3]
    ys, xs = ys.ravel(), xs.ravel()
    start = truth[ys, xs] + 0.6  # 0.6 px off, slope underestimated
    d, z, sx, _ = refine_slanted(L, R, ys, xs, start, np.full(len(ys), 0.35), np.zeros(len(ys)))
    ok = np.isfinite(d) & (z >= 0.6)
    assert ok.mean() >= 0.9
    e = d[ok] - truth[ys, xs][ok]
    assert np.median(np.abs(e)) <= 0.12  # the right view holds half the texture samples per window
    assert np.abs(np.median(sx[ok]) - 0.5) <= 0.05


def _steep_starts(slope, seed):
    """A pair of a surface rising ``slope`` px per px and starts up to 0.8 px and 0.25 px/px off, on a grid."""
    h, w = 80, 240
    truth, _ = _hinge(h, w, slope=slope, x0=20, bend=10)
    L, R = synthetic_pair(truth, seed=seed, noise=1.5)
    ys, xs = np.mgrid[20:60:2, 80:220:2]
    ys, xs = ys.ravel(), xs.ravel()
    rng = np.random.default_rng(seed)
    start = truth[ys, xs] + rng.uniform(-0.8, 0.8, len(ys))
    bx = slope + rng.uniform(-0.25, 0.25, len(ys))
    return L, R, ys, xs, start, bx, truth[ys, xs]


def test_slanted_window_converges_towards_truth_as_iterations_grow():
    """An undamped Gauss-Newton step overshoots on a steep surface and cycles between two
    windows (its error grows with more iterations: median 0.105 px at 4, 0.112 at 10); each
    step is halved instead while it lowers the window's ZNCC."""
    L, R, ys, xs, start, bx, truth = _steep_starts(0.5, 2)
    medians = []
    for it in (4, 10):
        d, z, _, _ = refine_slanted(L, R, ys, xs, start, bx, np.zeros(len(ys)), iterations=it)
        ok = np.isfinite(d) & (z >= 0.6)
        e = np.abs(d - truth)[ok]
        assert ok.mean() >= 0.98
        medians.append(np.median(e))
        if it == 4:
            assert np.median(e) <= 0.08 and (e < 0.1).mean() >= 0.6, (np.median(e), (e < 0.1).mean())
    assert medians[1] <= medians[0]


def test_slanted_window_not_converged_is_refused():
    """``max_last_step`` keeps exactly the windows that further iterations leave where they are.

    The limit used is the solver's own stop (``_SETTLED_PX``): a window stops once a step is below it."""
    L, R, ys, xs, start, bx, _ = _steep_starts(0.5, 3)
    zeros = np.zeros(len(ys))
    d6, _, _, _ = refine_slanted(L, R, ys, xs, start, bx, zeros, iterations=6)
    d7, _, _, _ = refine_slanted(L, R, ys, xs, start, bx, zeros, iterations=7)
    kept, _, _, _ = refine_slanted(L, R, ys, xs, start, bx, zeros, iterations=6, max_last_step=_SETTLED_PX)
    settled = np.isfinite(d6) & (d6 == d7)
    assert 0.1 < settled.mean() < 0.9  # both kinds are present
    np.testing.assert_array_equal(np.isfinite(kept), settled)
    np.testing.assert_array_equal(kept[settled], d6[settled])


def test_growth_completes_an_obliquely_seen_surface_against_truth():
    h, w = 96, 260
    truth, xx = _hinge(h, w, slope=0.5)
    L, R = synthetic_pair(truth, seed=5, noise=1.5)
    steep = (xx > 150) & (xx < w - 20)
    n = int(truth.max()) - 30 + 12
    first = match_stereo(L, R, min_disparity=30, num_disparities=n, options=PLAIN)
    grown = match_stereo(L, R, min_disparity=30, num_disparities=n, options=PLAIN.replace(grow=4))
    c0 = np.isfinite(first.disparity[steep]).mean()
    e = (grown.disparity - truth)[steep]
    c = np.isfinite(e).mean()
    e = e[np.isfinite(e)]
    assert c >= 0.92 and c >= c0 + 0.08, (c0, c)
    assert np.median(np.abs(e)) <= 0.15
    assert (np.abs(e) > 1).mean() <= 0.01
    assert grown.rejected["grown"] > 0


def test_every_unmatched_pixel_has_the_reason_it_was_rejected():
    """A raised square: its occluded left margin is rejected by a named check, matched pixels are 0."""
    h, w = 120, 220
    truth = np.full((h, w), 30.0)
    truth[30:90, 100:170] = 42.0
    L, R = synthetic_pair(truth, seed=3, order=0)
    res = match_stereo(L, R, min_disparity=20, num_disparities=32, options=PLAIN)
    assert ((res.reason == 0) == np.isfinite(res.disparity)).all()
    occluded = res.reason[32:88, 90:98]
    assert (occluded != 0).mean() >= 0.9
    named = {REASONS[k] for k in np.unique(occluded) if k}
    assert named <= {"left_right", "low_zncc", "not_converged", "median", "speckle", "no_prior"}
    counts = np.bincount(res.reason.ravel(), minlength=len(REASONS))
    for k, name in enumerate(REASONS[1:], start=1):
        if name in res.rejected and name not in ("outside_crop",):
            assert counts[k] == res.rejected[name], name


def test_row_check_drops_a_slit_bridged_at_the_depth_of_its_sides():
    L, R, truth, slit, away = slit_pair(seed=2)
    plain = match_stereo(L, R, min_disparity=16, num_disparities=40, options=PLAIN.replace(grow=4))
    checked = match_stereo(L, R, min_disparity=16, num_disparities=40,
                           options=PLAIN.replace(grow=4, row_zncc=0.0))
    e0, e1 = plain.disparity - truth, checked.disparity - truth
    with np.errstate(invalid="ignore"):
        bridged0 = (np.abs(e0) > 2)[slit].mean()
        bridged1 = (np.abs(e1) > 2)[slit].mean()
        dropped = checked.reason == REASONS.index("row")
        wrong_before = np.abs(e0) > 2
    assert bridged0 >= 0.5  # the square windows bridge most of the slit
    assert bridged1 <= 0.8 * bridged0, (bridged0, bridged1)
    assert dropped.sum() == checked.rejected["row"] > 0
    assert wrong_before[dropped].mean() >= 0.55  # what the check drops was mostly wrong
    # and elsewhere it costs next to nothing
    assert np.isfinite(e1[away]).mean() >= np.isfinite(e0[away]).mean() - 0.002
    assert np.nanmedian(np.abs(e1[away])) <= 0.06


def test_row_outliers_agree_with_brute_force_correlation():
    """Both tests of ``row_outliers`` against numpy correlation coefficients window by window
    (integer disparities, so the warp is exact; holes compare at disparity 0 as documented)."""
    from capture.match import row_outliers

    rng = np.random.default_rng(4)
    h, w, n = 60, 90, 9
    L = rng.random((h, w)).astype(np.float32) * 100
    d = np.round(10 + 3 * np.sin(np.arange(w) / 9.0)[None, :] + np.zeros((h, 1))).astype(np.float32)
    R = np.zeros_like(L)
    for y in range(h):
        for x in range(w):
            if 0 <= x - int(d[y, x]) < w:
                R[y, x - int(d[y, x])] = L[y, x]
    R += rng.normal(0, 25, R.shape).astype(np.float32)  # weak, varying agreement
    d[20:24, 30:60] = np.nan
    rows = row_outliers(L, R, d, row_zncc=0.3, window_zncc=0.5, half_zncc=None)
    halves = row_outliers(L, R, d, row_zncc=None, half_zncc=0.5)
    di = np.where(np.isfinite(d), d, 0).astype(int)
    r = n // 2

    def corr(y, x, rows_, cols_):
        a = np.array([L[yy, xx] for yy in rows_ for xx in cols_])
        b = np.array([R[yy, xx - di[yy, xx]] if xx - di[yy, xx] >= 0 else R[yy, 0] for yy in rows_ for xx in cols_])
        return np.corrcoef(a, b)[0, 1]

    checked = 0
    for y in range(12, h - 12, 3):
        for x in range(20, w - 12, 2):
            if not np.isfinite(d[y, x]):
                assert not rows[y, x] and not halves[y, x]
                continue
            cols = range(x - r, x + r + 1)
            zr, zw = corr(y, x, [y], cols), corr(y, x, range(y - r, y + r + 1), cols)
            zu, zd = corr(y, x, range(y - r, y + 1), cols), corr(y, x, range(y, y + r + 1), cols)
            if min(abs(zr - 0.3), abs(zw - 0.5), abs(min(zu, zd) - 0.5)) < 1e-3:
                continue  # too close to call in float32
            assert rows[y, x] == ((zr < 0.3) and (zw >= 0.5)), (y, x, zr, zw)
            assert halves[y, x] == (min(zu, zd) < 0.5), (y, x, zu, zd)
            checked += 1
    assert checked > 300 and rows.any() and halves.any() and not halves.all()


def test_growth_frontier_is_the_dilation_of_the_last_pass_within_the_holes():
    """The pixels a growth pass tries (numba loop over the last pass's pixels) against OpenCV's dilation."""
    import cv2

    from capture.match import _FRONTIER, _near

    rng = np.random.default_rng(3)
    h, w = 90, 130
    open_ = rng.random((h, w)) < 0.4
    fresh = rng.random((h, w)) < 0.01
    fresh[0, 0] = fresh[h - 1, w - 1] = fresh[h // 2, 0] = True  # at the borders too
    ys, xs = np.nonzero(fresh)
    got = _near(open_, ys.astype(np.int64), xs.astype(np.int64), _FRONTIER)
    k = 2 * _FRONTIER + 1
    expect = open_ & (cv2.dilate(fresh.astype(np.uint8), np.ones((k, k), np.uint8)) > 0)
    assert np.array_equal(got, np.flatnonzero(expect))


def _lanczos4_reference(row, x):
    """Lanczos-4 resampling of one row at positions ``x``, straight from the kernel's definition
    (``np.sinc``), clamped at the borders."""
    i = np.floor(x).astype(int)
    out = np.zeros(len(x))
    taps = np.arange(-3, 5)
    for n, (xi, ii) in enumerate(zip(x, i)):
        u = xi - (ii + taps)
        wts = np.sinc(u) * np.sinc(u / 4)
        out[n] = np.sum(row[np.clip(ii + taps, 0, len(row) - 1)] * wts) / wts.sum()
    return out


def test_row_resampling_matches_the_kernels_definitions_for_any_shift():
    """The hand-written row resampler (fast floor, series sine) against np.sinc and Keys' formula,
    shifts of either sign, fractions near 0 and 1 included."""
    from capture.subpixel import _ifloor, _warp_rows

    rng = np.random.default_rng(4)
    h, w = 6, 64
    A = rng.uniform(0, 255, (h, w)).astype(np.float32)
    B = rng.uniform(-1, 1, (h, w)).astype(np.float32)
    d = rng.uniform(-7.5, 7.5, (h, w)).astype(np.float32)
    d[0, :8] = [-3.0, 2.0, 0.999999, -0.999999, 1e-7, -1e-7, 0.5, -0.5]
    outA, outB = _warp_rows(A, B, d, True)
    for y in range(h):
        x = np.arange(w) - d[y].astype(np.float64)
        np.testing.assert_allclose(outA[y], _lanczos4_reference(A[y].astype(np.float64), x), atol=2e-3)
        np.testing.assert_allclose(outB[y], _lanczos4_reference(B[y].astype(np.float64), x), atol=2e-5)
    keysA, _ = _warp_rows(A, B, d, False)
    for y in range(h):
        x = np.arange(w) - d[y].astype(np.float64)
        i = np.floor(x).astype(int)
        t = x - i
        wk = [((-0.5 * t + 1) * t - 0.5) * t, (1.5 * t - 2.5) * t * t + 1, ((-1.5 * t + 2) * t + 0.5) * t,
              (0.5 * t - 0.5) * t * t]
        ref = sum(A[y][np.clip(i + k - 1, 0, w - 1)] * wk[k] for k in range(4))
        np.testing.assert_allclose(keysA[y], ref, atol=2e-3)
    for v in (-2.5, -2.0, -1e-9, 0.0, 1e-9, 0.999, 3.0, -1e6 - 0.5):
        assert _ifloor(v) == int(np.floor(v))


def test_growth_keeps_a_window_only_when_it_has_converged():
    """``grow_max_step`` and ``grow_iterations`` reach growth's windows: of the windows given one step
    about half have settled, and almost none to within 0.001 px (below the solver's 0.01 px stop)."""
    h, w = 96, 260
    truth, _ = _hinge(h, w, slope=0.5)
    L, R = synthetic_pair(truth, seed=5, noise=1.5)
    n = int(truth.max()) - 30 + 12

    def grown(max_step, steps):
        o = PLAIN.replace(grow=4, grow_max_step=max_step, grow_iterations=steps)
        return match_stereo(L, R, min_disparity=30, num_disparities=n, options=o).rejected["grown"]

    settled = grown(0.2, 4)
    assert settled >= 0.95 * grown(None, 4)  # four steps settle almost every window that is kept
    assert grown(0.2, 1) <= 0.7 * settled
    assert grown(0.001, 4) <= 0.05 * settled
