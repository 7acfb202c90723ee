"""Compiled inner loops of the synthetic talker (numba, cached on disk)."""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["blend_and_pose"]


@numba.njit(cache=True, nogil=True)
def blend_and_pose(coef, fields, rest, R, t, out):  # pragma: no cover - compiled
    """``out[i, v] = R[i] @ (rest[v] + sum_f coef[i, f] fields[f, v]) + t[i]``.

    Written by hand because the blend and the rigid pose fuse into one pass
    over the vertices: NumPy needs a [n, V, 3] temporary per step, this
    writes each output vertex once (float64 arithmetic, float32 output).

    Parameters
    ----------
    coef : float64 [n, F]
    fields : float64 [F, V, 3]
    rest : float64 [V, 3]
    R : float64 [n, 3, 3]
    t : float64 [n, 3]
    out : float32 [n, V, 3]
    """
    n, nf = coef.shape
    nv = rest.shape[0]
    for i in range(n):
        r00, r01, r02 = R[i, 0, 0], R[i, 0, 1], R[i, 0, 2]
        r10, r11, r12 = R[i, 1, 0], R[i, 1, 1], R[i, 1, 2]
        r20, r21, r22 = R[i, 2, 0], R[i, 2, 1], R[i, 2, 2]
        t0, t1, t2 = t[i, 0], t[i, 1], t[i, 2]
        for v in range(nv):
            x = rest[v, 0]
            y = rest[v, 1]
            z = rest[v, 2]
            for f in range(nf):
                c = coef[i, f]
                x += c * fields[f, v, 0]
                y += c * fields[f, v, 1]
                z += c * fields[f, v, 2]
            out[i, v, 0] = np.float32(r00 * x + r01 * y + r02 * z + t0)
            out[i, v, 1] = np.float32(r10 * x + r11 * y + r12 * z + t1)
            out[i, v, 2] = np.float32(r20 * x + r21 * y + r22 * z + t2)
