"""States, transitions and directed geodesics against networkx and brute force."""

import networkx as nx
import numpy as np
import pytest

from lipcap.errors import LipcapError
from manifold.gmatrix import sentence_velocities
from manifold.states import fit_states, geodesic_distances, geodesic_path, transition_counts


def _random_digraph(K=40, p=0.07, seed=0):
    rng = np.random.default_rng(seed)
    A = (rng.random((K, K)) < p).astype(int)
    np.fill_diagonal(A, 1)
    return A


def test_dijkstra_future_and_past_match_networkx():
    A = _random_digraph()
    g = nx.DiGraph([(int(i), int(j)) for i, j in zip(*np.nonzero(A)) if i != j])
    g.add_nodes_from(range(A.shape[0]))
    fut = geodesic_distances(A)
    past = geodesic_distances(A, direction="past")
    for s in range(A.shape[0]):
        ref_f = nx.single_source_shortest_path_length(g, s)
        ref_p = nx.single_source_shortest_path_length(g.reverse(), s)
        for t in range(A.shape[0]):
            assert fut[s, t] == ref_f.get(t, np.inf)
            assert past[s, t] == ref_p.get(t, np.inf)


def test_geodesic_path_has_minimal_length_and_valid_edges():
    A = _random_digraph(seed=3)
    d = geodesic_distances(A)
    s, t = np.unravel_index(np.argmax(np.where(np.isfinite(d), d, -1)), d.shape)
    path = geodesic_path(A, int(s), int(t))
    assert len(path) - 1 == d[s, t]
    assert all(A[a, b] for a, b in zip(path[:-1], path[1:]))


def test_transition_counts_never_cross_sentence_boundary():
    labels = np.array([0, 1, 1, 2, 3, 3, 0, 2])
    sent = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    C = transition_counts(labels, sent, 4)
    ref = np.zeros((4, 4), int)
    for i in range(len(labels) - 1):
        if sent[i] == sent[i + 1]:
            ref[labels[i], labels[i + 1]] += 1
    np.testing.assert_array_equal(C, ref)
    assert C[2, 3] == 0  # the 2 -> 3 step spans the boundary
    assert C.sum() == len(labels) - 2


def test_velocities_never_cross_sentence_boundary():
    X = np.r_[np.arange(5.0), 1000 + np.arange(4.0) * 2][:, None]
    s = np.r_[np.zeros(5, int), np.ones(4, int)]
    V = sentence_velocities(X, s)
    np.testing.assert_array_equal(V[:, 0], [1, 1, 1, 1, 1, 2, 2, 2, 2])
    assert np.all(sentence_velocities(X, np.arange(9))[:, 0] == 0)  # one-frame sentences


def test_fewer_frames_than_states_is_a_one_line_error():
    with pytest.raises(LipcapError, match="cannot form 10 states"):
        fit_states(np.zeros((5, 3)), 10)


def test_kmeans_states_cover_well_separated_clusters():
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]])
    Y = np.repeat(centres, 50, 0) + 0.1 * rng.standard_normal((150, 3))
    labels, c = fit_states(Y, 3)
    for k in range(3):
        assert len(set(labels[k * 50 : (k + 1) * 50])) == 1
    assert np.sort(np.linalg.norm(c, axis=1)).round() .tolist() == [0, 10, 10]
