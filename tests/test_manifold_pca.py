"""Out-of-core PCA (EM-PCA and subspace iteration) against scikit-learn's dense PCA."""

import numpy as np
import pytest
from sklearn.decomposition import PCA

from manifold.empca import as_blocks, em_pca, principal_angles, subspace_pca
from manifold.gmatrix import n_holding


def _data(n=700, d=240, rank=12, seed=0):
    rng = np.random.default_rng(seed)
    scales = 30.0 * 0.6 ** np.arange(rank)
    Z = rng.standard_normal((n, rank)) * scales
    W = np.linalg.qr(rng.standard_normal((d, rank)))[0].T
    return (Z @ W + 0.05 * rng.standard_normal((n, d)) + 7.0).astype(np.float32)


@pytest.mark.parametrize("fn", [em_pca, subspace_pca], ids=["em", "subspace"])
def test_principal_angles_against_sklearn_below_1e_3_rad(fn):
    X = _data()
    ref = PCA(40, svd_solver="full").fit(X.astype(np.float64))
    m = n_holding(ref.explained_variance_, 0.99)
    res = fn(as_blocks(X, block_size=128, mean=X.mean(0, dtype=np.float64)), 40)
    ang = principal_angles(res.components[:m], ref.components_[:m])
    assert m >= 5
    assert ang.max() < 1e-3
    # each of those components individually, up to sign
    cos = np.abs(np.sum(res.components[:m] * ref.components_[:m], axis=1))
    assert np.all(np.arccos(np.minimum(cos, 1.0)) < 1e-3)
    np.testing.assert_allclose(res.explained_variance[:m], ref.explained_variance_[:m], rtol=1e-4)


def test_projections_and_total_variance_match_dense_reference():
    X = _data(seed=1)
    mean = X.mean(0, dtype=np.float64)
    res = em_pca(as_blocks(X, block_size=100, mean=mean), 20)
    Xc = X.astype(np.float64) - mean
    np.testing.assert_allclose(res.projections, Xc @ res.components.T, rtol=0, atol=1e-4 * np.abs(res.projections).max())
    assert res.total_variance == pytest.approx(Xc.var(0, ddof=1).sum(), rel=1e-5)
    assert res.converged


def test_components_orthonormal_and_sorted_by_variance():
    X = _data(seed=2)
    res = subspace_pca(as_blocks(X, mean=X.mean(0, dtype=np.float64)), 30)
    np.testing.assert_allclose(res.components @ res.components.T, np.eye(30), atol=1e-10)
    assert np.all(np.diff(res.explained_variance) <= 1e-9)


def test_first_power_step_on_uncentred_blocks_equals_centred_product():
    from manifold.empca import FirstPowerStep

    X = _data(seed=3)
    step = FirstPowerStep(X.shape[1], 12, random_state=1)
    for a in range(0, X.shape[0], 100):
        step(a, X[a : a + 100])
    mean = X.mean(0, dtype=np.float64)
    Yc = X.astype(np.float64) - mean
    ref = Yc.T @ (Yc @ step.omega)
    assert np.linalg.norm(step.result(mean) - ref) < 1e-4 * np.linalg.norm(ref)
    res = subspace_pca(as_blocks(X, mean=mean), 10, start=step.result(mean))
    sk = PCA(10, svd_solver="full").fit(X.astype(np.float64))
    assert principal_angles(res.components[:5], sk.components_[:5]).max() < 1e-3
