"""The photograph preset (capture.photo.match_photograph) against ground truth and a tuned StereoSGBM."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture.photo import PhotoOptions, match_photograph

skimage_data = pytest.importorskip("skimage.data")


def _scores(d, truth, region):
    """Bad-2 with holes counted as bad, and mean end-point error over matched pixels."""
    sel = np.isfinite(truth) & region
    e = np.abs(d[sel].astype(np.float64) - truth[sel])
    matched = np.isfinite(e)
    bad = ~matched | (np.where(matched, e, 0) > 2)
    return 100 * bad.mean(), e[matched].mean()


@pytest.mark.slow
def test_motorcycle_preset_beats_tuned_sgbm_on_bad2_and_matched_epe():
    from capture.bench_disparity import sgbm_tuned

    L, R, truth = skimage_data.stereo_motorcycle()
    ours = match_photograph(L, R, min_disparity=0, num_disparities=64).disparity
    base = sgbm_tuned(L, R, min_disparity=0, num_disparities=64)
    h, w = truth.shape
    everywhere = np.ones((h, w), bool)
    held_out = np.zeros((h, w), bool)
    held_out[:, int(0.6 * w):] = True
    for region in (everywhere, held_out):
        bad_ours, epe_ours = _scores(ours, truth, region)
        bad_sgbm, epe_sgbm = _scores(base, truth, region)
        assert bad_ours <= 8.0
        assert bad_ours < bad_sgbm
        assert epe_ours < epe_sgbm


def _texture(rng, shape, sigma=1.0, std=40.0, mean=128.0):
    t = cv2.GaussianBlur(rng.normal(0, 1, shape).astype(np.float32), (0, 0), sigma)
    return np.clip(mean + std * t / t.std(), 0, 255).astype(np.float32)


def test_occluded_band_takes_the_far_planes_disparity():
    # a near square (disparity 20) over a far textured plane (disparity 6); the square is brighter,
    # as objects in photographs differ in colour (the fill relies on segments of the left image)
    rng = np.random.default_rng(1)
    h, w, d_far, d_near = 120, 200, 6, 20
    far = _texture(rng, (h, w + 64), std=25.0, mean=80.0)
    near = _texture(rng, (h, w + 64), std=25.0, mean=180.0)
    y0, y1, x0, x1 = 30, 90, 90, 150
    xx = np.arange(w)
    left = np.empty((h, w), np.float32)
    right = np.empty((h, w), np.float32)
    for y in range(h):
        left[y] = far[y, xx + 32]
        right[y] = far[y, xx + 32 + d_far]
        if y0 <= y < y1:
            left[y, x0:x1] = near[y, x0 + 32:x1 + 32]
            right[y, x0 - d_near:x1 - d_near] = near[y, x0 + 32:x1 + 32]
    res = match_photograph(left, right, min_disparity=0, num_disparities=32)
    # seen by the left camera only: x0 - 14 .. x0 - 1, less the 2 columns next to the square, which
    # the square's census windows reach (window matching fattens a foreground edge by up to the
    # window's half-width)
    band = np.zeros((h, w), bool)
    band[y0 + 3:y1 - 3, x0 - (d_near - d_far) + 1:x0 - 2] = True
    assert res.occluded[band].mean() > 0.8
    assert not res.matched[band].any() or res.matched[band].mean() < 0.2
    assert np.mean(np.abs(res.disparity[band] - d_far) <= 1.0) > 0.95
    # the square itself keeps its own disparity
    inside = np.zeros((h, w), bool)
    inside[y0 + 5:y1 - 5, x0 + 5:x1 - 5] = True
    assert np.mean(np.abs(res.disparity[inside] - d_near) <= 1.0) > 0.95


def _slanted_pair(rng, noise):
    """A textured plane with disparity 10 + 0.02 x, with Gaussian noise of sigma ``noise``."""
    h, w = 120, 200
    tex = _texture(rng, (h, 2 * w), sigma=1.5, std=12.0)
    truth = (10 + 0.02 * np.arange(w, dtype=np.float32))[None, :].repeat(h, 0)
    u = np.arange(2 * w, dtype=np.float32)
    xs = np.arange(w, dtype=np.float32)
    left = tex[:, 50:50 + w].copy()
    # the right pixel xr sees the left pixel x with x - d(x) = xr
    xl_of_xr = np.interp(xs, xs - truth[0], xs)
    right = np.stack([np.interp(xl_of_xr + 50, u, tex[y]) for y in range(h)]).astype(np.float32)
    left = left + rng.normal(0, noise, left.shape).astype(np.float32)
    right = right + rng.normal(0, noise, right.shape).astype(np.float32)
    return left, right, truth


def test_noise_scaled_thresholds_keep_a_noisy_pair_dense_where_fixed_ones_drop_it():
    rng = np.random.default_rng(2)
    scaled = PhotoOptions(min_zncc=0.7, noise_scaled=True)
    fixed = PhotoOptions(min_zncc=0.7, noise_scaled=False)
    region = (slice(10, -10), slice(40, -10))  # away from the left band the right camera does not see
    clean = _slanted_pair(rng, 0.0)
    for o in (scaled, fixed):  # both keep a clean pair
        res = match_photograph(clean[0], clean[1], min_disparity=0, num_disparities=24, options=o)
        assert res.matched[region].mean() > 0.9
    left, right, truth = _slanted_pair(rng, 10.0)
    res_s = match_photograph(left, right, min_disparity=0, num_disparities=24, options=scaled)
    res_f = match_photograph(left, right, min_disparity=0, num_disparities=24, options=fixed)
    assert res_s.noise_sigma == pytest.approx(10.0, rel=0.25)
    assert res_s.matched[region].mean() > 0.75
    assert res_f.matched[region].mean() < 0.5
    # what the scaled checks keep is right
    kept = res_s.matched[region]
    err = np.abs(res_s.disparity[region] - truth[region])[kept]
    assert np.mean(err <= 1.0) > 0.95


def test_options_validate_each_field_by_name():
    with pytest.raises(ValueError, match=r"option p2 = 1.0: must be at least p1"):
        PhotoOptions(p1=2.0, p2=1.0)
    with pytest.raises(ValueError, match=r"option min_confidence = 1.5: must be a number >= 0.0 and <= 1.0"):
        PhotoOptions(min_confidence=1.5)
    with pytest.raises(ValueError, match=r"option median_radius = 2.5: must be a whole number"):
        PhotoOptions(median_radius=2.5)
    with pytest.raises(ValueError, match="option lambda_ad"):
        PhotoOptions(lambda_ad=float("nan"))
    with pytest.raises(ValueError, match="option census_radius_y .* more than 64 neighbours"):
        PhotoOptions(census_radius_y=4, census_radius_x=4)  # 9 x 9 window: 80 neighbours
    with pytest.raises(TypeError, match="options"):
        match_photograph(np.zeros((20, 20)), np.zeros((20, 20)), min_disparity=0, num_disparities=4, options={})
    with pytest.raises(ValueError, match="num_disparities"):
        match_photograph(np.zeros((20, 20)), np.zeros((20, 20)), min_disparity=0, num_disparities=0)


def test_disparity_scores_count_holes_as_bad_and_average_the_matched_errors():
    from capture.bench_disparity import disparity_scores

    nan = np.nan
    truth = np.array([[10, 10, 10, 10, nan]], np.float32)
    d = np.array([[10.5, 13, nan, 9, 50]], np.float32)  # errors 0.5, 3, hole, 1; no truth at the last
    s = disparity_scores(d, truth)
    assert s["bad2_all_pct"] == pytest.approx(50.0)  # the 3 px error and the hole
    assert s["epe_matched_px"] == pytest.approx((0.5 + 3 + 1) / 3)
    assert s["matched_pct"] == pytest.approx(75.0)
    left = np.array([[True, True, False, False, False]])
    assert disparity_scores(d, truth, left)["bad2_all_pct"] == pytest.approx(50.0)


def test_bench_disparity_is_a_bench_stage():
    from lipcap.cli import build_parser

    args = build_parser().parse_args(["bench", "disparity", "--json", "--repeats", "2"])
    assert args.json and args.repeats == 2
    assert args.func.__module__ == "capture.cli_disparity_bench"
