"""``lipcap template``: a registration template wrapped from a take's own data.

The template is the base topology (a generic face, or the user's mesh with a
JSON sidecar of vertex groups) wrapped onto the subject's reconstructed
surface at one neutral frame ``N`` (``TAKE/surfaces/<N>.ply``), with the
painted markers seen in that frame placed on it:

1. **Observations.** The blue markers are detected in frame ``N``'s colour
   images (:func:`registration.markers.detect_markers`) and lifted onto the
   surface along their camera rays (:func:`registration.take.lift_to_surface`);
   a dot lifted by both colour cameras is averaged.
2. **Similarity alignment** of the base to the surface: the base's face
   frame is turned to face the IR cameras (its y up along the cameras' up),
   its nose tip put on the surface point nearest the cameras, then refined
   by ICP (Open3D; point-to-point with scale, then point-to-plane) on the
   base skin that faces the cameras.
3. **Non-rigid fit** (:func:`registration.dense.register_to_surface`, ARAP
   with point-to-plane closest points) through a stiffness schedule from
   stiff to soft; the base's lip outline is pulled onto the lifted lip
   contour. Skin no IR camera sees gets no closest-point term, so it follows
   the ARAP regulariser smoothly from the fitted skin around it.
4. **Marker layout.** Each lifted point marker goes to its closest template
   triangle (triangle + barycentric coordinates); the lifted lip contour,
   ordered around the mouth, is resampled every few millimetres into
   contour samples.

Nothing under ``TAKE/truth/`` is read.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from lipcap.errors import LipcapError
from lipcap.frames import frame_file_key, list_frames, missing_frame
from lipcap.resume import content_key
from lipcap.rigfile import read_rig
from registration.dense import Landmarks, register_to_surface, vertex_normals
from registration.take import FACING_COS, _read_surface, _scene, detect_frame, lift_to_surface, visible_points

__all__ = ["BaseMesh", "WrapOptions", "REQUIRED_GROUPS", "default_base", "read_base_mesh", "wrap_template"]

#: Vertex groups a base mesh's sidecar must name.
REQUIRED_GROUPS = ("skin", "lips", "inner_lips", "upper_lip", "lower_lip")


def default_base() -> Path:
    """The shipped generic base face (``registration/data/base_face.ply`` + ``.json``)."""
    return Path(__file__).resolve().parent / "data" / "base_face.ply"


@dataclass
class WrapOptions:
    """Every option of the wrap; recorded in the template's ``template.json``.

    Attributes
    ----------
    min_markers : int
        Fewest point markers frame ``N`` must show (after merging the colour
        cameras); fewer is an error suggesting another frame.
    max_lip_gap_mm : float
        Largest opening of the lips beyond the base's (the painted outline's
        height at the midline, measured minus base); above it the frame is
        not neutral.
    merge_mm : float
        Dots lifted by two colour cameras within this distance are one marker.
    contour_spacing_mm : float
        Spacing of the contour samples along the lifted lip outline.
    stages : list of (stiffness start, stiffness end, iterations, max distance mm, contour gate mm)
        The stiff-to-soft schedule of the non-rigid fit.
    facing_cos : float
        A vertex gets a closest-point term when it faces an IR camera within
        ``arccos(facing_cos)`` and no surface hides it.
    contour_weight : float
        Weight of the lip-outline landmarks against the data term.
    fit_scale : bool
        Also fit the base's scale in the similarity alignment (a base of
        another size than the subject); off, the base keeps its millimetres,
        which a partial surface pins better than it pins a scale.
    """

    min_markers: int = 12
    max_lip_gap_mm: float = 3.0
    merge_mm: float = 2.0
    contour_spacing_mm: float = 3.0
    stages: list = field(default_factory=lambda: [[200.0, 50.0, 6, 8.0, 3.0], [50.0, 10.0, 6, 4.0, 2.0],
                                                  [10.0, 2.0, 8, 3.0, 1.5]])
    facing_cos: float = FACING_COS
    contour_weight: float = 2.0
    fit_scale: bool = False


@dataclass
class BaseMesh:
    """A base topology to wrap: vertices (mm, face frame), triangles, vertex groups, lip outline."""

    vertices: np.ndarray
    faces: np.ndarray
    groups: dict
    lip_outline: np.ndarray | None  # [K, 3] closed polyline on the base (mm), or None
    path: Path
    sidecar: Path


def read_base_mesh(path=None) -> BaseMesh:
    """Read a base mesh (PLY or OBJ) and its JSON sidecar ``<mesh>.json``.

    The sidecar is ``{"groups": {name: [vertex indices]}, "lip_outline_mm":
    [[x, y, z], ...] (optional)}``; :data:`REQUIRED_GROUPS` must be there.
    The base is in a face frame: millimetres, x towards the subject's left,
    y up, z out of the face.

    Raises
    ------
    LipcapError
        One line naming the file: unreadable mesh, missing sidecar, a
        missing or malformed vertex group.
    """
    from lipcap.atomic import load_json
    from lipcap.ply import read_ply_mesh

    path = default_base() if path is None else Path(path)
    if not path.is_file():
        raise LipcapError(f"{path}: no base mesh here (expected a PLY or OBJ file)")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        v, f, _ = read_ply_mesh(path)
    elif suffix == ".obj":
        v, f = _read_obj(path)
    else:
        raise LipcapError(f"{path}: a base mesh must be a .ply or .obj file")
    sidecar = path.with_suffix(".json")
    if not sidecar.is_file():
        raise LipcapError(f"{sidecar}: missing: the base mesh {path.name} needs a JSON sidecar with its vertex groups "
                          f"({', '.join(REQUIRED_GROUPS)})")
    side = load_json(sidecar)
    groups = side.get("groups") if isinstance(side, dict) else None
    if not isinstance(groups, dict):
        raise LipcapError(f"{sidecar}: expected an object with 'groups' (vertex group name to vertex indices)")
    out = {}
    for name, idx in groups.items():
        a = np.asarray(idx) if isinstance(idx, list) else None
        if a is None or a.ndim != 1 or (a.size and (a.dtype.kind not in "iu" or a.min() < 0 or a.max() >= len(v))):
            raise LipcapError(f"{sidecar}: vertex group '{name}' is not a list of vertex indices below {len(v)}")
        out[str(name)] = a.astype(np.int64)
    for name in REQUIRED_GROUPS:
        if name not in out or not len(out[name]):
            raise LipcapError(f"{sidecar}: no vertex group '{name}'; a base mesh needs the groups "
                              f"{', '.join(REQUIRED_GROUPS)}")
    outline = side.get("lip_outline_mm")
    if outline is not None:
        outline = np.asarray(outline, dtype=np.float64) if isinstance(outline, list) else np.zeros(0)
        if outline.ndim != 2 or outline.shape[1:] != (3,) or len(outline) < 8 or not np.isfinite(outline).all():
            raise LipcapError(f"{sidecar}: 'lip_outline_mm' must be at least 8 finite [x, y, z] points")
    return BaseMesh(np.asarray(v, np.float64), np.asarray(f, np.int64), out, outline, path, sidecar)


def _read_obj(path: Path):
    import open3d as o3d

    m = o3d.io.read_triangle_mesh(str(path))
    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.triangles, np.int64)
    if len(v) == 0 or len(f) == 0 or not np.isfinite(v).all():
        raise LipcapError(f"{path}: no readable triangle mesh in this OBJ file")
    return v, f


def _observe(take: Path, rig, frame: int, scene, pattern, merge_mm: float):
    """Point markers [n, 3] and lip-contour points [m, 3] of one frame, lifted onto its surface."""
    colour = [c for c in rig.cameras.values() if c.kind == "colour"]
    if not colour:
        raise LipcapError(f"{take / 'rig.yaml'}: no colour camera to detect the markers in")
    per_cam, contour, keys = [], [], {}
    for cam in colour:
        have = list_frames(take / "images" / cam.name, pattern=pattern)
        if frame not in have:
            raise LipcapError(f"{missing_frame(take / 'images' / cam.name, have, frame)}: missing image of camera {cam.name}")
        keys[cam.name] = frame_file_key(have[frame])
        d = detect_frame({"path": have[frame]})
        p = lift_to_surface(scene, cam, d["dots"]) if len(d["dots"]) else np.zeros((0, 3))
        per_cam.append(p[np.isfinite(p).all(1)])
        if len(d["contour"]):
            c = lift_to_surface(scene, cam, d["contour"])
            contour.append(c[np.isfinite(c).all(1)])
    return _merge(per_cam, merge_mm), (np.concatenate(contour) if contour else np.zeros((0, 3))), keys


def _merge(per_cam: list, tol: float) -> np.ndarray:
    """One point per marker: mutual nearest dots of two cameras within ``tol`` averaged, the others kept."""
    pts = [p for p in per_cam if len(p)]
    if not pts:
        return np.zeros((0, 3))
    out = pts[0]
    for p in pts[1:]:
        d, j = cKDTree(p).query(out)
        back = cKDTree(out).query(p)[1]
        pair = (d < tol) & (back[np.minimum(j, len(p) - 1)] == np.arange(len(out)))
        merged = out.copy()
        merged[pair] = 0.5 * (out[pair] + p[j[pair]])
        used = np.zeros(len(p), bool)
        used[j[pair]] = True
        out = np.concatenate([merged, p[~used]])
    return out


def _camera_frame(rig, surface: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation [3, 3] face -> rig for a face looking at the cameras, upright as they are; and the cameras."""
    cams = [rig[n] for pair in rig.pairs for n in pair] or list(rig.cameras.values())
    centres = np.array([c.centre for c in cams])
    z = centres.mean(0) - surface.mean(0)
    z /= np.linalg.norm(z)
    up = -np.mean([c.R[1] for c in cams], axis=0)  # image y points down
    y = up - z * (up @ z)
    y /= np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z], 1), cams


