"""Rig extrinsics: every camera's pose in one rig frame, refined jointly.

Calibrate each camera on its own first (:mod:`capture.intrinsics`), then:

1. **Initialisation.** Each kept view gives a board -> camera pose. The
   cameras form a graph whose edges are the views two cameras share; a
   maximum spanning tree of that graph (``scipy.sparse.csgraph``), rooted at
   the reference camera, chains relative poses out from it. Each edge's
   relative pose is a robust consensus over the shared views (rotation by
   the chordal mean of the inliers, ``scipy.spatial.transform.Rotation.mean``).
   Board poses in the rig frame are then averaged over the cameras that saw
   them; for a plain chessboard, whose corner order a detector may return
   turned by 180 degrees, a view seen the other way round by one camera is
   turned back here.
2. **Bundle adjustment.** Camera poses (the reference camera fixed), board
   poses and, by default, each camera's intrinsics and distortion are refined
   together over all cameras and views with ``scipy.optimize.least_squares``
   (trust-region reflective with exact steps, the Jacobian's sparsity
   pattern exploited so that finite differences need only 21 grouped
   evaluations, ``x_scale='jac'``, Huber loss). Observations that stay inconsistent with the rest after the fit
   are rejected and reported, and the fit is repeated without them.

Rig frame: the reference camera's frame (by default the first camera of the
first stereo pair): ``x_cam = R @ X_rig + t`` with ``R = I, t = 0`` for it.
:func:`align_rig` moves a calibration into another rig's frame.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix, lil_matrix
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree
from scipy.spatial.transform import Rotation

from capture.intrinsics import robust_sigma
from lipcap.board import BoardSpec
from lipcap.errors import LipcapError
from lipcap.rigfile import Camera, Rig

__all__ = [
    "RigCalibration",
    "calibrate_rig",
    "initial_poses",
    "bundle_adjust",
    "align_rig",
    "relative_pose",
    "project_points",
    "camera_kind",
    "default_pairs",
]


# --------------------------------------------------------------------------- small pose helpers

def _T(rvec, tvec) -> np.ndarray:
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3))[0]
    T[:3, 3] = np.asarray(tvec, np.float64).reshape(3)
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def _rvec(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _mean_pose(Ts) -> np.ndarray:
    Ts = np.asarray(Ts)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_matrix(Ts[:, :3, :3]).mean().as_matrix()
    out[:3, 3] = Ts[:, :3, 3].mean(0)
    return out


def relative_pose(cam_a: Camera, cam_b: Camera) -> tuple[np.ndarray, np.ndarray]:
    """``(R, T)`` taking camera ``a`` coordinates to camera ``b`` (``x_b = R x_a + T``), as ``cv2.stereoCalibrate``."""
    R = cam_b.R @ cam_a.R.T
    return R, cam_b.t - R @ cam_a.t


def _board_flip(board: BoardSpec) -> np.ndarray | None:
    """Board -> board transform of a plain chessboard's 180 degree corner-order ambiguity."""
    if board.kind != "chessboard":
        return None
    W = (board.nx - 1) * board.square_mm
    H = (board.ny - 1) * board.square_mm
    F = np.diag([-1.0, -1.0, 1.0, 1.0])
    F[0, 3], F[1, 3] = W, H
    return F


# --------------------------------------------------------------------------- naming conventions

def camera_kind(name: str) -> str:
    """``"colour"`` for names containing colour/color/rgb, else ``"ir"``."""
    n = name.lower()
    return "colour" if any(k in n for k in ("colour", "color", "rgb")) else "ir"


def default_pairs(names) -> list[tuple[str, str]]:
    """Stereo pairs by name: ``<prefix>0`` with ``<prefix>1`` (e.g. ``left_ir0``, ``left_ir1``)."""
    names = list(names)
    pairs = []
    for a in names:
        if a.endswith("0") and a[:-1] + "1" in names:
            pairs.append((a, a[:-1] + "1"))
    return pairs


# --------------------------------------------------------------------------- initialisation

