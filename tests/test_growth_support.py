"""Growth kept off large holes (``match.grow_support``): the rule against brute force, its effect against truth."""

from __future__ import annotations

import numpy as np
import pytest

from capture.match import REASONS, _check_support, _Match
from capture.options import MatchOptions, ReconstructOptions


def _matched_count(keep, k):
    """Matched pixels of the k x k square around each pixel, those outside the image unmatched (brute force)."""
    r = k // 2
    padded = np.pad(keep, r)
    return np.array([[padded[y:y + k, x:x + k].sum() for x in range(keep.shape[1])] for y in range(keep.shape[0])])


@pytest.mark.parametrize("k, least", [(9, 0.5), (5, 0.6), (3, 0.7)])
def test_support_check_drops_exactly_the_grown_matches_with_too_few_matched_neighbours(k, least):
    rng = np.random.default_rng(3)
    h, w = 40, 56
    keep = rng.random((h, w)) < 0.55
    keep[5:20, 30:50] = True  # a filled block: its grown pixels are all supported
    grown = keep & (rng.random((h, w)) < 0.3)
    d = np.where(keep, 7.0, np.nan).astype(np.float32)
    m = _Match(d=d, zncc=np.ones((h, w), np.float32), keep=keep.copy(), reason=np.zeros((h, w), np.uint8),
               candidate=d.copy(), rejected={})
    _check_support(m, grown, MatchOptions(grow_support=least, grow_support_window=k))
    expect = grown & (_matched_count(keep, k) < least * k * k)
    assert expect.sum() > 20 and (grown & ~expect).sum() > 20  # both kinds occur
    assert (m.keep == (keep & ~expect)).all()
    assert (m.reason[expect] == REASONS.index("unsupported")).all() and (m.reason[~expect] == 0).all()
    assert m.rejected["unsupported"] == expect.sum()
    assert np.isnan(m.d[expect]).all() and (m.d[keep & ~expect] == 7.0).all()


@pytest.mark.parametrize("grow", [0, 4])
def test_with_a_prior_the_matches_where_it_had_none_are_judged_too(grow):
    """A raised square whose left edge and the occluded band beside it the prior lost: the matches
    there are dropped exactly where the map the check judged has too little support around them."""
    from scenes import synthetic_pair

    from capture.match import match_stereo

    k = 9
    truth = np.full((120, 220), 30.0)
    truth[30:90, 100:170] = 42.0
    L, R = synthetic_pair(truth, seed=3, order=0)
    o = MatchOptions(grow=grow, grow_support_window=k)
    prior = match_stereo(L, R, min_disparity=20, num_disparities=32, options=o).disparity
    prior[:, 80:112] = np.nan
    res = match_stereo(L, R, min_disparity=20, num_disparities=32, options=o, prior=prior)
    assert res.temporal["prior"]
    dropped = res.reason == REASONS.index("unsupported")
    judged = (res.reason == 0) | dropped  # the map the check saw
    low = judged & (_matched_count(judged, k) < 0.5 * k * k)
    lost = ~np.isfinite(prior)
    assert (low & lost).sum() >= 5  # something to judge where the prior had none
    assert not (dropped & ~low).any()
    assert not (low & lost & ~dropped).any()
    if grow == 0:  # nothing grown: exactly the prior's holes are judged
        assert (dropped == (low & lost)).all()


def test_support_check_sees_the_row_checks_holes(monkeypatch):
    """The support check runs after the row check, on the map it left."""
    import capture.match as cm
    from scenes import slit_pair

    seen = []
    check = cm._check_support

    def spy(m, suspect, o):
        seen.append(int((m.reason == REASONS.index("row")).sum()))
        return check(m, suspect, o)

    monkeypatch.setattr(cm, "_check_support", spy)
    L, R, *_ = slit_pair(seed=2)
    res = cm.match_stereo(L, R, min_disparity=16, num_disparities=40, options=MatchOptions(grow=4, row_zncc=0.0))
    dropped = int((res.reason == REASONS.index("row")).sum())
    assert dropped > 0 and seen == [dropped]


@pytest.fixture(scope="module")
def full_size_take(tmp_path_factory):
    """One frame of the sample rig at full size (1280 x 1024): a face with occluding profiles."""
    from sample_rigs.take import render_take

    root = tmp_path_factory.mktemp("support") / "take"
    render_take(root, seconds=1 / 60, width=1280, height=1024, seed=11, jobs=2, progress=False)
    return root


def _judged(root, depth):
    from capture.reconstruct import seen_by_both
    from lipcap.rigfile import read_rig
    from lipcap.take import Take

    t = Take(root)
    rig = read_rig(t.truth.rig)
    errors, seen = [], 0
    for a, b in rig.pairs:
        za, zb = np.load(t.truth.depth(a, 0)), np.load(t.truth.depth(b, 0))
        mask = seen_by_both(za, rig[a], zb, rig[b])
        z = np.load(t.depth_map(depth, a, 0))
        ok = mask & np.isfinite(z)
        errors.append((z - za)[ok])
        seen += int(mask.sum())
    e = np.concatenate(errors)
    return e, len(e) / seen


def test_support_check_drops_gross_pixels_at_the_profiles_and_little_else(full_size_take):
    """Against the rendered truth: fewer pixels millimetres off, the same median, completeness kept."""
    from capture.reconstruct import reconstruct_take
    from lipcap.take import Take

    rig = Take(full_size_take).truth.rig
    base = ReconstructOptions()
    runs = {}
    for name, support in (("off", None), ("on", base.match.grow_support)):
        o = base.replace(match=base.match.replace(grow_support=support))
        reconstruct_take(full_size_take, rig=rig, options=o, jobs=1, save_depth=True, progress=False,
                         out=f"surfaces_{name}", depth_out=f"depth_{name}", confidence_out=f"confidence_{name}")
        runs[name] = _judged(full_size_take, f"depth_{name}")
    (e0, c0), (e1, c1) = runs["off"], runs["on"]
    gross0, gross1 = int((np.abs(e0) > 2).sum()), int((np.abs(e1) > 2).sum())
    assert gross0 >= 40  # the failure is there to remove (89 on this frame)
    assert gross1 <= 0.85 * gross0, (gross0, gross1)  # 65
    assert np.sqrt(np.mean(e1**2)) < np.sqrt(np.mean(e0**2))
    assert abs(np.median(np.abs(e1)) - np.median(np.abs(e0))) <= 0.001
    assert c1 >= c0 - 0.003 and c1 >= 0.95, (c0, c1)  # 0.9533 -> 0.9517
