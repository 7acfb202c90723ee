"""The local tangent space of the manifold and the four-way phase of each frame (paper, section 3.2).

At every frame ``F^y_i`` the shape-like vector ``s_i`` and the velocity-like
vector ``v_i`` are the gradients, in the task space, of the lip-opening
coordinate (the paper's first X component; see
:meth:`manifold.ManifoldModel.opening_coordinates`) and of its velocity,
estimated by a local least-squares linear regression over the nearest
training frames (:func:`frame_tangents`); :func:`local_tangents` does the
same per K-means state. The global S and V are the same regressions over
all frames; the zero-velocity plane is the zero set of the global linear
model of the velocity, whose normal is V.

Each frame's displacement along its trajectory, ``z_i``, is classified by the
signs of ``z_i . s_i`` (opening when positive) and ``z_i . v_i`` (the
opening velocity grows when positive): opening-accelerating,
opening-decelerating, closing-accelerating, closing-decelerating.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ._blas import lstsq, single_thread

__all__ = [
    "PHASE_NAMES",
    "frame_tangents",
    "local_tangents",
    "global_directions",
    "trajectory_displacements",
    "classify_phases",
    "true_phase_filters",
    "phase_agreement",
]

#: Class codes, the same as the generator's ``phase`` extra.
PHASE_NAMES = ("opening-accelerating", "opening-decelerating", "closing-accelerating", "closing-decelerating")


def _gradient(Y, u):
    A = np.hstack([Y - Y.mean(0), np.ones((Y.shape[0], 1))])
    coef, *_ = lstsq(A, u)
    return coef[:-1], coef[-1] + 0.0


def _unit(g):
    n = np.linalg.norm(g)
    return g / n if n > 0 else g


def frame_tangents(Y, shape, velocity, *, n_neighbors: int = 60, reference=None, block_size: int = 4096):
    """Local shape-like and velocity-like unit vectors at every frame.

    Parameters
    ----------
    Y : array [n, d]
        Task-space coordinates of the frames where the tangents are wanted.
    shape, velocity : array [m]
        The shape (opening) coordinate and its velocity of the reference
        frames.
    n_neighbors : int
        Size of the neighbourhood of the local regression.
    reference : array [m, d], optional
        Task-space coordinates of the frames the neighbours are drawn from
        (``Y`` itself by default).

    Returns
    -------
    s, v : ndarray [n, d] float32, unit rows

    Notes
    -----
    The paper defines the local tangent space at each ``F^y_i``. Here ``s_i``
    and ``v_i`` are the gradients of the local least-squares linear models
    of the shape and the velocity coordinate over the ``n_neighbors``
    nearest reference frames of ``F^y_i`` (a tiny ridge keeps the
    normal equations regular), normalised.
    """
    Y = np.asarray(Y, np.float64)
    R = Y if reference is None else np.asarray(reference, np.float64)
    shape = np.asarray(shape, np.float64)
    velocity = np.asarray(velocity, np.float64)
    k = int(min(max(n_neighbors, Y.shape[1] + 2), R.shape[0]))
    tree = cKDTree(R)
    s = np.zeros(Y.shape, np.float32)
    v = np.zeros(Y.shape, np.float32)
    d = Y.shape[1]
    for a in range(0, Y.shape[0], block_size):
        _, nn = tree.query(Y[a : a + block_size], k)
        P = R[nn]
        P -= P.mean(1, keepdims=True)
        U = np.stack([shape[nn], velocity[nn]], -1)
        U -= U.mean(1, keepdims=True)
        A = np.einsum("bki,bkj->bij", P, P)
        A += (1e-9 * np.trace(A, axis1=1, axis2=2) + 1e-300)[:, None, None] * np.eye(d)
        B = np.einsum("bki,bkc->bic", P, U)
        with single_thread():
            g = np.linalg.solve(A, B)
        n = np.linalg.norm(g, axis=1, keepdims=True)
        g = g / np.where(n > 0, n, 1.0)
        s[a : a + g.shape[0]] = g[:, :, 0]
        v[a : a + g.shape[0]] = g[:, :, 1]
    return s, v


def local_tangents(Y, shape, velocity, labels, centers, *, min_frames: int = 30):
    """Local shape-like and velocity-like unit vectors of every state.

    Parameters
    ----------
    Y : array [n, d]
        Task-space coordinates (first d dimensions).
    shape, velocity : array [n]
        The first shape coordinate and the first velocity coordinate.
    labels : array [n] int
    centers : array [K, d]
    min_frames : int
        The regression of a state uses its frames and those of its nearest
        states (by centre distance) until at least this many.

    Returns
    -------
    s, v : ndarray [K, d] float64, unit rows
    """
    Y = np.asarray(Y, np.float64)
    centers = np.asarray(centers, np.float64)
    K, d = centers.shape
    need = max(int(min_frames), d + 2)
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(np.asarray(labels)[order], np.arange(K + 1))
    members = [order[bounds[k] : bounds[k + 1]] for k in range(K)]
    cdist = np.linalg.norm(centers[:, None] - centers[None], axis=-1)
    s = np.zeros((K, d))
    v = np.zeros((K, d))
    for k in range(K):
        idx = []
        for j in np.argsort(cdist[k]):
            idx.append(members[j])
            if sum(len(m) for m in idx) >= need:
                break
        idx = np.concatenate(idx)
        s[k] = _unit(_gradient(Y[idx], shape[idx])[0])
        v[k] = _unit(_gradient(Y[idx], velocity[idx])[0])
    return s, v


def global_directions(Y, shape, velocity):
    """Global S, V (unit vectors) and the zero-velocity plane ``normal . y = offset``.

    Returns
    -------
    dict with ``S``, ``V`` [d], ``plane_normal`` [d] (= V), ``plane_offset``
    (float), ``shape_r2`` and ``velocity_r2`` (how well the linear models fit).
    """
    Y = np.asarray(Y, np.float64)
    gs, _ = _gradient(Y, shape)
    gv, cv = _gradient(Y, velocity)
    ym = Y.mean(0)

    def r2(g, u):
        pred = (Y - ym) @ g
        u = u - u.mean()
        return float(1 - ((u - pred) ** 2).sum() / max((u**2).sum(), 1e-300))

    n = np.linalg.norm(gv)
    # velocity = cv + gv . (y - ym) = 0  <=>  (gv/|gv|) . y = (gv . ym - cv) / |gv|
    return {
        "S": _unit(gs),
        "V": _unit(gv),
        "plane_normal": _unit(gv),
        "plane_offset": float((gv @ ym - cv) / n) if n > 0 else 0.0,
        "shape_r2": r2(gs, shape),
        "velocity_r2": r2(gv, velocity),
    }


def trajectory_displacements(Y, frame_sentence):
    """Displacement of each frame along its trajectory, never across sentences.

    The central difference ``(Y_{i+1} - Y_{i-1}) / 2`` where both neighbours
    are in the frame's sentence, else the one-sided difference; zero for a
    one-frame sentence. (The paper's ``z_i = F^y_i - F^y_{i+1}`` is the
    negated forward difference; the central one is centred on the frame.)
    """
    Y = np.asarray(Y, np.float64)
    s = np.asarray(frame_sentence)
    n = Y.shape[0]
    fwd = np.zeros_like(Y)
    bwd = np.zeros_like(Y)
    has_next = np.zeros(n, bool)
    has_prev = np.zeros(n, bool)
    if n > 1:
        same = s[1:] == s[:-1]
        d = Y[1:] - Y[:-1]
        has_next[:-1] = same
        has_prev[1:] = same
        fwd[:-1][same] = d[same]
        bwd[1:][same] = d[same]
    both = has_next & has_prev
    z = fwd + bwd
    z[both] *= 0.5
    return z


def classify_phases(Y, frame_sentence, s, v, labels=None):
    """Four-way phase of every frame from the signs of ``z . s_i`` and ``z . v_i``.

    Parameters
    ----------
    Y : array [n, d]
    frame_sentence : array [n]
    s, v : array [n, d] (per frame) or [K, d] (per state, with ``labels``)
    labels : array [n] int, optional

    Returns
    -------
    ndarray [n] int8
        0 opening-accelerating, 1 opening-decelerating, 2 closing-accelerating,
        3 closing-decelerating, -1 where the frame does not move.

    Notes
    -----
    Opening when the shape coordinate grows along the displacement
    (``z . s > 0``); accelerating when the velocity coordinate moves away
    from zero: it grows while opening, falls while closing.
    """
    z = trajectory_displacements(Y, frame_sentence)
    if labels is not None:
        s, v = s[labels], v[labels]
    zs = np.einsum("ij,ij->i", z, s)
    zv = np.einsum("ij,ij->i", z, v)
    opening = zs > 0
    up = zv > 0
    out = np.where(opening, np.where(up, 0, 1), np.where(up, 3, 2)).astype(np.int8)
    out[~np.any(z != 0, axis=1)] = -1
    return out


def _central_derivative(x, frame_sentence, fps):
    x = np.asarray(x, np.float64)
    s = np.asarray(frame_sentence)
    d = trajectory_displacements(x[:, None], s)[:, 0] * fps
    return d


def true_phase_filters(aperture_mm, frame_sentence, *, fps: float = 60.0, speed_threshold: float = 10.0,
                       accel_threshold: float = 200.0):
    """Frames whose true aperture moves fast enough for the phase to be defined.

    Parameters
    ----------
    aperture_mm : array [n]
        True inner-lip gap per frame.
    speed_threshold : float
        mm/s; frames with ``|d aperture / dt|`` above it count for opening vs
        closing.
    accel_threshold : float
        mm/s^2; frames that also have ``|d^2 aperture / dt^2|`` above it count
        for the four-way class.

    Returns
    -------
    fast, fast_and_accel : ndarray [n] bool
    speed, accel : ndarray [n] float64 (mm/s, mm/s^2), central differences within sentences
    """
    speed = _central_derivative(aperture_mm, frame_sentence, fps)
    accel = _central_derivative(speed, frame_sentence, fps)
    fast = np.abs(speed) > speed_threshold
    return fast, fast & (np.abs(accel) > accel_threshold), speed, accel


def phase_agreement(predicted, true_phase, fast, fast_and_accel):
    """Agreement of predicted and true phase codes.

    Returns
    -------
    open_close : float
        Fraction of ``fast`` frames with the same opening/closing half.
    four_way : float
        Fraction of ``fast_and_accel`` frames with the same class.
    """
    p = np.asarray(predicted)
    t = np.asarray(true_phase)
    f = fast & (t >= 0) & (p >= 0)
    g = fast_and_accel & (t >= 0) & (p >= 0)
    oc = float(np.mean((p[f] <= 1) == (t[f] <= 1))) if f.any() else float("nan")
    fw = float(np.mean(p[g] == t[g])) if g.any() else float("nan")
    return oc, fw