def _edge_consensus(rels: list[list[np.ndarray]], *, rot_tol_deg=1.0, trans_tol=0.02):
    """Robust consensus of candidate relative poses; ``rels[i]`` are one view's candidates.

    Returns the consensus pose and, per view, the index of the chosen candidate.
    """
    cands = [(i, k, T) for i, cs in enumerate(rels) for k, T in enumerate(cs)]
    best, best_score = None, -1
    for _, _, T in cands:
        score = 0
        for _, _, U in cands:
            tn = max(np.linalg.norm(T[:3, 3]), 1.0)
            if _angle_deg(T[:3, :3], U[:3, :3]) < rot_tol_deg and np.linalg.norm(T[:3, 3] - U[:3, 3]) < trans_tol * tn + 1.0:
                score += 1
        if score > best_score:
            best, best_score = T, score
    choice = []
    inl = []
    for cs in rels:
        d = [(_angle_deg(best[:3, :3], U[:3, :3]), k) for k, U in enumerate(cs)]
        a, k = min(d)
        choice.append(k)
        if a < 3 * rot_tol_deg:
            inl.append(cs[k])
    return _mean_pose(inl if inl else [best]), choice


def initial_poses(intrinsics: dict, board: BoardSpec, *, reference: str | None = None):
    """Initial camera and board poses in the rig frame from per-camera board poses.

    Parameters
    ----------
    intrinsics : dict camera -> Intrinsics
    board : BoardSpec
    reference : str, optional
        The camera whose frame is the rig frame (default: the first).

    Returns
    -------
    cam_T : dict camera -> ndarray [4, 4]
        Rig -> camera transforms.
    board_T : dict view -> ndarray [4, 4]
        Board -> rig transforms.
    flips : set of (camera, view)
        Chessboard views whose corner order was turned by 180 degrees.

    Raises
    ------
    ValueError
        ``reference`` is not one of the cameras.
    LipcapError
        A camera that shares no view with the others.
    """
    names = list(intrinsics)
    ref = reference or names[0]
    if ref not in intrinsics:
        raise ValueError(f"reference {ref!r} is not among the cameras ({', '.join(names)})")
    F = _board_flip(board)
    poses = {c: {v: _T(*p) for v, p in intrinsics[c].poses.items()} for c in names}
    n = len(names)
    W = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            W[i, j] = W[j, i] = len(set(poses[names[i]]) & set(poses[names[j]]))
    # maximum spanning tree over shared views = minimum over (big - shared)
    big = W.max() + 1.0
    M = np.where(W > 0, big - W, 0.0)
    tree = minimum_spanning_tree(csr_matrix(M))
    tree = tree + tree.T
    order, pred = breadth_first_order(tree, names.index(ref), directed=False, return_predecessors=True)
    placed = set(order.tolist())
    lonely = [names[i] for i in range(n) if i not in placed]
    if lonely:
        raise LipcapError(
            f"camera {lonely[0]} shares no board view with camera {ref} or any camera linked to it; "
            "cannot place it in the rig (capture views that both see)")
    cam_T = {ref: np.eye(4)}
    for i in order[1:]:
        a, b = names[pred[i]], names[i]
        common = sorted(set(poses[a]) & set(poses[b]))
        rels = []
        for v in common:
            Ta_inv = _inv(poses[a][v])
            cs = [poses[b][v] @ Ta_inv]
            if F is not None:
                cs.append(poses[b][v] @ F @ Ta_inv)
            rels.append(cs)
        rel, _ = _edge_consensus(rels)
        cam_T[b] = rel @ cam_T[a]
    # board poses: from the camera seeing most corners, flips resolved against it
    views = sorted({v for c in names for v in poses[c]})
    board_T, flips = {}, set()
    for v in views:
        seen = [c for c in names if v in poses[c]]
        c0 = max(seen, key=lambda c: len(intrinsics[c].observations[v][0]))
        T0 = _inv(cam_T[c0]) @ poses[c0][v]
        ests = []
        for c in seen:
            Tc = poses[c][v]
            if F is not None and c != c0:
                pred_T = cam_T[c] @ T0
                if _angle_deg(pred_T[:3, :3], (Tc @ F)[:3, :3]) < _angle_deg(pred_T[:3, :3], Tc[:3, :3]):
                    flips.add((c, v))
                    Tc = Tc @ F
            ests.append(_inv(cam_T[c]) @ Tc)
        board_T[v] = _mean_pose(ests)
    return cam_T, board_T, flips


