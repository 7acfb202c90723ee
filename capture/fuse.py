"""Fusion of both pods' depth into one triangle mesh per frame (Open3D).

Each pod's disparity map becomes a mesh by *depth-map triangulation*: the
rectified pixel grid (every ``stride``-th pixel) is split into two
triangles per cell, and a triangle is dropped when one of its edges is much
longer than the pixel footprint at its depth (a depth discontinuity, where
the grid would bridge the foreground and the background). The vertices are
the triangulated pixels themselves, so no smoothing touches the lips.

The two pods see the middle of the face both; there the vertex of the pod
with the better view is kept (:func:`merge_pods`): each vertex is projected
into the other pod's rectified reference camera and dropped when the other
pod has a valid pixel on the same surface (within ``same_surface_mm``) seen
more frontally (larger ``|cos|`` between the surface normal and the line of
sight, which sets the depth noise of a pair). Small disconnected pieces
are dropped per pod on the pixel grid (``cv2.connectedComponentsWithStats``);
Open3D then removes statistical outliers and computes normals.

References
----------
Rusu, R. B. et al. (2008). Towards 3D point cloud based object maps for
household environments. Robotics and Autonomous Systems 56(11) (statistical
outlier removal, as in ``open3d.geometry.PointCloud.remove_statistical_outlier``).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from capture.options import FuseOptions
from capture.rectify import Rectification
from capture.triangulate import box_around, disparity_to_points, view_cosine

__all__ = ["PodSurface", "pod_surface", "merge_pods", "fuse_pods", "write_ply"]


@dataclass
class PodSurface:
    """One pod's grid mesh in the rig frame.

    Attributes
    ----------
    vertices : float64 [N, 3]   rig frame, mm
    triangles : int32 [T, 3]    counter-clockwise seen from the cameras
    pixels : int32 [N, 2]       rectified (x, y) of each vertex
    view_cos : float32 [N]      |cos| between normal and line of sight
    confidence : float32 [N]
    points_rect : float64 [H, W, 3] the rectified-frame point map (NaN = none)
    rect : Rectification
    """

    vertices: np.ndarray
    triangles: np.ndarray
    pixels: np.ndarray
    view_cos: np.ndarray
    confidence: np.ndarray
    points_rect: np.ndarray
    rect: Rectification
    quality_map: np.ndarray  # [H, W] view_cos on the rectified grid (0 = none)


def pod_surface(disparity, rect: Rectification, *, confidence=None, view_cos=None,
                options: FuseOptions | None = None) -> PodSurface:
    """Grid-triangulate one pod's disparity map (see the module notes).

    Parameters
    ----------
    disparity : float [H, W]
    rect : Rectification
    confidence : float [H, W], optional
    view_cos : float [H, W], optional
        Precomputed :func:`capture.triangulate.view_cosine` of the same map.
    options : capture.options.FuseOptions, optional
        ``stride`` (use every ``stride``-th pixel in x and y), ``cut_factor``
        (longest allowed triangle edge in units of the pixel footprint
        ``stride * z / f``), ``min_component_pixels`` (connected regions of
        the valid-pixel mask, 8-connected on the rectified grid, smaller than
        this are dropped; default ``H * W / 400``).

    Returns
    -------
    PodSurface
    """
    import cv2

    o = FuseOptions() if options is None else options
    stride, cut_factor, min_component_pixels = o.stride, o.cut_factor, o.min_component_pixels
    d = np.array(disparity, np.float32)  # a copy: small components are cleared in it
    h, w = d.shape
    finite = np.isfinite(d)
    # the components and the points only within the box around the matched pixels (the face):
    # beyond it every point is NaN
    box = box_around(finite)
    P = np.full((h, w, 3), np.nan, np.float32)
    if box is not None:
        y0, y1, x0, x1 = box
        _, labels, cstats, _ = cv2.connectedComponentsWithStats(finite[y0:y1, x0:x1].astype(np.uint8), connectivity=8)
        small = cstats[:, cv2.CC_STAT_AREA] < (min_component_pixels or max(16, h * w // 400))
        small[0] = False  # background label
        if small.any():
            d[y0:y1, x0:x1][small[labels]] = np.nan
        P[y0:y1, x0:x1] = disparity_to_points(d, rect, box=(y0, y1, x0, x1))
    conf = np.ones((h, w), np.float32) if confidence is None else np.asarray(confidence, np.float32)
    cosv = view_cosine(P) if view_cos is None else np.asarray(view_cos, np.float32)
    qmap = np.where(np.isfinite(cosv), cosv, 0).astype(np.float32)
    S = P[::stride, ::stride]
    hs, ws = S.shape[:2]
    valid = np.all(np.isfinite(S), -1)
    index = np.full((hs, ws), -1, np.int64)
    index[valid] = np.arange(valid.sum())
    k = np.float32(cut_factor * stride / rect.focal_px)
    tris = _grid_triangles(np.ascontiguousarray(S, np.float32), index, k)
    ys, xs = np.nonzero(valid)
    px = np.stack([xs * stride, ys * stride], -1).astype(np.int32)
    verts = rect.rect_to_rig(S[valid])
    return PodSurface(
        vertices=verts, triangles=tris, pixels=px,
        view_cos=qmap[px[:, 1], px[:, 0]], confidence=conf[px[:, 1], px[:, 0]],
        points_rect=P, rect=rect, quality_map=qmap,
    )


@njit(cache=True, inline="always")
def _edge_ok(S, ya, xa, yb, xb, k):
    """Edge of two finite grid points no longer than ``k`` times the nearer one's depth (float32, as NumPy)."""
    e0 = S[ya, xa, 0] - S[yb, xb, 0]
    e1 = S[ya, xa, 1] - S[yb, xb, 1]
    e2 = S[ya, xa, 2] - S[yb, xb, 2]
    lim = k * min(S[ya, xa, 2], S[yb, xb, 2])
    return e0 * e0 + e1 * e1 + e2 * e2 <= lim * lim


