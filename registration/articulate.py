"""A frame's start for the dense fit: the template's jaw and lip modes fitted to that frame.

The dense fit's closest-point terms pin the skin along its normals only, and
the painted markers lie 10 mm or more apart, clear of the lips: what the
skin does between them (an opened jaw stretching the cheeks, lips rounding
and closing) is left to the fit's rigidity, which spreads it wrongly. The
base face's articulation (its jaw hinge and lip modes, carried in the
template's frame by ``lipcap template``) spans that motion in a few
numbers, fitted here per frame to the frame's markers, lip outline and
surface; the dense fit then starts from it, and keeps it as its rest
shape. A frame fitted from the template is fitted from nothing before it.
A frame that starts from the previous frame's result with ``start=previous``
keeps its own articulated shape as the rest shape, so only the start differs;
one with too few markers to be posed is not articulated.

Written here: a fit of a rig's few articulation parameters to points, a
curve and a surface at once is specific to this template format; the
solver is SciPy's ``least_squares``.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

__all__ = ["articulated", "fit_articulation", "moving_vertices"]


def _in_frame(art: dict, R: np.ndarray, t: np.ndarray) -> dict:
    """The articulation moved rigidly with the template into a frame (``x -> R x + t``)."""
    out = dict(art)
    if art["jaw"] is not None:
        j = art["jaw"]
        out["jaw"] = {"hinge_mm": R @ j["hinge_mm"] + t, "axis": R @ j["axis"], "slide_mm_per_deg": R @ j["slide_mm_per_deg"],
                      "open_deg": j["open_deg"]}
    if art["modes"] is not None:
        out["modes"] = art["modes"] @ R.T
    return out


def moving_vertices(art: dict, n_vertices: int) -> np.ndarray:
    """The vertices [V] bool the articulation moves: a jaw weight above 0.05, or a lip mode moving them more than
    0.05 mm a unit.

    Parameters
    ----------
    art : dict
        :func:`registration.layout.read_articulation`, in any frame (the test is rotation-invariant).
    n_vertices : int
    """
    moved = np.zeros(n_vertices, bool)
    if art.get("jaw_weights") is not None:
        moved |= art["jaw_weights"] > 0.05
    if art.get("modes") is not None:
        moved |= np.linalg.norm(art["modes"], axis=2).max(0) > 0.05
    return moved


def articulated(X: np.ndarray, art: dict, params: np.ndarray) -> np.ndarray:
    """``X`` (the template, posed) with the jaw opened to ``params[0]`` degrees and lip modes ``params[1:]``.

    Parameters
    ----------
    X : array [V, 3]
        The template in the frame ``art`` is given in; it carries the
        articulation of ``art`` (``open_deg``, ``coefficients``).
    art : dict
        :func:`registration.layout.read_articulation`, in ``X``'s frame.
    params : array [1 + K]
        Absolute jaw opening (degrees; ignored without a jaw) and mode coefficients.
    """
    V = X
    if art["jaw"] is not None:
        j = art["jaw"]
        a = float(params[0]) - j["open_deg"]
        if a:
            Rj = Rotation.from_rotvec(j["axis"] / np.linalg.norm(j["axis"]) * np.radians(a)).as_matrix()
            V = V + art["jaw_weights"][:, None] * ((X - j["hinge_mm"]) @ (Rj - np.eye(3)).T + a * j["slide_mm_per_deg"])
    if art["modes"] is not None and len(params) > 1:
        V = V + np.tensordot(np.asarray(params[1:], np.float64) - art["coefficients"][:len(params) - 1], art["modes"], axes=1)
    return V


def fit_articulation(tpl, pose: np.ndarray, R: np.ndarray, t: np.ndarray, P3: np.ndarray, curve: np.ndarray,
                     sv: np.ndarray, sn: np.ndarray, *, data_vertices: np.ndarray, bound: float = 8.0,
                     jaw_range: tuple[float, float] = (-5.0, 25.0), gate_mm: float = 4.0, rounds: int = 6,
                     damping: float = 1e-3, max_jump_mm: float = 12.0,
                     surface_weight: float = 1.0, tree=None) -> tuple[np.ndarray, dict]:
    """The template posed in a frame, its jaw and lip modes fitted to the frame's observations.

    Each round pairs the template's contour samples with their nearest
    lifted contour point and the moving seen skin with its nearest surface
    point (within ``gate_mm``), then solves for the jaw angle and the mode
    coefficients with the pairs held (SciPy ``least_squares``, squared
    residuals): the point markers within ``max_jump_mm`` of the rigid pose to
    their lifted positions, the contour samples to their pairs, the skin to
    its pairs' tangent planes (each term a mean over its pairs, the skin's
    weighted by ``surface_weight``), the coefficients damped towards the
    template's.

    Parameters
    ----------
    tpl : registration.layout.Template
        With ``articulation``.
    pose : array [V, 3]
        The template posed rigidly in the frame.
    R, t : array [3, 3], array [3]
        That pose: ``pose = tpl.vertices @ R.T + t``.
    P3 : array [M, 3]
        The lifted point markers (NaN: unseen).
    curve : array [m, 3]
        The lifted lip-contour points.
    sv, sn : array [S, 3]
        The frame's surface points and normals.
    data_vertices : array of int
        The seen skin that may pair with the surface.
    bound : float
        Largest magnitude of a mode coefficient.
    tree : scipy.spatial.cKDTree, optional
        Of ``sv``, when the caller has it (built here otherwise).

    Returns
    -------
    X : array [V, 3]
    info : dict
        ``jaw_open_deg`` (None without a jaw) and ``lip_modes`` (name: coefficient).
    """
    art = _in_frame(tpl.articulation, R, t)
    K = 0 if art["modes"] is None else len(art["modes"])
    p0 = np.concatenate([[art["jaw"]["open_deg"] if art["jaw"] is not None else 0.0], art["coefficients"][:K]])
    lo = np.concatenate([[jaw_range[0]], np.full(K, -bound)])
    hi = np.concatenate([[jaw_range[1]], np.full(K, bound)])
    p0 = np.clip(p0, lo + 1e-9, hi - 1e-9)
    fixed_jaw = art["jaw"] is None
    if fixed_jaw:
        lo[0], hi[0] = -1e-9, 1e-9
        p0[0] = 0.0
    skin = np.intersect1d(np.asarray(data_vertices, np.int64), np.flatnonzero(moving_vertices(art, len(pose))))
    pts = tpl.points
    with np.errstate(invalid="ignore"):
        # a dot of another marker aside: farther from the rigid pose than an opened jaw moves the chin
        ok_m = np.isfinite(P3).all(1) & (np.linalg.norm(tpl.marker_positions(pose)[pts] - P3, axis=1) < max_jump_mm)
    cids = tpl.contour
    tree = cKDTree(sv) if tree is None else tree
    ctree = cKDTree(curve) if len(curve) else None
    p = p0.copy()
    for _ in range(rounds):
        X = articulated(pose, art, p)
        d, j = tree.query(X[skin], distance_upper_bound=gate_mm)
        ok_s = np.isfinite(d)
        s_idx, s_pt, s_n = skin[ok_s], sv[j[ok_s]], sn[j[ok_s]]
        c_idx, c_pt = np.zeros(0, np.int64), np.zeros((0, 3))
        if ctree is not None and len(cids):
            dc, jc = ctree.query(tpl.marker_positions(X)[cids], distance_upper_bound=gate_mm)
            okc = np.isfinite(dc)
            c_idx, c_pt = cids[okc], curve[jc[okc]]
        n_terms = int(ok_m.sum()) + len(c_idx) + len(s_idx)
        if n_terms < 8:
            break
        wm = 1.0 / np.sqrt(max(int(ok_m.sum()), 1))
        wc = 1.0 / np.sqrt(max(len(c_idx), 1))
        ws = np.sqrt(surface_weight / max(len(s_idx), 1))

        # the residuals see only the vertices of the paired markers' triangles and the paired skin:
        # the solver's many evaluations articulate those alone
        m_ids = np.concatenate([pts[ok_m], c_idx])
        tri_v = tpl.faces[tpl.triangles[m_ids]]
        sub, local = np.unique(np.concatenate([tri_v.ravel(), s_idx]), return_inverse=True)
        tri_l, s_l = local[:tri_v.size].reshape(tri_v.shape), local[tri_v.size:]
        bary, pose_s = tpl.bary[m_ids], pose[sub]
        art_s = dict(art, jaw_weights=None if art.get("jaw_weights") is None else art["jaw_weights"][sub],
                     modes=None if art["modes"] is None else art["modes"][:, sub])
        targets = np.concatenate([P3[ok_m], c_pt])
        wmc = np.repeat([wm, wc], [int(ok_m.sum()), len(c_idx)])[:, None]

        def residuals(q):
            Y = articulated(pose_s, art_s, q)
            M = np.einsum("mk,mkj->mj", bary, Y[tri_l])
            r = [(wmc * (M - targets)).ravel(), ws * np.einsum("ij,ij->i", Y[s_l] - s_pt, s_n),
                 np.sqrt(damping) * (q[1:] - p0[1:])]
            return np.concatenate(r)

        sol = least_squares(residuals, p, bounds=(lo, hi), max_nfev=40)
        step = np.abs(sol.x - p).max()
        p = sol.x
        if step < 1e-3:
            break
    X = articulated(pose, art, p)
    return X, {"jaw_open_deg": float(p[0]) if not fixed_jaw else None,
               "lip_modes": dict(zip(art["mode_names"], map(float, p[1:])))}