def _similarity(base: BaseMesh, sv: np.ndarray, sn: np.ndarray, contour: np.ndarray, rig,
                opts: "WrapOptions") -> tuple[float, np.ndarray, np.ndarray]:
    """Scale, rotation and translation with ``rig ~ s R base + t``.

    Starts facing the cameras with the nose tip on the surface point nearest
    them, then ICP (Open3D, point-to-plane) on the base skin that faces the
    cameras, then :func:`_similarity_icp` with the lip outline pinned to the
    lifted contour: the surface alone lets a smooth face slide along itself.
    """
    import open3d as o3d

    R0, _ = _camera_frame(rig, sv)
    skin = np.setdiff1d(base.groups["skin"], base.groups.get("cavity", []))
    nose = base.vertices[skin[np.argmax(base.vertices[skin, 2])]]
    s_nose = sv[np.argmax(sv @ R0[:, 2])]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R0, s_nose - R0 @ nose
    front = skin[vertex_normals(base.vertices, base.faces)[skin, 2] > 0.3]
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(base.vertices[front]))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sv))
    dst.normals = o3d.utility.Vector3dVector(sn)
    est = o3d.pipelines.registration
    crit = est.ICPConvergenceCriteria(max_iteration=40)
    for d in (15.0, 6.0):
        T = est.registration_icp(src, dst, d, T, est.TransformationEstimationPointToPlane(), crit).transformation
    return _similarity_icp(base.vertices[front], sv, sn, base.lip_outline, contour, 1.0, T[:3, :3].copy(),
                           T[:3, 3].copy(), opts)


