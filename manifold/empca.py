"""Out-of-core PCA of the frame matrix F: EM-PCA and block subspace iteration.

Both methods see the data only through passes over row blocks (frames), so F
(frames x 3V, 1.5 GB in float32 at the paper's scale) is read in chunks from
the memory-mapped sequence and never copied whole, and never in float64.
Each pass costs two float32 matrix products per block; everything of size
k x k or 3V x k is accumulated in float64.

* :func:`em_pca` is the EM algorithm for PCA in its zero-noise limit
  (Roweis 1998), the method the paper uses.
* :func:`subspace_pca` is randomized block subspace (power) iteration with
  oversampling and a Rayleigh-Ritz step (Halko, Martinsson and Tropp 2011),
  the same algorithm as scikit-learn's randomized solver, but one pass per
  power iteration and out-of-core.

With an orthonormal basis the E and M steps of EM-PCA are one step of
orthogonal iteration, ``C <- orth(Y^T Y C)``: both functions run the same
iteration (:func:`_orthogonal_iteration`); :func:`subspace_pca` carries
oversampled columns and may start from a first product, :func:`em_pca`
carries exactly ``n_components``. Both end with a Rayleigh-Ritz step on the
last pass's sums that rotates the basis onto the principal axes; the projections ``Fx`` of the training frames
come from that pass, the leading ones recomputed in float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import subspace_angles
from tqdm import tqdm

from ._blas import eigh, qr, single_thread

__all__ = ["PCAResult", "em_pca", "subspace_pca", "principal_angles", "as_blocks", "FirstPowerStep"]


@dataclass
class PCAResult:
    """Principal axes of a data matrix.

    Attributes
    ----------
    components : ndarray [k, D] float64, orthonormal rows, by decreasing variance
    explained_variance : ndarray [k] float64 (divided by ``n - 1``)
    total_variance : float, the sum of all variances of the data
    projections : ndarray [n, k] float64, the centred data on the components
    n_iter : int, passes used by the iteration (the final pass not counted)
    converged : bool
    """

    components: np.ndarray
    explained_variance: np.ndarray
    total_variance: float
    projections: np.ndarray
    n_iter: int
    converged: bool


def as_blocks(data, *, block_size: int = 2048, mean=None):
    """Wrap an in-memory [n, D] array as a block source (centred by ``mean``).

    Returns a callable that yields ``(start, float32 block)`` on each call,
    the interface every function here takes.
    """
    X = np.asarray(data)
    m = None if mean is None else np.asarray(mean, dtype=np.float32)

    def blocks():
        for a in range(0, X.shape[0], block_size):
            b = np.asarray(X[a : a + block_size], dtype=np.float32)
            yield a, (b - m if m is not None else b)

    blocks.n_samples, blocks.n_features = X.shape
    return blocks


class FirstPowerStep:
    """The first power-iteration product, accumulated on uncentred blocks.

    Fed the blocks of another pass over the data (the stabilisation), it
    accumulates ``X^T X Omega`` for a Gaussian ``Omega``; :meth:`result`
    removes the mean, ``Y^T Y Omega = X^T X Omega - n m (m^T Omega)``, and
    hands :func:`subspace_pca` a starting product so its own first pass is
    saved. (The correction cancels digits in float32; a starting subspace
    needs few, and all later passes use the centred data.)
    """

    def __init__(self, n_features: int, n_columns: int, random_state=0):
        self.omega = _random_start(n_features, n_columns, random_state)
        self._o32 = np.ascontiguousarray(self.omega, dtype=np.float32)
        self.S = np.zeros((n_features, n_columns))
        self.n = 0

    def __call__(self, start, block):
        self.S += block.T @ (block @ self._o32)
        self.n += block.shape[0]

    def result(self, mean):
        m = np.asarray(mean, np.float64)
        return self.S - self.n * np.outer(m, m @ self.omega)


def principal_angles(A, B):
    """Principal angles (radians, ascending) between the row spaces of A and B."""
    with single_thread():
        return np.sort(subspace_angles(np.asarray(A, np.float64).T, np.asarray(B, np.float64).T))


def _random_start(D, k, random_state):
    rng = np.random.default_rng(random_state)
    return rng.standard_normal((D, k))


def _pass_products(blocks, C32, progress, desc, n, sum_squares=True):
    """One pass: S = Y^T (Y C), the projections Z = Y C (float32) and the sum of squares of Y.

    A block source with a ``pass_products(C32, sum_squares)`` method (one
    that runs the blocks as tasks on an executor) computes the pass itself.
    """
    own = getattr(blocks, "pass_products", None)
    if own is not None:
        return own(C32, sum_squares)
    S = np.zeros((C32.shape[0], C32.shape[1]))
    Z = np.empty((n, C32.shape[1]), np.float32)
    ss = 0.0
    with tqdm(total=n, desc=desc, unit="frame", disable=None if progress else True, leave=False) as bar:
        for a, Yb in blocks():
            Zb = Yb @ C32
            Z[a : a + Yb.shape[0]] = Zb
            S += (Zb.T @ Yb).T  # faster than Yb.T @ Zb (no transposed big operand)
            if sum_squares:
                ss += float(np.einsum("ij,ij->", Yb, Yb, dtype=np.float64))
            bar.update(Yb.shape[0])
    return S, ss, Z


def _finish(blocks, Q, w, W, Z, n, k, exact, progress):
    """Principal axes from the Ritz pairs of the last pass, and the projections.

    ``Q W`` are the Ritz vectors in the span of the last pass's basis Q, ``Z
    = Y Q`` its float32 projections, so ``Z W`` projects on the axes with no
    further pass. The leading ``exact`` columns (an int, or a float: those
    holding that fraction of the recovered variance) are recomputed in
    float64 in one light pass, so that they equal, to rounding,
    ``(frame - mean) @ components.T`` computed later for a single frame.
    """
    comps = (Q @ W[:, :k]).T
    sgn = np.sign(comps[np.arange(k), np.abs(comps).argmax(1)])
    sgn[sgn == 0] = 1
    comps *= sgn[:, None]
    proj = (Z.astype(np.float64) @ W[:, :k]) * sgn
    var = np.maximum(w[:k], 0) / max(n - 1, 1)
    if exact:
        ne = int(exact) if isinstance(exact, (int, np.integer)) and not isinstance(exact, bool) else _n_holding(var, float(exact))
        ne = max(0, min(k, ne))
        own = getattr(blocks, "project", None)
        if ne and own is not None:  # a block source running its blocks as tasks
            proj[:, :ne] = own(np.ascontiguousarray(comps[:ne].T))
        elif ne:
            C = np.ascontiguousarray(comps[:ne].T)
            with tqdm(total=n, desc="pca: project", unit="frame", disable=None if progress else True, leave=False) as bar:
                for a, Yb in blocks():
                    proj[a : a + Yb.shape[0], :ne] = Yb.astype(np.float64) @ C
                    bar.update(Yb.shape[0])
    return comps, var, proj


def _n_holding(var, fraction):
    # the same count as manifold.gmatrix.n_holding
    c = np.cumsum(var) / max(var.sum(), 1e-300)
    return int(min(len(var), np.searchsorted(c, fraction - 1e-12) + 1))


def _ritz_rotation(Q, S):
    """Ritz values (decreasing) and rotation W of Y^T Y in span(Q), Q orthonormal, S = Y^T Y Q."""
    T = Q.T @ S
    w, W = eigh(0.5 * (T + T.T))
    order = np.argsort(w)[::-1]
    return w[order], W[:, order]


def _converged(prev, cur, m, tol):
    if prev is None:
        return False, np.inf
    ang = principal_angles(prev[:, :m].T, cur[:, :m].T)
    return bool(ang.max() < tol), float(ang.max())


def em_pca(blocks, n_components: int = 100, *, max_iter: int = 30, tol: float = 1e-4, fraction: float = 0.99,
           exact=0.99, random_state=0, progress: bool = False) -> PCAResult:
    """Principal components by the EM algorithm for PCA (zero-noise limit).

    Parameters
    ----------
    blocks : callable
        Yields ``(start, block [b, D] float32)`` of *centred* data on each call
        (see :func:`as_blocks`); needs attributes ``n_samples``, ``n_features``.
        Optional attributes ``pass_products(C32, sum_squares) -> (S, ss, Z)``
        and ``project(C) -> Y C`` (float64) run a pass's blocks elsewhere
        (as tasks on an executor, :mod:`manifold.blocks`).
    n_components : int
    max_iter : int
        Maximum number of EM iterations (passes over the data).
    tol : float
        Stop when the largest principal angle (radians) between successive
        estimates of the subspace of the components holding ``fraction`` of the
        recovered variance falls below ``tol``.
    fraction : float
    exact : int or float
        Projections computed in float64 (one light extra pass) for this many
        leading components, or for those holding this fraction of the
        recovered variance; the others come from the last pass in float32.
    random_state : int

    Returns
    -------
    PCAResult

    Notes
    -----
    With Y the centred data (frames as rows) and C [D, k] the current basis,
    the E step solves for the latent coordinates ``X = Y C (C^T C)^-1`` and the
    M step re-estimates ``C = Y^T X (X^T X)^-1``. Both sums over frames are
    accumulated in one pass per iteration. The span of C converges to the
    principal subspace. C is kept orthonormal (the span, which is all EM
    defines, is unchanged; then ``(C^T C)^-1 = I``, and the M step's right
    factor ``(X^T X)^-1``, singular on data of lower rank than k, is not
    formed). The Rayleigh-Ritz step of the last pass rotates the basis onto
    the principal axes. The convergence check uses the Ritz
    vectors of each iterate, obtained from the M-step sums at no extra pass.

    References
    ----------
    S. Roweis, "EM algorithms for PCA and SPCA", NIPS 10 (1998).
    """
    # E and M steps with an orthonormal C are one step of orthogonal (subspace) iteration, C <- orth(Y^T Y C)
    return _orthogonal_iteration(blocks, n_components, 0, max_iter=max_iter, tol=tol, fraction=fraction, exact=exact,
                                 start=None, random_state=random_state, progress=progress, desc="em-pca")


def subspace_pca(blocks, n_components: int = 100, *, oversamples: int = 20, max_iter: int = 10, tol: float = 1e-4,
                 fraction: float = 0.99, exact=0.99, start=None, random_state=0, progress: bool = False) -> PCAResult:
    """Principal components by randomized block subspace iteration, out-of-core.

    Parameters
    ----------
    blocks : callable
        As for :func:`em_pca`.
    n_components : int
    oversamples : int
        Extra basis vectors carried through the iteration; they speed up the
        convergence of the leading components.
    max_iter : int
        Maximum number of power iterations (one pass over the data each).
    tol, fraction, exact
        As for :func:`em_pca`.
    start : array [D, k + oversamples], optional
        A first product ``Y^T Y Omega`` (see :class:`FirstPowerStep`); the
        iteration starts from its span, which saves a pass.

    Returns
    -------
    PCAResult

    Notes
    -----
    Starts from a Gaussian random basis, repeats ``Q <- orth(Y^T Y Q)`` with
    one pass per iteration (both products of a block in the same pass); the
    Rayleigh-Ritz step of the last pass gives the axes.

    References
    ----------
    N. Halko, P.-G. Martinsson, J. A. Tropp, "Finding structure with
    randomness", SIAM Review 53 (2011), algorithm 4.4.
    """
    return _orthogonal_iteration(blocks, n_components, oversamples, max_iter=max_iter, tol=tol, fraction=fraction,
                                 exact=exact, start=start, random_state=random_state, progress=progress, desc="pca")


def _orthogonal_iteration(blocks, n_components, oversamples, *, max_iter, tol, fraction, exact, start, random_state,
                          progress, desc) -> PCAResult:
    """``Q <- orth(Y^T Y Q)``, one pass per iteration, to convergence of the leading subspace (both methods)."""
    n, D = blocks.n_samples, blocks.n_features
    k = int(min(n_components, n, D))
    p = int(min(k + oversamples, n, D))
    Q, _ = qr(_random_start(D, p, random_state) if start is None else np.asarray(start, np.float64)[:, :p])
    prev = None
    converged = False
    it = 0
    ss = 0.0
    for it in range(1, max_iter + 1):
        # one pass: S = Y^T (Y Q) and the projections Z = Y Q (the E step of EM-PCA and its M-step sums)
        S, ss_it, Z = _pass_products(blocks, np.ascontiguousarray(Q, dtype=np.float32), progress, f"{desc} {it}", n,
                                     sum_squares=it == 1)
        ss = ss_it if it == 1 else ss
        w, W = _ritz_rotation(Q, S)
        m = _n_holding(np.maximum(w[:k], 0), fraction)
        V = Q @ W
        converged, _ = _converged(prev, V, m, tol)
        prev = V
        if converged or it == max_iter:
            break
        Q, _ = qr(S)
    comps, var, proj = _finish(blocks, Q, w, W, Z, n, k, exact, progress)
    return PCAResult(comps, var, ss / max(n - 1, 1), proj, it, converged)
