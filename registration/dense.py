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
from numba import njit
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


class _Mesh:
    """What the solver needs of a template that does not change between calls: its edges and operators.

    ``D`` [E, n] is the signed edge incidence (``D @ X`` the edge vectors),
    ``Dabs`` [n, E] the unsigned one (a vertex's sum over its edges),
    ``F`` [n, T] the face incidence (a vertex's sum over its faces).
    """

    def __init__(self, template: np.ndarray, faces: np.ndarray, like: "_Mesh | None" = None):
        n = len(template)
        if like is not None:  # the same faces: only the rest edge vectors differ
            self.__dict__.update(like.__dict__)
            self._like = like
            self.d0 = template[self.edges[:, 0]] - template[self.edges[:, 1]]
            return
        self._like = None
        self.n, self.faces = n, faces
        self.edges = edges_of(faces)
        e = len(self.edges)
        self.L = _laplacian(n, self.edges)
        self.Lt = self.L.T.tocsr()
        self.LtL = (self.Lt @ self.L).tocsr()
        self.d0 = template[self.edges[:, 0]] - template[self.edges[:, 1]]
        rows = np.r_[np.arange(e), np.arange(e)]
        self.D = sp.csr_matrix((np.r_[np.ones(e), -np.ones(e)], (rows, self.edges.T.ravel())), shape=(e, n))
        self.Dabs = abs(self.D).T.tocsr()
        t = len(faces)
        self.F = sp.csr_matrix((np.ones(3 * t), (faces.T.ravel(), np.tile(np.arange(t), 3))), shape=(n, t))
        self._order = None

    def order(self) -> np.ndarray:
        """A fill-reducing order of the solver's V x V systems (SuperLU's minimum degree on ``L^T L + I``)."""
        if self._like is not None:
            return self._like.order()
        if self._order is None:
            lu = splu((self.LtL + sp.identity(self.n)).tocsc(), permc_spec="MMD_AT_PLUS_A",
                      options={"SymmetricMode": True})
            self._order = np.argsort(lu.perm_c)
        return self._order

    def normals(self, X: np.ndarray) -> np.ndarray:
        """Area-weighted unit vertex normals [n, 3] (:func:`vertex_normals`, summed by a sparse product)."""
        v = X[self.faces]
        nv = self.F @ np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return nv / np.maximum(np.linalg.norm(nv, axis=1, keepdims=True), 1e-12)

    def rotations(self, X: np.ndarray) -> np.ndarray:
        """Per-vertex best rotations [n, 3, 3] of the rest one-rings onto those of ``X`` (Kabsch)."""
        d1 = self.D @ X
        S = (self.Dabs @ (self.d0[:, :, None] * d1[:, None, :]).reshape(-1, 9)).reshape(-1, 3, 3)
        return _polar(S)


#: the templates' :class:`_Mesh`, by the digest of their rest shape and faces (a take registers one template)
_MESHES: dict = {}
#: one :class:`_Mesh` per topology (the digest of its faces), whose operators and order later rest shapes share
_TOPOLOGY: dict = {}


def _mesh(template: np.ndarray, faces: np.ndarray) -> _Mesh:
    import hashlib

    h = hashlib.blake2b(digest_size=16)
    for a in (template, faces):
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    key = h.hexdigest()
    m = _MESHES.get(key)
    if m is None:
        # a frame's own rest shape (its articulated start) shares the template's topology and operators
        fh = hashlib.blake2b(np.ascontiguousarray(faces).tobytes(), digest_size=16).hexdigest()
        like = _TOPOLOGY.get(fh)
        if len(_MESHES) >= 4:
            _MESHES.clear()
        m = _MESHES[key] = _Mesh(template, faces, like)
        if like is None:
            _TOPOLOGY.clear()
            _TOPOLOGY[fh] = m
    return m


def _polar(S: np.ndarray) -> np.ndarray:
    """The rotations ``V U^T`` of ``S = U s V^T`` [n, 3, 3], the reflection case turned (:func:`_polar_kernel`)."""
    return _polar_kernel(np.ascontiguousarray(S, np.float64))