def _similarity_icp(src, sv, sn, outline, contour, s, R, t, opts, *, iterations: int = 30):
    """Point-to-plane ICP of a similarity, with the base's lip outline held to the lifted contour points.

    Written here because Open3D's ICP takes one correspondence set; this one
    solves the linearised similarity (rotation, translation, scale) for the
    surface's point-to-plane terms and the outline's point-to-point terms
    together, each iteration one 7 x 7 normal system.
    """
    from scipy.spatial.transform import Rotation

    tree = cKDTree(sv)
    ctree = cKDTree(contour) if outline is not None and len(contour) else None
    c0 = src.mean(0)
    for it in range(iterations):
        gate = 3.0 if it < iterations // 2 else 1.5
        P = s * src @ R.T + t
        d, j = tree.query(P, distance_upper_bound=gate)
        ok = np.isfinite(d)
        n, q, p = sn[j[ok]], sv[j[ok]], P[ok] - (s * c0 @ R.T + t)
        # rows for [omega, v, sigma]: n . (omega x p + v + sigma p) = n . (q - P)
        A = np.c_[np.cross(p, n), n, np.einsum("ij,ij->i", n, p)]
        b = np.einsum("ij,ij->i", n, q - P[ok])
        if ctree is not None:
            O = s * outline @ R.T + t
            dc, jc = ctree.query(O, distance_upper_bound=2 * gate)
            okc = np.isfinite(dc)
            o = O[okc] - (s * c0 @ R.T + t)
            w = np.sqrt(opts.contour_weight * len(p) / max(okc.sum(), 1) / 10.0)
            for k in range(3):  # omega x o = cross terms of each coordinate
                e = np.zeros(3)
                e[k] = 1.0
                A = np.r_[A, w * np.c_[np.cross(o, e), np.tile(e, (len(o), 1)), o[:, k]]]
                b = np.r_[b, w * (contour[jc[okc], k] - O[okc, k])]
        x = np.linalg.lstsq(A, b, rcond=None)[0] if opts.fit_scale else np.r_[np.linalg.lstsq(A[:, :6], b, rcond=None)[0], 0.0]
        dR = Rotation.from_rotvec(x[:3]).as_matrix()
        m = s * c0 @ R.T + t  # P' = m + v + (1 + sigma) dR (P - m)
        s, R, t = s * (1.0 + x[6]), dR @ R, (1.0 + x[6]) * (t - m) @ dR.T + m + x[3:6]
        if np.linalg.norm(x[:3]) < 1e-7 and np.linalg.norm(x[3:6]) < 1e-5:
            break
    return float(s), R, t


