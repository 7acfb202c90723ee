"""The distance matrix D of G and its PCA (task space) against dense references."""

import numpy as np
import pytest
from scipy.spatial.distance import cdist
from sklearn.decomposition import PCA

from lipcap.errors import LipcapError
from manifold.distance import TaskSpace, distance_matrix, pairwise_distances, procrustes_error


def _g(n=300, seed=0):
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 2 * np.pi, n)
    G = np.c_[np.cos(t), 0.5 * np.sin(t), 0.2 * np.cos(2 * t), 0.1 * rng.standard_normal((n, 3))]
    return G


def test_blockwise_distances_match_cdist():
    G = _g()
    D = distance_matrix(G, block_size=37)
    assert D.dtype == np.float32
    np.testing.assert_allclose(D, cdist(G, G), rtol=1e-6, atol=1e-6)
    assert np.all(np.diag(D) == 0)
    np.testing.assert_allclose(pairwise_distances(G[:10], G[5:50], block_size=3), cdist(G[:10], G[5:50]), atol=1e-6)


def _sign_align(A, B):
    return A * np.sign(np.sum(A * B, axis=0))


def test_pca_of_d_matches_dense_eigendecomposition():
    G = _g()
    ts = TaskSpace(6, method="pca", tol=1e-8).fit(G)
    D = cdist(G, G)
    Dc = D - D.mean(0)
    w, V = np.linalg.eigh(Dc.T @ Dc)
    w, V = w[::-1][:6], V[:, ::-1][:, :6]
    Y_ref = Dc @ V
    n = G.shape[0]
    np.testing.assert_allclose(ts.eigenvalues_, w / (n - 1), rtol=1e-5)
    assert ts.total_variance_ == pytest.approx((Dc**2).sum() / (n - 1), rel=1e-6)
    Y = _sign_align(ts.Y_.astype(np.float64), Y_ref)
    assert np.abs(Y - Y_ref).max() < 1e-4 * np.abs(Y_ref).max()


def test_mds_matches_dense_classical_mds_and_pca_of_g():
    G = _g(seed=1)
    ts = TaskSpace(4, method="mds", tol=1e-8).fit(G)
    D2 = cdist(G, G) ** 2
    n = G.shape[0]
    J = np.eye(n) - 1.0 / n
    w, U = np.linalg.eigh(-0.5 * J @ D2 @ J)
    Y_ref = U[:, ::-1][:, :4] * np.sqrt(w[::-1][:4])
    Y = _sign_align(ts.Y_.astype(np.float64), Y_ref)
    assert np.abs(Y - Y_ref).max() < 1e-4 * np.abs(Y_ref).max()
    # classical MDS of euclidean distances is the PCA of G (scikit-learn), up to signs
    P = PCA(4).fit_transform(G)
    assert np.abs(_sign_align(ts.Y_.astype(np.float64), P) - P).max() < 1e-4 * np.abs(P).max()


@pytest.mark.parametrize("method", ["pca", "mds"])
def test_out_of_sample_projection_of_training_rows_reproduces_embedding(method):
    G = _g(seed=2)
    ts = TaskSpace(5, method=method).fit(G)
    Y = ts.transform(G[[0, 17, 250]])
    ref = ts.Y_[[0, 17, 250]].astype(np.float64)
    assert np.linalg.norm(Y - ref) / np.linalg.norm(ref) < 1e-6


def test_landmark_embedding_approaches_exact_embedding():
    G = _g(n=800, seed=3)
    exact = TaskSpace(3).fit(G).Y_
    errs = [procrustes_error(TaskSpace(3, landmarks=m, random_state=1).fit(G).Y_, exact) for m in (40, 400)]
    assert errs[1] < 0.05
    assert errs[1] < errs[0]
    lm = TaskSpace(3, method="mds", landmarks=200).fit(G)  # landmark MDS
    assert procrustes_error(lm.Y_, TaskSpace(3, method="mds").fit(G).Y_) < 0.05


def test_task_space_rejects_bad_input():
    with pytest.raises(ValueError, match="method"):  # API misuse: a parameter, not a file
        TaskSpace(3, method="isomap")
    ts = TaskSpace(3).fit(_g(n=50))
    with pytest.raises(LipcapError, match="columns"):
        ts.transform(np.zeros((2, 4)))
