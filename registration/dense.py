"""Dense registration of one template mesh to a frame's surface.

The template is deformed as rigidly as possible (ARAP, Sorkine and Alexa
2007) while its vertices are pulled onto the target surface (closest points,
with distance and normal-compatibility rejection) and its marker landmarks
onto their measured 3D positions. Every frame is registered from the
previous frame's result, so all frames share the template's topology.

No maintained Python library offers ARAP with soft landmark and data terms
on an arbitrary mesh (libigl's ``arap`` takes hard constraints only and is
not a dependency here), so the solver is written here with SciPy's sparse
factorisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, cg, splu
from scipy.spatial import cKDTree

__all__ = ["Landmarks", "edges_of", "register_to_surface", "vertex_normals"]


@dataclass
class Landmarks:
    """Points on the template given by triangle and barycentric coordinates.

    Attributes
    ----------
    triangles : int array [M]
    barycentric : float array [M, 3]
    positions : float array [M, 3]
        Measured positions in the target frame (mm); rows with NaN are ignored.
    """

    triangles: np.ndarray
    barycentric: np.ndarray
    positions: np.ndarray


def edges_of(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges [E, 2] of a triangle mesh."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e.sort(axis=1)
    return np.unique(e, axis=0)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals [V, 3]."""
    v = vertices[faces]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def _laplacian(n: int, edges: np.ndarray) -> sp.csr_matrix:
    i, j = edges[:, 0], edges[:, 1]
    w = np.ones(len(edges))
    W = sp.coo_matrix((np.r_[w, w], (np.r_[i, j], np.r_[j, i])), shape=(n, n)).tocsr()
    return (sp.diags(np.asarray(W.sum(1)).ravel()) - W).tocsr()


def _arap_rotations(rest, cur, edges, n):
    """Per-vertex best rotations of the rest one-rings onto the current ones."""
    d0 = rest[edges[:, 0]] - rest[edges[:, 1]]
    d1 = cur[edges[:, 0]] - cur[edges[:, 1]]
    outer = d0[:, :, None] * d1[:, None, :]
    S = np.zeros((n, 3, 3))
    np.add.at(S, edges[:, 0], outer)
    np.add.at(S, edges[:, 1], outer)
    U, _, Vt = np.linalg.svd(S)
    R = np.einsum("nji,nkj->nik", Vt, U)  # V U^T
    flip = np.linalg.det(R) < 0
    if flip.any():
        U[flip, :, -1] *= -1
        R[flip] = np.einsum("nji,nkj->nik", Vt[flip], U[flip])
    return R


def register_to_surface(
    template: np.ndarray,
    faces: np.ndarray,
    target_points: np.ndarray,
    target_normals: np.ndarray | None = None,
    *,
    init: np.ndarray | None = None,
    landmarks: Landmarks | None = None,
    data_vertices: np.ndarray | None = None,
    iterations: int = 12,
    stiffness: tuple[float, float] = (20.0, 2.0),
    landmark_weight: float = 10.0,
    plane_weight: float = 1.0,
    point_weight: float = 0.05,
    max_distance_mm: float = 4.0,
    max_normal_angle_deg: float = 30.0,
) -> tuple[np.ndarray, dict]:
    """Deform ``template`` onto a target surface given as oriented points.

    Parameters
    ----------
    template : array [V, 3]
        Rest shape (mm); its edge vectors are what ARAP preserves.
    faces : int array [T, 3]
    target_points : array [P, 3]
        The frame's surface samples (mm), e.g. a reconstructed point cloud.
    target_normals : array [P, 3], optional
        Used to reject correspondences whose normals disagree.
    init : array [V, 3], optional
        Starting positions (the previous frame's result); ``template`` by default.
    landmarks : Landmarks, optional
        Marker correspondences, weighted by ``landmark_weight``.
    data_vertices : bool or int array, optional
        Vertices allowed a closest-point term (e.g. the visible skin, not the
        inner mouth); all by default.
    iterations : int
    stiffness : (start, end)
        ARAP weight, decreased geometrically over the iterations.
    max_distance_mm, max_normal_angle_deg : float
        Correspondence rejection thresholds.

    Returns
    -------
    vertices : array [V, 3]
    info : dict
        ``rms_data_mm`` (RMS distance of accepted correspondences),
        ``matched_fraction``, ``landmark_rms_mm``.

    Notes
    -----
    Each iteration finds closest points (k-d tree), estimates per-vertex ARAP
    rotations, then solves one sparse linear system (factorised once, three
    right-hand sides) for all vertex positions:
    ``w_s |L X - b(R)|^2 + sum_i c_i |X_i - q_i|^2 + w_m |B X - p|^2``.

    References
    ----------
    O. Sorkine and M. Alexa, "As-rigid-as-possible surface modeling", SGP 2007.
    B. Amberg, S. Romdhani and T. Vetter, "Optimal step nonrigid ICP
    algorithms for surface registration", CVPR 2007.
    """
    from threadpoolctl import threadpool_limits

    # the systems are small: multithreaded BLAS only adds contention here,
    # parallelism comes from registering takes (or pods) side by side
    with threadpool_limits(1):
        return _register(template, faces, target_points, target_normals, init, landmarks, data_vertices, iterations,
                         stiffness, landmark_weight, plane_weight, point_weight, max_distance_mm, max_normal_angle_deg)