def _closest_on_mesh(points, vertices, faces):
    """Closest triangle, barycentric coordinates and point on a mesh for each of ``points`` (Open3D)."""
    import open3d as o3d

    r = _scene(vertices, faces).compute_closest_points(o3d.core.Tensor(np.asarray(points, np.float32)))
    tri = r["primitive_ids"].numpy().astype(np.int64)
    uv = r["primitive_uvs"].numpy().astype(np.float64)
    w = np.clip(np.c_[1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], 0, 1)
    w /= w.sum(1, keepdims=True)
    return tri, w, np.einsum("nk,nkj->nj", w, np.asarray(vertices, np.float64)[np.asarray(faces)[tri]])


def _ordered_loop(points: np.ndarray, to_face, *, bins: int = 120) -> np.ndarray:
    """A closed polyline through contour points, ordered by angle around the mouth in the face frame.

    Each angular bin's points give one vertex (their median), so the painted
    line's width and the two colour cameras' samples collapse onto its middle.
    """
    p = to_face(points)
    c = np.median(p, 0)
    ang = np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0])
    k = np.clip(((ang + np.pi) / (2 * np.pi) * bins).astype(int), 0, bins - 1)
    loop = np.array([np.median(points[k == b], 0) for b in range(bins) if (k == b).sum() >= 2])
    for _ in range(2):  # light smoothing along the loop
        loop = 0.25 * np.roll(loop, 1, 0) + 0.5 * loop + 0.25 * np.roll(loop, -1, 0)
    return loop


def _resample_loop(loop: np.ndarray, spacing: float) -> np.ndarray:
    closed = np.r_[loop, loop[:1]]
    s = np.r_[0, np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))]
    m = max(8, int(round(s[-1] / spacing)))
    t = np.arange(m) * s[-1] / m
    return np.stack([np.interp(t, s, closed[:, k]) for k in range(3)], -1)


