"""Discrete states on the manifold and the directed transition graph (paper, section 3.3)."""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra, shortest_path

from lipcap.errors import LipcapError

__all__ = ["fit_states", "transition_counts", "geodesic_distances", "geodesic_path"]


def fit_states(Y, n_states: int, *, random_state=0, n_init: int = 1, method: str = "full", batch_size: int = 8192):
    """K-means states of the task-space coordinates.

    Parameters
    ----------
    Y : array [n, d]
    n_states : int
    method : {"full", "minibatch"}
        scikit-learn's ``KMeans`` (Lloyd) or ``MiniBatchKMeans`` (Sculley
        2010), whose cost per step does not grow with n.
    batch_size : int
        ``minibatch``: frames per mini-batch.

    Returns
    -------
    labels : ndarray [n] int32
        The nearest centre of every frame (for ``minibatch`` too: its labels
        are those of a last full assignment).
    centers : ndarray [n_states, d] float64
    """
    from sklearn.cluster import KMeans, MiniBatchKMeans

    if method not in ("full", "minibatch"):
        raise ValueError(f"method: unknown K-means method {method!r} (use 'full' or 'minibatch')")

    Y = np.asarray(Y, np.float64)
    if n_states < 1:
        raise ValueError(f"n_states: must be at least 1, got {n_states}")
    if Y.shape[0] < n_states:
        raise LipcapError(f"{Y.shape[0]} training frames cannot form {n_states} states; use fewer states "
                          f"(n_states)")
    try:
        from threadpoolctl import threadpool_limits

        limit = threadpool_limits(limits=1)  # OpenMP threads spin badly on shared cores; Lloyd on [n, 3] is cheap
    except ImportError:  # pragma: no cover
        limit = None
    try:
        if method == "full":
            km = KMeans(n_clusters=n_states, n_init=n_init, random_state=random_state).fit(Y)
        else:
            # k-means++ on a sample of 3 batches (at least 3 per state); batches big enough to hold every state
            km = MiniBatchKMeans(n_clusters=n_states, n_init=n_init, random_state=random_state,
                                 batch_size=int(max(batch_size, 2 * n_states)),
                                 init_size=int(min(Y.shape[0], max(3 * batch_size, 3 * n_states))),
                                 max_no_improvement=20, reassignment_ratio=0.0).fit(Y)
    finally:
        if limit is not None:
            limit.restore_original_limits()
    return km.labels_.astype(np.int32), km.cluster_centers_


def transition_counts(labels, frame_sentence, n_states: int):
    """Counts of state j at frame i followed by state k at frame i+1 in the same sentence.

    Returns
    -------
    ndarray [n_states, n_states] int64
        Self-transitions (staying in a state) are on the diagonal. The binary
        adjacency of the paper is ``counts > 0``.
    """
    labels = np.asarray(labels)
    s = np.asarray(frame_sentence)
    same = np.flatnonzero(s[1:] == s[:-1])
    C = np.zeros((n_states, n_states), np.int64)
    np.add.at(C, (labels[same], labels[same + 1]), 1)
    return C


def geodesic_distances(adjacency, *, sources=None, direction: str = "future"):
    """Directed geodesic distances: the minimum number of state transitions.

    Parameters
    ----------
    adjacency : array or sparse [K, K]
        ``A[j, k]`` nonzero iff a frame of state j is followed by a frame of
        state k.
    sources : int or array of int, optional
        Rows to compute (all by default).
    direction : {"future", "past"}
        ``future``: transitions from the source forwards in time;
        ``past``: on the reversed graph (how many transitions ago a state
        could have been).

    Returns
    -------
    ndarray [len(sources), K] float64, ``inf`` where unreachable.

    Notes
    -----
    Dijkstra's algorithm with unit edge costs (SciPy ``csgraph``).
    """
    A = csr_matrix((np.asarray(adjacency.todense() if hasattr(adjacency, "todense") else adjacency) != 0).astype(np.float64))
    if direction == "past":
        A = A.T.tocsr()
    elif direction != "future":
        raise LipcapError(f"direction must be 'future' or 'past', got {direction!r}")
    return shortest_path(A, method="D", directed=True, unweighted=True, indices=sources)


def geodesic_path(adjacency, source: int, target: int):
    """One minimum-transition path of states from ``source`` to ``target`` (empty if unreachable)."""
    A = csr_matrix((np.asarray(adjacency) != 0).astype(np.float64))
    _, pred = dijkstra(A, directed=True, unweighted=True, indices=source, return_predecessors=True)
    if source != target and pred[target] < 0:
        return []
    path = [int(target)]
    while path[-1] != source:
        path.append(int(pred[path[-1]]))
    return path[::-1]