@njit(cache=True)
def _grid_triangles(S, index, k):
    """The two triangles of each grid cell whose corners are all valid and whose edges are short.

    ``(00, 10, 01)`` and ``(01, 10, 11)``: counter-clockwise seen from the camera
    (image y down, x right, z away); the first triangles of all cells, then the
    second ones, each in row-major order. A loop over the cells, because the
    array expression made ten temporaries of the grid's size per edge.
    """
    h, w = index.shape
    first = np.empty(((h - 1) * (w - 1), 3), np.int32)
    second = np.empty(((h - 1) * (w - 1), 3), np.int32)
    n1 = n2 = 0
    for y in range(h - 1):
        for x in range(w - 1):
            i00, i01, i10, i11 = index[y, x], index[y, x + 1], index[y + 1, x], index[y + 1, x + 1]
            if i01 < 0 or i10 < 0 or not _edge_ok(S, y, x + 1, y + 1, x, k):
                continue
            if i00 >= 0 and _edge_ok(S, y, x, y, x + 1, k) and _edge_ok(S, y, x, y + 1, x, k):
                first[n1, 0], first[n1, 1], first[n1, 2] = i00, i10, i01
                n1 += 1
            if i11 >= 0 and _edge_ok(S, y, x + 1, y + 1, x + 1, k) and _edge_ok(S, y + 1, x, y + 1, x + 1, k):
                second[n2, 0], second[n2, 1], second[n2, 2] = i01, i10, i11
                n2 += 1
    out = np.empty((n1 + n2, 3), np.int32)
    out[:n1] = first[:n1]
    out[n1:] = second[:n2]
    return out


def _lookup_other(surf: PodSurface, other: PodSurface, same_surface_mm: float):
    """For each vertex of ``surf``: other's quality on the same surface (0 = not seen)."""
    r = other.rect
    X = r.rig_to_rect(surf.vertices)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = r.P1[0, 0] * X[:, 0] / X[:, 2] + r.P1[0, 2]
        v = r.P1[1, 1] * X[:, 1] / X[:, 2] + r.P1[1, 2]
    h, w = other.quality_map.shape
    ui, vi = np.rint(u), np.rint(v)
    inside = (X[:, 2] > 0) & (ui >= 0) & (vi >= 0) & (ui < w) & (vi < h)
    ui = np.where(inside, ui, 0).astype(np.int64)
    vi = np.where(inside, vi, 0).astype(np.int64)
    Po = other.points_rect[vi, ui]
    with np.errstate(invalid="ignore"):
        same = inside & (np.abs(Po[:, 2] - X[:, 2]) < same_surface_mm)
    q = np.where(same, other.quality_map[vi, ui], 0.0)
    return q, same