def _midline_height(points_face: np.ndarray, band_mm: float = 4.0) -> float | None:
    """Height (mm) of a lip outline at the midline: top minus bottom within ``band_mm`` of x = 0."""
    near = np.abs(points_face[:, 0]) < band_mm
    if near.sum() < 2:
        return None
    y = points_face[near, 1]
    c = np.median(points_face[:, 1])
    up, lo = y[y > c], y[y <= c]
    return float(up.max() - lo.min()) if len(up) and len(lo) else None


def _seen_vertices(X, faces, cams, allowed, facing_cos) -> np.ndarray:
    """Vertices of ``allowed`` that some IR camera sees, facing it within ``arccos(facing_cos)``."""
    vn = vertex_normals(X, faces)
    scene = _scene(X, faces)
    seen = np.zeros(len(X), bool)
    for cam in cams:
        to_cam = cam.centre - X
        facing = np.einsum("ij,ij->i", vn, to_cam) > facing_cos * np.linalg.norm(to_cam, axis=1)
        seen |= facing & visible_points(X, scene, cam, tolerance_mm=1.5)
    return np.flatnonzero(seen & allowed)


def _fit(rest: np.ndarray, base: BaseMesh, sv, sn, contour: np.ndarray, cams, opts: WrapOptions):
    """The non-rigid fit through the stiffness schedule; returns the vertices and the last stage's figures."""
    allowed = np.zeros(len(rest), bool)
    allowed[base.groups["skin"]] = True
    allowed[base.groups.get("cavity", np.zeros(0, int))] = False
    lm_tri = lm_bary = None
    if base.lip_outline is not None and len(contour):
        lm_tri, lm_bary, _ = _closest_on_mesh(base.lip_outline, base.vertices, base.faces)
    tree = cKDTree(contour) if len(contour) else None
    X, info = rest.copy(), {}
    for s0, s1, iters, max_d, gate in opts.stages:
        dv = _seen_vertices(X, base.faces, cams, allowed, opts.facing_cos)
        lm = None
        if lm_tri is not None:
            cur = np.einsum("mk,mkj->mj", lm_bary, X[base.faces[lm_tri]])
            d, j = tree.query(cur, distance_upper_bound=gate)
            ok = np.isfinite(d)
            lm = Landmarks(lm_tri[ok], lm_bary[ok], contour[j[ok]])
        X, info = register_to_surface(rest, base.faces, sv, sn, init=X, landmarks=lm, data_vertices=dv,
                                      iterations=int(iters), stiffness=(float(s0), float(s1)),
                                      landmark_weight=opts.contour_weight, max_distance_mm=float(max_d))
        info["data_vertices"] = int(len(dv))
    return X, info


