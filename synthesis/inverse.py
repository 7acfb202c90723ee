"""The inverse map Y -> X -> meshes (paper, section 4.2).

The task space Y is a relative embedding with no formula back to X, so a
point of Y is mapped back as a convex (barycentric) combination of training
frames near it, and the same weights combine their PCA parameters ``F^x`` or
their original (stabilised) frames ``F``.

:class:`DelaunayInverseMap` is the paper's method: a Delaunay
tetrahedralisation of the training points in the first three dimensions of
Y (SciPy/Qhull), and the barycentric coordinates of the enclosing
tetrahedron. :class:`NeighbourSimplexMap` is its equivalent in more
dimensions, where a Delaunay triangulation of tens of thousands of points is
out of reach: the weights of the point of the convex hull of the ``k``
nearest training points that is closest to the query.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import nnls
from scipy.spatial import Delaunay, cKDTree

__all__ = ["DelaunayInverseMap", "NeighbourSimplexMap", "convex_weights", "apply_weights"]


def convex_weights(points, query, *, ridge=1e-6):
    """Non-negative weights summing to one whose combination of ``points`` is nearest ``query``.

    Parameters
    ----------
    points : array [k, d]
    query : array [d]
    ridge : float
        Relative weight of a distance-weighted penalty ``sum (w_i d_i)^2``
        that makes the solution unique and favours the nearest points.

    Returns
    -------
    w : ndarray [k] float64, ``w >= 0``, ``w.sum() == 1``

    Notes
    -----
    Solved as a non-negative least-squares problem (SciPy ``nnls``) with the
    sum-to-one constraint added as a heavily weighted row. When the query
    lies in the convex hull of the points and the points are affinely
    independent, ``w`` are its barycentric coordinates (up to the ridge).
    """
    P = np.asarray(points, np.float64)
    q = np.asarray(query, np.float64)
    k, d = P.shape
    dist = np.linalg.norm(P - q, axis=1)
    scale = max(float(dist.max()), 1e-12)
    big = 1e3
    A = np.vstack([(P - q).T / scale, np.sqrt(ridge) * np.diag(dist / scale), big * np.ones((1, k))])
    b = np.zeros(A.shape[0])
    b[-1] = big
    w, _ = nnls(A, b, maxiter=50 * k)
    s = w.sum()
    return w / s if s > 0 else np.full(k, 1.0 / k)


def apply_weights(indices, weights, values):
    """``sum_j weights[:, j] * values[indices[:, j]]`` for every query row.

    Parameters
    ----------
    indices : int array [m, w]
    weights : array [m, w]
    values : array [N, ...] or callable
        Training rows (e.g. ``F^x`` [N, k]), or a function returning the rows
        for an array of indices (e.g. ``ManifoldModel.frames`` reading the
        stabilised frames [n, V, 3] lazily); each distinct row is read once.

    Returns
    -------
    ndarray [m, ...] float32 (float64 if ``values`` is float64)
    """
    indices = np.asarray(indices)
    weights = np.asarray(weights)
    used = weights != 0
    uniq, inv = np.unique(indices[used], return_inverse=True)
    rows = values(uniq) if callable(values) else np.asarray(values)[uniq]
    rows = np.asarray(rows)
    dt = np.float64 if rows.dtype == np.float64 else np.float32
    W = np.zeros((indices.shape[0], uniq.size), dt)
    r, _ = np.nonzero(used)
    np.add.at(W, (r, inv), weights[used].astype(dt))
    flat = rows.reshape(uniq.size, -1).astype(dt, copy=False)
    return (W @ flat).reshape((indices.shape[0],) + rows.shape[1:])


class _Base:
    def _snap(self, Q, idx, w):
        # a query on a training point returns that frame exactly (coincident
        # training points would otherwise make the choice arbitrary)
        d, nn = self.tree_.query(Q, k=1)
        on = d <= self.snap_tol
        if on.any():
            idx[on] = 0
            w[on] = 0.0
            idx[on, 0] = nn[on]
            w[on, 0] = 1.0
        return idx, w

    def transform(self, Y, values):
        """Map points of Y to combinations of training rows (see :func:`apply_weights`)."""
        idx, w, _ = self.weights(Y)
        return apply_weights(idx, w, values)


class DelaunayInverseMap(_Base):
    """Barycentric inverse map on a Delaunay triangulation of the training points in Y.

    Parameters
    ----------
    n_dims : int, default 3
        Dimensions of Y used (the paper uses the first three).
    n_outside : int, default 8
        Points outside the convex hull of the training points are mapped by
        :func:`convex_weights` on their ``n_outside`` nearest training points
        (the nearest point of those points' convex hull).
    snap_tol : float
        A query within this distance of a training point returns that point.

    Attributes
    ----------
    tri_ : scipy.spatial.Delaunay
    tree_ : scipy.spatial.cKDTree

    Notes
    -----
    SciPy's ``Delaunay.transform`` gives barycentric coordinates by an affine
    solve; they equal the paper's ratios of tetrahedron volumes
    ``B_i = V(p, F_j, F_k, F_l) / V(F_i, F_j, F_k, F_l)``. A training point
    that Qhull leaves out of the triangulation (coincident with another) is
    still returned exactly at its own position by the snapping rule.

    References
    ----------
    The paper, section 4.2, "Calculating the Inverse Mapping".
    """

    def __init__(self, *, n_dims: int = 3, n_outside: int = 8, snap_tol: float = 1e-9):
        self.n_dims = n_dims
        self.n_outside = n_outside
        self.snap_tol = snap_tol

    def fit(self, Y):
        Y = np.asarray(Y, np.float64)[:, : self.n_dims]
        if Y.shape[0] < self.n_dims + 1:
            raise ValueError(f"need at least {self.n_dims + 1} training points")
        self.points_ = Y
        self.tri_ = Delaunay(Y)
        self.tree_ = cKDTree(Y)
        return self

    def weights(self, Y):
        """Training-point indices and barycentric weights for each query.

        Returns
        -------
        indices : ndarray [m, w] int64
        weights : ndarray [m, w] float64, non-negative, rows summing to 1
        inside : ndarray [m] bool
            Whether the query lies in the convex hull of the training points.
        """
        Q = np.atleast_2d(np.asarray(Y, np.float64))[:, : self.n_dims]
        d = self.n_dims
        width = max(d + 1, self.n_outside)
        m = Q.shape[0]
        idx = np.zeros((m, width), np.int64)
        w = np.zeros((m, width))
        s = self.tri_.find_simplex(Q)
        inside = s >= 0
        if inside.any():
            T = self.tri_.transform[s[inside]]
            b = np.einsum("mij,mj->mi", T[:, :d, :], Q[inside] - T[:, d, :])
            bary = np.c_[b, 1.0 - b.sum(axis=1)]
            bary = np.clip(bary, 0.0, None)  # round-off on faces
            bary /= bary.sum(axis=1, keepdims=True)
            idx[inside, : d + 1] = self.tri_.simplices[s[inside]]
            w[inside, : d + 1] = bary
        out = np.flatnonzero(~inside)
        if out.size:
            k = min(self.n_outside, self.points_.shape[0])
            _, nn = self.tree_.query(Q[out], k=k)
            nn = nn.reshape(out.size, k)
            for r, i in enumerate(out):
                idx[i, :k] = nn[r]
                w[i, :k] = convex_weights(self.points_[nn[r]], Q[i])
        idx, w = self._snap(Q, idx, w)
        return idx, w, inside


class NeighbourSimplexMap(_Base):
    """Inverse map in any number of dimensions of Y, on the nearest training points.

    Parameters
    ----------
    n_dims : int, default 8
        Dimensions of Y used.
    n_neighbours : int, optional
        Training points combined per query (``2 * (n_dims + 1)`` by default).
    ridge : float
        See :func:`convex_weights`.
    snap_tol : float

    Notes
    -----
    A Delaunay triangulation of N points in d dimensions has O(N^ceil(d/2))
    simplices, impractical beyond four or five dimensions for a capture of
    tens of thousands of frames. Instead, the weights are those of the point
    nearest the query in the convex hull of its nearest training points: the
    barycentric coordinates of an enclosing simplex of neighbours when there
    is one, the nearest face of that hull when the query lies outside. Written
    here because no library offers a constrained barycentric map of this
    kind; the solve is SciPy's ``nnls``.
    """

    def __init__(self, *, n_dims: int = 8, n_neighbours: int | None = None, ridge: float = 1e-6, snap_tol: float = 1e-9):
        self.n_dims = n_dims
        self.n_neighbours = n_neighbours
        self.ridge = ridge
        self.snap_tol = snap_tol

    def fit(self, Y):
        Y = np.asarray(Y, np.float64)[:, : self.n_dims]
        self.points_ = Y
        self.tree_ = cKDTree(Y)
        self.k_ = min(self.n_neighbours or 2 * (Y.shape[1] + 1), Y.shape[0])
        return self

    def weights(self, Y):
        """Indices [m, k], weights [m, k] (non-negative, rows summing to 1), inside [m]."""
        Q = np.atleast_2d(np.asarray(Y, np.float64))[:, : self.n_dims]
        k = self.k_
        _, nn = self.tree_.query(Q, k=k)
        nn = np.asarray(nn).reshape(Q.shape[0], k)
        w = np.zeros((Q.shape[0], k))
        inside = np.zeros(Q.shape[0], bool)
        for i in range(Q.shape[0]):
            P = self.points_[nn[i]]
            w[i] = convex_weights(P, Q[i], ridge=self.ridge)
            inside[i] = np.linalg.norm(w[i] @ P - Q[i]) <= 1e-6 * (1 + np.linalg.norm(Q[i]))
        idx, w = self._snap(Q, nn.astype(np.int64), w)
        return idx, w, inside