# --------------------------------------------------------------------------- projection

def project_points(P_board, view_rv, view_t, cam_rv, cam_t, intr) -> np.ndarray:
    """OpenCV-model projection of board points through board and camera poses, vectorised.

    Parameters
    ----------
    P_board : ndarray [n, 3]
        Board points, mm.
    view_rv, view_t : ndarray [n, 3]
        Board -> rig rotation vectors and translations, per point.
    cam_rv, cam_t : ndarray [n, 3]
        Rig -> camera rotation vectors and translations, per point.
    intr : ndarray [n, 9]
        ``fx fy cx cy k1 k2 p1 p2 k3`` per point.

    Returns
    -------
    ndarray [n, 2]
        Pixels.

    Notes
    -----
    Written with NumPy rather than ``cv2.projectPoints`` so that every
    observation of every camera and view is projected in one call, as the
    bundle adjustment's finite differences need; it matches
    ``cv2.projectPoints`` to rounding (see the tests).
    """
    Rv = _rotmats(view_rv)
    Rc = _rotmats(cam_rv)
    X = np.einsum("nij,nj->ni", Rv, P_board) + view_t
    X = np.einsum("nij,nj->ni", Rc, X) + cam_t
    return _project_cam(X, intr)


def _project_cam(X, intr):
    """Camera-frame points [n, 3] to pixels with per-point intrinsics [n, 9]."""
    x = X[:, 0] / X[:, 2]
    y = X[:, 1] / X[:, 2]
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = intr.T
    r2 = x * x + y * y
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([fx * xd + cx, fy * yd + cy], axis=1)