def wrap_template(take, out, *, frame: int, base=None, rig=None, pattern: str | None = None,
                  options: WrapOptions | None = None, overwrite: bool = False) -> Path:
    """Wrap the base mesh onto a take's surface at ``frame`` and write the registration template.

    Parameters
    ----------
    take : path-like
        A take with ``surfaces/<frame:06d>.ply`` (``lipcap reconstruct``) and
        the colour images of that frame.
    out : path-like
        The template folder (:func:`registration.layout.write_template`).
    frame : int
        A neutral frame: lips closed or nearly, markers visible.
    base : path-like, optional
        A PLY or OBJ base mesh with its ``.json`` sidecar (:func:`read_base_mesh`);
        the shipped generic face by default.
    rig : path-like, optional
        The calibration (``TAKE/rig.yaml`` by default).
    pattern : str, optional
        Colour frame file names (:func:`lipcap.frames.parse_pattern`).
    options : WrapOptions, optional
    overwrite : bool
        Write into a folder lipcap cannot prove it wrote (its own files only).

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    LipcapError
        No surface at ``frame``; fewer than ``min_markers`` point markers or
        no lip contour seen; the lips open wider than ``max_lip_gap_mm``;
        a base mesh without the required vertex groups.
    """
    from registration.layout import write_template

    take = Path(take)
    opts = options or WrapOptions()
    if isinstance(frame, bool) or int(frame) != frame or frame < 0:
        raise ValueError(f"frame must be a non-negative integer, got {frame!r}")
    frame = int(frame)
    rig_path = take / "rig.yaml" if rig is None else Path(rig)
    base_mesh = read_base_mesh(base)
    surface = take / "surfaces" / f"{frame:06d}.ply"
    if not surface.is_file():
        have = sorted(p.stem for p in (take / "surfaces").glob("[0-9]*.ply")) if (take / "surfaces").is_dir() else []
        hint = f"frames with surfaces: {have[0]} to {have[-1]}" if have else f"run 'lipcap reconstruct {take}' first"
        raise LipcapError(f"{surface}: no surface at frame {frame} ({hint}); choose another --frame")
    rig_ = read_rig(rig_path)
    sv, sf, sn = _read_surface(surface)
    scene = _scene(sv, sf)
    points, contour, image_keys = _observe(take, rig_, frame, scene, pattern, opts.merge_mm)
    where = f"{take / 'images'} frame {frame}"
    if len(points) < opts.min_markers:
        raise LipcapError(f"{where}: {len(points)} point markers found, at least {opts.min_markers} needed; "
                          "choose another --frame where the painted markers are seen")
    if len(contour) < 20:
        raise LipcapError(f"{where}: no painted lip contour found; choose another --frame where the lip outline is seen")
    s, R, t = _similarity(base_mesh, sv, sn, contour, rig_, opts)

    def to_face(p):
        return (np.asarray(p) - t) @ R / s

    loop = _ordered_loop(contour, to_face)
    gap = None
    if base_mesh.lip_outline is not None:
        h, h0 = _midline_height(to_face(loop)), _midline_height(base_mesh.lip_outline)
        gap = None if h is None or h0 is None else h - h0
        if gap is not None and gap > opts.max_lip_gap_mm:
            raise LipcapError(f"{where}: the mouth is open ({gap:.1f} mm wider than the base's lips, at most "
                              f"{opts.max_lip_gap_mm:g}); choose another --frame where the lips are closed")
    cams = [rig_[n] for pair in rig_.pairs for n in pair] or [c for c in rig_.cameras.values() if c.kind == "ir"]
    rest = s * base_mesh.vertices @ R.T + t
    X, info = _fit(rest, base_mesh, sv, sn, contour, cams, opts)
    markers = _layout(X, base_mesh.faces, points, loop, opts.contour_spacing_mm)
    record = {"format": "lipcap-template", "version": 1, "source": "registration.wrap",
              "take": str(take), "frame": frame, "base": str(base_mesh.path), "rig": str(rig_path),
              "options": asdict(opts),
              "inputs": {"surface": content_key(surface), "rig": content_key(rig_path),
                         "base": content_key(base_mesh.path), "base_sidecar": content_key(base_mesh.sidecar),
                         "images": image_keys},
              "fit": {"scale": s, "lip_gap_mm": gap, "point_markers": int(len(points)),
                      "contour_samples": int(sum(m["kind"] == "contour" for m in markers)), **info}}
    return write_template(out, X, base_mesh.faces, {k: v.tolist() for k, v in base_mesh.groups.items()}, markers,
                          overwrite=overwrite, record=record)


def _layout(X, faces, points, loop, spacing) -> list[dict]:
    """Markers on the template: each point marker and each contour sample at its closest triangle."""
    out = []
    if len(points):
        tri, w, _ = _closest_on_mesh(points, X, faces)
        order = np.lexsort((points[:, 0], -np.round(points[:, 1], 0)))  # top to bottom, then along x: stable ids
        for i, k in enumerate(order):
            out.append({"id": f"p{i:02d}", "kind": "point", "triangle": int(tri[k]), "bary": [float(b) for b in w[k]]})
    samp = _resample_loop(loop, spacing)
    tri, w, _ = _closest_on_mesh(samp, X, faces)
    for j in range(len(samp)):
        out.append({"id": f"lip_outline_{j:03d}", "kind": "contour", "contour": "lip_outline",
                    "triangle": int(tri[j]), "bary": [float(b) for b in w[j]]})
    return out
