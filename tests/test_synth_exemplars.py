"""Recorded transitions between targets (the default method's interpolation)."""

import numpy as np

from synthesis.exemplars import TransitionExemplars
from synthesis.space import SynthesisSpace
from synthesis.synth import Targets


def _periodic_space(n_sent=12, n=240, period=40, K=20):
    t = np.arange(n)
    phase = 2 * np.pi * t / period
    x = np.c_[np.sin(phase), np.cos(phase), 0.3 * np.sin(2 * phase)]  # a closed loop with harmonics
    Fx = np.tile(x, (n_sent, 1))
    fs = np.repeat(np.arange(n_sent), n)
    Y = np.c_[Fx[:, :2], 0.2 * np.tile(np.cos(2 * phase), n_sent)]
    labels = np.tile((t % period) * K // period, n_sent)  # states are phase bins
    centres = np.stack([Y[labels == k].mean(0) for k in range(K)])
    return SynthesisSpace(Y=Y, Fx=Fx, labels=labels, frame_sentence=fs, mean=np.zeros(6), components=np.eye(3, 6),
                          faces=np.zeros((0, 3), int), groups={}, centres=centres), x, labels


def test_segment_between_two_phase_states_follows_the_recorded_loop():
    space, x, labels = _periodic_space()
    ex = TransitionExemplars().fit(space, space.centres)
    # from the state of phase 0 to the state 10 frames later: the recorded quarter loop
    fx, y, m = ex.segment(int(labels[0]), int(labels[10]), 10)
    assert m > 5
    # the kernel average of windows starting within the first phase bin (2 frames wide)
    ref = np.mean([x[i : i + 11] for i in (0, 1)], axis=0)
    np.testing.assert_allclose(fx, ref, atol=0.12)
    # far from the straight chord between the end points (the loop bulges)
    chord = np.linspace(fx[0], fx[-1], 11)
    assert np.abs(fx - chord).max() > 0.25


def test_unmatched_segments_fall_back_to_the_line_and_windows_never_cross_sentences():
    space, x, labels = _periodic_space(n_sent=3, n=40)
    ex = TransitionExemplars().fit(space, space.centres)
    # 45 steps: no window of one 40-frame sentence is that long
    fx, y, m = ex.segment(int(labels[0]), int(labels[5]), 45)
    assert fx is None and m == 0.0
    tg = Targets(frames=[2, 47], states=[labels[0], labels[5]], labels=["a", "b"], n_frames=50)
    lx = np.linspace(0, 1, 50)[:, None] * np.ones((1, 3))
    ly = np.zeros((50, 3))
    fx, y, matched = ex.trajectory(tg, lx, ly)
    assert matched == 0.0
    np.testing.assert_allclose(fx, lx, atol=1e-6)


def test_compiled_segment_equals_the_numpy_reference():
    space, x, labels = _periodic_space()
    rng = np.random.default_rng(0)
    space.Y = space.Y + rng.normal(scale=0.05, size=space.Y.shape)  # break ties between windows
    ex = TransitionExemplars(max_windows=16).fit(space, space.centres)
    for a, b, n in [(0, 5, 10), (3, 9, 7), (12, 2, 12)]:
        f1, y1, m1 = ex.segment(a, b, n)
        f2, y2, m2 = ex.segment_numpy(a, b, n)
        np.testing.assert_allclose(f1, f2, atol=1e-5)
        np.testing.assert_allclose(y1, y2, atol=1e-5)
        assert m1 == np.float64(m2) or abs(m1 - m2) < 1e-6


def test_trajectory_passes_through_the_targets_and_carries_the_recorded_bulge():
    space, x, labels = _periodic_space()
    ex = TransitionExemplars().fit(space, space.centres)
    tg = Targets(frames=[0, 10, 20], states=[labels[0], labels[10], labels[20]], labels=["a", "b", "c"], n_frames=21)
    # lines between target shapes that are *not* the windows' end frames (offset by 0.4)
    ends = np.stack([x[0], x[10], x[20]]) + 0.4
    lx = np.stack([np.interp(np.arange(21), [0, 10, 20], ends[:, j]) for j in range(3)], axis=1)
    ly = np.zeros((21, 3))
    fx, y, matched = ex.trajectory(tg, lx, ly)
    assert matched == 1.0
    np.testing.assert_allclose(fx[[0, 10, 20]], ends, atol=1e-6)  # exactly through the given targets
    # between them: the recorded loop's departure from its chord, shrunk by m / (m + 1)
    _, _, m = ex.segment(int(labels[0]), int(labels[10]), 10)
    chord = np.linspace(x[0], x[10], 11)
    want = lx[:11] + m / (m + 1.0) * (x[:11] - chord)
    np.testing.assert_allclose(fx[:11], want, atol=0.12)