def _rotmats(rv: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for many rotation vectors [n, 3] -> [n, 3, 3]."""
    th = np.linalg.norm(rv, axis=1)
    small = th < 1e-12
    k = rv / np.where(small, 1.0, th)[:, None]
    c, s = np.cos(th), np.sin(th)
    Kx = np.zeros((len(rv), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2] = -k[:, 2], k[:, 1]
    Kx[:, 1, 0], Kx[:, 1, 2] = k[:, 2], -k[:, 0]
    Kx[:, 2, 0], Kx[:, 2, 1] = -k[:, 1], k[:, 0]
    R = np.eye(3)[None] + s[:, None, None] * Kx + (1.0 - c)[:, None, None] * (Kx @ Kx)
    return R


# --------------------------------------------------------------------------- bundle adjustment

@dataclass
class RigCalibration:
    """The result of :func:`calibrate_rig`.

    Attributes
    ----------
    rig : Rig
        Calibrated cameras in the rig frame and the stereo pairs.
    initial_rig : Rig
        Per-camera intrinsics and chained poses, before the bundle adjustment.
    board_poses : dict view -> ndarray [4, 4]
        Refined board -> rig transforms (mm).
    observations : dict (camera, view) -> (ids [M], corners [M, 2])
        The corners used.
    residuals : dict (camera, view) -> ndarray [M, 2]
        Projected minus observed, pixels.
    rms_px : float
        RMS reprojection error (2D distance) over all observations.
    camera_rms_px : dict camera -> float
    pair_rms_px : dict (a, b) -> float
        Over both cameras' observations of the views the pair shares.
    view_rms_px : dict (camera, view) -> float
    rejected : dict (camera, view) -> str
        Observations dropped by the rig-level consistency check.
    flips : set of (camera, view)
        Chessboard views whose corner order was turned back.
    std : dict
        Standard deviations from the fit's covariance: ``"focal_px"``
        (camera -> [fx, fy]), ``"principal_point_px"`` (camera -> [cx, cy]),
        ``"baseline_mm"`` (pair -> float).
    nfev : int
        Residual evaluations of the last fit.
    frame : str
        The rig frame, in words.
    """

    rig: Rig
    initial_rig: Rig
    board_poses: dict
    observations: dict
    residuals: dict
    rms_px: float
    camera_rms_px: dict
    pair_rms_px: dict
    view_rms_px: dict
    rejected: dict = field(default_factory=dict)
    flips: set = field(default_factory=set)
    std: dict = field(default_factory=dict)
    nfev: int = 0
    frame: str = ""


class _Problem:
    """Parameter packing and residuals of the joint bundle adjustment."""

    def __init__(self, names, ref, views, obs, objp, refine_intrinsics, free=None, base=None):
        self.names, self.ref, self.views = list(names), ref, list(views)
        self.refine = refine_intrinsics
        self.free_cams = [c for c in self.names if c != ref]
        cam_idx = {c: i for i, c in enumerate(self.names)}
        view_idx = {v: i for i, v in enumerate(self.views)}
        self.keys = list(obs)
        oc, ov, P, uv, counts = [], [], [], [], []
        for (c, v) in self.keys:
            ids, xy = obs[(c, v)]
            oc.append(np.full(len(ids), cam_idx[c]))
            ov.append(np.full(len(ids), view_idx[v]))
            P.append(objp[ids])
            uv.append(xy)
            counts.append(len(ids))
        self.oc, self.ov = np.concatenate(oc), np.concatenate(ov)
        self.P, self.uv = np.concatenate(P), np.concatenate(uv)
        self.splits = np.cumsum(counts)[:-1]
        nv = len(self.views)
        self.n_cam = 6 * len(self.free_cams)
        self.n_view = 6 * nv
        # intrinsics refined per camera: fx fy cx cy k1 k2 p1 p2 k3, less those held (e.g. k3)
        free = free or {}
        self.free = {c: (np.asarray(free[c], bool) if c in free else np.ones(9, bool)) for c in self.names}
        self.base = {c: np.asarray(base[c], np.float64).copy() for c in self.names} if base is not None else None
        self.intr_idx, self.intr_off = {}, {}
        o = self.n_cam + self.n_view
        for c in self.names:
            self.intr_idx[c] = np.nonzero(self.free[c])[0] if refine_intrinsics else np.zeros(0, int)
            self.intr_off[c] = o
            o += len(self.intr_idx[c])
        self.n_intr = o - self.n_cam - self.n_view
        self.cam_slot = {c: (self.free_cams.index(c) if c != ref else -1) for c in self.names}

    def pack(self, cam_T, board_T, intr):
        x = []
        for c in self.free_cams:
            x += [_rvec(cam_T[c][:3, :3]), cam_T[c][:3, 3]]
        for v in self.views:
            x += [_rvec(board_T[v][:3, :3]), board_T[v][:3, 3]]
        if self.refine:
            x += [np.asarray(intr[c], np.float64)[self.intr_idx[c]] for c in self.names]
        return np.concatenate(x)

    def unpack(self, x, intr_fixed):
        nc = len(self.names)
        cam = np.zeros((nc, 6))
        for i, c in enumerate(self.names):
            s = self.cam_slot[c]
            if s >= 0:
                cam[i] = x[6 * s: 6 * s + 6]
        view = x[self.n_cam: self.n_cam + self.n_view].reshape(-1, 6)
        src = self.base if self.base is not None else intr_fixed
        intr = np.array([src[c] for c in self.names], np.float64)
        if self.refine:
            for i, c in enumerate(self.names):
                o = self.intr_off[c]
                intr[i, self.intr_idx[c]] = x[o: o + len(self.intr_idx[c])]
        return cam, view, intr

    def residuals(self, x, intr_fixed):
        cam, view, intr = self.unpack(x, intr_fixed)
        # one rotation per camera and per board pose, composed per observation
        R = _rotmats(cam[:, :3])[self.oc] @ _rotmats(view[:, :3])[self.ov]
        t = np.einsum("nij,nj->ni", _rotmats(cam[:, :3])[self.oc], view[self.ov, 3:]) + cam[self.oc, 3:]
        uv = _project_cam(np.einsum("nij,nj->ni", R, self.P) + t, intr[self.oc])
        return (uv - self.uv).ravel()

    def groups(self):
        """Column groups for finite differences: columns in one group touch disjoint residuals.

        Parameter ``k`` of every camera forms one group (cameras have disjoint
        observations), and parameter ``k`` of every board pose another, so the
        whole Jacobian takes 21 central differences whatever the rig's size.
        """
        rows = np.arange(len(self.oc))
        cam_rows = [np.concatenate([2 * rows[self.oc == i], 2 * rows[self.oc == i] + 1]) for i in range(len(self.names))]
        view_rows = [np.concatenate([2 * rows[self.ov == i], 2 * rows[self.ov == i] + 1]) for i in range(len(self.views))]
        out = []
        for k in range(6):
            out.append([(6 * self.cam_slot[c] + k, cam_rows[i]) for i, c in enumerate(self.names) if self.cam_slot[c] >= 0])
            out.append([(self.n_cam + 6 * i + k, view_rows[i]) for i in range(len(self.views))])
        if self.refine:
            for k in range(9):
                out.append([(self.intr_off[c] + int(np.searchsorted(self.intr_idx[c], k)), cam_rows[i])
                            for i, c in enumerate(self.names) if self.free[c][k]])
        return [g for g in out if g]

    def jacobian(self, x, intr_fixed):
        """Central-difference Jacobian over the sparsity structure (dense array)."""
        J = np.zeros((2 * len(self.oc), x.size))
        for group in self._groups:
            cols = np.array([j for j, _ in group])
            h = 1e-6 * np.maximum(1.0, np.abs(x[cols]))
            xp, xm = x.copy(), x.copy()
            xp[cols] += h
            xm[cols] -= h
            d = self.residuals(xp, intr_fixed) - self.residuals(xm, intr_fixed)
            for (j, r), hj in zip(group, h):
                J[r, j] = d[r] / (2.0 * hj)
        return J

    def sparsity(self):
        n_obs = len(self.oc)
        m = self.n_cam + self.n_view + self.n_intr
        A = lil_matrix((2 * n_obs, m), dtype=np.int8)
        rows = np.arange(n_obs)
        for c_i, c in enumerate(self.names):
            sel = rows[self.oc == c_i]
            r = np.concatenate([2 * sel, 2 * sel + 1])
            s = self.cam_slot[c]
            if s >= 0:
                for k in range(6):
                    A[r, 6 * s + k] = 1
            if self.refine:
                for j in range(len(self.intr_idx[c])):
                    A[r, self.intr_off[c] + j] = 1
        for v_i in range(len(self.views)):
            sel = rows[self.ov == v_i]
            r = np.concatenate([2 * sel, 2 * sel + 1])
            for k in range(6):
                A[r, self.n_cam + 6 * v_i + k] = 1
        return A.tocsr()


def _single_thread_blas():
    """BLAS on one thread: the trust-region steps (an SVD of a tall, thin Jacobian) ran
    several times faster so than with threads contending for the cores (measured)."""
    try:  # optional
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _intr_vec(K, dist):
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *np.asarray(dist).ravel()[:5]])


def bundle_adjust(obs, objp, names, ref, cam_T, board_T, intr, *, refine_intrinsics=True, loss="huber",
                  f_scale_px=None, max_nfev=None, free=None):
    """Jointly refine camera poses, board poses and (optionally) intrinsics.

    Parameters
    ----------
    obs : dict (camera, view) -> (ids [M], corners [M, 2])
    objp : ndarray [N, 3]
        Board points, mm.
    names : list of str
        Cameras; ``ref`` among them stays fixed at the rig origin.
    cam_T, board_T : dict
        Initial rig -> camera and board -> rig transforms.
    intr : dict camera -> ndarray [9]
        ``fx fy cx cy k1 k2 p1 p2 k3``.
    refine_intrinsics : bool
    free : dict camera -> bool [9], optional
        Which of ``fx fy cx cy k1 k2 p1 p2 k3`` are refined per camera (default
        all); the others stay at their value in ``intr`` (e.g. ``k3 = 0`` for
        a camera calibrated with ``CALIB_FIX_K3``).
    loss : str
        ``least_squares`` loss; ``"huber"`` with ``f_scale_px`` (default three
        times the initial robust residual spread) behaves as least squares on
        inliers and tempers outliers.

    Returns
    -------
    cam_T, board_T, intr, residuals, info
        Refined values; ``residuals`` per observation key [M, 2]; ``info``
        holds ``nfev``, ``cost``, ``sigma_px`` and the covariance of the
        parameters (``cov``, with the packing in ``problem``).

    Notes
    -----
    Sparse bundle adjustment [1]_ with ``scipy.optimize.least_squares``
    (``method='trf'``, ``x_scale='jac'``, exact trust-region steps). The
    Jacobian's sparsity pattern (:meth:`_Problem.sparsity`: each observation
    depends on one camera and one board pose) is exploited by grouped central
    differences, 21 groups whatever the rig's size (:meth:`_Problem.groups`).
    Passing the pattern as ``jac_sparsity`` instead forces iterative (LSMR)
    trust-region steps, which on this ill-conditioned problem (focal length
    against distortion against board distance) stalled: after 100
    evaluations the principal points were still 0.2 px from the optimum
    that exact steps reach in about 15. The grouping is written here because
    SciPy's column grouping is private; it is exact for this block structure.

    References
    ----------
    .. [1] B. Triggs, P. McLauchlan, R. Hartley, A. Fitzgibbon, "Bundle
       adjustment - a modern synthesis", Vision Algorithms: Theory and
       Practice, LNCS 1883, 2000.
    """
    from scipy.optimize import least_squares  # lazy: loads scipy.sparse.linalg; only the adjustment needs it

    views = sorted({v for (_, v) in obs})
    prob = _Problem(names, ref, views, obs, objp, refine_intrinsics, free=free, base=intr)
    x0 = prob.pack(cam_T, board_T, intr)
    r0 = prob.residuals(x0, intr)
    if f_scale_px is None:
        f_scale_px = max(3.0 * robust_sigma(r0), 0.05)
    common = dict(method="trf", x_scale="jac", loss=loss, f_scale=f_scale_px, ftol=1e-10, xtol=1e-10, gtol=1e-10,
                  args=(intr,), max_nfev=max_nfev or 100)
    prob._groups = prob.groups()
    with _single_thread_blas():
        res = least_squares(prob.residuals, x0, jac=prob.jacobian, tr_solver="exact", **common)
    cam, view, iv = prob.unpack(res.x, intr)
    out_cam = {}
    for i, c in enumerate(names):
        out_cam[c] = _T(cam[i, :3], cam[i, 3:]) if c != ref else np.eye(4)
    out_board = {v: _T(view[i, :3], view[i, 3:]) for i, v in enumerate(views)}
    out_intr = {c: iv[i].copy() for i, c in enumerate(names)}
    r = res.fun.reshape(-1, 2)
    resid = dict(zip(prob.keys, np.split(r, prob.splits)))
    # covariance from the Jacobian at the solution (Gauss-Newton approximation)
    J = res.jac.toarray() if hasattr(res.jac, "toarray") else np.asarray(res.jac)
    dof = max(r.size - len(res.x), 1)
    s2 = float(np.sum(r**2) / dof)
    with _single_thread_blas():
        JtJ = J.T @ J
        try:
            cov = s2 * np.linalg.inv(JtJ)
        except np.linalg.LinAlgError:  # pragma: no cover - singular problems
            cov = s2 * np.linalg.pinv(JtJ)
    info = {"nfev": int(res.nfev), "cost": float(res.cost), "sigma_px": float(np.sqrt(s2)), "cov": cov,
            "problem": prob, "x": res.x}
    return out_cam, out_board, out_intr, resid, info


def _rms(r):
    r = np.asarray(r).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(r**2, axis=1)))) if len(r) else float("nan")


def _baseline_std(info, names, ref, pair):
    """Standard deviation of a pair's baseline from the parameter covariance (numeric gradient)."""
    cov, prob, x = info["cov"], info["problem"], info["x"]
    if cov is None:
        return float("nan")

    def baseline(xx):
        cam, _, _ = prob.unpack(xx, None if prob.refine else {c: np.zeros(9) for c in names})
        cs = {}
        for i, c in enumerate(names):
            T = _T(cam[i, :3], cam[i, 3:]) if c != ref else np.eye(4)
            cs[c] = -T[:3, :3].T @ T[:3, 3]
        return np.linalg.norm(cs[pair[0]] - cs[pair[1]])

    g = np.zeros_like(x)
    for c in pair:
        s = prob.cam_slot[c]
        if s < 0:
            continue
        for k in range(6):
            j = 6 * s + k
            h = 1e-6 * max(1.0, abs(x[j]))
            xp, xm = x.copy(), x.copy()
            xp[j] += h
            xm[j] -= h
            g[j] = (baseline(xp) - baseline(xm)) / (2 * h)
    return float(np.sqrt(max(g @ cov @ g, 0.0)))


