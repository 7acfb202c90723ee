"""Phone mid-points on the manifold and the bilabial comparison (paper, section 5)."""

from __future__ import annotations

import numpy as np

from lipcap.phones import normalise_phone

__all__ = ["phone_midpoints", "phone_clusters", "bilabial_comparison", "BILABIAL_SET"]

#: The paper's bilabials.
BILABIAL_SET = ("p", "b", "m")


def phone_midpoints(sequences, offsets):
    """The training frame at the temporal mid-point of every labelled phone.

    Parameters
    ----------
    sequences : list of MeshSequence
    offsets : array of int
        Index of each sequence's first frame among the training frames.

    Returns
    -------
    frames : ndarray [P] int64
    labels : list of str (TIMIT symbols)
    """
    frames, labels = [], []
    for seq, off in zip(sequences, offsets):
        for s in seq.sentences:
            for ph in seq.phones(s.id):
                lab = normalise_phone(ph.label) or ph.label
                i = int(round(0.5 * (ph.start + ph.end) * seq.fps))
                if s.frames == 0:
                    continue
                i = min(max(i, 0), s.frames - 1)
                frames.append(int(off) + s.start + i)
                labels.append(lab)
    return np.asarray(frames, np.int64), labels


def phone_clusters(Y, frames, labels, *, min_count: int = 2):
    """Per-phone mean and covariance of the mid-points in Y.

    Returns
    -------
    dict of label -> {"count", "mean" [d], "cov" [d, d]} for phones with at
    least ``min_count`` mid-points.
    """
    Y = np.asarray(Y, np.float64)
    out = {}
    labels = np.asarray(labels, dtype=object)
    for lab in sorted(set(labels.tolist())):
        idx = np.asarray(frames)[labels == lab]
        if idx.size < min_count:
            continue
        P = Y[idx]
        out[str(lab)] = {"count": int(idx.size), "mean": P.mean(0), "cov": np.cov(P, rowvar=False)}
    return out


def bilabial_comparison(Y, frames, labels, phases, S, V, *, phones=BILABIAL_SET):
    """Where the /p b m/ mid-points lie on the speech cycle.

    Parameters
    ----------
    Y : array [n, d]
    frames, labels : mid-points (see :func:`phone_midpoints`)
    phases : array [n] int
        Per-frame phase code (see :func:`manifold.tangent.classify_phases`).
    S, V : array [d]
        Global shape and velocity directions.

    Returns
    -------
    dict of phone -> {"count", "opening_fraction", "closing_fraction",
    "mean_s", "mean_v", "sd_s", "sd_v"}; positions along S and V are relative
    to the mean of all training frames.
    """
    Y = np.asarray(Y, np.float64)
    ym = Y.mean(0)
    labels = np.asarray(labels, dtype=object)
    out = {}
    for ph in phones:
        idx = np.asarray(frames)[labels == ph]
        if idx.size == 0:
            out[ph] = {"count": 0}
            continue
        p = np.asarray(phases)[idx]
        moving = p >= 0
        a = (Y[idx] - ym) @ S
        b = (Y[idx] - ym) @ V
        out[ph] = {
            "count": int(idx.size),
            "opening_fraction": float(np.mean(p[moving] <= 1)) if moving.any() else float("nan"),
            "closing_fraction": float(np.mean(p[moving] >= 2)) if moving.any() else float("nan"),
            "mean_s": float(a.mean()),
            "mean_v": float(b.mean()),
            "sd_s": float(a.std()),
            "sd_v": float(b.std()),
        }
    return out
