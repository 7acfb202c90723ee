"""Velocities within sentences and the shape+velocity matrix G (paper, section 3.1)."""

from __future__ import annotations

import numpy as np

__all__ = ["sentence_velocities", "transitions_within", "GScaling", "n_holding"]


def n_holding(variance, fraction: float = 0.99) -> int:
    """The smallest number of leading components holding ``fraction`` of ``variance``'s sum."""
    v = np.asarray(variance, dtype=np.float64)
    c = np.cumsum(v) / max(v.sum(), 1e-300)
    return int(min(len(v), np.searchsorted(c, fraction - 1e-12) + 1))


def sentence_velocities(X, frame_sentence):
    """First differences ``X_i - X_{i-1}`` that never cross a sentence boundary.

    Parameters
    ----------
    X : array [N, k]
        Per-frame coordinates in frame order.
    frame_sentence : array [N] int
        The sentence (or take) of each frame; frames of one sentence are
        contiguous.

    Returns
    -------
    ndarray [N, k] float32
        The backward difference ``X_i - X_{i-1}`` (per frame, i.e. mm per
        1/60 s at 60 Hz). The first frame of a sentence has no predecessor and
        takes the forward difference ``X_{i+1} - X_i`` of the same sentence; a
        one-frame sentence has zero velocity.

    Notes
    -----
    The paper's ``F'^x_i = F^x_i - F^x_{i-1}``.
    """
    X = np.asarray(X)
    s = np.asarray(frame_sentence)
    V = np.zeros(X.shape, np.float32)
    if X.shape[0] < 2:
        return V
    same = s[1:] == s[:-1]
    d = (X[1:].astype(np.float64) - X[:-1]).astype(np.float32)
    V[1:][same] = d[same]
    first = np.ones(X.shape[0], bool)
    first[1:] = ~same
    nxt = np.zeros(X.shape[0], bool)
    nxt[:-1] = same  # frame i has a successor in its sentence
    f = first & nxt
    V[f] = d[np.flatnonzero(f)]
    return V


def transitions_within(frame_sentence):
    """Indices ``i`` such that frames ``i`` and ``i+1`` are in the same sentence."""
    s = np.asarray(frame_sentence)
    return np.flatnonzero(s[1:] == s[:-1])


class GScaling:
    """``G = [alpha (F^x - mu), beta (F'^x - mu')]`` with both blocks in [-1, 1].

    Parameters
    ----------
    n_x : int
        Number of leading X components used in both blocks.

    Attributes
    ----------
    mu_, mu_vel_ : ndarray [n_x] float64
    alpha_, beta_ : float
        ``1 / max |F^x - mu|`` and ``1 / max |F'^x - mu'|`` over all entries of
        the block.

    Notes
    -----
    One scalar per block (not per column) so that within each block the
    components keep their relative variance: the first X component (jaw
    opening) still dominates the shape block and the first velocity
    component the velocity block, the ordering the paper's S and V rely on.
    Scaling both blocks to a maximum absolute value of 1 makes neither
    block dominate the distances. Per-column scaling would give every
    low-variance (noise) component the weight of the first.
    """

    def __init__(self, n_x: int):
        self.n_x = int(n_x)

    def fit(self, Fx, Fv):
        A = np.asarray(Fx, np.float64)[:, : self.n_x]
        B = np.asarray(Fv, np.float64)[:, : self.n_x]
        self.mu_ = A.mean(0)
        self.mu_vel_ = B.mean(0)
        self.alpha_ = 1.0 / max(np.abs(A - self.mu_).max(), 1e-12)
        self.beta_ = 1.0 / max(np.abs(B - self.mu_vel_).max(), 1e-12)
        return self

    def transform(self, Fx, Fv):
        A = np.asarray(Fx, np.float64)[:, : self.n_x]
        B = np.asarray(Fv, np.float64)[:, : self.n_x]
        return np.hstack([self.alpha_ * (A - self.mu_), self.beta_ * (B - self.mu_vel_)])