def calibrate_rig(intrinsics: dict, board: BoardSpec, *, pairs=None, reference: str | None = None,
                  refine_intrinsics: bool = True, kinds: dict | None = None, consistency_factor: float = 3.0,
                  consistency_min_px: float = 0.5) -> RigCalibration:
    """Calibrate the whole rig from per-camera calibrations.

    Parameters
    ----------
    intrinsics : dict camera -> Intrinsics
        From :func:`capture.intrinsics.calibrate_intrinsics`.
    board : BoardSpec
    pairs : list of (str, str), optional
        Stereo pairs (default :func:`default_pairs`).
    reference : str, optional
        The camera whose frame is the rig frame (default: the first camera
        of the first pair, else the first camera).
    refine_intrinsics : bool
        Refine intrinsics and distortion in the joint adjustment too.
    kinds : dict camera -> "ir" | "colour", optional
        Default :func:`camera_kind`.
    consistency_factor, consistency_min_px : float
        After the fit, an observation (one camera's view) whose RMS exceeds
        both ``consistency_factor`` times that camera's median view RMS and
        the median plus ``consistency_min_px`` is rejected and the fit redone
        (at most three times).

    Returns
    -------
    RigCalibration

    Raises
    ------
    ValueError
        A pair names a camera that is not calibrated, or ``reference`` is not one of the cameras.
    LipcapError
        A camera that shares no view with the others, or whose every view is inconsistent with the rig.
    """
    names = list(intrinsics)
    pairs = list(default_pairs(names) if pairs is None else pairs)
    for a, b in pairs:
        for c in (a, b):
            if c not in intrinsics:
                raise ValueError(f"pairs ({a}, {b}) names camera {c!r}, which has no images")
    ref = reference or (pairs[0][0] if pairs else names[0])
    if ref not in intrinsics:
        raise ValueError(f"reference {ref!r} is not among the cameras ({', '.join(names)})")
    kinds = kinds or {}
    objp = board.object_points()
    n_corners = len(objp)
    cam_T, board_T, flips = initial_poses(intrinsics, board, reference=ref)
    obs = {}
    for c in names:
        for v, (ids, xy) in intrinsics[c].observations.items():
            if (c, v) in flips:
                ids = (n_corners - 1 - ids).astype(np.int32)
            obs[(c, v)] = (ids, xy)
    intr0 = {c: _intr_vec(intrinsics[c].K, intrinsics[c].dist) for c in names}
    # a distortion term the per-camera stage held fixed (k3, see capture.intrinsics) stays fixed here
    free = {c: np.array([True] * 8 + [not getattr(intrinsics[c], "fixed_k3", False)]) for c in names}

    def make_rig(cT, iv):
        rig = Rig(pairs=list(pairs))
        for c in names:
            K = np.array([[iv[c][0], 0, iv[c][2]], [0, iv[c][1], iv[c][3]], [0, 0, 1.0]])
            rig.cameras[c] = Camera(c, K, iv[c][4:9], cT[c][:3, :3], cT[c][:3, 3], intrinsics[c].size,
                                    kinds.get(c, camera_kind(c)))
        return rig

    initial = make_rig(cam_T, intr0)
    rejected = {}
    for round_ in range(4):
        cT, bT, iv, resid, info = bundle_adjust(obs, objp, names, ref, cam_T, board_T, intr0,
                                                refine_intrinsics=refine_intrinsics, free=free)
        vr = {k: _rms(r) for k, r in resid.items()}
        if round_ == 3:
            break
        bad = []
        for c in names:
            ks = [k for k in vr if k[0] == c]
            med = float(np.median([vr[k] for k in ks]))
            lim = max(consistency_factor * med, med + consistency_min_px)
            bad += [k for k in ks if vr[k] > lim]
        if not bad:
            break
        for k in bad:
            rejected[k] = (f"reprojection RMS {vr[k]:.2f} px after the joint fit, inconsistent with the other "
                           "cameras' views of this board pose")
            del obs[k]
        left = {c for c, _ in obs}
        for c in names:
            if c not in left:
                raise LipcapError(f"camera {c}: every view was inconsistent with the rest of the rig")
        cam_T, board_T, intr0 = cT, {v: T for v, T in bT.items() if any(k[1] == v for k in obs)}, iv
    rig = make_rig(cT, iv)
    allr = np.concatenate(list(resid.values()))
    cam_rms = {c: _rms(np.concatenate([r for k, r in resid.items() if k[0] == c])) for c in names}
    pair_rms = {}
    std = {"focal_px": {}, "baseline_mm": {}}
    for a, b in pairs:
        common = {v for (c, v) in resid if c == a} & {v for (c, v) in resid if c == b}
        rr = [resid[(c, v)] for v in common for c in (a, b)]
        pair_rms[(a, b)] = _rms(np.concatenate(rr)) if rr else float("nan")
        std["baseline_mm"][(a, b)] = _baseline_std(info, names, ref, (a, b))
    if info["cov"] is not None and refine_intrinsics:
        prob = info["problem"]
        d = np.sqrt(np.maximum(np.diag(info["cov"]), 0))
        for c in names:
            o = prob.intr_off[c]
            std["focal_px"][c] = d[o: o + 2].copy()
            std.setdefault("principal_point_px", {})[c] = d[o + 2: o + 4].copy()
    return RigCalibration(
        rig=rig, initial_rig=initial, board_poses=bT, observations=obs, residuals=resid, rms_px=_rms(allr),
        camera_rms_px=cam_rms, pair_rms_px=pair_rms, view_rms_px=vr, rejected=rejected, flips=flips, std=std,
        nfev=info["nfev"], frame=f"the frame of camera {ref} (x right, y down, z along its optical axis; mm)")


def align_rig(rig: Rig, reference: Rig) -> Rig:
    """Express ``rig`` in ``reference``'s rig frame (a rigid motion fitted over the cameras both have).

    The rotation is the chordal mean of the per-camera frame rotations and
    the translation the mean offset; scale is not changed (the board sets it).
    """
    common = [c for c in rig.cameras if c in reference.cameras]
    if not common:
        raise LipcapError("the reference rig shares no camera name with this calibration")
    # X_est = A X_ref + b, so R_ref = R_est A and t_ref = R_est b + t_est
    A = Rotation.from_matrix(np.array([rig[c].R.T @ reference[c].R for c in common])).mean().as_matrix()
    b = np.mean([rig[c].R.T @ (reference[c].t - rig[c].t) for c in common], axis=0)
    out = Rig(pairs=list(rig.pairs))
    for n, c in rig.cameras.items():
        out.cameras[n] = Camera(n, c.K, c.dist, c.R @ A, c.R @ b + c.t, c.size, c.kind)
    return out
