"""Shared geometry: the least-squares rigid transform between corresponding point sets."""

from __future__ import annotations

import numpy as np

__all__ = ["rigid_fit"]


def rigid_fit(src, dst, *, weights=None) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation taking ``src`` onto ``dst`` (Kabsch).

    Parameters
    ----------
    src : array [m, 3] or [n, m, 3]
        Points, or corresponding points of ``n`` frames.
    dst : array [m, 3]
        The points they correspond to.
    weights : array [m], optional
        Non-negative weight of each correspondence (default: all equal).

    Returns
    -------
    R : ndarray [3, 3] or [n, 3, 3] float64
        Proper rotations (det +1).
    t : ndarray [3] or [n, 3] float64
        Translations, so that ``src @ R.T + t`` is closest to ``dst`` (weighted squared distances).

    Raises
    ------
    ValueError
        ``src`` and ``dst`` are not [m, 3] point sets of one size, or ``weights`` is not [m]
        with a positive sum.

    Notes
    -----
    Batched Kabsch algorithm (SVD of the 3x3 cross-covariance, with the
    reflection fix). Written with batched NumPy because SciPy's
    ``Rotation.align_vectors`` solves one frame per call.

    References
    ----------
    W. Kabsch, "A solution for the best rotation to relate two sets of
    vectors", Acta Cryst. A32 (1976).
    """
    P = np.asarray(src, dtype=np.float64)
    single = P.ndim == 2
    if single:
        P = P[None]
    Q = np.asarray(dst, dtype=np.float64)
    if P.ndim != 3 or P.shape[2] != 3:
        raise ValueError(f"src must be [m, 3] or [n, m, 3] points, not of shape {np.shape(src)}")
    if Q.shape != P.shape[1:]:
        raise ValueError(f"dst must be [m, 3] points matching src {np.shape(src)}, not of shape {np.shape(dst)}")
    w = np.ones(Q.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != Q.shape[:1] or not w.sum() > 0:
        raise ValueError(f"weights must be [{Q.shape[0]}] with a positive sum, not of shape {w.shape}")
    w = w / w.sum()
    pc = np.einsum("m,nmk->nk", w, P)
    qc = w @ Q
    H = np.matmul(np.transpose(P - pc[:, None], (0, 2, 1)), w[:, None] * (Q - qc))
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("nji,nkj->nik", Vt, U)))
    d[d == 0] = 1.0
    Dg = np.zeros((P.shape[0], 3, 3))
    Dg[:, 0, 0] = 1.0
    Dg[:, 1, 1] = 1.0
    Dg[:, 2, 2] = d
    R = np.einsum("nji,njk,nlk->nil", Vt, Dg, U)
    t = qc - np.einsum("nij,nj->ni", R, pc)
    if single:
        return R[0], t[0]
    return R, t
