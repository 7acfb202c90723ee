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

__all__ = ["DelaunayInverseMap", "NeighbourSimplexMap", "convex_weights", "convex_weights_batch", "apply_weights"]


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


def _project_simplex(V):
    """Euclidean projection of every row of ``V`` onto the probability simplex (sort-based)."""
    m, k = V.shape
    U = -np.sort(-V, axis=1)
    css = np.cumsum(U, axis=1) - 1.0
    ind = np.arange(1, k + 1)
    cond = U - css / ind > 0
    rho = k - 1 - np.argmax(cond[:, ::-1], axis=1)
    theta = css[np.arange(m), rho] / (rho + 1)
    return np.maximum(V - theta[:, None], 0.0)


_FISTA = None


def _fista_kernel():
    """Compiled FISTA over the simplex for a batch of small quadratic problems."""
    global _FISTA
    if _FISTA is None:
        import numba

        @numba.njit(cache=True, nogil=True)
        def fista(G, L, n_iter):  # pragma: no cover - compiled
            m, k, _ = G.shape
            W = np.zeros((m, k))
            w = np.zeros(k)
            z = np.zeros(k)
            v = np.zeros(k)
            u = np.zeros(k)
            for i in range(m):
                w[:] = 0.0
                w[0] = 1.0
                z[:] = w
                tk = 1.0
                for _ in range(n_iter):
                    for a in range(k):
                        g = 0.0
                        for b in range(k):
                            g += G[i, a, b] * z[b]
                        v[a] = z[a] - g / L[i]
                    # projection of v onto the simplex (sort-based)
                    for a in range(k):  # insertion sort, descending
                        x = v[a]
                        b = a - 1
                        while b >= 0 and u[b] < x:
                            u[b + 1] = u[b]
                            b -= 1
                        u[b + 1] = x
                    css = 0.0
                    theta = 0.0
                    for a in range(k):
                        css += u[a]
                        t = (css - 1.0) / (a + 1)
                        if u[a] - t > 0:
                            theta = t
                    tk1 = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * tk * tk))
                    for a in range(k):
                        wn = v[a] - theta
                        if wn < 0.0:
                            wn = 0.0
                        z[a] = wn + ((tk - 1.0) / tk1) * (wn - w[a])
                        w[a] = wn
                    tk = tk1
                W[i] = w
            return W

        _FISTA = fista
    return _FISTA


def convex_weights_batch(points, queries, *, ridge=1e-6, n_iter=300):
    """:func:`convex_weights` for many queries at once, vectorised.

    Parameters
    ----------
    points : array [m, k, d]
        The candidate points of each query.
    queries : array [m, d]
    ridge : float
    n_iter : int
        Iterations of the accelerated projected gradient (FISTA) over the
        simplex; the support it finds is then solved exactly (equality
        constrained least squares on the support, batched), which is kept
        wherever it stays non-negative.

    Returns
    -------
    w : ndarray [m, k], rows non-negative and summing to one

    Notes
    -----
    Written here (FISTA with the sort-based simplex projection of Duchi et
    al. 2008, compiled with numba) because SciPy's ``nnls`` solves one
    problem per call from Python, too slow per frame for real-time synthesis.
    """
    P = np.asarray(points, np.float64)
    q = np.asarray(queries, np.float64)
    m, k, d = P.shape
    A = P - q[:, None, :]  # [m, k, d]: w @ A[i] is the residual
    dist = np.linalg.norm(A, axis=2)
    scale = np.maximum(dist.max(axis=1), 1e-12)
    A = A / scale[:, None, None]
    dn = dist / scale[:, None]
    G = np.einsum("mkd,mjd->mkj", A, A)
    G[:, np.arange(k), np.arange(k)] += ridge * dn ** 2
    L = np.maximum(np.abs(G).sum(axis=2).max(axis=1), 1e-12)  # Gershgorin bound on the largest eigenvalue
    w = _fista_kernel()(G, L, int(n_iter))
    # exact solve on the support: [G 1; 1' 0] [w; mu] = [0; 1], off-support w = 0
    sup = w > 1e-9
    M = np.zeros((m, k + 1, k + 1))
    M[:, :k, :k] = G
    M[:, :k, k] = 1.0
    M[:, k, :k] = 1.0
    off = ~sup
    r, c = np.nonzero(off)
    M[r, c, :] = 0.0
    M[r, :, c] = 0.0
    M[r, c, c] = 1.0
    rhs = np.zeros((m, k + 1))
    rhs[:, k] = 1.0
    try:
        sol = np.linalg.solve(M, rhs[..., None])[..., 0][:, :k]
    except np.linalg.LinAlgError:
        sol = np.full((m, k), -1.0)
    good = np.isfinite(sol).all(axis=1) & (sol >= -1e-12).all(axis=1)
    sol = np.clip(sol, 0.0, None)
    w[good] = sol[good] / sol[good].sum(axis=1, keepdims=True)
    return w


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
    import scipy.sparse as sp

    indices = np.asarray(indices)
    weights = np.asarray(weights)
    used = weights != 0
    uniq, inv = np.unique(indices[used], return_inverse=True)
    rows = values(uniq) if callable(values) else np.asarray(values)[uniq]
    rows = np.asarray(rows)
    dt = np.float64 if rows.dtype == np.float64 else np.float32
    r, _ = np.nonzero(used)
    W = sp.csr_matrix((weights[used].astype(dt), (r, inv.ravel())), shape=(indices.shape[0], uniq.size))
    flat = rows.reshape(uniq.size, -1).astype(dt, copy=False)
    return np.asarray(W @ flat).reshape((indices.shape[0],) + rows.shape[1:])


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
            idx[out, :k] = nn
            w[out, :k] = convex_weights_batch(self.points_[nn], Q[out])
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
        P = self.points_[nn]
        w = convex_weights_batch(P, Q, ridge=self.ridge)
        res = np.linalg.norm(np.einsum("mk,mkd->md", w, P) - Q, axis=1)
        inside = res <= 1e-6 * (1 + np.linalg.norm(Q, axis=1))
        idx, w = self._snap(Q, nn.astype(np.int64), w)
        return idx, w, inside