def merge_pods(surfaces, *, same_surface_mm: float = 2.0):
    """Keep each overlapping surface point once, from the pod that sees it best.

    Returns
    -------
    vertices [N, 3], triangles [T, 3], overlap : dict
        ``overlap`` has the number of vertices seen by both pods and the
        median and RMS of their separation along the other pod's line of
        sight (mm), a calibration and matching self-check.
    """
    keep_masks = []
    seps = []
    n_both = 0
    for i, s in enumerate(surfaces):
        keep = np.ones(len(s.vertices), bool)
        for j, o in enumerate(surfaces):
            if i == j:
                continue
            q_other, same = _lookup_other(s, o, same_surface_mm)
            better = (q_other > s.view_cos) | ((q_other == s.view_cos) & (j < i))
            keep &= ~(same & better)
            if i < j:
                n_both += int(same.sum())
                X = o.rect.rig_to_rect(s.vertices[same])
                h, w = o.quality_map.shape
                u = np.clip(np.rint(o.rect.P1[0, 0] * X[:, 0] / X[:, 2] + o.rect.P1[0, 2]).astype(np.int64), 0, w - 1)
                v = np.clip(np.rint(o.rect.P1[1, 1] * X[:, 1] / X[:, 2] + o.rect.P1[1, 2]).astype(np.int64), 0, h - 1)
                seps.append(o.points_rect[v, u, 2] - X[:, 2])
        keep_masks.append(keep)
    verts, tris, off = [], [], 0
    for s, keep in zip(surfaces, keep_masks):
        remap = np.full(len(s.vertices), -1, np.int64)
        remap[keep] = np.arange(keep.sum()) + off
        t = remap[s.triangles]
        t = t[np.all(t >= 0, 1)]
        verts.append(s.vertices[keep])
        tris.append(t)
        off += int(keep.sum())
    sep = np.concatenate(seps) if seps else np.zeros(0)
    sep = sep[np.isfinite(sep)]
    overlap = {
        "overlap_vertices": n_both,
        "overlap_median_separation_mm": float(np.median(sep)) if sep.size else None,
        "overlap_rms_separation_mm": float(np.sqrt(np.mean(sep**2))) if sep.size else None,
    }
    return (np.concatenate(verts) if verts else np.zeros((0, 3)),
            np.concatenate(tris).astype(np.int32) if tris else np.zeros((0, 3), np.int32), overlap)


def fuse_pods(surfaces, *, options: FuseOptions | None = None):
    """Merge pods and clean the mesh with Open3D.

    Parameters
    ----------
    surfaces : list of PodSurface
    options : capture.options.FuseOptions, optional
        ``same_surface_mm`` (:func:`merge_pods`), ``outlier_neighbours`` and
        ``outlier_std`` (``PointCloud.remove_statistical_outlier``).

    Returns
    -------
    mesh : open3d.geometry.TriangleMesh
        With vertex normals (oriented towards the cameras).
    stats : dict
        Vertex and triangle counts, removed outliers, pod overlap figures.
    """
    import open3d as o3d

    o = FuseOptions() if options is None else options
    outlier_neighbours = o.outlier_neighbours
    V, T, overlap = merge_pods(surfaces, same_surface_mm=o.same_surface_mm)
    stats = {"merged_vertices": int(len(V)), **overlap}
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(T))
    removed = 0
    if len(V) > outlier_neighbours:
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(V))
        _, keep_idx = pcd.remove_statistical_outlier(nb_neighbors=outlier_neighbours, std_ratio=o.outlier_std)
        mask = np.ones(len(V), bool)
        mask[np.asarray(keep_idx, np.int64)] = False
        removed = int(mask.sum())
        if removed:
            mesh.remove_vertices_by_mask(mask)
    stats["outliers_removed"] = removed
    mesh.remove_unreferenced_vertices()
    mesh.compute_vertex_normals()
    stats["vertices"] = len(mesh.vertices)
    stats["triangles"] = len(mesh.triangles)
    return mesh, stats


def write_ply(path, mesh, *, atomic: bool = True) -> None:
    """Write an Open3D mesh as binary PLY, atomically (``atomic=False``: to ``path`` itself, a caller's temporary)."""
    import open3d as o3d

    from lipcap.atomic import atomic_path

    with atomic_path(path) if atomic else contextlib.nullcontext(Path(path)) as tmp:
        if not o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False, compressed=False, print_progress=False):
            raise OSError(f"{path}: Open3D could not write the mesh")
