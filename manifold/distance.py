"""The distance matrix D of G and its PCA: the task space Y (paper, section 3.1).

The paper forms ``D_ij = |G_i - G_j|`` (euclidean) and decomposes D "using
another iteration of PCA". Two readings are implemented:

``method="pca"`` (default, the paper's wording)
    PCA of the rows of D: every frame is described by its vector of distances
    to all training frames; these row vectors are centred by the column means
    ``m`` of D and projected on the leading eigenvectors V of the covariance
    ``Dc^T Dc / (n - 1)`` with ``Dc = J D`` (J the centring matrix). A
    frame's task-space coordinates are ``y = (d - m) V`` for its distance row
    ``d``. Because distances (not squared distances) enter, Y is a *nonlinear*
    function of G: this is what bends the shape+velocity cloud into the
    paraboloid the paper shows.
``method="mds"``
    Classical metric MDS / principal coordinates (Gower 1966) of the
    double-centred squared distances ``B = -1/2 J (D o D) J``. For euclidean
    distances this reproduces a PCA of G itself (a rotation of G), so it is
    linear in G; it is offered for comparison (the paper's footnote 2).

Both are computed without ever holding D in float64: D is built in row
blocks (Gram trick ``|g_i|^2 + |g_j|^2 - 2 g_i . g_j`` in float64 BLAS, then
stored in float32, 3.3 GB at 28,800 frames) and the leading eigenpairs are
found by block subspace iteration over matrix products with D.

With ``landmarks=M`` only the distances to M training frames drawn uniformly
at random are used, held out of core (a memory-mapped scratch file, filled
and read by the block tasks of :mod:`manifold.blocks`): for ``pca`` the rows of the N x M matrix are used as the
features (column sampling: ``Dc Dc^T ~ (N/M) Dc_L Dc_L^T``, so the scores are
scaled by ``sqrt(N/M)``; Nystrom-type approximation); for ``mds`` it is
landmark MDS (de Silva and Tenenbaum 2004). Memory and time grow as N x M.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.linalg import orthogonal_procrustes
from tqdm import tqdm

from lipcap.errors import LipcapError

from ._blas import eigh, qr, single_thread

__all__ = ["pairwise_distances", "distance_matrix", "top_eigenpairs", "TaskSpace", "procrustes_error"]


_KERNEL = None


def _distance_kernel():
    import numba

    @numba.njit(cache=True, nogil=True)
    def kernel(A, Bt, sa, sb, out, colsum):
        # out[i, j] = sqrt(max(|a_i|^2 + |b_j|^2 - 2 a_i.b_j, 0)) in float64 arithmetic,
        # written once in out's dtype; colsum[j] += out[i, j]; returns sum of out^2.
        # G has few columns (2 n_x), so the products are formed here, row by row
        # with the inner loops over j (SIMD), rather than by BLAS: one pass over the
        # output and no float64 temporary block.
        n, d = A.shape
        m = Bt.shape[1]
        row = np.empty(m)
        sq = 0.0
        for i in range(n):
            for j in range(m):
                row[j] = sa[i] + sb[j]
            for k in range(d):
                c = -2.0 * A[i, k]
                for j in range(m):
                    row[j] += c * Bt[k, j]
            for j in range(m):
                d2 = row[j]
                out[i, j] = np.sqrt(d2) if d2 > 0.0 else 0.0
            for j in range(m):
                w = np.float64(out[i, j])
                colsum[j] += w
                sq += w * w
        return sq

    return kernel


def pairwise_distances(A, B, *, block_size: int = 1024, out=None, dtype=np.float32, progress: bool = False,
                       desc: str = "distances", stats: bool = False):
    """Euclidean distances between the rows of A [n, d] and B [m, d], in blocks.

    Computed in float64 with the Gram identity ``|a|^2 + |b|^2 - 2 a.b`` (a
    numba kernel, one pass over the output) and stored as ``dtype`` (float32
    by default).

    Returns
    -------
    out : ndarray [n, m]
    colmean, sumsq : ndarray [m] float64, float
        Only with ``stats``: the column means and the sum of squares of the
        stored values, accumulated in float64 in the same pass.
    """
    global _KERNEL
    if _KERNEL is None:
        _KERNEL = _distance_kernel()
    A = np.ascontiguousarray(A, np.float64)
    B = np.ascontiguousarray(B, np.float64)
    if out is None:
        out = np.empty((A.shape[0], B.shape[0]), dtype)
    bsq = np.einsum("ij,ij->i", B, B)
    Bt = np.ascontiguousarray(B.T)
    colsum = np.zeros(B.shape[0])
    sumsq = 0.0
    with tqdm(total=A.shape[0], desc=desc, unit="row", disable=None if progress else True, leave=False) as bar:
        for a in range(0, A.shape[0], block_size):
            Ab = A[a : a + block_size]
            sumsq += _KERNEL(Ab, Bt, np.einsum("ij,ij->i", Ab, Ab), bsq, out[a : a + Ab.shape[0]], colsum)
            bar.update(Ab.shape[0])
    if stats:
        return out, colsum / max(A.shape[0], 1), sumsq
    return out


def distance_matrix(G, *, block_size: int = 1024, progress: bool = False, stats: bool = False):
    """The symmetric n x n euclidean distance matrix of the rows of G, float32.

    With ``stats`` also its column means and sum of squares (see
    :func:`pairwise_distances`). The Gram identity leaves rounding residue
    on the diagonal; it is set to exactly 0 and the statistics corrected.
    """
    D, colmean, sumsq = pairwise_distances(G, G, block_size=block_size, progress=progress, desc="distance matrix",
                                           stats=True)
    diag = np.diagonal(D).astype(np.float64).copy()
    np.fill_diagonal(D, 0.0)
    n = D.shape[0]
    colmean = colmean - diag / max(n, 1)
    sumsq = sumsq - float(diag @ diag)
    return (D, colmean, sumsq) if stats else D


def top_eigenpairs(matmat, n: int, k: int, *, oversamples: int = 10, max_iter: int = 200, tol: float = 1e-10,
                   random_state=0, start=None, progress: bool = False):
    """Leading eigenpairs of a symmetric positive semi-definite operator.

    Parameters
    ----------
    matmat : callable
        ``matmat(X [n, p] float64) -> A X [n, p]``.
    n, k : int
        Size of A and number of eigenpairs.
    tol : float
        Stop when the residuals ``|A v - lambda v|`` of the k leading Ritz pairs
        are all below ``tol * lambda_1``.
    start : array [n, q], optional
        A starting block (a warm start); completed with random columns.

    Returns
    -------
    w : ndarray [k] (decreasing), V : ndarray [n, k] orthonormal
    n_iter : int

    Notes
    -----
    Block subspace iteration with Rayleigh-Ritz at every step (Saad,
    "Numerical methods for large eigenvalue problems", ch. 5), one block
    product per iteration; used instead of ARPACK (``eigsh``) because a block
    product with the 3.3 GB matrix D costs about what a single vector does.
    """
    k = int(min(k, n))
    p = int(min(n, k + oversamples))
    rng = np.random.default_rng(random_state)
    X0 = rng.standard_normal((n, p))
    if start is not None:
        q = min(p, start.shape[1])
        X0[:, :q] = start[:, :q] / np.linalg.norm(start[:, :q], axis=0)
    Q, _ = qr(X0)
    AQ = matmat(Q)
    w = V = None
    it = 0
    with tqdm(total=max_iter, desc="task-space eigenvectors", disable=None if progress else True, leave=False) as bar:
        for it in range(1, max_iter + 1):
            T = Q.T @ AQ
            T = 0.5 * (T + T.T)
            w, W = eigh(T)
            order = np.argsort(w)[::-1]
            w, W = w[order], W[:, order]
            V = Q @ W
            AV = AQ @ W
            res = np.linalg.norm(AV[:, :k] - V[:, :k] * w[:k], axis=0)
            bar.update(1)
            if res.max() <= tol * max(abs(w[0]), 1e-300) or it == max_iter:
                break
            Q, _ = qr(AV)
            AQ = matmat(Q)
    return w[:k], V[:, :k], it


def procrustes_error(Y_approx, Y_exact):
    """Relative Frobenius error of ``Y_approx`` after the best orthogonal alignment to ``Y_exact``."""
    A = np.asarray(Y_approx, np.float64)
    B = np.asarray(Y_exact, np.float64)
    A = A - A.mean(0)
    B = B - B.mean(0)
    with single_thread():
        R, _ = orthogonal_procrustes(A, B)
    return float(np.linalg.norm(A @ R - B) / max(np.linalg.norm(B), 1e-300))


class TaskSpace:
    """PCA of the distance matrix of G, with out-of-sample projection.

    Parameters
    ----------
    n_components : int
        Dimensions of Y kept.
    method : {"pca", "mds"}
        See the module notes.
    landmarks : int, optional
        Use distances to this many training frames only.
    block_size, tol, random_state, progress
        Options of the blockwise computation and the eigensolver.
    warm_start_landmarks : int
        For ``pca`` on more than 4x this many frames, the eigensolver starts
        from ``D J Y_L`` with ``Y_L`` the landmark embedding on this many
        landmarks (one product with D instead of several iterations).
    block_rows : int
        Landmarks: training rows per block task (:mod:`manifold.blocks`).
    scratch_dir : path, optional
        Landmarks: where the n x M distances are memory-mapped (a temporary
        subfolder, removed after :meth:`fit`; the system's temporary folder
        by default).
    executor : concurrent.futures.Executor, optional
        Landmarks: runs the block tasks (all in this process by default).

    Attributes
    ----------
    reference_ : ndarray [m, dG] float64
        The training rows of G distances are measured to (all, or the landmarks).
    landmark_index_ : ndarray [m] int64 or None
    centre_ : ndarray [m] float64
        Column means of D (``pca``) or of D o D (``mds``).
    basis_ : ndarray [m, n_components] float64
        ``y = (d ** power_ - centre_) @ basis_``.
    power_ : int
        1 for ``pca``, 2 for ``mds``.
    eigenvalues_ : ndarray [n_components]
        Variance of Y along each axis.
    total_variance_ : float
        Total variance of the decomposed matrix (the denominator of
        ``explained_variance_ratio_``).
    explained_variance_ratio_ : ndarray [n_components]
    Y_ : ndarray [n, n_components] float32
        Training coordinates.
    n_iter_ : int
    """

    def __init__(self, n_components: int = 10, *, method: str = "pca", landmarks: int | None = None,
                 block_size: int = 1024, tol: float = 1e-5, max_iter: int = 100, warm_start_landmarks: int = 1000,
                 random_state=0, progress: bool = False, block_rows: int = 8192, scratch_dir=None, executor=None):
        if method not in ("pca", "mds"):
            raise ValueError(f"method: unknown task-space method {method!r} (use 'pca' or 'mds')")
        self.n_components = int(n_components)
        self.method = method
        self.landmarks = None if not landmarks else int(landmarks)
        self.block_size = int(block_size)
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.warm_start_landmarks = int(warm_start_landmarks)
        self.random_state = random_state
        self.progress = progress
        self.block_rows = int(block_rows)
        self.scratch_dir = scratch_dir
        self.executor = executor

    def fit(self, G, *, keep_distances: bool = False):
        """Fit on the training rows of G [n, dG]; ``Y_`` holds their coordinates."""
        G = np.asarray(G, np.float64)
        n = G.shape[0]
        if n < 3:
            raise LipcapError(f"the task space needs at least 3 frames, got {n}")
        k = min(self.n_components, n - 1)
        self.power_ = 1 if self.method == "pca" else 2
        self.distances_ = None
        if self.landmarks is None or self.landmarks >= n:
            self.landmark_index_ = None
            self._fit_exact(G, k, keep_distances)
        else:
            if self.landmarks <= k:
                raise ValueError(f"landmarks = {self.landmarks}: must exceed the task-space dimensions ({k}) "
                                 f"(option task_space.landmarks)")
            rng = np.random.default_rng(self.random_state)
            self.landmark_index_ = np.sort(rng.choice(n, self.landmarks, replace=False))
            self._fit_landmarks(G, k)
        self.explained_variance_ratio_ = self.eigenvalues_ / max(self.total_variance_, 1e-300)
        return self

    def _fit_exact(self, G, k, keep):
        n = G.shape[0]
        D, m, sq = distance_matrix(G, block_size=self.block_size, progress=self.progress, stats=True)
        self.reference_ = G
        if self.method == "pca":

            def matmat(X):  # D J D X, D symmetric
                P = D @ X.astype(np.float32)
                P = P.astype(np.float64)
                P -= P.mean(0)
                return (D @ P.astype(np.float32)).astype(np.float64)

            start = None
            if n >= 4 * self.warm_start_landmarks:
                # warm start from the landmark embedding: V ~ D J Y_L spans nearly the same space
                lm = TaskSpace(k, landmarks=self.warm_start_landmarks, block_size=self.block_size,
                               random_state=self.random_state, scratch_dir=self.scratch_dir).fit(self.reference_)
                YL = lm.Y_.astype(np.float64)
                start = (D @ (YL - YL.mean(0)).astype(np.float32)).astype(np.float64)
            w, V, it = top_eigenpairs(matmat, n, k, tol=self.tol, max_iter=self.max_iter, start=start,
                                      random_state=self.random_state, progress=self.progress)
            self.total_variance_ = (sq - n * float(m @ m)) / (n - 1)
            self.eigenvalues_ = np.maximum(w, 0) / (n - 1)
            self.centre_ = m
            self.basis_ = V
        else:
            D2mean = np.zeros(n)
            for a in range(0, n, self.block_size):
                blk = D[a : a + self.block_size].astype(np.float64) ** 2
                D2mean += blk.sum(0)
            D2mean /= n

            def matmat(X):  # -1/2 J (D o D) J X, in blocks of rows
                Xc = X - X.mean(0)
                out = np.empty_like(Xc)
                for a in range(0, n, self.block_size):
                    blk = D[a : a + self.block_size].astype(np.float64)
                    blk *= blk
                    out[a : a + blk.shape[0]] = blk @ Xc
                out -= out.mean(0)
                return -0.5 * out

            w, U, it = top_eigenpairs(matmat, n, k, tol=self.tol, max_iter=self.max_iter,
                                      random_state=self.random_state, progress=self.progress)
            w = np.maximum(w, 1e-300)
            self.total_variance_ = float(D2mean.sum() / (2 * n)) * n / (n - 1)
            self.eigenvalues_ = w / (n - 1)
            self.centre_ = D2mean
            self.basis_ = -0.5 * U / np.sqrt(w)
        self.n_iter_ = it
        self.Y_ = self._project_distances(D).astype(np.float32)
        if keep:
            self.distances_ = D

    def _fit_landmarks(self, G, k):
        """The landmark route, out of core: the n x M distances live in a memmapped scratch file.

        Three passes of block tasks over that file (:mod:`manifold.blocks`):
        the distances with their column sums, the M x M covariance of the
        centred rows, and the projection; the folder is removed after.
        """
        import shutil
        import tempfile

        from . import blocks as bk

        if self.scratch_dir is not None:
            Path(self.scratch_dir).mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix="lipcap-landmarks-", dir=self.scratch_dir)).resolve()
        try:
            self._fit_landmarks_in(G, k, tmp, bk)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    def _fit_landmarks_in(self, G, k, tmp, bk):
        n = G.shape[0]
        L = self.landmark_index_
        M = L.size
        self.reference_ = G[L]
        g_path = bk.save_block_input(tmp, "G", G)
        ref_path = bk.save_block_input(tmp, "reference", self.reference_)
        d_path = str(tmp / "distances.npy")
        sized = np.lib.format.open_memmap(d_path, mode="w+", dtype=np.float32, shape=(n, M))  # the file, n x M
        del sized  # unmapped here: each task maps its own rows
        spans = bk.row_blocks(n, self.block_rows)
        run = dict(executor=self.executor, progress=self.progress)
        parts = bk.run_blocks(bk.distance_block, [{"g": g_path, "ref": ref_path, "out": d_path, "start": a, "stop": b}
                                                  for a, b in spans], desc="landmark distances", **run)
        colsum = np.sum([p[0] for p in parts], axis=0)
        if self.method == "pca":
            m = colsum / n
            m_path = bk.save_block_input(tmp, "mean", m)
            C = np.zeros((M, M))
            for Cb in bk.run_blocks(bk.gram_block, [{"d": d_path, "mean": m_path, "start": a, "stop": b} for a, b in spans],
                                    desc="landmark covariance", **run):
                C += Cb
            w, V = eigh(C)
            order = np.argsort(w)[::-1][:k]
            scale = np.sqrt(n / M)
            self.centre_ = m
            self.basis_ = V[:, order] * scale
            self.eigenvalues_ = np.maximum(w[order], 0) * (n / M) / (n - 1)
            self.total_variance_ = float(np.trace(C)) * (n / M) / (n - 1)
        else:
            DL = np.load(d_path, mmap_mode="r", allow_pickle=False)
            DLL = DL[L].astype(np.float64) ** 2
            del DL
            J = np.eye(M) - 1.0 / M
            B = -0.5 * J @ DLL @ J
            w, U = eigh(0.5 * (B + B.T))
            order = np.argsort(w)[::-1][:k]
            w, U = np.maximum(w[order], 1e-300), U[:, order]
            self.centre_ = DLL.mean(0)
            self.basis_ = -0.5 * U / np.sqrt(w)
            self.eigenvalues_ = w / (M - 1)
            self.total_variance_ = float(np.trace(B)) / (M - 1)
        self.n_iter_ = 0
        basis_path = bk.save_block_input(tmp, "basis", self.basis_)
        Yp = bk.run_blocks(bk.project_block, [{"d": d_path, "basis": basis_path, "power": self.power_, "start": a,
                                                "stop": b} for a, b in spans], desc="landmark projection", **run)
        Y = np.concatenate(Yp) if Yp else np.zeros((0, self.basis_.shape[1]))
        Y -= self.centre_ @ self.basis_
        self.Y_ = Y.astype(np.float32)

    def _project_distances(self, D):
        # y = (d ** power - centre) @ basis = d ** power @ basis - centre @ basis, in float64
        offset = self.centre_ @ self.basis_
        out = np.empty((D.shape[0], self.basis_.shape[1]))
        for a in range(0, D.shape[0], self.block_size):
            blk = D[a : a + self.block_size].astype(np.float64)
            if self.power_ == 2:
                blk *= blk
            out[a : a + blk.shape[0]] = blk @ self.basis_
        out -= offset
        return out

    def transform(self, G):
        """Task-space coordinates of new rows of G (out-of-sample projection).

        Distances to the training rows (or landmarks) are computed in float64
        and pass through the same centring and basis as the training frames.
        """
        G = np.asarray(G, np.float64)
        if G.ndim != 2 or G.shape[1] != self.reference_.shape[1]:
            raise LipcapError(f"G rows must have {self.reference_.shape[1]} columns, got shape {G.shape}")
        out = np.empty((G.shape[0], self.basis_.shape[1]))
        for a in range(0, G.shape[0], self.block_size):
            d = pairwise_distances(G[a : a + self.block_size], self.reference_, dtype=np.float64)
            out[a : a + d.shape[0]] = self._project_distances(d)
        return out