def _register(template, faces, target_points, target_normals, init, landmarks, data_vertices, iterations, stiffness,
              landmark_weight, plane_weight, point_weight, max_distance_mm, max_normal_angle_deg):
    template = np.asarray(template, np.float64)
    n = template.shape[0]
    edges = edges_of(np.asarray(faces))
    L = _laplacian(n, edges)
    LtL = (L.T @ L).tocsr()
    K = sp.kron(LtL, sp.identity(3)).tocsr()
    X = template.copy() if init is None else np.asarray(init, np.float64).copy()
    tree = cKDTree(target_points)
    tn = None if target_normals is None else np.asarray(target_normals, np.float64)
    allowed = np.ones(n, bool)
    if data_vertices is not None:
        dv = np.asarray(data_vertices)
        allowed = dv if dv.dtype == bool else np.isin(np.arange(n), dv)
    B = p = None
    if landmarks is not None:
        ok = np.isfinite(landmarks.positions).all(1)
        tri = np.asarray(faces)[landmarks.triangles[ok]]
        m = tri.shape[0]
        B = sp.coo_matrix((landmarks.barycentric[ok].ravel(), (np.repeat(np.arange(m), 3), tri.ravel())), shape=(m, n)).tocsr()
        p = landmarks.positions[ok]
        BB = sp.kron((B.T @ B), sp.identity(3)).tocsr()
    cos_max = np.cos(np.radians(max_normal_angle_deg))
    stiff = np.geomspace(stiffness[0], stiffness[1], max(iterations, 1))
    d0 = template[edges[:, 0]] - template[edges[:, 1]]
    info = {}
    for it in range(iterations):
        dist, idx = tree.query(X, distance_upper_bound=max_distance_mm)
        acc = allowed & np.isfinite(dist)
        if tn is not None and acc.any():
            vn = vertex_normals(X, faces)
            acc[acc] &= np.einsum("ij,ij->i", vn[acc], tn[idx[acc]]) > cos_max
        R = _arap_rotations(template, X, edges, n)
        # b = L applied to the rotated rest shape: sum_j (R_i + R_j)/2 (p_i - p_j)
        re = 0.5 * np.einsum("eij,ej->ei", R[edges[:, 0]] + R[edges[:, 1]], d0)
        b = np.zeros((n, 3))
        np.add.at(b, edges[:, 0], re)
        np.add.at(b, edges[:, 1], -re)
        w_s = stiff[it]
        q = np.zeros((n, 3))
        q[acc] = target_points[idx[acc]]
        # data term: point-to-plane (lets vertices slide along the surface so that
        # ARAP and the landmarks place them tangentially) plus a little point-to-point
        if tn is not None:
            nq = np.zeros((n, 3))
            nq[acc] = tn[idx[acc]]
        else:
            nq = np.zeros((n, 3))
            nq[acc] = vertex_normals(X, faces)[acc]
        c = acc * point_weight
        blocks = plane_weight * acc[:, None, None] * nq[:, :, None] * nq[:, None, :] + c[:, None, None] * np.eye(3)
        rows = (3 * np.arange(n)[:, None, None] + np.arange(3)[None, :, None]).repeat(3, 2)
        cols = (3 * np.arange(n)[:, None, None] + np.arange(3)[None, None, :]).repeat(3, 1)
        Dd = sp.coo_matrix((blocks.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * n, 3 * n))
        A = w_s * K + Dd
        rhs = w_s * (L.T @ b) + np.einsum("nij,nj->ni", blocks, q)
        if B is not None:
            A = A + landmark_weight * BB
            rhs += landmark_weight * (B.T @ p)
        if not acc.any() and B is None:
            A = A + sp.identity(3 * n) * 1e-6
            rhs += 1e-6 * X
        # CG on the coupled 3n system, preconditioned by the decoupled (isotropic
        # data term) n x n system factorised once: a handful of iterations suffice
        A = A.tocsr()
        iso = w_s * LtL + sp.diags(acc * (plane_weight / 3.0 + point_weight))
        if B is not None:
            iso = iso + landmark_weight * (B.T @ B)
        if not acc.any() and B is None:
            iso = iso + sp.identity(n) * 1e-6
        lu = splu(iso.tocsc(), permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True})
        M = LinearOperator((3 * n, 3 * n), matvec=lambda r: lu.solve(np.asarray(r).reshape(n, 3)).reshape(-1), dtype=np.float64)
        sol, _ = cg(A, rhs.reshape(-1), x0=X.reshape(-1), rtol=1e-7, maxiter=200, M=M)
        X = sol.reshape(n, 3)
        info = {"matched_fraction": float(acc[allowed].mean()) if allowed.any() else 0.0,
                "rms_data_mm": float(np.sqrt(np.mean(dist[acc] ** 2))) if acc.any() else float("nan")}
    if B is not None:
        info["landmark_rms_mm"] = float(np.sqrt(np.mean(np.sum((B @ X - p) ** 2, 1))))
    return X, info
