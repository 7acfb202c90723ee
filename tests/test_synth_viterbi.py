"""Fixed-length Viterbi paths against brute force and against hmmlearn."""

import itertools

import numpy as np
import pytest

from synthesis.markov import TransitionModel, transition_counts
from synthesis.viterbi import chain_path, fixed_length_path, segment_path_numba


def _random_model(K, n_frames, seed, smoothing=0.0):
    rng = np.random.default_rng(seed)
    # a sticky random walk over K states in two sentences
    labels = [0]
    for _ in range(n_frames - 1):
        labels.append((labels[-1] + rng.choice([0, 0, 1, 1, 2, -1])) % K)
    labels = np.array(labels)
    fs = (np.arange(n_frames) >= n_frames // 2).astype(int)
    return TransitionModel(smoothing=smoothing).fit(labels, fs, n_states=K), labels, fs


def _brute_force(P, a, b, n):
    K = P.shape[0]
    best, best_path = -np.inf, None
    for mid in itertools.product(range(K), repeat=n - 1):
        path = (a, *mid, b)
        with np.errstate(divide="ignore"):
            lp = sum(np.log(P[i, j]) for i, j in zip(path[:-1], path[1:]))
        if lp > best:
            best, best_path = lp, path
    return best, best_path


def test_transition_counts_ignore_sentence_boundaries():
    labels = np.array([0, 1, 1, 2, 0, 0])
    fs = np.array([0, 0, 0, 0, 1, 1])
    C = transition_counts(labels, fs, n_states=3).toarray()
    expected = np.zeros((3, 3))
    for j, k in [(0, 1), (1, 1), (1, 2), (0, 0)]:  # 2 -> 0 crosses the boundary
        expected[j, k] += 1
    np.testing.assert_array_equal(C, expected)


def test_smoothed_rows_are_distributions_and_keep_plausible_unseen_transitions():
    m, labels, fs = _random_model(12, 400, 1, smoothing=0.5)
    P = m.dense_transmat()
    np.testing.assert_allclose(P.sum(axis=1), 1.0, atol=1e-12)
    seen = m.counts_.toarray() > 0
    # every seen transition keeps a probability; an unseen two-step transition gets one too
    assert np.all(P[seen] > 0)
    two_step = (seen.astype(int) @ seen.astype(int) > 0) & ~seen
    assert two_step.any() and np.all(P[two_step] > 0)
    # relative frequency ordering is preserved within a row
    C = m.counts_.toarray()
    j = int(np.argmax(C.sum(1)))
    order = np.argsort(C[j][seen[j]])
    assert np.all(np.diff(P[j][seen[j]][order]) >= -1e-12)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_viterbi_equals_brute_force_on_small_graphs(seed, backend):
    m, _, _ = _random_model(5, 200, seed, smoothing=0.3)
    P = m.dense_transmat()
    rng = np.random.default_rng(seed + 10)
    for n in (1, 2, 3, 5):
        a, b = rng.integers(0, 5, 2)
        best, _ = _brute_force(P, int(a), int(b), n)
        r = fixed_length_path(m, int(a), int(b), n, backend=backend)
        if not np.isfinite(best):
            assert r.fallbacks
            continue
        assert r.states.size == n + 1  # exactly n transitions
        assert r.states[0] == a and r.states[-1] == b
        assert r.log_probability == pytest.approx(best, abs=1e-9)
        assert m.log_probability(r.states) == pytest.approx(best, abs=1e-9)


def test_viterbi_equals_hmmlearn_with_endpoint_forcing_emissions():
    hmmlearn = pytest.importorskip("hmmlearn.hmm")
    K = 40
    m, _, _ = _random_model(K, 3000, 7, smoothing=0.2)
    P = m.dense_transmat()
    rng = np.random.default_rng(3)
    for _ in range(4):
        a, b = (int(x) for x in rng.integers(0, K, 2))
        n = int(rng.integers(15, 30))
        # symbols: 0 "anything", 1 "the end state", 2 filler; every state emits 0 with 1/2,
        # only b emits 1, so the observation 0...0 1 forces the start (startprob) and the end.
        emis = np.tile([0.5, 0.0, 0.5], (K, 1))
        emis[b] = [0.5, 0.5, 0.0]
        h = hmmlearn.CategoricalHMM(n_components=K, init_params="", params="")
        h.n_features = 3
        h.startprob_ = np.eye(K)[a]
        h.transmat_ = P
        h.emissionprob_ = emis
        obs = np.zeros((n + 1, 1), int)
        obs[-1] = 1
        with np.errstate(divide="ignore"):
            ref_logp, ref_path = h.decode(obs, algorithm="viterbi")
        ours = fixed_length_path(m, a, b, n)
        assert ours.states[0] == a and ours.states[-1] == b and ours.states.size == n + 1
        # remove the emission factor (1/2 per frame) from hmmlearn's figure
        assert ours.log_probability == pytest.approx(ref_logp - (n + 1) * np.log(0.5), abs=1e-7)
        assert m.log_probability(ref_path) == pytest.approx(ours.log_probability, abs=1e-7)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_chain_path_hits_every_target_on_its_frame(backend):
    m, labels, _ = _random_model(20, 2000, 4, smoothing=0.5)
    frames = np.array([3, 9, 17, 22, 30])
    states = labels[[100, 108, 116, 121, 129]]
    r = chain_path(m, states, frames, 40, backend=backend)
    ref = chain_path(m, states, frames, 40, backend="numpy")
    assert r.log_probability == pytest.approx(ref.log_probability, abs=1e-9)
    assert r.states.size == 40
    np.testing.assert_array_equal(r.states[frames], states)
    assert not r.fallbacks
    assert m.log_probability(r.states) == pytest.approx(r.log_probability, abs=1e-8)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_unreachable_target_falls_back_to_nearest_reachable_state(backend):
    # a chain 0 -> 1 -> 2 -> 3 -> 4 with self-loops: 4 is 4 steps from 0
    labels = np.array([0, 0, 1, 1, 2, 2, 3, 3, 4, 4])
    m = TransitionModel(smoothing=0.0).fit(labels, n_states=5)
    centres = np.arange(5.0)[:, None]
    r = chain_path(m, [0, 4], [0, 2], 3, centres=centres, backend=backend)
    assert r.fallbacks and r.fallbacks[0]["target"] == 4 and r.fallbacks[0]["reached"] == 2
    # the segment runs to the nearest reachable state (2), the path is at the target on its frame
    np.testing.assert_array_equal(r.states, [0, 1, 4])
    # and the next segment starts from the target, not from where the fallback got to
    r = chain_path(m, [0, 4, 4], [0, 2, 4], 5, centres=centres, backend=backend)
    assert len(r.fallbacks) == 1
    np.testing.assert_array_equal(r.states, [0, 1, 4, 4, 4])
    # the log-probability is that of the path's transitions other than the jump 1 -> 4
    want = m.log_probability([0, 1]) + m.log_probability([4, 4, 4])
    assert r.log_probability == pytest.approx(want, abs=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_corridor_segment_kernel_equals_brute_force(seed):
    m, _, _ = _random_model(5, 200, seed, smoothing=0.0)
    P = m.dense_transmat()
    rng = np.random.default_rng(seed + 20)
    for n in (1, 2, 3, 5):
        a, b = (int(x) for x in rng.integers(0, 5, 2))
        best, _ = _brute_force(P, a, b, n)
        r = segment_path_numba(m, a, b, n)
        if not np.isfinite(best):
            assert r is None
            continue
        states, lp = r
        assert states.size == n + 1 and states[0] == a and states[-1] == b
        assert lp == pytest.approx(best, abs=1e-9)


def test_corridor_segment_kernel_equals_full_forward_pass_on_a_large_sparse_graph():
    # 400 states, few edges each: the corridor between a and b is a small part of the graph
    m, labels, _ = _random_model(400, 6000, 5, smoothing=0.05)
    rng = np.random.default_rng(8)
    checked = 0
    for _ in range(30):
        i = int(rng.integers(0, labels.size - 40))
        n = int(rng.integers(3, 30))
        a, b = int(labels[i]), int(labels[i + n])
        ref = fixed_length_path(m, a, b, n, backend="numpy")
        fast = segment_path_numba(m, a, b, n)
        if ref.fallbacks:
            assert fast is None
            continue
        checked += 1
        np.testing.assert_array_equal(fast[0], ref.states)
        assert fast[1] == pytest.approx(ref.log_probability, abs=1e-9)
    assert checked >= 20


def test_compiled_fallback_equals_the_whole_graph_fallback():
    from synthesis.viterbi import fallback_path_numba

    m, labels, _ = _random_model(300, 3000, 11, smoothing=0.0)
    rng = np.random.default_rng(3)
    centres = rng.normal(size=(300, 3))
    checked = 0
    for _ in range(200):
        a, b = (int(x) for x in rng.integers(0, 300, 2))
        n = int(rng.integers(1, 4))
        cost = np.linalg.norm(centres - centres[b], axis=1)
        ref = fixed_length_path(m, a, b, n, backend="numpy", end_cost=cost)
        if not ref.fallbacks:
            continue
        checked += 1
        states, lp, reached = fallback_path_numba(m, a, n, cost)
        assert reached == ref.fallbacks[0]["reached"] and states[0] == a and states.size == n + 1
        assert lp == pytest.approx(ref.log_probability, abs=1e-9)
        assert m.log_probability(states) == pytest.approx(lp, abs=1e-9)
    assert checked >= 20


def test_reachable_within_equals_powers_of_the_adjacency():
    from synthesis.viterbi import reachable_within

    m, _, _ = _random_model(60, 400, 4, smoothing=0.0)
    A = (m.dense_transmat() > 0).astype(int)
    for s in (0, 7, 31):
        R = np.zeros(60, int)
        R[s] = 1
        for n in range(5):
            np.testing.assert_array_equal(reachable_within(m, s, n), R > 0)
            R = R + R @ A


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_targets_outside_the_model_are_a_one_line_error(backend):
    from lipcap.errors import LipcapError
    from synthesis.viterbi import fallback_path_numba, reachable_within

    m, _, _ = _random_model(10, 200, 2, smoothing=0.05)
    for bad in ([0, 10], [-1, 3]):
        with pytest.raises(LipcapError, match="state"):
            chain_path(m, bad, [0, 4], 6, backend=backend)
    with pytest.raises(LipcapError, match="state"):
        reachable_within(m, -3, 2)
    with pytest.raises(LipcapError, match="state"):
        fallback_path_numba(m, 12, 2, np.zeros(10))


def test_the_fallback_takes_the_nearest_reachable_state_however_improbable():
    # 0 -> 1 is likely, 0 -> 2 rare; 3 is out of reach in 1 step; 2 is nearer 3 than 1 is, by
    # 1e-6 only (a cost-times-a-million score would take the more probable 1)
    labels = np.array([0, 1] * 50 + [0, 2] + [2, 3] * 2)
    m = TransitionModel(smoothing=0.0).fit(labels, n_states=4)
    centres = np.array([[0.0], [2.0 + 2e-6], [2.0 + 1e-6], [2.0]])
    for backend in ("numpy", "numba"):
        r = chain_path(m, [0, 3], [0, 1], 2, centres=centres, backend=backend)
        assert r.fallbacks[0]["reached"] == 2, backend


def test_corridor_kernel_equals_the_forward_pass_where_hundreds_of_states_are_reached():
    from synthesis.viterbi import reachable_within

    # 600 states visited in random order: each has some 30 successors, so after two steps more
    # than 256 states are active (the kernel then orders them by a scan rather than a sort)
    rng = np.random.default_rng(12)
    labels = rng.integers(0, 600, 20000)
    m = TransitionModel(smoothing=0.05).fit(labels, n_states=600)
    assert reachable_within(m, int(labels[0]), 2).sum() > 256
    for _ in range(12):
        a, b = (int(x) for x in rng.integers(0, 600, 2))
        n = int(rng.integers(3, 9))
        ref = fixed_length_path(m, a, b, n, backend="numpy")
        fast = segment_path_numba(m, a, b, n)
        assert not ref.fallbacks
        np.testing.assert_array_equal(fast[0], ref.states)
        assert fast[1] == pytest.approx(ref.log_probability, abs=1e-9)
    # every path equally probable (each state has 20 successors, each transition seen once):
    # the path is decided by the tie rule alone, which the scan must keep
    succ = rng.integers(0, 600, (600, 20))
    labels = np.stack([np.repeat(np.arange(600), 20), succ.ravel()], axis=1).ravel()
    m = TransitionModel(smoothing=0.0).fit(labels, np.repeat(np.arange(labels.size // 2), 2), n_states=600)
    checked = 0
    for _ in range(20):
        a, b = (int(x) for x in rng.integers(0, 600, 2))
        n = int(rng.integers(3, 7))
        ref = fixed_length_path(m, a, b, n, backend="numpy")
        fast = segment_path_numba(m, a, b, n)
        if ref.fallbacks:
            assert fast is None
            continue
        checked += 1
        np.testing.assert_array_equal(fast[0], ref.states)
    assert checked >= 10
