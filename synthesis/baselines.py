"""Direct interpolation of timed targets: the baselines synthesis is measured against.

The paper compares its manifold paths with "a direct interpolation of phone
targets". Here the same targets are interpolated linearly and by a cubic
spline, either in the task space Y (then mapped back by the inverse map) or
in the PCA space X (the targets' own shapes).
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

__all__ = ["interpolate_targets"]


def interpolate_targets(target_frames, values, n_frames, *, kind="linear"):
    """Interpolate per-target values at every frame.

    Parameters
    ----------
    target_frames : array [m] int
        Strictly increasing frames of the targets.
    values : array [m, d]
        The targets' values (points of Y or parameters of X).
    n_frames : int
    kind : {"linear", "spline"}
        Piecewise linear, or a natural cubic spline (SciPy ``CubicSpline``)
        through the targets. Before the first and after the last target the
        value is held.

    Returns
    -------
    ndarray [n_frames, d] float64
    """
    t = np.asarray(target_frames, np.float64).ravel()
    v = np.asarray(values, np.float64)
    v = v.reshape(t.size, -1)
    x = np.arange(int(n_frames), dtype=np.float64)
    if t.size == 1:
        return np.repeat(v, int(n_frames), axis=0)
    if kind == "linear" or t.size == 2:
        return np.stack([np.interp(x, t, v[:, j]) for j in range(v.shape[1])], axis=1)
    if kind != "spline":
        raise ValueError(f"unknown interpolation {kind!r}")
    cs = CubicSpline(t, v, axis=0, bc_type="natural")
    out = cs(np.clip(x, t[0], t[-1]))
    return out
