"""The barycentric inverse map from Y back to X and to meshes."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from synthesis.inverse import DelaunayInverseMap, NeighbourSimplexMap, apply_weights, convex_weights


def _tet_volume(p0, p1, p2, p3):
    return abs(np.dot(p0 - p3, np.cross(p1 - p3, p2 - p3))) / 6.0


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(0)
    Y = rng.normal(size=(400, 5))
    F = rng.normal(size=(400, 30, 3)).astype(np.float32)  # "frames" attached to each point
    return Y, F


def test_delaunay_map_reproduces_every_training_frame_at_its_own_point(cloud):
    Y, F = cloud
    m = DelaunayInverseMap(n_dims=3).fit(Y)
    out = m.transform(Y, F)
    np.testing.assert_array_equal(out, F)


def test_barycentric_weights_equal_the_papers_volume_ratios(cloud):
    Y, _ = cloud
    m = DelaunayInverseMap(n_dims=3).fit(Y)
    rng = np.random.default_rng(1)
    Q = rng.uniform(-0.5, 0.5, size=(50, 3))
    idx, w, inside = m.weights(Q)
    assert inside.all()
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    for q, i, b in zip(Q, idx, w):
        P = Y[i[:4], :3]
        V = _tet_volume(*P)
        ratios = [_tet_volume(*(q if r == c else P[r] for r in range(4))) / V for c in range(4)]
        np.testing.assert_allclose(b[:4], ratios, atol=1e-9)
        np.testing.assert_allclose(b[:4] @ P, q, atol=1e-9)


def test_points_outside_the_hull_map_to_the_nearest_part_of_the_neighbours_hull(cloud):
    Y, F = cloud
    m = DelaunayInverseMap(n_dims=3).fit(Y)
    far = np.array([[10.0, 0, 0], [0, -9, 0]])
    idx, w, inside = m.weights(far)
    assert not inside.any()
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-9)
    # the combination lies on the hull of the training points, no further out than its extreme point
    comb = np.einsum("mk,mkd->md", w, Y[idx, :3])
    hull = ConvexHull(Y[:, :3])
    eq = hull.equations
    assert np.all(comb @ eq[:, :3].T + eq[:, 3] <= 1e-6)
    assert comb[0, 0] == pytest.approx(Y[:, 0].max(), abs=0.35)


def test_convex_weights_give_barycentric_coordinates_inside_a_simplex():
    P = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    q = np.array([0.2, 0.3, 0.1])
    w = convex_weights(P, q, ridge=0.0)
    np.testing.assert_allclose(w, [0.4, 0.2, 0.3, 0.1], atol=1e-6)


def test_neighbour_simplex_map_in_five_dimensions(cloud):
    Y, F = cloud
    m = NeighbourSimplexMap(n_dims=5).fit(Y)
    np.testing.assert_array_equal(m.transform(Y[:50], F), F[:50])
    rng = np.random.default_rng(2)
    Q = Y[rng.integers(0, 400, 30)] * 0.7 + Y[rng.integers(0, 400, 30)] * 0.3
    idx, w, _ = m.weights(Q)
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-9)
    # a linear function of Y is reproduced wherever the query is inside its neighbours' hull
    a = rng.normal(size=5)
    _, _, inside = m.weights(Q)
    vals = Y @ a
    est = apply_weights(idx, w, vals)
    assert inside.sum() >= 10
    np.testing.assert_allclose(est[inside], Q[inside] @ a, atol=1e-4)


def test_apply_weights_reads_each_row_once_through_a_callable():
    vals = np.arange(20.0).reshape(10, 2)
    seen = []

    def rows(ix):
        seen.append(np.array(ix))
        return vals[ix]

    idx = np.array([[1, 2], [2, 3]])
    w = np.array([[0.5, 0.5], [0.25, 0.75]])
    out = apply_weights(idx, w, rows)
    np.testing.assert_allclose(out, [0.5 * vals[1] + 0.5 * vals[2], 0.25 * vals[2] + 0.75 * vals[3]])
    assert len(seen) == 1 and sorted(seen[0]) == [1, 2, 3]


def test_batched_convex_weights_match_scipy_nnls():
    from synthesis.inverse import convex_weights_batch

    rng = np.random.default_rng(5)
    P = rng.normal(size=(40, 12, 6))
    Q = rng.normal(size=(40, 6)) * 0.6
    wb = convex_weights_batch(P, Q)
    assert (wb >= 0).all()
    np.testing.assert_allclose(wb.sum(1), 1.0, atol=1e-12)
    for i in range(40):
        wr = convex_weights(P[i], Q[i])
        # same nearest point of the hull (the objective's minimiser in Y), whatever the weights
        np.testing.assert_allclose(wb[i] @ P[i], wr @ P[i], atol=2e-3)
