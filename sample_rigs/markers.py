"""Blue painted markers on the skin: point dots and lip-outline contours.

Markers are attached to the reference (rest) face by triangle id and
barycentric coordinates, so they move exactly with the surface. Paint is
defined on the reference surface: a point marker covers the skin within
``size_mm / 2`` of its centre, a contour covers the skin within
``width / 2`` of a dense polyline along the outer lip outline (distances in
reference-face millimetres). The truth of a contour is a chain of samples
along it (kind ``contour``), one every ~3 mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from lipcap.errors import LipcapError
from sample_rigs.render import make_scene, undistort_normalised

__all__ = ["MarkerSet", "vermilion_outline", "place_markers", "marker_positions", "paint", "marker_visibility", "PAINT_RGB"]

#: albedo of the blue paint (linear RGB)
PAINT_RGB = np.array([0.06, 0.16, 0.72])


@dataclass
class MarkerSet:
    """Markers attached to a triangle mesh.

    Attributes
    ----------
    ids : list of str
    kinds : list of str
        ``point`` or ``contour``.
    size_mm : ndarray [M]
        Dot diameter (points) or line width (contour samples).
    triangle : ndarray [M] int64
        Triangle of the reference mesh holding the marker.
    bary : ndarray [M, 3] float64
        Barycentric weights of the triangle's three vertices.
    contour : ndarray [M] int64
        Contour index of a contour sample, -1 for points.
    contour_names : list of str
    paint_lines : list of ndarray [K, 3]
        Dense reference-face polylines of the contours (closed), for painting.
    contour_width_mm : list of float
    rest : ndarray [M, 3]
        Marker positions on the reference face (mm): paint is defined there.
    """

    ids: list
    kinds: list
    size_mm: np.ndarray
    triangle: np.ndarray
    bary: np.ndarray
    contour: np.ndarray
    contour_names: list
    paint_lines: list
    contour_width_mm: list
    rest: np.ndarray | None = None  # [M, 3] positions on the reference face, mm

    def __len__(self):
        return len(self.ids)

    def near_triangles(self, vertices, faces, *, margin_mm: float = 0.5) -> np.ndarray:
        """Triangles [T] bool of the reference mesh that any paint may touch (a cheap prefilter)."""
        tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
        cen = tri.mean(1)
        rad = np.linalg.norm(tri - cen[:, None], axis=2).max(1)
        near = np.zeros(len(cen), bool)
        pts = np.flatnonzero(np.asarray(self.kinds) == "point")
        sources = []
        if len(pts):
            sources.append((self.rest[pts], float(self.size_mm[pts].max()) / 2))
        for line, width in zip(self.paint_lines, self.contour_width_mm):
            sources.append((line, width / 2))
        for P, r in sources:
            d, _ = cKDTree(P).query(cen)
            near |= d <= rad + r + margin_mm
        return near

    def to_json(self) -> dict:
        return {
            "markers": [
                {"id": i, "kind": k, "size_mm": float(s), "triangle": int(t), "bary": [float(b) for b in w],
                 "rest_mm": [round(float(x), 6) for x in r], **({"contour": self.contour_names[c]} if c >= 0 else {})}
                for i, k, s, t, w, c, r in zip(self.ids, self.kinds, self.size_mm, self.triangle, self.bary, self.contour, self.rest)
            ],
            "contours": [{"name": n, "width_mm": float(w), "polyline_rest_mm": np.round(p, 5).tolist()}
                         for n, w, p in zip(self.contour_names, self.contour_width_mm, self.paint_lines)],
        }

    @classmethod
    def from_json(cls, d: dict, *, source: str = "markers.json") -> "MarkerSet":
        try:
            ms = d["markers"]
            names = [c["name"] for c in d.get("contours", [])]
            return cls(
                ids=[m["id"] for m in ms], kinds=[m["kind"] for m in ms],
                size_mm=np.array([m["size_mm"] for m in ms], np.float64),
                triangle=np.array([m["triangle"] for m in ms], np.int64),
                bary=np.array([m["bary"] for m in ms], np.float64).reshape(-1, 3),
                contour=np.array([names.index(m["contour"]) if "contour" in m else -1 for m in ms], np.int64),
                contour_names=names,
                paint_lines=[np.array(c["polyline_rest_mm"], np.float64).reshape(-1, 3) for c in d.get("contours", [])],
                contour_width_mm=[float(c["width_mm"]) for c in d.get("contours", [])],
                rest=np.array([m["rest_mm"] for m in ms], np.float64).reshape(-1, 3),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise LipcapError(f"{source}: malformed marker list ({e})") from None


def marker_positions(markers: MarkerSet, vertices, faces) -> np.ndarray:
    """Marker positions [..., M, 3] on meshes ``vertices`` [..., V, 3] (same topology)."""
    tri = np.asarray(faces)[markers.triangle]  # [M, 3]
    v = np.asarray(vertices)
    return np.einsum("mk,...mkj->...mj", markers.bary, v[..., tri, :].astype(np.float64))


def _closest_on_mesh(points, vertices, faces):
    import open3d as o3d  # lazy: Open3D takes about a second to load; only ray casting needs it

    scene = make_scene(vertices, faces)
    r = scene.compute_closest_points(o3d.core.Tensor(np.asarray(points, np.float32)))
    ids = r["primitive_ids"].numpy().astype(np.int64)
    uv = r["primitive_uvs"].numpy().astype(np.float64)
    # refine in float64 on the triangle: least-squares barycentrics of the closest point
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)[ids]]
    w = np.c_[1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]]
    return ids, np.clip(w, 0, 1) / np.clip(w, 0, 1).sum(1, keepdims=True), np.einsum("nk,nkj->nj", w, tri)


def _lip_outline(vertices, faces, groups, n=240):
    """A closed, ordered polyline along the outer boundary of the ``lips`` group."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces)
    lips = np.zeros(len(V), bool)
    lips[groups["lips"]] = True
    other = np.ones(len(V), bool)
    other[groups["lips"]] = False
    if "cavity" in groups:
        other[groups["cavity"]] = False
    # boundary vertices: lip vertices sharing a triangle with outer (non-lip, non-cavity) skin
    on_edge = np.zeros(len(V), bool)
    mixed = lips[F].any(1) & other[F].any(1)
    on_edge[F[mixed].ravel()] = True
    b = np.flatnonzero(on_edge & lips)
    if len(b) < 12:
        raise LipcapError("the face mesh's 'lips' group has no outer boundary to paint a contour on")
    c = V[groups["inner_lips"]].mean(0) if "inner_lips" in groups else V[groups["lips"]].mean(0)
    ang = np.arctan2(V[b, 1] - c[1], V[b, 0] - c[0])
    order = np.argsort(ang)
    pts, ang = V[b[order]], ang[order]
    # resample evenly in angle (periodic linear interpolation of each coordinate)
    a = np.linspace(-np.pi, np.pi, n, endpoint=False)
    ext_a = np.r_[ang - 2 * np.pi, ang, ang + 2 * np.pi]
    ext_p = np.r_[pts, pts, pts]
    loop = np.stack([np.interp(a, ext_a, ext_p[:, k]) for k in range(3)], -1)
    # light smoothing (boundary vertices zig-zag between rings)
    for _ in range(3):
        loop = 0.25 * np.roll(loop, 1, 0) + 0.5 * loop + 0.25 * np.roll(loop, -1, 0)
    return loop


