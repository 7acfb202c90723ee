"""The parts of the photograph preset against plain-Python references and constructed truth."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from capture.census import adcensus_cost_volume, census_transform
from capture.fill import fill_background, fill_median8, left_right_check
from capture.photo import estimate_noise, segment_planes
from capture.sgm8 import right_winners, sgm8_aggregate, winners


def _census_reference(img, ry, rx):
    h, w = img.shape
    out = np.zeros((h, w), np.uint64)
    for y in range(h):
        for x in range(w):
            bits = []
            for v in range(-ry, ry + 1):
                for u in range(-rx, rx + 1):
                    if u or v:
                        yy, xx = min(max(y + v, 0), h - 1), min(max(x + u, 0), w - 1)
                        bits.append("1" if img[yy, xx] < img[y, x] else "0")
            out[y, x] = int("".join(bits) or "0", 2)
    return out


def test_census_codes_equal_a_plain_python_census():
    img = np.random.default_rng(0).integers(0, 6, (9, 13)).astype(np.float32)  # many ties
    for ry, rx in ((3, 4), (1, 1), (2, 3)):
        assert np.array_equal(census_transform(img, radius_y=ry, radius_x=rx), _census_reference(img, ry, rx))


def test_adcensus_cost_is_the_documented_sum_of_two_saturated_terms():
    rng = np.random.default_rng(1)
    L = rng.integers(0, 256, (10, 16, 3)).astype(np.float32)
    R = rng.integers(0, 256, (10, 16, 3)).astype(np.float32)
    C = adcensus_cost_volume(L, R, min_disparity=-1, num_disparities=5, border_cost=0.75)
    cl, cr = _census_reference(L.mean(2), 3, 4), _census_reference(R.mean(2), 3, 4)
    for y, x, k in [(0, 0, 0), (4, 7, 2), (9, 15, 4), (5, 3, 4), (2, 15, 0)]:
        xr = x - (k - 1)
        if not 0 <= xr < 16:
            assert C[y, x, k] == pytest.approx(0.75)
            continue
        ham = bin(int(cl[y, x]) ^ int(cr[y, xr])).count("1")
        ad = np.abs(L[y, x] - R[y, xr]).mean()
        assert C[y, x, k] == pytest.approx(2 - np.exp(-ham / 30) - np.exp(-ad / 10), rel=1e-5)


def _sgm_reference(C, G, P1, P2, tau):
    H, W, D = C.shape
    S = np.zeros_like(C, dtype=np.float64)
    for dy, dx in [(0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1)]:
        Lr = np.zeros_like(S)
        ys = range(H) if dy >= 0 else range(H - 1, -1, -1)
        xs = list(range(W)) if dx >= 0 else list(range(W - 1, -1, -1))
        for y in ys:
            for x in xs:
                py, px = y - dy, x - dx
                if not (0 <= py < H and 0 <= px < W):
                    Lr[y, x] = C[y, x]
                    continue
                prev = Lr[py, px]
                m = prev.min()
                p2 = max(P2 * tau / (tau + abs(G[y, x] - G[py, px])), P1)
                for k in range(D):
                    cands = [prev[k], m + p2]
                    if k > 0:
                        cands.append(prev[k - 1] + P1)
                    if k < D - 1:
                        cands.append(prev[k + 1] + P1)
                    Lr[y, x, k] = C[y, x, k] + min(cands) - m
        S += Lr
    return S


def test_eight_path_aggregation_equals_the_sgm_recursion_written_out():
    rng = np.random.default_rng(2)
    C = rng.random((6, 7, 5)).astype(np.float32) * 2
    G = rng.integers(0, 60, (6, 7)).astype(np.float32)
    S = sgm8_aggregate(C, G, p1=0.3, p2=1.2, tau=15.0)
    assert np.allclose(S, _sgm_reference(C, G, 0.3, 1.2, 15.0), rtol=1e-5, atol=1e-4)


def test_winners_take_the_lowest_cost_and_the_parabola_vertex():
    S = np.array([[[3.0, 1.0, 2.0, 5.0], [0.5, 2.0, 3.0, 0.6]]], np.float32)
    k, off, best, second = winners(S)
    assert k.tolist() == [[1, 0]]
    assert off[0, 0] == pytest.approx(0.5 * (3 - 2) / (3 - 2 * 1 + 2))  # vertex of 3, 1, 2
    assert off[0, 1] == 0  # at the end of the range
    assert best[0, 0] == 1 and second[0, 0] == 5 and second[0, 1] == pytest.approx(0.6)
    # the right view's winner of x_right: the left pixel x_right + d0 + k with the lowest cost
    assert right_winners(S, min_disparity=0).tolist() == [[1, 0]]


def test_left_right_check_tells_occlusion_from_mismatch():
    # background at disparity 1 (x < 5), a nearer surface at disparity 3 (x >= 5): the right camera
    # does not see the left pixels 3 and 4 (their background lies behind the surface there)
    k = np.array([[1, 1, 1, 1, 1, 3, 3, 0, 3, 3]])  # pixel 7: a wrong winner
    kr = np.array([[1, 1, 3, 3, 3, 3, 3, 1, 1, 1]])
    ok, occ = left_right_check(k, kr, min_disparity=0, tolerance=0)
    assert ok[0].tolist() == [False, True, True, False, False, True, True, False, True, True]
    # pixel 0's match would leave the image: no right pixel sees it either; pixel 7 is seen by
    # the right pixel 4 (at disparity 3), so it is a mismatch
    assert occ[0].tolist() == [True, False, False, True, True, False, False, False, False, False]


def test_background_fill_takes_the_smaller_row_neighbour():
    nan = np.nan
    d = np.array([[nan, 4, nan, nan, 9, nan, 2, nan]], np.float32)
    out = fill_background(d, np.isnan(d))
    assert out[0].tolist() == [4, 4, 4, 4, 9, 2, 2, 2]


def test_median8_fill_is_the_median_of_the_nearest_valid_pixels_in_eight_directions():
    d = np.full((5, 5), 1.0, np.float32)
    d[:, 3:] = 7.0
    holes = np.zeros((5, 5), bool)
    holes[2, 2] = True
    out = fill_median8(d, holes)
    # the nearest valid pixels: five at disparity 1 (left, above, below), three at 7 (right)
    assert out[2, 2] == pytest.approx(1.0)
    assert np.array_equal(out[~holes], d[~holes])


def test_segment_planes_recover_planes_despite_outliers():
    rng = np.random.default_rng(3)
    h, w = 40, 60
    labels = np.zeros((h, w), np.int32)
    labels[:, 30:] = 1
    yy, xx = np.mgrid[0:h, 0:w]
    truth = np.where(labels == 0, 0.1 * xx - 0.05 * yy + 10, -0.2 * xx + 0.3 * yy + 40).astype(np.float32)
    d = truth + rng.normal(0, 0.05, truth.shape).astype(np.float32)
    outliers = rng.random(truth.shape) < 0.2
    d[outliers] += rng.choice([-15, 12], outliers.sum())
    planes, support, rms = segment_planes(labels, d, np.ones((h, w), bool))
    assert np.allclose(planes[0], [0.1, -0.05, 10], atol=0.02)
    assert np.allclose(planes[1], [-0.2, 0.3, 40], atol=0.05)
    assert support.tolist() == [h * 30, h * 30]
    assert (rms < 0.2).all()


def test_noise_estimate_finds_added_noise_on_a_smooth_image():
    rng = np.random.default_rng(4)
    yy, xx = np.mgrid[0:200, 0:300]
    smooth = 100 + 50 * np.sin(xx / 30.0) * np.cos(yy / 40.0)
    for sigma in (2.0, 8.0):
        noisy = smooth + rng.normal(0, sigma, smooth.shape)
        assert estimate_noise(noisy) == pytest.approx(sigma, rel=0.15)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 12), st.integers(1, 12), st.integers(0, 4), st.integers(0, 3), st.integers(0, 4))
def test_census_matches_the_reference_on_any_small_image(h, w, seed, ry, rx):
    if (2 * ry + 1) * (2 * rx + 1) - 1 > 64:
        return
    img = np.random.default_rng(seed).integers(0, 4, (h, w)).astype(np.float32)
    assert np.array_equal(census_transform(img, radius_y=ry, radius_x=rx), _census_reference(img, ry, rx))


def test_parts_name_the_bad_parameter():
    with pytest.raises(ValueError, match="radius"):
        census_transform(np.zeros((4, 4)), radius_y=4, radius_x=4)
    with pytest.raises(ValueError, match="p2"):
        sgm8_aggregate(np.zeros((2, 2, 2)), np.zeros((2, 2)), p1=1.0, p2=0.5, tau=1.0)
    with pytest.raises(ValueError, match="tolerance"):
        left_right_check(np.zeros((2, 2)), np.zeros((2, 2)), min_disparity=0, tolerance=-1)
    with pytest.raises(ValueError, match="num_disparities"):
        adcensus_cost_volume(np.zeros((4, 4)), np.zeros((4, 4)), min_disparity=0, num_disparities=0)


def _weighted_median_reference(d, g, r, sigma):
    h, w = d.shape
    out = d.copy()
    for y in range(h):
        for x in range(w):
            vals, wts = [], []
            for yy in range(max(0, y - r), min(h, y + r + 1)):
                for xx in range(max(0, x - r), min(w, x + r + 1)):
                    vals.append(d[yy, xx])
                    wts.append(np.exp(-np.sum((g[yy, xx] - g[y, x]) ** 2) / (2 * sigma**2)))
            order = np.argsort(vals, kind="stable")
            acc = np.cumsum(np.asarray(wts)[order])
            out[y, x] = np.asarray(vals)[order][np.searchsorted(acc, 0.5 * acc[-1] * (1 - 1e-9))]
    return out


def test_guided_median_is_the_colour_weighted_median_and_repeatable():
    from capture.fill import guided_median

    rng = np.random.default_rng(5)
    d = rng.integers(0, 9, (9, 11)).astype(np.float32) + 0.25
    g = rng.integers(0, 255, (9, 11, 3)).astype(np.float32)
    everywhere = np.ones(d.shape, bool)
    out = guided_median(d, g, everywhere, radius=2, sigma=40.0)
    assert np.array_equal(out, _weighted_median_reference(d, g, 2, 40.0))
    assert np.array_equal(out, guided_median(d, g, everywhere, radius=2, sigma=40.0))
    only = np.zeros(d.shape, bool)
    only[4, 5] = True
    part = guided_median(d, g, only, radius=2, sigma=40.0)
    assert part[4, 5] == out[4, 5] and np.array_equal(part[~only], d[~only])


@settings(max_examples=15, deadline=None)
@given(st.integers(8, 24), st.integers(8, 40), st.integers(-4, 4), st.integers(1, 20), st.integers(0, 3),
       st.booleans())
def test_the_preset_gives_a_dense_map_for_any_small_pair(h, w, d0, n, seed, colour):
    from capture.photo import match_photograph

    rng = np.random.default_rng(seed)
    shape = (h, w, 3) if colour else (h, w)
    left = rng.integers(0, 256, shape).astype(np.uint8)
    right = np.roll(left, -2, axis=1) if seed % 2 else np.zeros(shape, np.uint8)  # textured or blank
    res = match_photograph(left, right, min_disparity=d0, num_disparities=n)
    assert res.disparity.shape == (h, w) and res.confidence.shape == (h, w)
    assert np.isfinite(res.disparity).all()
    assert ((res.confidence >= 0) & (res.confidence <= 1)).all()
    assert not (res.matched & res.filled).any()