@njit(cache=True)
def _polar_kernel(S):
    """Per 3 x 3 matrix ``s``: ``V`` from the eigenvectors of ``s^T s`` (cyclic Jacobi), ``U`` from ``s V``.

    The best rotation of Kabsch/ARAP, ``R = V U^T``, with ``U``'s last column
    (the smallest singular value's) turned where ``R`` would be a reflection;
    ``U``'s last column is the cross product of the first two, so a rank-2
    ``s`` (a flat one-ring) needs no third singular vector. NumPy's batched
    SVD calls LAPACK once per matrix, which is most of its time at 3 x 3.
    """
    n = S.shape[0]
    R = np.empty((n, 3, 3))
    A = np.empty((3, 3))
    V = np.empty((3, 3))
    Us = np.empty((3, 3))
    pairs = ((0, 1), (0, 2), (1, 2))
    for k in range(n):
        s = S[k]
        for i in range(3):
            for j in range(3):
                a = 0.0
                for m in range(3):
                    a += s[m, i] * s[m, j]
                A[i, j] = a
                V[i, j] = 1.0 if i == j else 0.0
        scale = A[0, 0] * A[0, 0] + A[1, 1] * A[1, 1] + A[2, 2] * A[2, 2]
        for _ in range(16):
            off = A[0, 1] * A[0, 1] + A[0, 2] * A[0, 2] + A[1, 2] * A[1, 2]
            if off <= 1e-32 * scale:
                break
            for p, q in pairs:
                apq = A[p, q]
                if apq == 0.0:
                    continue
                theta = (A[q, q] - A[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / np.sqrt(t * t + 1.0)
                sn = t * c
                for r in range(3):
                    arp, arq = A[r, p], A[r, q]
                    A[r, p] = c * arp - sn * arq
                    A[r, q] = sn * arp + c * arq
                for r in range(3):
                    apr, aqr = A[p, r], A[q, r]
                    A[p, r] = c * apr - sn * aqr
                    A[q, r] = sn * apr + c * aqr
                for r in range(3):
                    vrp, vrq = V[r, p], V[r, q]
                    V[r, p] = c * vrp - sn * vrq
                    V[r, q] = sn * vrp + c * vrq
        # the singular values' order, largest first
        i0, i1, i2 = 0, 1, 2
        if A[i0, i0] < A[i1, i1]:
            i0, i1 = i1, i0
        if A[i1, i1] < A[i2, i2]:
            i1, i2 = i2, i1
        if A[i0, i0] < A[i1, i1]:
            i0, i1 = i1, i0
        order = (i0, i1, i2)
        # u1 = s v1 / |s v1|, u2 = s v2 made orthogonal to u1, u3 = u1 x u2
        for col in range(2):
            c_ = order[col]
            for r in range(3):
                Us[r, col] = s[r, 0] * V[0, c_] + s[r, 1] * V[1, c_] + s[r, 2] * V[2, c_]
        nrm = np.sqrt(Us[0, 0] ** 2 + Us[1, 0] ** 2 + Us[2, 0] ** 2)
        if nrm < 1e-300:
            for i in range(3):
                for j in range(3):
                    R[k, i, j] = 1.0 if i == j else 0.0
            continue
        for r in range(3):
            Us[r, 0] /= nrm
        d = Us[0, 0] * Us[0, 1] + Us[1, 0] * Us[1, 1] + Us[2, 0] * Us[2, 1]
        for r in range(3):
            Us[r, 1] -= d * Us[r, 0]
        nrm = np.sqrt(Us[0, 1] ** 2 + Us[1, 1] ** 2 + Us[2, 1] ** 2)
        if nrm < 1e-12 * np.sqrt(A[i0, i0]):  # rank 1: any unit vector orthogonal to u1
            a0, a1, a2 = Us[0, 0], Us[1, 0], Us[2, 0]
            if abs(a0) < 0.9:
                Us[0, 1], Us[1, 1], Us[2, 1] = 0.0, -a2, a1
            else:
                Us[0, 1], Us[1, 1], Us[2, 1] = a2, 0.0, -a0
            nrm = np.sqrt(Us[0, 1] ** 2 + Us[1, 1] ** 2 + Us[2, 1] ** 2)
        for r in range(3):
            Us[r, 1] /= nrm
        Us[0, 2] = Us[1, 0] * Us[2, 1] - Us[2, 0] * Us[1, 1]
        Us[1, 2] = Us[2, 0] * Us[0, 1] - Us[0, 0] * Us[2, 1]
        Us[2, 2] = Us[0, 0] * Us[1, 1] - Us[1, 0] * Us[0, 1]
        detv = (V[0, i0] * (V[1, i1] * V[2, i2] - V[2, i1] * V[1, i2])
                - V[1, i0] * (V[0, i1] * V[2, i2] - V[2, i1] * V[0, i2])
                + V[2, i0] * (V[0, i1] * V[1, i2] - V[1, i1] * V[0, i2]))
        if detv < 0.0:  # R = V U^T would reflect: turn u3
            for r in range(3):
                Us[r, 2] = -Us[r, 2]
        for i in range(3):
            for j in range(3):
                R[k, i, j] = V[i, i0] * Us[j, 0] + V[i, i1] * Us[j, 1] + V[i, i2] * Us[j, 2]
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
    tree: cKDTree | None = None,
    preconditioners: dict | None = None,
    rtol: float = 1e-7,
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
    tree : scipy.spatial.cKDTree, optional
        A k-d tree of ``target_points``, built by the caller once for several
        calls on the same surface (built here otherwise).
    preconditioners : dict, optional
        Factorised preconditioners kept between calls on the same frame
        (pass the same empty dict to each fit round of one frame), one per
        stiffness: a later call reuses the one of its stiffness. They only
        precondition the conjugate gradients, which still converge to the
        same tolerance on the call's own system. Without it each iteration
        factorises its own.
    rtol : float
        Relative residual at which each iteration's conjugate gradients stop.

    Returns
    -------
    vertices : array [V, 3]
    info : dict
        ``rms_data_mm`` (RMS distance of accepted correspondences),
        ``matched_fraction``, ``landmark_rms_mm``.

    Notes
    -----
    Each iteration finds closest points (k-d tree), estimates per-vertex ARAP
    rotations, then solves one sparse linear system for all vertex positions,
    ``w_s |L X - b(R)|^2 + sum_i c_i |X_i - q_i|^2 + w_m |B X - p|^2``, by
    conjugate gradients on the coupled 3V unknowns (the point-to-plane term
    couples a vertex's coordinates), preconditioned by the decoupled V x V
    system with an isotropic data term, factorised (SuperLU, in a fill-reducing
    order found once per topology). The template's edges and operators are
    computed once per topology and kept: a rest shape of the same faces (a
    frame's articulated start) shares them, with its own edge vectors.

    References
    ----------
    O. Sorkine and M. Alexa, "As-rigid-as-possible surface modeling", SGP 2007.
    B. Amberg, S. Romdhani and T. Vetter, "Optimal step nonrigid ICP
    algorithms for surface registration", CVPR 2007.
    """
    from threadpoolctl import threadpool_limits

    # the systems are small: multithreaded BLAS only adds contention here,
    # parallelism comes from registering frames side by side (the executor)
    with threadpool_limits(1):
        return _register(template, faces, target_points, target_normals, init, landmarks, data_vertices, iterations,
                         stiffness, landmark_weight, plane_weight, point_weight, max_distance_mm, max_normal_angle_deg,
                         tree, preconditioners, rtol)


def _register(template, faces, target_points, target_normals, init, landmarks, data_vertices, iterations, stiffness,
              landmark_weight, plane_weight, point_weight, max_distance_mm, max_normal_angle_deg, tree, preconditioners,
              rtol):
    template = np.asarray(template, np.float64)
    faces = np.asarray(faces)
    mesh = _mesh(template, faces)
    n, e0, e1 = mesh.n, mesh.edges[:, 0], mesh.edges[:, 1]
    X = template.copy() if init is None else np.asarray(init, np.float64).copy()
    tree = cKDTree(target_points) if tree is None else tree
    tn = None if target_normals is None else np.asarray(target_normals, np.float64)
    allowed = np.ones(n, bool)
    if data_vertices is not None:
        dv = np.asarray(data_vertices)
        allowed = dv if dv.dtype == bool else np.isin(np.arange(n), dv)
    B = p = BtB = None
    if landmarks is not None:
        ok = np.isfinite(landmarks.positions).all(1)
        tri = faces[landmarks.triangles[ok]]
        m = tri.shape[0]
        B = sp.coo_matrix((landmarks.barycentric[ok].ravel(), (np.repeat(np.arange(m), 3), tri.ravel())), shape=(m, n)).tocsr()
        p = landmarks.positions[ok]
        BtB = (B.T @ B).tocsr()
        Btp = B.T @ p
    cos_max = np.cos(np.radians(max_normal_angle_deg))
    stiff = np.geomspace(stiffness[0], stiffness[1], max(iterations, 1))
    eye = np.eye(3)
    info = {}
    for it in range(iterations):
        dist, idx = tree.query(X, distance_upper_bound=max_distance_mm)
        acc = allowed & np.isfinite(dist)
        vn = None
        if tn is not None and acc.any():
            vn = mesh.normals(X)
            acc[acc] &= np.einsum("ij,ij->i", vn[acc], tn[idx[acc]]) > cos_max
        R = mesh.rotations(X)
        # b = L applied to the rotated rest shape: sum_j (R_i + R_j)/2 (p_i - p_j)
        b = mesh.D.T @ (0.5 * np.einsum("eij,ej->ei", R[e0] + R[e1], mesh.d0))
        w_s = float(stiff[it])
        q = np.zeros((n, 3))
        q[acc] = target_points[idx[acc]]
        # data term: point-to-plane (lets vertices slide along the surface so that
        # ARAP and the landmarks place them tangentially) plus a little point-to-point
        nq = np.zeros((n, 3))
        if tn is not None:
            nq[acc] = tn[idx[acc]]
        else:
            nq[acc] = (mesh.normals(X) if vn is None else vn)[acc]
        c = acc * point_weight
        blocks = plane_weight * acc[:, None, None] * nq[:, :, None] * nq[:, None, :] + c[:, None, None] * eye
        rhs = w_s * (mesh.Lt @ b) + np.einsum("nij,nj->ni", blocks, q)
        if B is not None:
            rhs += landmark_weight * Btp
        eps = 1e-6 if not acc.any() and B is None else 0.0
        if eps:
            rhs += eps * X
        A = LinearOperator((3 * n, 3 * n), matvec=_system(mesh.LtL, w_s, blocks, BtB, landmark_weight, eps),
                           dtype=np.float64)
        M = _preconditioner(mesh, w_s, acc, plane_weight, point_weight, BtB, landmark_weight, eps, preconditioners)
        sol, _ = cg(A, rhs.reshape(-1), x0=X.reshape(-1), rtol=rtol, maxiter=200, M=M)
        X = sol.reshape(n, 3)
        info = {"matched_fraction": float(acc[allowed].mean()) if allowed.any() else 0.0,
                "rms_data_mm": float(np.sqrt(np.mean(dist[acc] ** 2))) if acc.any() else float("nan")}
    if B is not None:
        info["landmark_rms_mm"] = float(np.sqrt(np.mean(np.sum((B @ X - p) ** 2, 1))))
    return X, info


def _system(LtL, w_s, blocks, BtB, landmark_weight, eps):
    """``x -> A x`` of one iteration's 3V system, without assembling A (``x`` the [V, 3] positions, raveled)."""
    n = LtL.shape[0]

    def matvec(x):
        Y = np.asarray(x).reshape(n, 3)
        out = w_s * (LtL @ Y) + np.einsum("nij,nj->ni", blocks, Y)
        if BtB is not None:
            out += landmark_weight * (BtB @ Y)
        if eps:
            out += eps * Y
        return out.reshape(-1)

    return matvec


def _preconditioner(mesh: _Mesh, w_s, acc, plane_weight, point_weight, BtB, landmark_weight, eps, kept):
    """The decoupled V x V system (the data term made isotropic) factorised, as a 3V preconditioner.

    With ``kept`` (a dict), the one of stiffness ``w_s`` found there is used,
    or the new one kept there.
    """
    lu = None if kept is None else kept.get(w_s)
    if lu is None:
        iso = w_s * mesh.LtL + sp.diags(acc * (plane_weight / 3.0 + point_weight))
        if BtB is not None:
            iso = iso + landmark_weight * BtB
        if eps:
            iso = iso + sp.identity(mesh.n) * eps
        order = mesh.order()
        # symmetric positive definite in a fill-reducing order: no pivoting needed
        lu = splu(iso.tocsr()[order][:, order].tocsc(), permc_spec="NATURAL",
                  options={"SymmetricMode": True, "DiagPivotThresh": 0.0})
        if kept is not None:
            kept[w_s] = lu
    n, order = mesh.n, mesh.order()

    def solve(r):
        x = np.empty((n, 3))
        x[order] = lu.solve(np.asarray(r).reshape(n, 3)[order])
        return x.reshape(-1)

    return LinearOperator((3 * n, 3 * n), matvec=solve, dtype=np.float64)
