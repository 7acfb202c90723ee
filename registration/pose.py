"""A frame's rigid head pose refined on its surface, before the jaw and lip modes are fitted.

The pose from the skull's markers alone (Kabsch) carries their lifting
noise and the template's own marker placement: a few tenths of a degree of
tilt that the dense fit can only take out slowly, as ARAP's local-global
iterations turn a whole region (a rotation of the upper face costs its
rigidity term nothing, and each iteration's rotations lag its positions).
Fitted with the skull's seen skin against the surface's tangent planes as
well, the pose starts the dense fit where it would end, so a frame fitted
from the template and one fitted from the frame before it agree.

Written here: a point-to-plane rigid ICP step with point landmarks is a
6 x 6 linear solve per iteration (Chen and Medioni 1992), simpler to write
than to bend Open3D's registration (which takes no landmarks) to; the
closest points come from SciPy's k-d tree.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

__all__ = ["refine_pose"]


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices [N, 3, 3] of vectors [N, 3]: ``_skew(v) @ w == v x w``."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1), np.stack([v[:, 2], z, -v[:, 0]], 1),
                     np.stack([-v[:, 1], v[:, 0], z], 1)], 1)


def refine_pose(skin: np.ndarray, markers: np.ndarray, targets: np.ndarray, sv: np.ndarray, sn: np.ndarray, *,
                tree: cKDTree | None = None, iterations: int = 4, gate_mm: float = 3.0,
                surface_weight: float = 100.0) -> tuple[np.ndarray, np.ndarray, dict]:
    """The rigid motion that best puts posed skin on a surface and posed markers on their lifted positions.

    Minimises ``mean_m |R m + t - p_m|^2 + surface_weight * mean_s (n_s . (R x_s + t - q_s))^2``
    over the rotation ``R`` and translation ``t``, pairing each skin vertex
    ``x_s`` with its closest surface point ``q_s`` (within ``gate_mm``, normal
    ``n_s``) anew at each iteration, the rotation linearised about the
    points' centroid (Gauss-Newton).

    Parameters
    ----------
    skin : array [S, 3]
        Posed vertices that move with the head (the skull's seen skin).
    markers : array [M, 3]
        Posed marker positions, and ``targets`` [M, 3] their lifted
        positions (rows with NaN are left out).
    sv, sn : array [P, 3]
        The frame's surface points and unit normals.
    tree : scipy.spatial.cKDTree, optional
        Of ``sv``.
    iterations : int
    gate_mm : float
        Largest distance of a skin vertex's pair.
    surface_weight : float
        Weight of the surface's mean squared residual against the markers'.

    Returns
    -------
    R : array [3, 3]
    t : array [3]
        The motion ``x -> R x + t`` to apply after the given pose.
    info : dict
        ``rotation_deg`` and ``translation_mm`` of that motion, and
        ``skin_pairs``.
    """
    skin = np.asarray(skin, np.float64)
    ok = np.isfinite(markers).all(1) & np.isfinite(targets).all(1)
    m, p = np.asarray(markers, np.float64)[ok], np.asarray(targets, np.float64)[ok]
    tree = cKDTree(sv) if tree is None else tree
    R, t = np.eye(3), np.zeros(3)
    c = skin.mean(0) if len(skin) else (m.mean(0) if len(m) else np.zeros(3))
    pairs = 0
    for _ in range(iterations):
        x = skin @ R.T + t
        d, j = tree.query(x, distance_upper_bound=gate_mm)
        hit = np.isfinite(d)
        pairs = int(hit.sum())
        if pairs + len(m) < 6:
            break
        q, n, xs = sv[j[hit]], sn[j[hit]], x[hit]
        # surface rows: n . (x - q) + w . ((x - c) x n) + tau . n
        Js = np.hstack([np.cross(xs - c, n), n])
        rs = np.einsum("ij,ij->i", xs - q, n)
        mm = m @ R.T + t
        # marker rows: (m - p) + w x (m - c) + tau = (m - p) - [m - c]x w + tau
        Jm = np.concatenate([-_skew(mm - c), np.broadcast_to(np.eye(3), (len(mm), 3, 3))], axis=2).reshape(-1, 6)
        rm = (mm - p).reshape(-1)
        ws = surface_weight / max(pairs, 1)
        wm = 1.0 / max(len(m), 1)
        A = ws * Js.T @ Js + wm * Jm.T @ Jm
        b = ws * Js.T @ rs + wm * Jm.T @ rm
        step = -np.linalg.solve(A + 1e-9 * np.eye(6), b)
        dR = Rotation.from_rotvec(step[:3]).as_matrix()
        # x -> dR (x - c) + c + tau, after the motion so far
        R, t = dR @ R, dR @ (t - c) + c + step[3:]
        if np.abs(step[:3]).max() < 1e-6 and np.abs(step[3:]).max() < 1e-5:
            break
    angle = float(np.degrees(Rotation.from_matrix(R).magnitude()))
    return R, t, {"rotation_deg": angle, "translation_mm": float(np.linalg.norm(t + R @ c - c)),
                  "skin_pairs": pairs}
