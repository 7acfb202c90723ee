"""Per-vertex error between two sequences of one topology, for a colour map.

The error of a vertex is the Euclidean distance (mm) between its positions
in the two sequences at the frames shown together. No alignment is applied:
both sequences are in the face frame, so any offset is part of the error.
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

__all__ = ["vertex_error", "sequence_error_range"]


def vertex_error(a, b, *, out=None) -> np.ndarray:
    """Distance between corresponding vertices.

    Parameters
    ----------
    a, b : array [V, 3] or [N, V, 3]
        Vertex positions, mm.
    out : ndarray, optional
        Float32 array of the result's shape, written in place (the viewer
        updates the mesh's scalars this way every frame).

    Returns
    -------
    ndarray [V] or [N, V], float32, mm
    """
    a = np.asarray(a, dtype=np.float32)
    b = np.asarray(b, dtype=np.float32)
    if a.shape != b.shape or a.shape[-1] != 3:
        raise ValueError(f"vertex arrays must have one shape [..., V, 3], got {a.shape} and {b.shape}")
    d = a - b
    e = np.sqrt(np.einsum("...i,...i->...", d, d))
    if out is None:
        return e.astype(np.float32, copy=False)
    out[...] = e
    return out


def sequence_error_range(seq_a, seq_b, frames_a, frames_b, *, chunk: int = 512, percentile: float = 100.0,
                         progress: bool = True) -> float:
    """The largest (or a percentile of the) vertex error over the frames shown together.

    Parameters
    ----------
    seq_a, seq_b : MeshSequence
    frames_a, frames_b : int arrays [M]
        Frame of each sequence at each timeline frame.
    chunk : int, keyword-only
        Frames read at a time (memory stays bounded on long sequences).
    percentile : float, keyword-only
        100 for the maximum; lower values keep one outlier from washing out
        the colour scale.
    progress : bool, keyword-only
        A progress bar on long sequences (more than 4,000 frames).

    Returns
    -------
    float
        mm; the colour map's upper limit (0 when the sequences agree).
    """
    frames_a = np.asarray(frames_a)
    frames_b = np.asarray(frames_b)
    peaks = []
    values = []
    starts = range(0, len(frames_a), chunk)
    for s in tqdm(starts, desc="error scale", unit="chunk", leave=False, disable=True if not progress or len(frames_a) <= 4000 else None):
        ea = np.asarray(seq_a.vertices[frames_a[s : s + chunk]])
        eb = np.asarray(seq_b.vertices[frames_b[s : s + chunk]])
        e = vertex_error(ea, eb)
        if percentile >= 100.0:
            peaks.append(float(e.max()) if e.size else 0.0)
        else:
            values.append(np.percentile(e, percentile, axis=1))
    if percentile >= 100.0:
        return max(peaks) if peaks else 0.0
    return float(np.max(np.concatenate(values))) if values else 0.0
