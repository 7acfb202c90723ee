"""Frame-to-frame tracking of point markers with stable identities."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["assign", "track_markers"]


def assign(predicted: np.ndarray, detected: np.ndarray, gate_px: float) -> np.ndarray:
    """Match predicted marker positions to detections (Hungarian, gated).

    Parameters
    ----------
    predicted : array [M, 2]
        NaN rows are markers with no prediction.
    detected : array [n, 2]
    gate_px : float
        Matches farther than this are refused.

    Returns
    -------
    int array [M]
        Index of the detection of each marker, -1 where none.
    """
    out = np.full(len(predicted), -1, np.int64)
    ok = np.isfinite(predicted).all(1)
    if not ok.any() or len(detected) == 0:
        return out
    P = predicted[ok]
    C = np.linalg.norm(P[:, None, :] - detected[None, :, :], axis=2)
    big = 1e6
    C = np.where(C <= gate_px, C, big)
    r, c = linear_sum_assignment(C)
    good = C[r, c] < big
    idx = np.flatnonzero(ok)
    out[idx[r[good]]] = c[good]
    return out


def track_markers(
    detections: list[np.ndarray],
    initial: np.ndarray,
    *,
    gate_px: float = 6.0,
    max_missing: int = 5,
) -> np.ndarray:
    """Track markers through a sequence of per-frame detections.

    Parameters
    ----------
    detections : list of arrays [n_f, 2]
        Dot centroids found in each frame (any order).
    initial : array [M, 2]
        Where each marker (by identity) is expected in the first frame, e.g.
        the projection of the marker layout on the template; NaN for markers
        not expected to be visible.
    gate_px : float
        Largest accepted distance between prediction and detection.
    max_missing : int
        A marker unseen for this many frames is predicted no further until
        it is re-acquired near its last position.

    Returns
    -------
    array [F, M, 2]
        Tracked positions, NaN where a marker was not found.

    Notes
    -----
    Constant-velocity prediction, then an optimal one-to-one assignment
    (Hungarian algorithm, SciPy) with a gate, so identities stay stable when
    markers cross close to each other and no detection is used twice.
    """
    M = len(initial)
    F = len(detections)
    out = np.full((F, M, 2), np.nan)
    last = np.asarray(initial, np.float64).copy()
    vel = np.zeros((M, 2))
    missing = np.zeros(M, np.int64)
    for f, det in enumerate(detections):
        det = np.asarray(det, np.float64).reshape(-1, 2)
        pred = last + vel
        pred[missing > max_missing] = last[missing > max_missing]
        g = np.where(missing > 0, gate_px * 2, gate_px) if f else np.full(M, gate_px * 2)
        match = assign(pred, det, float(g.max()))
        # enforce the per-marker gate
        hit = match >= 0
        d = np.full(M, np.inf)
        d[hit] = np.linalg.norm(det[match[hit]] - pred[hit], axis=1)
        hit &= d <= g
        # a frame with no detection at all (markers hidden, or too faint to find) tracks nothing
        new = np.where(hit[:, None], det[np.maximum(match, 0)], np.nan) if len(det) else np.full((M, 2), np.nan)
        out[f] = new
        seen = hit & np.isfinite(last).all(1)
        vel[seen] = new[seen] - last[seen] if f else 0.0
        vel[~hit] *= 0.5
        last[hit] = new[hit]
        missing[hit] = 0
        missing[~hit] += 1
    return out
