"""Recorded transitions between two targets: data-driven interpolation from the training frames.

For two consecutive targets (state ``a`` at frame ``t``, state ``b`` at frame
``t + n``) the training recording holds many windows of ``n + 1`` frames of
one sentence that start near ``a`` and end near ``b`` on the manifold: real
lip movements between those two targets in that time. Their kernel-weighted
mean, frame by frame, is a non-parametric estimate of the movement between
the targets, with the recorded frames' own dynamics. What is transferred is
the window's departure from its own chord (the straight line between its
end frames), added to the straight line between the targets' shapes: the
trajectory passes through the targets as given and moves between them as
the recordings do, shrunk towards the line where few windows match.

This is the "trajectory concatenation" end of the paper's spectrum (section 4:
synthesis "lying between traditional spline-based techniques and trajectory
concatenation"), conditioned on the same state targets the Viterbi path uses.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["TransitionExemplars"]


_KERNEL = None


def _kernel():
    global _KERNEL
    if _KERNEL is None:
        import numba

        @numba.njit(cache=True, nogil=True)
        def seg(cptr, cand, Y3, C, fs, Fx, Y, a, b, n, max_w, h2):  # pragma: no cover - compiled
            N = fs.size
            lo, hi = cptr[a], cptr[a + 1]
            idx = np.empty(hi - lo, np.int64)
            d2 = np.empty(hi - lo)
            m = 0
            for j in range(lo, hi):
                i = cand[j]
                if i + n < N and fs[i + n] == fs[i]:
                    dd = 0.0
                    for c in range(Y3.shape[1]):
                        dd += (Y3[i, c] - C[a, c]) ** 2 + (Y3[i + n, c] - C[b, c]) ** 2
                    idx[m] = i
                    d2[m] = dd
                    m += 1
            fx = np.zeros((n + 1, Fx.shape[1]))
            y = np.zeros((n + 1, Y.shape[1]))
            if m == 0:
                return fx, y, 0.0
            order = np.argsort(d2[:m])[:max_w]
            dmin = d2[order[0]]
            w = np.exp(-(d2[order] - dmin) / h2)
            sw = w.sum()
            m_eff = sw * sw / (w * w).sum()
            for r in range(order.size):
                i = idx[order[r]]
                wr = w[r] / sw
                for t in range(n + 1):
                    for c in range(Fx.shape[1]):
                        fx[t, c] += wr * Fx[i + t, c]
                    for c in range(Y.shape[1]):
                        y[t, c] += wr * Y[i + t, c]
            return fx, y, m_eff

        _KERNEL = seg
    return _KERNEL


class TransitionExemplars:
    """Kernel-weighted recorded windows between pairs of timed state targets.

    Parameters
    ----------
    near_frames : int, default 800
        Windows may start in the states nearest the start target's state,
        as many as hold about ``near_frames`` training frames together (so
        the candidate set does not depend on the number of states).
    bandwidth : float, default 0.7
        Gaussian kernel width, in units of the median distance between
        neighbouring state centres (so it does not depend on the scale of Y).
    prior_weight : float, default 1.0
        Weight, in windows, of the straight line between the targets: the
        windows' mean departure from their chord is added to the line with
        the factor ``m_eff / (m_eff + prior_weight)``, ``m_eff`` the effective
        number of windows (Kish). (1 and 4 were compared on three held-out
        seeds of new sentences: 1 was better on all, by 0.7-1 %.)
    max_windows : int, default 64
        Windows averaged per segment (the best weighted).
    dims : int, optional
        Dimensions of Y in which start and end are compared (default: those
        of the state centres).

    Attributes
    ----------
    h_ : float
        The kernel width in units of Y.
    candidates_ : list of ndarray
        Per state, the training frames windows may start at.

    Notes
    -----
    A window starting at training frame ``i`` gets the weight
    ``exp(-(|Y_i - c_a|^2 + |Y_{i+n} - c_b|^2) / h^2)`` with ``c`` the state
    centres; windows crossing a sentence boundary are excluded.
    """

    def __init__(self, *, near_frames: int = 800, bandwidth: float = 0.7, prior_weight: float = 1.0, max_windows: int = 64,
                 dims: int | None = None):
        self.near_frames = near_frames
        self.bandwidth = bandwidth
        self.prior_weight = prior_weight
        self.max_windows = max_windows
        self.dims = dims

    def fit(self, space, centres):
        """Index the training frames of a :class:`SynthesisSpace` by state.

        Parameters
        ----------
        space : SynthesisSpace
        centres : array [K, >= dims]
            Centres of the states in Y.
        """
        C = np.asarray(centres, np.float64)
        self.dims_ = int(C.shape[1] if self.dims is None else min(self.dims, C.shape[1]))
        C = C[:, : self.dims_]
        self.centres_ = C
        K = C.shape[0]
        tree = cKDTree(C)
        nn = tree.query(C, k=min(2, K))[0]
        spacing = float(np.median(nn[:, -1])) if K > 1 else 1.0
        self.h_ = max(self.bandwidth * spacing, 1e-12)
        members = [[] for _ in range(K)]
        for i, s in enumerate(np.asarray(space.labels)):
            members[s].append(i)
        members = [np.asarray(m, np.int64) for m in members]
        self.n_near_ = int(np.clip(round(self.near_frames * K / max(len(space.labels), 1)), 1, K))
        near = tree.query(C, k=self.n_near_)[1].reshape(K, -1)
        self.candidates_ = [np.sort(np.concatenate([members[j] for j in near[k]])) for k in range(K)]
        self._cptr = np.r_[0, np.cumsum([c.size for c in self.candidates_])].astype(np.int64)
        self._cand = np.concatenate(self.candidates_).astype(np.int64) if K else np.zeros(0, np.int64)
        self.Y3_ = np.asarray(space.Y, np.float64)[:, : self.dims_]
        self.Y_ = np.asarray(space.Y, np.float32)
        k = getattr(space, "n_mesh_components", space.Fx.shape[1])
        self.n_x_ = int(k)
        self.Fx_ = np.ascontiguousarray(np.asarray(space.Fx, np.float32)[:, :k])
        self.fs_ = np.ascontiguousarray(np.asarray(space.frame_sentence, np.int64))
        return self

    def segment(self, a: int, b: int, n: int):
        """Weighted mean recorded window from state ``a`` to state ``b`` over ``n`` steps.

        Compiled (numba); :meth:`segment_numpy` is the same computation in NumPy.

        Returns
        -------
        fx : ndarray [n + 1, n_x_] or None
        y : ndarray [n + 1, dY] or None
        m_eff : float
        """
        fx, y, m = _kernel()(self._cptr, self._cand, self.Y3_, self.centres_, self.fs_, self.Fx_, self.Y_,
                             int(a), int(b), int(n), int(self.max_windows), float(self.h_ ** 2))
        if m <= 0:
            return None, None, 0.0
        return fx.astype(np.float32), y.astype(np.float32), float(m)

    def segment_numpy(self, a: int, b: int, n: int):
        """Weighted mean recorded window from state ``a`` to state ``b`` over ``n`` steps (NumPy).

        Returns
        -------
        fx : ndarray [n + 1, n_x_] or None
            (the leading ``space.n_mesh_components`` columns of ``F^x``)
        y : ndarray [n + 1, dY] or None
        m_eff : float
            Effective number of windows (0 when none matched).
        """
        N = self.fs_.size
        st = self.candidates_[a]
        st = st[st + n < N]
        st = st[self.fs_[st + n] == self.fs_[st]]
        if st.size == 0:
            return None, None, 0.0
        d2 = ((self.Y3_[st] - self.centres_[a]) ** 2).sum(1) + ((self.Y3_[st + n] - self.centres_[b]) ** 2).sum(1)
        if st.size > self.max_windows:
            keep = np.argpartition(d2, self.max_windows)[: self.max_windows]
            st, d2 = st[keep], d2[keep]
        w = np.exp(-(d2 - d2.min()) / self.h_ ** 2)  # relative weights (the scale cancels)
        sw = w.sum()
        if not sw > 1e-300:
            return None, None, 0.0
        m_eff = float(sw ** 2 / (w ** 2).sum())
        w = (w / sw).astype(np.float32)
        idx = st[:, None] + np.arange(n + 1)[None, :]
        fx = np.einsum("c,ctk->tk", w, self.Fx_[idx])
        y = np.einsum("c,ctk->tk", w, self.Y_[idx])
        return fx, y, m_eff

    def trajectory(self, targets, line_x, line_y):
        """Recorded-window trajectory through all targets: the lines plus the windows' departures.

        Parameters
        ----------
        targets : Targets
        line_x, line_y : array [n_frames, >= n_x_], [n_frames, dY]
            The straight lines between the targets' shapes / points (held
            before the first and after the last target).

        Returns
        -------
        fx : ndarray [n_frames, k] float32 (the width of ``line_x``)
        y : ndarray [n_frames, dY] float32
        matched : float
            Fraction of segments with at least one recorded window.

        Notes
        -----
        For a segment of ``n`` steps with weighted mean window ``W`` (``m``
        effective windows), the trajectory is
        ``line + m / (m + prior_weight) * (W - chord(W))`` with
        ``chord(W)_t = (1 - t/n) W_0 + (t/n) W_n``: it equals the line at both
        targets.
        """
        full = np.array(line_x, np.float64)
        fx = full[:, : self.n_x_].copy()
        y = np.array(line_y, np.float64)
        f, s = targets.frames, targets.states
        hits = 0
        lam = self.prior_weight
        for i in range(f.size - 1):
            a, b = f[i], f[i + 1]
            n = int(b - a)
            sx, sy, m = self.segment(int(s[i]), int(s[i + 1]), n)
            if sx is None or not m > 0:
                continue
            hits += 1
            tau = (np.arange(n + 1, dtype=np.float64) / n)[:, None]
            g = m / (m + lam)
            # interior frames only: the end frames' departures are zero by construction
            fx[a + 1 : b] += g * (sx - ((1 - tau) * sx[:1] + tau * sx[-1:]))[1:-1]
            y[a + 1 : b] += g * (sy - ((1 - tau) * sy[:1] + tau * sy[-1:]))[1:-1]
        full[:, : self.n_x_] = fx  # components past n_x_ (negligible variance) stay on the line
        return full.astype(np.float32), y.astype(np.float32), hits / max(1, f.size - 1)
