"""Fixed-length maximum-probability paths on the sparse state graph (paper, section 4.1).

Given a start state, path log-probabilities are propagated forward over the
graph for exactly ``n`` transitions and the best path is recovered by a
backtrace, "in a manner similar to dynamic programming". Every step is a max
over the incoming edges of every state, vectorised over the edges (one
``np.maximum.reduceat`` over the edge list, or a numba loop), so a path of
``n`` steps costs O(n x edges).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lipcap.errors import LipcapError

__all__ = ["fixed_length_path", "chain_path", "target_posteriors", "segment_path_numba", "fallback_path_numba", "PathResult", "forward_numpy", "forward_numba"]

NEG_INF = -np.inf


def forward_numpy(incoming, delta0, n_steps):
    """Forward pass: ``delta[t, k]``, the best log-probability of reaching ``k`` after ``t`` steps.

    Parameters
    ----------
    incoming : (indptr, sources, logp)
        Edges into each state grouped by destination (``TransitionModel.incoming``).
    delta0 : array [K]
        Log-probability of each start state (``-inf`` for excluded states).
    n_steps : int

    Returns
    -------
    delta : ndarray [n_steps + 1, K] float64
    """
    indptr, src, logp = incoming
    K = indptr.size - 1
    delta = np.full((n_steps + 1, K), NEG_INF)
    delta[0] = delta0
    nonempty = np.flatnonzero(indptr[1:] > indptr[:-1])
    starts = indptr[:-1][nonempty]
    for t in range(1, n_steps + 1):
        v = delta[t - 1][src]
        v += logp
        delta[t, nonempty] = np.maximum.reduceat(v, starts)
    return delta


_numba_kernel = None


def _get_numba_kernel():
    global _numba_kernel
    if _numba_kernel is None:
        import numba

        @numba.njit(cache=True, nogil=True)
        def kernel(indptr, src, logp, delta):  # pragma: no cover - compiled
            n1, K = delta.shape
            for t in range(1, n1):
                prev = delta[t - 1]
                cur = delta[t]
                for k in range(K):
                    best = -np.inf
                    for e in range(indptr[k], indptr[k + 1]):
                        v = prev[src[e]] + logp[e]
                        if v > best:
                            best = v
                    cur[k] = best

        _numba_kernel = kernel
    return _numba_kernel


def forward_numba(incoming, delta0, n_steps):
    """The same forward pass as :func:`forward_numpy`, as a compiled numba loop."""
    indptr, src, logp = incoming
    K = indptr.size - 1
    delta = np.full((n_steps + 1, K), NEG_INF)
    delta[0] = delta0
    _get_numba_kernel()(indptr, src, logp, delta)
    return delta


def _backtrace(incoming, delta, end):
    indptr, src, logp = incoming
    n = delta.shape[0] - 1
    path = np.empty(n + 1, np.int64)
    path[n] = end
    for t in range(n, 0, -1):
        k = path[t]
        a, b = indptr[k], indptr[k + 1]
        v = delta[t - 1][src[a:b]] + logp[a:b]
        path[t - 1] = src[a + int(np.argmax(v))]
    return path


@dataclass
class PathResult:
    """A state path and what happened on the way.

    Attributes
    ----------
    states : ndarray [n + 1] int64
        ``states[0]`` is the start, ``states[-1]`` the end; ``n`` transitions.
    log_probability : float
        Sum of the transitions' log-probabilities (start/end weights excluded).
    fallbacks : list of dict
        One entry per segment whose target could not be reached in the given
        number of steps: ``{"segment", "target", "reached", "steps"}``.
    """

    states: np.ndarray
    log_probability: float
    fallbacks: list = field(default_factory=list)


def fixed_length_path(model, start, end, n_steps, *, backend="numpy", end_cost=None) -> PathResult:
    """The most probable path from ``start`` to ``end`` in exactly ``n_steps`` transitions.

    Parameters
    ----------
    model : TransitionModel
    start : int or array [K]
        A start state, or log-weights of every possible start (free start).
    end : int, array [K] or None
        An end state, log-weights of every possible end, or ``None`` (free end).
    n_steps : int
        Number of transitions (the path has ``n_steps + 1`` states).
    backend : {"numpy", "numba"}
    end_cost : array [K] or callable returning one, optional
        Used only when ``end`` is a state that cannot be reached in exactly
        ``n_steps``: the path then ends at the reachable state of least
        ``end_cost`` (e.g. the distance of each state's centre to the target's
        centre in Y), and the result records the fallback.

    Returns
    -------
    PathResult

    Raises
    ------
    LipcapError
        If nothing at all is reachable (cannot happen with a fitted model
        whose states all have a successor).

    Notes
    -----
    The forward pass keeps ``delta[t]`` for every step; the backtrace
    re-evaluates the max over the incoming edges of the one state on the
    path at each step, so no argmax table is stored.

    References
    ----------
    The paper, section 4.1: "path probabilities are forward propagated across
    the graph structure for n frames. The optimal path ... is then determined
    by backtracing".
    """
    K = model.n_states_
    n_steps = int(n_steps)
    if n_steps < 0:
        raise ValueError("n_steps must be >= 0")
    if np.ndim(start) == 0:
        s = int(start)
        if not 0 <= s < K:
            raise LipcapError(f"start state {s} is not a state of the model (0..{K - 1})")
        delta0 = np.full(K, NEG_INF)
        delta0[s] = 0.0
    else:
        delta0 = np.asarray(start, np.float64)
    fwd = forward_numba if backend == "numba" else forward_numpy
    delta = fwd(model.incoming, delta0, n_steps)
    last = delta[-1]
    fallbacks = []
    if end is None:
        score = last
    elif np.ndim(end) == 0:
        e = int(end)
        if not 0 <= e < K:
            raise LipcapError(f"end state {e} is not a state of the model (0..{K - 1})")
        if np.isfinite(last[e]):
            score = np.full(K, NEG_INF)
            score[e] = last[e]
        else:
            if callable(end_cost):
                end_cost = end_cost()
            cost = np.asarray(end_cost, np.float64) if end_cost is not None else np.zeros(K)
            best = _nearest_then_most_probable(last, cost)
            score = np.full(K, NEG_INF)
            if best >= 0:
                score[best] = last[best]
            fallbacks.append({"target": e, "steps": n_steps})
    else:
        score = last + np.asarray(end, np.float64)
    best_end = int(np.argmax(score))
    if not np.isfinite(score[best_end]):
        raise LipcapError(f"no path of {n_steps} steps leaves the start state")
    if fallbacks:
        fallbacks[0]["reached"] = best_end
    states = _backtrace(model.incoming, delta, best_end)
    return PathResult(states=states, log_probability=float(last[best_end] - delta0[states[0]]), fallbacks=fallbacks)


def _target_segment(model, a, b, n, backend, C):
    """``(states, log_probability, fallback or None)`` of one segment ``a -> b`` in ``n`` steps."""
    cost = None if C is None else (lambda: np.linalg.norm(C - C[b], axis=1))
    if backend == "numba":
        fast = segment_path_numba(model, a, b, n)
        if fast is not None:
            return fast[0], fast[1], None
        if C is not None and n > 0:
            states, lp, e = fallback_path_numba(model, a, n, cost())
            return states, lp, {"target": b, "steps": n, "reached": e}
    r = fixed_length_path(model, a, b, n, backend=backend, end_cost=cost)
    return r.states, r.log_probability, (r.fallbacks[0] if r.fallbacks else None)


def chain_path(model, target_states, target_frames, n_frames, *, backend="numpy", centres=None,
               free_ends=True) -> PathResult:
    """The most probable state path through timed targets, one state per frame.

    Parameters
    ----------
    model : TransitionModel
    target_states : array [m] int
        The state each target must be in.
    target_frames : array [m] int
        Frame of each target, strictly increasing, in ``[0, n_frames)``.
    n_frames : int
        Length of the output path.
    centres : array [K, d], optional
        State centres in Y; when a target is out of reach in the given number
        of frames the segment follows the best path to the reachable state
        nearest (in Y) the target up to the frame before the target, the path
        then jumps to the target at its frame and the next segment starts
        from it (recorded in ``fallbacks``, whose ``reached`` is the state the
        segment's path would have ended in; the jump into the target is not a
        transition of the chain and the log-probability leaves it out: it is
        that of the path's other transitions).
        Without centres the nearest state is the most probable reachable one.
    free_ends : bool, default True
        Frames before the first and after the last target follow the most
        probable path of that length into / out of the target (free start
        weighted by the state prior, free end); otherwise they hold the
        first / last target state.

    Returns
    -------
    PathResult
        ``states`` has ``n_frames`` entries.

    Notes
    -----
    With hard targets the best path through all of them decomposes into the
    best path of each segment, so segments are solved independently. Targets
    on the same frame are merged (the first one is kept).
    """
    ts = np.asarray(target_states, np.int64).ravel()
    tf = np.asarray(target_frames, np.int64).ravel()
    if ts.size != tf.size or ts.size == 0:
        raise LipcapError("synthesis needs at least one target (state and frame)")
    if ts.min() < 0 or ts.max() >= model.n_states_:
        raise LipcapError(f"targets name state {ts.max() if ts.max() >= model.n_states_ else ts.min()}, "
                          f"the model has states 0..{model.n_states_ - 1}")
    order = np.argsort(tf, kind="stable")
    ts, tf = ts[order], tf[order]
    keep = np.r_[True, tf[1:] != tf[:-1]]
    ts, tf = ts[keep], tf[keep]
    if tf[0] < 0 or tf[-1] >= n_frames:
        raise LipcapError(f"target frames {tf[0]}..{tf[-1]} fall outside the {n_frames} frames of the utterance")
    K = model.n_states_
    out = np.empty(int(n_frames), np.int64)
    logp = 0.0
    fallbacks = []
    cur = int(ts[0])
    # lead-in: frames 0..tf[0]
    if tf[0] > 0:
        if free_ends:
            r = fixed_length_path(model, model.log_prior_, cur, tf[0], backend=backend)
            out[: tf[0] + 1] = r.states
            logp += r.log_probability
        else:
            out[: tf[0] + 1] = cur
    else:
        out[0] = cur
    C = None if centres is None else np.asarray(centres)
    for i in range(1, ts.size):
        b = int(ts[i])
        states, lp, fb = _target_segment(model, cur, b, int(tf[i] - tf[i - 1]), backend, C)
        if fb is not None:
            fb["segment"] = i - 1
            fallbacks.append(fb)
            lp = model.log_probability(states[:-1])  # the path jumps from states[-2] to the target
        out[tf[i - 1] : tf[i] + 1] = states
        logp += lp
        # rejoin at the target itself: starting the next segment from the state reached instead
        # can strand the rest of the utterance in a corner of the graph, target after target
        cur = b
        out[tf[i]] = b
    tail = int(n_frames - 1 - tf[-1])
    if tail > 0:
        if free_ends:
            r = fixed_length_path(model, cur, None, tail, backend=backend)
            out[tf[-1] :] = r.states
            logp += r.log_probability
        else:
            out[tf[-1] :] = cur
    assert out.min() >= 0 and out.max() < K
    return PathResult(states=out, log_probability=float(logp), fallbacks=fallbacks)


def target_posteriors(model, target_states, target_frames, n_frames) -> np.ndarray:
    """Posterior state probabilities of every frame given the timed targets.

    The forward-backward algorithm on the Markov chain with every target
    clamped (an indicator at its frame), a free start weighted by the state
    prior and a free end: ``gamma[t, k] = P(q_t = k | all targets)``.

    Parameters
    ----------
    model : TransitionModel
    target_states, target_frames : array [m] int
    n_frames : int

    Returns
    -------
    gamma : ndarray [n_frames, K] float64, rows summing to 1

    Notes
    -----
    Where the Viterbi path is the single most probable path, ``gamma``
    averages over all the paths through the targets; ``gamma @ state_means``
    is the posterior-mean trajectory, the least-squares estimate under the
    model. Each step is one sparse matrix-vector product, rescaled to sum to
    one (no underflow).
    """
    P, PT = model.transmat_pair()
    K = model.n_states_
    n = int(n_frames)
    clamp = np.full(n, -1, np.int64)
    ts = np.asarray(target_states, np.int64).ravel()
    tf = np.asarray(target_frames, np.int64).ravel()
    for s, f in zip(ts[::-1], tf[::-1]):  # the first target of a frame wins
        clamp[f] = s
    al = np.empty((n, K))
    a = np.exp(model.log_prior_)
    for t in range(n):
        if t:
            a = PT @ a
        if clamp[t] >= 0:  # a target out of reach is imposed all the same
            a = np.zeros(K)
            a[clamp[t]] = 1.0
        a = a / a.sum()
        al[t] = a
    g = np.empty((n, K))
    b = np.ones(K)
    for t in range(n - 1, -1, -1):
        if t < n - 1:
            b = P @ b
        if clamp[t] >= 0:
            b = np.eye(1, K, clamp[t]).ravel() * max(b[clamp[t]], 1e-300)
        b = b / b.sum()
        gt = al[t] * b
        s = gt.sum()
        g[t] = gt / s if s > 0 else al[t]
    return g


_kernels = None


def _get_kernels():
    """The compiled segment and reach kernels (built once; they share one forward pass)."""
    global _kernels
    if _kernels is None:
        import numba

        @numba.njit(cache=True, nogil=True)
        def forward_active(optr, odst, ologp, a, n, dist, h):  # pragma: no cover - compiled
            # max-product forward pass from a over the growing set of states reached; once at
            # most h steps are left, states more than the steps left from the target (dist) are
            # skipped (h < 0: nothing is skipped)
            K = optr.size - 1
            delta = np.full((n + 1, K), -np.inf)
            psi = np.empty((n + 1, K), np.int64)  # read only where delta is finite, which sets it
            delta[0, a] = 0.0
            active = np.empty(K, np.int64)
            new = np.empty(K, np.int64)
            active[0] = a
            na = 1
            for t in range(1, n + 1):
                rem = n - t
                nn = 0
                for q in range(na):
                    j = active[q]
                    dj = delta[t - 1, j]
                    for e in range(optr[j], optr[j + 1]):
                        k = odst[e]
                        if rem <= h and dist[k] > rem:
                            continue
                        v = dj + ologp[e]
                        if v > delta[t, k]:  # strict: the lowest-numbered predecessor wins ties
                            if delta[t, k] == -np.inf:
                                new[nn] = k
                                nn += 1
                            delta[t, k] = v
                            psi[t, k] = j
                # the next step visits its states in increasing order (ties: the lowest-numbered
                # predecessor wins): a sort for few, a scan of the reached row for many
                if nn < 256:
                    active[:nn] = np.sort(new[:nn])
                else:
                    nn = 0
                    row = delta[t]
                    for k in range(K):
                        if row[k] != -np.inf:
                            active[nn] = k
                            nn += 1
                na = nn
                if na == 0:
                    break
            return delta, psi

        @numba.njit(cache=True, nogil=True)
        def bfs_levels(ptr, idx, s, depth):  # pragma: no cover - compiled
            # breadth-first steps from s along the edges ptr/idx (CSR), up to depth; depth + 1 beyond
            K = ptr.size - 1
            dist = np.full(K, depth + 1, np.int64)
            dist[s] = 0
            front = np.empty(K, np.int64)
            nxt = np.empty(K, np.int64)
            front[0] = s
            nf = 1
            for level in range(1, depth + 1):
                nn = 0
                for f in range(nf):
                    k = front[f]
                    for e in range(ptr[k], ptr[k + 1]):
                        j = idx[e]
                        if dist[j] > level:
                            dist[j] = level
                            nxt[nn] = j
                            nn += 1
                front, nxt = nxt, front
                nf = nn
                if nf == 0:
                    break
            return dist

        @numba.njit(cache=True, nogil=True)
        def segment(optr, odst, ologp, iptr, isrc, a, b, n):  # pragma: no cover - compiled
            # steps from each state to b (breadth-first over incoming edges), only up to h = n // 2:
            # the forward pass prunes with it in its second half, where at most h steps are left;
            # in its first half it only holds states reachable from a in fewer than n - h steps.
            # Two balls of radius n/2 instead of one of radius n (the same path: a state pruned
            # cannot reach b, so it is never a predecessor on the best path)
            h = n // 2
            dist = bfs_levels(iptr, isrc, b, h)
            path = np.empty(n + 1, np.int64)
            delta, psi = forward_active(optr, odst, ologp, a, n, dist, h)
            if not np.isfinite(delta[n, b]):
                return path, -np.inf, False
            path[n] = b
            for t in range(n, 0, -1):
                path[t - 1] = psi[t, path[t]]
            return path, delta[n, b], True

        @numba.njit(cache=True, nogil=True)
        def reach(optr, odst, ologp, a, n):  # pragma: no cover - compiled
            delta, psi = forward_active(optr, odst, ologp, a, n, np.zeros(1, np.int64), -1)
            return delta[n], psi

        _kernels = (segment, reach, bfs_levels)
    return _kernels


def _nearest_then_most_probable(last, cost):
    """Index of the reachable state (finite ``last``) of least ``cost``, ties to the most probable; -1 if none."""
    ok = np.isfinite(last)
    if not ok.any():
        return -1
    cmin = cost[ok].min()
    near = ok & (cost <= cmin + 1e-12 * max(1.0, abs(cmin)))
    return int(np.argmax(np.where(near, last, NEG_INF)))


def reachable_within(model, start, n):
    """Boolean mask [K] of the states reachable from ``start`` in at most ``n`` steps (compiled BFS).

    With self-transitions plausible (:func:`synthesis.markov.plausible_transitions`)
    these are also the states reachable in exactly ``n`` steps.
    """
    if not 0 <= int(start) < model.n_states_:
        raise LipcapError(f"state {start} is not a state of the model (0..{model.n_states_ - 1})")
    optr, odst, _ = model.outgoing
    return _get_kernels()[2](optr, odst, int(start), int(n)) <= int(n)


def fallback_path_numba(model, a, n, end_cost):
    """Best ``n``-step path from ``a`` to the reachable state of least ``end_cost`` (ties: most probable).

    The fallback of :func:`chain_path` when a target is out of reach: the
    same choice as :func:`fixed_length_path` with ``end_cost``, over the
    states reachable from ``a`` only (a compiled forward pass over the
    growing reachable set rather than the whole graph at every step).

    Returns
    -------
    states : ndarray [n + 1] int64
    log_probability : float
    reached : int
    """
    if not 0 <= int(a) < model.n_states_:
        raise LipcapError(f"state {a} is not a state of the model (0..{model.n_states_ - 1})")
    optr, odst, ologp = model.outgoing
    last, psi = _get_kernels()[1](optr, odst, ologp, int(a), int(n))
    e = _nearest_then_most_probable(last, np.asarray(end_cost, np.float64))
    if e < 0:
        raise LipcapError(f"no path of {n} steps leaves state {a}")
    path = np.empty(int(n) + 1, np.int64)
    path[-1] = e
    for t in range(int(n), 0, -1):
        path[t - 1] = psi[t, path[t]]
    return path, float(last[e]), e


def segment_path_numba(model, a, b, n):
    """One fixed-length segment ``a -> b`` in ``n`` steps, forward and backtrace compiled.

    Only states that are reachable from ``a`` and, in the second half of the
    segment, can still reach ``b`` in the steps left are visited (a
    breadth-first search from ``b`` over the incoming edges, ``n // 2`` steps
    deep, bounds them), so a segment costs the edges of that corridor rather
    than of the whole graph.

    Returns ``(states, log_probability)`` or ``None`` when ``b`` is out of
    reach (the caller then takes the documented fallback). Same result as
    :func:`fixed_length_path`, without its per-call NumPy overhead.
    """
    optr, odst, ologp = model.outgoing
    iptr, isrc, _ = model.incoming
    path, lp, ok = _get_kernels()[0](optr, odst, ologp, iptr, isrc, int(a), int(b), int(n))
    return (path, float(lp)) if ok else None