def vermilion_outline(face, *, upper_mm: float = 8.0, lower_mm: float = 9.0) -> np.ndarray:
    """The lip outline (vermilion border) of a :class:`sample_rigs.face.Face`, a closed polyline [M, 3].

    For each column of the lip contact ring, the point ``upper_mm`` (upper
    lip) or ``lower_mm`` (lower lip) times ``sqrt(profile)`` from the contact
    line along the column's skin vertices: the border is highest at the
    midline and meets the contact line at the mouth corners.
    """
    m, c = face.n_columns, face.contact_ring
    rings = np.arange(c, face.n_rings)
    pts = []
    for k in range(m):
        col = rings * m + k
        side = face.side[c * m + k]
        target = (upper_mm if side > 0 else lower_mm) * np.sqrt(max(face.profile[c * m + k], 0.0))
        d = face.dist_mm[col]
        j = int(np.clip(np.searchsorted(d, target), 1, len(col) - 1))
        a = (target - d[j - 1]) / max(d[j] - d[j - 1], 1e-9)
        pts.append((1 - a) * face.vertices[col[j - 1]] + a * face.vertices[col[j]])
    return np.array(pts)


def place_markers(vertices, faces, groups=None, *, n_points: int = 36, seed: int = 0, contour: bool = True,
                  outline=None, contour_width_mm: float = 1.2, contour_spacing_mm: float = 3.0) -> MarkerSet:
    """Place point markers over the lower face and a contour along the lip outline.

    Parameters
    ----------
    vertices : ndarray [V, 3]
        The reference (rest) face, face frame mm.
    faces : ndarray [T, 3]
    groups : dict, optional
        Vertex groups (``lips``, ``skin``, ``cavity``, ``inner_lips``); without
        them points are placed anywhere facing forward and no contour is made.
    n_points : int
        Point markers (a few dozen).
    seed : int
    contour : bool
        Paint the outer lip outline.
    outline : ndarray [K, 3], optional
        The closed lip outline to paint (e.g. :func:`vermilion_outline`);
        by default the outer boundary of the ``lips`` group.

    Returns
    -------
    MarkerSet

    Notes
    -----
    Points: farthest-point sampling over forward-facing triangles of the
    lower face (below the nose, off the lips, at least 8 mm from the mesh's
    open boundary so that every dot is whole), diameters 2-4 mm.
    """
    rng = np.random.default_rng([seed, 0x3A4C])
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    groups = groups or {}
    tri = V[F]
    cen = tri.mean(1)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(nrm, axis=1)
    nrm = nrm / np.maximum(area2, 1e-12)[:, None]
    ok = (nrm[:, 2] > 0.45) & (area2 > 1e-9)
    if "skin" in groups:
        skin = np.zeros(len(V), bool)
        skin[groups["skin"]] = True
        ok &= skin[F].all(1)
    # keep dots whole: away from the mesh's open boundary (edges used by one triangle)
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    boundary = np.unique(uniq[count == 1])
    if len(boundary):
        d, _ = cKDTree(V[boundary]).query(cen)
        ok &= d > 8.0
    if "lips" in groups:
        d, _ = cKDTree(V[groups["lips"]]).query(cen)
        ok &= d > 5.0
    if "mouth_corners" in groups or "lips" in groups:
        ok &= (cen[:, 1] < 28.0) & (cen[:, 1] > V[:, 1].min() + 8) & (np.abs(cen[:, 0]) < 0.8 * np.abs(V[:, 0]).max())
    cand = np.flatnonzero(ok)
    if len(cand) < n_points:
        raise LipcapError(f"only {len(cand)} triangles can hold point markers, {n_points} asked for")
    chosen = [int(cand[rng.integers(len(cand))])]
    dmin = np.linalg.norm(cen[cand] - cen[chosen[0]], axis=1)
    for _ in range(n_points - 1):
        k = int(np.argmax(dmin))
        chosen.append(int(cand[k]))
        dmin = np.minimum(dmin, np.linalg.norm(cen[cand] - cen[cand[k]], axis=1))
    chosen = np.array(chosen[:n_points], np.int64)
    w = rng.dirichlet([6, 6, 6], len(chosen))
    ids = [f"p{i:02d}" for i in range(len(chosen))]
    kinds = ["point"] * len(chosen)
    sizes = list(rng.uniform(2.0, 4.0, len(chosen)))
    tris, barys, cont = list(chosen), list(w), [-1] * len(chosen)
    names, lines, widths = [], [], []
    if contour and (outline is not None or "lips" in groups):
        loop = np.asarray(outline, np.float64) if outline is not None else _lip_outline(V, F, groups)
        # snap onto the surface, then sample a dense paint polyline and the truth samples
        _, _, loop = _closest_on_mesh(loop, V, F)
        seg = np.linalg.norm(np.roll(loop, -1, 0) - loop, axis=1)
        s = np.r_[0, np.cumsum(seg)]
        total = s[-1]
        closed = np.r_[loop, loop[:1]]
        dense_s = np.arange(0, total, 0.1)
        dense = np.stack([np.interp(dense_s, s, closed[:, k]) for k in range(3)], -1)
        _, _, dense = _closest_on_mesh(dense, V, F)
        m = max(8, int(round(total / contour_spacing_mm)))
        samp = np.stack([np.interp(np.arange(m) * total / m, s, closed[:, k]) for k in range(3)], -1)
        t_ids, t_w, _ = _closest_on_mesh(samp, V, F)
        names.append("lip_outline")
        lines.append(dense)
        widths.append(float(contour_width_mm))
        for j in range(m):
            ids.append(f"lip_outline_{j:03d}")
            kinds.append("contour")
            sizes.append(float(contour_width_mm))
            tris.append(int(t_ids[j]))
            barys.append(t_w[j])
            cont.append(0)
    ms = MarkerSet(ids, kinds, np.array(sizes), np.array(tris, np.int64), np.array(barys).reshape(-1, 3),
                   np.array(cont, np.int64), names, lines, widths)
    ms.rest = marker_positions(ms, V, F)
    return ms


