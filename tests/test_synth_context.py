"""Targets' shapes given their state and phone (synthesis.context_shapes)."""

import numpy as np
import pytest

from lipcap.phones import Phone
from synthesis.context_shapes import ContextShapes, frame_phone_codes
from synthesis.exemplars import TransitionExemplars
from synthesis.space import SynthesisSpace
from synthesis.synth import Targets


def _space(rng, n_sent=20, n=60):
    """One state, two phones: the frames of /uw/ are rounded (x1 = +1), those of /iy/ spread (x1 = -1)."""
    N = n_sent * n
    Y = rng.normal(scale=0.01, size=(N, 2))
    Fx = np.zeros((N, 2))
    phones = []
    for s in range(n_sent):
        ph = [Phone(0.0, 0.5, "uw"), Phone(0.5, 1.0, "iy")]  # 30 frames each at 60 fps
        phones.append((s * n, ph))
        Fx[s * n : s * n + 30, 1] = 1.0
        Fx[s * n + 30 : (s + 1) * n, 1] = -1.0
    Fx[:, 0] = rng.normal(scale=0.05, size=N)
    space = SynthesisSpace(Y=Y, Fx=Fx, labels=np.zeros(N, int), frame_sentence=np.repeat(np.arange(n_sent), n),
                           mean=np.zeros(6), components=np.eye(2, 6), faces=np.zeros((0, 3), int), groups={},
                           training_phones=phones)
    return space


def test_frame_phone_codes_follow_the_phone_times_and_stop_at_the_sentence():
    tp = [(0, [Phone(0.0, 0.5, "uw"), Phone(0.5, 1.0, "ix")]), (60, [Phone(0.0, 0.2, "h#")])]
    codes, names = frame_phone_codes(tp, 80, 60.0)
    assert names == ["uw", "ix", "h#"]
    assert (codes[:30] == 0).all() and (codes[30:60] == 1).all() and (codes[60:72] == 2).all() and (codes[72:] == -1).all()
    codes, names = frame_phone_codes(tp, 80, 60.0, fold=True)
    assert names == ["uw", "ih", "sil"]  # the 39 classes (ix -> ih, h# -> sil)
    # labels running past their sentence's 50 frames do not label the next sentence
    fs = np.r_[np.zeros(50, int), np.ones(30, int)]
    codes, _ = frame_phone_codes(tp[:1], 80, 60.0, frame_sentence=fs)
    assert (codes[30:50] == 1).all() and (codes[50:] == -1).all()


def test_the_label_itself_comes_first_then_its_fold():
    rng = np.random.default_rng(1)
    space = _space(rng)
    # the first half of every sentence (x1 = +1) is a closure, pcl in half the sentences and a
    # pause h# in the others; pcl, h# and bcl (never spoken) all fold to "sil"
    space.training_phones = [(st, [Phone(0.0, 0.5, "pcl" if i % 2 else "h#"), ph[1]]) for i, (st, ph) in
                             enumerate(space.training_phones)]
    fs = space.frame_sentence
    space.Fx[(fs % 2 == 0) & (np.arange(fs.size) % 60 < 30), 1] = 0.0  # the pauses are neutral, the closures shut
    ex = TransitionExemplars().fit(space, space.centres)
    state_x = space.state_means(space.Fx)
    cs = ContextShapes().fit(space, ex, state_x, space.state_means(space.Y))
    x, _, matched = cs.shapes(Targets(frames=[0, 1, 2], states=[0, 0, 0], labels=["pcl", "bcl", "sil"], n_frames=3))
    assert matched == 1.0
    # pcl by its own frames only (matched by the fold, the pauses would halve it)
    assert x[0, 1] == pytest.approx((64 * 1.0 + state_x[0, 1]) / 65, abs=0.02)
    # bcl by its fold: closures (+1) and pauses (0) together, about half-way; "sil" (not a TIMIT
    # symbol: no error) as the fold class it names
    assert 0.25 < x[1, 1] < 0.75 and x[2, 1] == pytest.approx(x[1, 1])


def test_the_phone_picks_its_own_frames_out_of_a_shared_state():
    rng = np.random.default_rng(0)
    space = _space(rng)
    ex = TransitionExemplars().fit(space, space.centres)
    state_x = space.state_means(space.Fx)
    assert abs(state_x[0, 1]) < 1e-9  # the state's mean is neither rounded nor spread
    cs = ContextShapes().fit(space, ex, state_x, space.state_means(space.Y))
    tg = Targets(frames=[0, 5, 9, 12], states=[0, 0, 0, 0], labels=["uw", "iy", "zh", None], n_frames=13)
    x, y, matched = cs.shapes(tg)
    # 64 frames of the phone, equal weights: (64 * (+-1) + 1 * 0) / 65
    np.testing.assert_allclose(x[:2, 1], [64 / 65, -64 / 65], atol=0.02)
    # a phone never spoken there, and a target without a phone: the state's mean
    np.testing.assert_allclose(x[2:], state_x[[0, 0]], atol=1e-12)
    assert matched == 0.5
    # in Y the state's own dimensions keep the state's mean (all of them here)
    np.testing.assert_allclose(y, space.state_means(space.Y)[[0, 0, 0, 0]], atol=1e-12)
    # targets without labels at all keep their states' means
    x2, _, m2 = cs.shapes(Targets(frames=[0], states=[0], labels=[], n_frames=1))
    np.testing.assert_allclose(x2, state_x[[0]])
    assert m2 == 0.0
