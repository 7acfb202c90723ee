"""The speckle matcher against exactly known synthetic disparities and independent references."""

from __future__ import annotations

import numpy as np
import pytest

from capture.match import match_stereo, sgm_aggregate, zncc_cost_volume
from capture.sgbm import sgbm_disparity
from scenes import PLAIN, bump_disparity, synthetic_pair


def _errors(d, truth, margin):
    e = (d - truth)[:, margin:]
    return e[np.isfinite(e)], np.isfinite(e).mean()


def test_lucas_kanade_subpixel_has_no_fractional_bias():
    """Mean error per fractional disparity bin <= 0.015 px (issue floor 0.03); the parabola pixel-locks."""
    h, w = 64, 160
    ours, parab = [], []
    for f in np.arange(0.05, 1.0, 0.1):
        truth = np.full((h, w), 40 + f)
        L, R = synthetic_pair(truth, seed=int(f * 100))
        e, _ = _errors(match_stereo(L, R, min_disparity=25, num_disparities=32, options=PLAIN).disparity, truth, 50)
        parabola = PLAIN.replace(refine=False)
        ep, _ = _errors(match_stereo(L, R, min_disparity=25, num_disparities=32, options=parabola).disparity, truth, 50)
        ours.append(e.mean())
        parab.append(ep.mean())
    ours, parab = np.abs(ours), np.abs(parab)
    assert ours.max() <= 0.015, ours
    assert parab.max() >= 0.025  # the reference behaviour this refinement removes
    assert ours.max() < parab.max() / 2.5


def test_matcher_is_robust_to_gain_offset_and_blur_differences():
    """Curved surface, 0.5 px extra blur, different gain/offset, noise: sub-0.1 px errors."""
    h, w = 160, 240
    truth = bump_disparity(h, w, base=50, height=14)
    L, R = synthetic_pair(truth, seed=7, gains=(200.0, 110.0), offsets=(5.0, 40.0), blurs=(0.0, 0.6), noise=2.0)
    res = match_stereo(L, R, min_disparity=30, num_disparities=50, options=PLAIN)
    e, completeness = _errors(res.disparity, truth, 80)
    assert completeness >= 0.95
    assert np.median(np.abs(e)) <= 0.08
    assert np.sqrt(np.mean(e**2)) <= 0.15
    assert (np.abs(e) > 1).mean() <= 0.002
    assert res.confidence[np.isfinite(res.disparity)].min() >= 0.6


def test_rms_at_most_half_of_opencv_sgbm():
    h, w = 160, 240
    truth = bump_disparity(h, w, base=50, height=14)
    L, R = synthetic_pair(truth, seed=11)
    e, c = _errors(match_stereo(L, R, min_disparity=30, num_disparities=50, options=PLAIN).disparity, truth, 80)
    es, cs = _errors(sgbm_disparity(L, R, min_disparity=30, num_disparities=50), truth, 80)
    rms, rms_sgbm = np.sqrt(np.mean(e**2)), np.sqrt(np.mean(es[np.abs(es) < 5] ** 2))
    assert rms <= 0.5 * rms_sgbm, (rms, rms_sgbm)
    assert c >= cs - 0.02


def test_left_right_check_rejects_occluded_pixels():
    """A raised square: left of its left edge the background is hidden from the right camera."""
    h, w = 120, 220
    truth = np.full((h, w), 30.0)
    truth[30:90, 100:170] = 42.0  # foreground, 12 px nearer
    L, R = synthetic_pair(truth, seed=3, order=0)
    d = match_stereo(L, R, min_disparity=20, num_disparities=32, options=PLAIN).disparity
    occluded = np.zeros((h, w), bool)
    occluded[32:88, 90:98] = True  # background x in [100-12, 100): hidden behind the square in the right view
    assert np.isfinite(d[occluded]).mean() <= 0.1
    visible = np.zeros((h, w), bool)
    visible[:, 50:] = True
    visible[25:95, 85:105] = False
    visible[25:95, 160:175] = False
    e = np.abs(d - truth)[visible]
    assert np.isfinite(e).mean() >= 0.95
    assert (e[np.isfinite(e)] > 1).mean() <= 0.002


def test_zncc_cost_volume_matches_direct_correlation():
    rng = np.random.default_rng(0)
    L = rng.random((20, 40)).astype(np.float32) * 100
    R = rng.random((20, 40)).astype(np.float32) * 100
    C = zncc_cost_volume(L, R, min_disparity=3, num_disparities=5, radius=2)
    for y, x, k in [(5, 20, 0), (10, 30, 4), (12, 15, 2)]:
        d = 3 + k
        a = L[y - 2:y + 3, x - 2:x + 3].ravel()
        b = R[y - 2:y + 3, x - d - 2:x - d + 3].ravel()
        z = np.corrcoef(a, b)[0, 1]
        assert C[y, x, k] == pytest.approx(1 - z, abs=1e-4)


def test_sgm_aggregation_matches_reference_recursion():
    """Four-path SGM against a direct implementation of Hirschmüller's recursion."""
    rng = np.random.default_rng(1)
    C = rng.random((6, 7, 5)).astype(np.float32)
    p1, p2 = 0.1, 0.5

    def path(costs):  # costs [N, D] along one path
        out = np.zeros_like(costs, dtype=np.float64)
        out[0] = costs[0]
        for i in range(1, len(costs)):
            prev = out[i - 1]
            m = prev.min()
            for k in range(costs.shape[1]):
                cands = [prev[k], m + p2]
                if k > 0:
                    cands.append(prev[k - 1] + p1)
                if k < costs.shape[1] - 1:
                    cands.append(prev[k + 1] + p1)
                out[i, k] = costs[i, k] + min(cands) - m
        return out

    ref = np.zeros(C.shape)
    for y in range(C.shape[0]):
        ref[y] += path(C[y])
        ref[y] += path(C[y, ::-1])[::-1]
    for x in range(C.shape[1]):
        ref[:, x] += path(C[:, x])
        ref[:, x] += path(C[::-1, x])[::-1]
    np.testing.assert_allclose(sgm_aggregate(C, p1=p1, p2=p2), ref, rtol=1e-5, atol=1e-5)


def test_passive_textured_photographs_are_matched():
    """Middlebury 2014 Motorcycle (scikit-image copy, with its ground truth): not only speckle."""
    import cv2
    import skimage.data

    l, r, gt = skimage.data.stereo_motorcycle()
    L = cv2.cvtColor(l, cv2.COLOR_RGB2GRAY)
    R = cv2.cvtColor(r, cv2.COLOR_RGB2GRAY)
    known = np.isfinite(gt)
    d = match_stereo(L, R, min_disparity=0, num_disparities=80, options=PLAIN).disparity
    ds = sgbm_disparity(L, R, min_disparity=0, num_disparities=80)
    e, es = np.abs(d - gt)[known], np.abs(ds - gt)[known]
    density = np.isfinite(e).mean()
    bad2 = (e[np.isfinite(e)] > 2).mean()
    bad2_sgbm = (es[np.isfinite(es)] > 2).mean()
    assert density >= 0.7
    assert bad2 <= 0.06
    assert bad2 <= bad2_sgbm  # where both answer, at least as reliable as OpenCV SGBM
