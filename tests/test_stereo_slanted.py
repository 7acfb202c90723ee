"""Slanted windows and hole growth, against exact synthetic truth and independent least squares."""

from __future__ import annotations

import numpy as np

from capture.match import REASONS, match_stereo, plane_prior
from capture.subpixel import refine_slanted
from test_stereo_synth import synthetic_pair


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


def test_growth_completes_an_obliquely_seen_surface_against_truth():
    h, w = 96, 260
    truth, xx = _hinge(h, w, slope=0.5)
    L, R = synthetic_pair(truth, seed=5, noise=1.5)
    steep = (xx > 150) & (xx < w - 20)
    n = int(truth.max()) - 30 + 12
    first = match_stereo(L, R, min_disparity=30, num_disparities=n)
    grown = match_stereo(L, R, min_disparity=30, num_disparities=n, grow=4)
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
    res = match_stereo(L, R, min_disparity=20, num_disparities=32)
    assert ((res.reason == 0) == np.isfinite(res.disparity)).all()
    occluded = res.reason[32:88, 90:98]
    assert (occluded != 0).mean() >= 0.9
    named = {REASONS[k] for k in np.unique(occluded) if k}
    assert named <= {"left_right", "low_zncc", "not_converged", "median", "speckle", "no_prior"}
    counts = np.bincount(res.reason.ravel(), minlength=len(REASONS))
    for k, name in enumerate(REASONS[1:], start=1):
        if name in res.rejected and name not in ("outside_crop",):
            assert counts[k] == res.rejected[name], name
