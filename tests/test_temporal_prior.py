"""The temporal prior of the matcher: the previous frame's disparity bounds each pixel's search.

Judged against the synthetic pairs' exact disparity (tests/scenes.py) and
against the full search on the same pair; the take-level tests check what
each frame records (which frame's disparities bounded its search) and that
the resume key follows the prior frame.
"""

import json
import os

import numpy as np
import pytest

from capture.match import match_stereo
from capture.options import MatchOptions, ReconstructOptions
from scenes import bump_disparity, make_take, synthetic_pair

#: the temporal prior turned on (it is off by default): segments of 30 frames
PRIOR = ReconstructOptions(temporal_segment=30)

H, W = 160, 224
D0, N = 20, 48


def _errors(d, truth):
    inner = np.zeros(truth.shape, bool)
    inner[8:-8, 16:-16] = True  # the left border sees no right image
    e = (d - truth)[inner]
    ok = np.isfinite(e)
    return {"median": float(np.median(np.abs(e[ok]))), "rms": float(np.sqrt(np.mean(e[ok] ** 2))),
            "completeness": float(ok.mean())}


def _match(L, R, prior=None, **kw):
    return match_stereo(L, R, min_disparity=D0, num_disparities=N, prior=prior, options=MatchOptions(**kw))


@pytest.fixture(scope="module")
def moving():
    """Two frames of a moving bump (it shifts 2 px and rises 1.5 px) and the full search of each."""
    t0 = bump_disparity(H, W, base=36.0, height=10.0)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    t1 = t0 + 1.5 * np.exp(-(((xx - W / 2 - 2) / (0.2 * W)) ** 2 + ((yy - H / 2) / (0.25 * H)) ** 2))
    pairs = [synthetic_pair(t, seed=3) for t in (t0, t1)]
    full = [_match(L, R) for L, R in pairs]
    return {"truth": (t0, t1), "pairs": pairs, "full": full}


def test_prior_from_the_previous_frame_matches_the_full_search_on_a_moving_scene(moving):
    (L, R), truth = moving["pairs"][1], moving["truth"][1]
    res = _match(L, R, prior=moving["full"][0].disparity)
    with_prior, full = _errors(res.disparity, truth), _errors(moving["full"][1].disparity, truth)
    assert res.temporal["prior"] is True and moving["full"][1].temporal == {"prior": False}
    # the band around the prior explained most of the scene: few tiles searched fully
    assert res.temporal["tiles_searched_fully"] < 0.5 * res.temporal["tiles"]
    assert with_prior["rms"] <= 1.05 * full["rms"] + 0.005
    assert with_prior["median"] <= full["median"] + 0.005
    assert with_prior["completeness"] >= full["completeness"] - 0.005
    assert with_prior["median"] < 0.1 and with_prior["completeness"] > 0.85


def test_a_wrong_prior_is_searched_fully_and_still_meets_the_floors(moving):
    (L, R), truth = moving["pairs"][1], moving["truth"][1]
    wrong = moving["full"][0].disparity + 8.0  # every pixel 8 px off, far outside the +-3 px band
    res = _match(L, R, prior=wrong)
    e, full = _errors(res.disparity, truth), _errors(moving["full"][1].disparity, truth)
    assert res.temporal["tiles_searched_fully"] >= 0.9 * res.temporal["tiles"]
    assert e["rms"] <= 1.05 * full["rms"] + 0.005
    assert e["median"] < 0.1 and e["completeness"] > 0.85


def test_a_prior_off_by_a_step_on_part_of_the_scene_is_not_kept(moving):
    (L, R), truth = moving["pairs"][1], moving["truth"][1]
    wrong = moving["full"][0].disparity.copy()
    wrong[40:100, 60:140] += 6.0  # a patch the prior cannot explain (a jaw that moved)
    res = _match(L, R, prior=wrong)
    e = res.disparity[40:100, 60:140] - truth[40:100, 60:140]
    ok = np.isfinite(e)
    assert ok.mean() > 0.95 and np.median(np.abs(e[ok])) < 0.1 and np.abs(e[ok]).max() < 1.0


def test_without_a_temporal_band_the_prior_is_ignored(moving):
    (L, R) = moving["pairs"][1]
    res = _match(L, R, prior=moving["full"][0].disparity + 8.0, temporal_band=None)
    assert res.temporal == {"prior": False}
    np.testing.assert_array_equal(res.disparity, moving["full"][1].disparity)


def test_a_prior_of_another_size_is_refused(moving):
    L, R = moving["pairs"][0]
    with pytest.raises(ValueError, match="prior"):
        _match(L, R, prior=np.zeros((H - 1, W), np.float32))


# -- take level: which frames have a prior, and the resume key -------------------------------------
@pytest.fixture(scope="module")
def take_with_gap(tmp_path_factory):
    """A 4-frame synthetic take without frame 2 (a gap), reconstructed once."""
    from capture.reconstruct import reconstruct_take

    root = tmp_path_factory.mktemp("temporal") / "take"
    make_take(root, frames=4)
    for cam in (root / "images").iterdir():
        (cam / "000002.png").unlink()
    first = reconstruct_take(root, jobs=1, progress=False, options=PRIOR)
    return root, first


def _record(root, f):
    return json.loads((root / "surfaces" / f"{f:06d}.json").read_text())


def test_the_first_frame_and_the_frame_after_a_gap_are_searched_fully(take_with_gap):
    root, first = take_with_gap
    assert first["failures"] == [] and sorted(first["done"]) == [0, 1, 3]
    used = {f: [p["temporal"]["prior"] for p in _record(root, f)["pairs"].values()] for f in (0, 1, 3)}
    assert {f: _record(root, f)["prior_frame"] for f in (0, 1, 3)} == {0: None, 1: 0, 3: None}
    assert used[0] == [False] * len(used[0]) and used[3] == [False] * len(used[3])
    assert used[1] == [True] * len(used[1])
    assert _record(root, 1)["key"]["previous"]["frame"] == 0


def test_the_resume_key_changes_when_the_prior_frame_changes(take_with_gap):
    from capture.reconstruct import reconstruct_take

    root, _ = take_with_gap
    keys = {f: _record(root, f)["key"] for f in (0, 1, 3)}
    for cam in (root / "images").iterdir():  # frame 0's images replaced (a newer modification time)
        p = cam / "000000.png"
        st = p.stat()
        os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    again = reconstruct_take(root, jobs=1, progress=False, options=PRIOR)
    # frame 0 for its images, frame 1 for its prior frame's key; frame 3 (after the gap) is kept
    assert again["skipped"] == [3]
    assert again["redone"] == {"inputs": 1, "previous": 1}
    assert _record(root, 1)["key"]["previous"] != keys[1]["previous"]
    assert _record(root, 1)["key"]["inputs"] == keys[1]["inputs"]


def test_segments_of_one_frame_search_every_frame_fully(tmp_path):
    from capture.reconstruct import reconstruct_take

    root = tmp_path / "take"
    make_take(root, frames=2)
    summary = reconstruct_take(root, jobs=1, progress=False, options=ReconstructOptions(temporal_segment=1))
    assert summary["failures"] == []
    assert [_record(root, f)["prior_frame"] for f in (0, 1)] == [None, None]
    assert not (root / "surfaces" / ".prior").exists()
