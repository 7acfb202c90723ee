"""The first-order Markov model of the manifold's states (paper, section 4.1).

Transition probabilities ``P(q_k | q_j)`` are relative frequencies of the
within-sentence transitions between the K-means states of the training
frames, smoothed so that unseen but plausible transitions keep a small
probability, and stored in log space as a sparse matrix.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from lipcap.errors import LipcapError

__all__ = ["TransitionModel", "transition_counts", "plausible_transitions"]


def transition_counts(labels, frame_sentence=None, *, n_states=None) -> sp.csr_matrix:
    """Count transitions ``j -> k`` between consecutive frames of the same sentence.

    Parameters
    ----------
    labels : array [N] int
        State of every frame, in recording order.
    frame_sentence : array [N] int, optional
        Sentence index of every frame; a transition is counted only between
        two consecutive frames of the same sentence. All frames belong to one
        sentence when omitted.
    n_states : int, optional
        Number of states K (``labels.max() + 1`` by default).

    Returns
    -------
    counts : scipy.sparse.csr_matrix [K, K] float64
        ``counts[j, k]`` is the number of frames in state ``j`` followed by a
        frame in state ``k``.
    """
    labels = np.asarray(labels, dtype=np.int64).ravel()
    if labels.size and labels.min() < 0:
        raise ValueError("state labels must be non-negative")
    K = int(n_states if n_states is not None else (labels.max() + 1 if labels.size else 0))
    if labels.size and labels.max() >= K:
        raise ValueError(f"state label {labels.max()} >= n_states {K}")
    keep = np.ones(max(labels.size - 1, 0), bool)
    if frame_sentence is not None:
        fs = np.asarray(frame_sentence).ravel()
        if fs.shape != labels.shape:
            raise ValueError("frame_sentence must have one entry per frame")
        keep = fs[1:] == fs[:-1]
    src, dst = labels[:-1][keep], labels[1:][keep]
    c = sp.coo_matrix((np.ones(src.size), (src, dst)), shape=(K, K)).tocsr()
    c.sum_duplicates()
    return c


def plausible_transitions(counts) -> sp.csr_matrix:
    """The set of transitions that smoothing may give probability to.

    ``j -> k`` is plausible when it was seen, when ``k == j`` (staying in a
    state for another 1/60 s), when ``k`` is two observed steps from ``j``,
    or when ``k`` follows a state that precedes ``j`` (``j`` and ``k`` are
    alternative successors of a common state). The last rule gives states
    that occur only at the end of sentences (no observed successors) a way on.

    Parameters
    ----------
    counts : sparse [K, K]

    Returns
    -------
    scipy.sparse.csr_matrix [K, K] bool
    """
    A = (sp.csr_matrix(counts) > 0).astype(np.float64)
    K = A.shape[0]
    eye = sp.identity(K, format="csr")
    M = A + eye + A @ A + A.T @ A
    return (M > 0).tocsr()


class TransitionModel:
    """First-order Markov model of the states, with smoothed sparse log-probabilities.

    Parameters
    ----------
    smoothing : float, default 0.5
        Additive (Lidstone) pseudo-count given to every plausible transition
        (see :func:`plausible_transitions`); 0 keeps the plain relative
        frequencies, so unseen transitions are impossible.

    Attributes
    ----------
    n_states_ : int
    counts_ : csr_matrix [K, K]
        Within-sentence transition counts.
    log_transmat_ : csr_matrix [K, K] float64
        ``log P(q_t = k | q_{t-1} = j)`` at ``[j, k]`` for the transitions
        with non-zero probability (absent entries are impossible).
    log_prior_ : ndarray [K]
        Log relative frequency of each state (used for free path ends).

    Notes
    -----
    ``P(k | j) = (c_jk + s m_jk) / (sum_k c_jk + s sum_k m_jk)`` with counts
    ``c`` and plausibility mask ``m``. Transitions across sentence boundaries
    are not counted (the paper's transition matrix counts only the temporal
    ordering inside an utterance).

    References
    ----------
    The paper, section 4.1: "each edge in the graph is labelled with a
    probability derived from the relative frequency of transitions between
    neighbouring graph nodes".
    """

    def __init__(self, *, smoothing: float = 0.5):
        self.smoothing = smoothing

    def fit(self, labels, frame_sentence=None, *, n_states=None):
        """Count transitions of a state sequence and smooth them.

        Parameters
        ----------
        labels : array [N] int
        frame_sentence : array [N] int, optional
        n_states : int, optional
        """
        return self.fit_counts(transition_counts(labels, frame_sentence, n_states=n_states),
                               state_counts=np.bincount(np.asarray(labels, np.int64).ravel(),
                                                        minlength=n_states or 0))

    def fit_counts(self, counts, *, state_counts=None):
        """Fit from a transition count matrix [K, K] (e.g. ``ManifoldModel.transition_counts_``)."""
        if self.smoothing < 0:
            raise ValueError("smoothing must be >= 0")
        C = sp.csr_matrix(counts, dtype=np.float64)
        if C.shape[0] != C.shape[1]:
            raise LipcapError(f"transition counts must be square, got {C.shape}")
        K = C.shape[0]
        if self.smoothing > 0:
            M = plausible_transitions(C).astype(np.float64)
            W = (C + self.smoothing * M).tocsr()
        else:
            W = C.copy()
        W.eliminate_zeros()
        rows = np.asarray(W.sum(axis=1)).ravel()
        if np.any(rows <= 0):
            # a state never followed by anything and no smoothing: it may only stay
            W = (W + sp.diags((rows <= 0).astype(np.float64))).tocsr()
            rows = np.asarray(W.sum(axis=1)).ravel()
        W = sp.diags(1.0 / rows) @ W
        W = W.tocsr()
        W.sort_indices()
        L = W.copy()
        L.data = np.log(L.data)
        self.n_states_ = K
        self.counts_ = C
        self.log_transmat_ = L
        sc = np.asarray(state_counts if state_counts is not None else np.asarray(C.sum(axis=1)).ravel(), np.float64)
        if sc.size < K:
            sc = np.pad(sc, (0, K - sc.size))
        sc = sc[:K] + 1e-3
        self.log_prior_ = np.log(sc / sc.sum())
        # incoming edges grouped by destination (CSR of the transpose) for the Viterbi
        T = L.T.tocsr()
        T.sort_indices()
        self._incoming = (T.indptr.astype(np.int64), T.indices.astype(np.int64), T.data.astype(np.float64))
        self._outgoing = (L.indptr.astype(np.int64), L.indices.astype(np.int64), L.data.astype(np.float64))
        return self

    # -- queries -------------------------------------------------------------------
    @property
    def incoming(self):
        """``(indptr, sources, log_probs)``: the edges into each state, grouped by destination."""
        return self._incoming

    @property
    def outgoing(self):
        """``(indptr, destinations, log_probs)``: the edges out of each state, grouped by source."""
        return self._outgoing

    @property
    def n_edges_(self) -> int:
        return int(self.log_transmat_.nnz)

    def log_probability(self, path) -> float:
        """Log-probability of a state path (sum of its transitions' log-probabilities)."""
        path = np.asarray(path, dtype=np.int64)
        if path.size < 2:
            return 0.0
        L = self.log_transmat_
        out = 0.0
        for j, k in zip(path[:-1], path[1:]):
            a, b = L.indptr[j], L.indptr[j + 1]
            pos = np.searchsorted(L.indices[a:b], k)
            if pos >= b - a or L.indices[a + pos] != k:
                return -np.inf
            out += L.data[a + pos]
        return float(out)

    def transmat_pair(self):
        """``(P, P.T)`` as CSR probability matrices (cached)."""
        if getattr(self, "_pair", None) is None:
            P = self.log_transmat_.copy()
            P.data = np.exp(P.data)
            P = P.tocsr()
            self._pair = (P, P.T.tocsr())
        return self._pair

    def dense_transmat(self) -> np.ndarray:
        """Transition probabilities as a dense [K, K] array (small models, tests)."""
        P = self.log_transmat_.copy()
        P.data = np.exp(P.data)
        return P.toarray()