def paint(markers: MarkerSet, rest_points, albedo, *, footprint_mm=0.0) -> np.ndarray:
    """Blend blue paint into ``albedo`` [N, 3] where ``rest_points`` [N, 3] lie under a marker.

    ``footprint_mm`` (scalar or [N]) is the size of a sample's footprint on
    the skin: paint coverage ramps linearly over that width across the edge
    (analytic anti-aliasing on top of supersampling; 0 = hard edge).
    """
    p = np.asarray(rest_points, np.float64)
    cover = np.zeros(len(p))
    fp = np.broadcast_to(np.asarray(footprint_mm, np.float64), (len(p),))
    pts = np.flatnonzero(np.asarray(markers.kinds) == "point")
    if len(pts):
        radii = markers.size_mm[pts] / 2
        d, j = cKDTree(markers.rest[pts]).query(p)
        cover = np.maximum(cover, _coverage(radii[j] - d, fp))
    for line, width in zip(markers.paint_lines, markers.contour_width_mm):
        d, _ = cKDTree(line).query(p)
        cover = np.maximum(cover, _coverage(width / 2 - d, fp))
    return albedo * (1 - cover[:, None]) + PAINT_RGB[None, :] * cover[:, None]


def _coverage(signed, fp):
    hard = (signed >= 0).astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        soft = np.clip(signed / np.where(fp > 0, fp, 1) + 0.5, 0, 1)
    return np.where(fp > 0, soft, hard)


def marker_visibility(markers: MarkerSet, points, normals, camera, scene, *, tol_mm: float = 0.05) -> np.ndarray:
    """Visible [M] bool: in the image, facing the camera and not occluded.

    A marker is visible when the ray from the camera centre to it meets no
    surface more than ``tol_mm`` before it, its surface faces the camera, it
    projects inside the image and the lens model does not fold it back.
    """
    import open3d as o3d  # lazy: as in _closest_on_mesh

    X = np.asarray(points, np.float64)
    C = camera.centre
    d = X - C
    dist = np.linalg.norm(d, axis=1)
    rays = np.c_[np.broadcast_to(C, X.shape), d].astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    unoccluded = t * dist >= dist - tol_mm
    facing = np.einsum("ij,ij->i", normals, -d) > 0
    uv = camera.project(X)
    w, h = camera.size
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
    xc = X @ camera.R.T + camera.t
    front = xc[:, 2] > 1e-6
    pin = xc[:, :2] / np.where(front, xc[:, 2], 1.0)[:, None]
    fold = np.linalg.norm(undistort_normalised(uv, camera) - pin, axis=1) < 1e-6
    return unoccluded & facing & inside & front & fold
