"""``lipcap template``: a registration template wrapped from a take's own data.

The template is the base topology (a generic face, or the user's mesh with a
JSON sidecar of vertex groups) wrapped onto the subject's reconstructed
surface at one neutral frame ``N`` (``TAKE/surfaces/<N>.ply``), with the
painted markers seen in that frame placed on it:

1. **Observations.** The blue markers are detected in frame ``N``'s colour
   images (:func:`registration.markers.detect_markers`) and lifted onto the
   surface along their camera rays (:func:`registration.take.lift_to_surface`);
   a dot lifted by both colour cameras is averaged.
2. **Alignment** of the base to the surface: its face frame turned to look
   at the IR cameras, its nose tip on the surface point nearest them, ICP
   (Open3D) of its forward-facing skin, then an ICP of the part that moves
   with the skull (forehead, brow, nose bridge, upper cheeks) for the head's
   pose, alternated with a fit of the jaw's opening (the base's jaw hinge
   and weights): an opened jaw slides the chin along itself, which no
   closest-point fit recovers; and of the lips' posture where the base
   carries lip modes (:func:`_fit_lip_modes`: closure and protrusion by
   default), which the fit along the normals cannot change.
3. **Non-rigid fit**: offsets along the aligned base's normals, cast onto
   the surface from the skin an IR camera sees, smoothed by the Laplacian
   of the offsets with a weight from stiff to soft. Skin no IR camera sees
   gets no observation and takes the offsets of the skin around it, fading
   out: it follows the regulariser smoothly. (``method="arap"`` fits with
   :func:`registration.dense.register_to_surface` instead, for comparison.)
4. **Marker layout.** Each lifted point marker goes to its closest template
   triangle (triangle + barycentric coordinates); the lifted lip contour,
   ordered around the mouth, is resampled every few millimetres into
   contour samples.

Nothing under ``TAKE/truth/`` is read.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from lipcap.errors import LipcapError
from lipcap.frames import frame_file_key, list_frames, missing_frame
from lipcap.resume import content_key
from lipcap.rigfile import read_rig
from lipcap.take import Take
from registration.dense import Landmarks, register_to_surface, vertex_normals
from registration.options import TemplateOptions, WrapOptions
from registration.take import (_read_surface, _scene, approach_surface, detect_frame, lift_to_surface, stereo_dots,
                               visible_points)

__all__ = ["BaseMesh", "TemplateOptions", "WrapOptions", "REQUIRED_GROUPS", "current_template_inputs", "default_base",
           "lip_gap_mm", "read_base_mesh", "template_inputs", "wrap_template"]

#: Vertex groups a base mesh's sidecar must name.
REQUIRED_GROUPS = ("skin", "lips", "inner_lips", "upper_lip", "lower_lip")


def default_base() -> Path:
    """The shipped generic base face (``registration/data/base_face.ply`` + ``.json``)."""
    return Path(__file__).resolve().parent / "data" / "base_face.ply"


@dataclass
class BaseMesh:
    """A base topology to wrap: vertices (mm, face frame), triangles, vertex groups, lip outline."""

    vertices: np.ndarray
    faces: np.ndarray
    groups: dict
    lip_outline: np.ndarray | None  # [K, 3] closed polyline on the base (mm), or None
    path: Path
    sidecar: Path
    jaw: dict | None = None  # "hinge_mm" [3], "axis" [3] (unit), "slide_mm_per_deg" [3], "weights" [V]; or None
    modes: np.ndarray | None = None  # [K, V, 3] lip displacement fields (mm per unit coefficient), or None
    mode_names: tuple[str, ...] = ()
    modes_file: Path | None = None

    def posed(self, jaw_deg: float, coefficients=None) -> np.ndarray:
        """The base's vertices with the jaw opened by ``jaw_deg`` degrees and its modes added.

        ``coefficients`` [K] weigh the sidecar's modes (none: the base's own
        lip posture); without a jaw or modes the base itself.
        """
        V = self.vertices
        if self.jaw is not None and jaw_deg:
            from scipy.spatial.transform import Rotation

            R = Rotation.from_rotvec(self.jaw["axis"] * np.radians(jaw_deg)).as_matrix()
            rel = self.vertices - self.jaw["hinge_mm"]
            move = rel @ (R - np.eye(3)).T + jaw_deg * self.jaw["slide_mm_per_deg"]
            V = V + self.jaw["weights"][:, None] * move
        if self.modes is not None and coefficients is not None and np.any(coefficients):
            V = V + np.tensordot(np.asarray(coefficients, np.float64), self.modes, axes=1)
        return V


def read_base_mesh(path=None) -> BaseMesh:
    """Read a base mesh (PLY or OBJ) and its JSON sidecar ``<mesh>.json``.

    The sidecar is ``{"groups": {name: [vertex indices]}, "lip_outline_mm":
    [[x, y, z], ...] (optional), "jaw": {"hinge_mm": [x, y, z], "axis":
    [x, y, z], "slide_mm_per_deg": [x, y, z] (optional), "weights": [one per
    vertex, 0 to 1]} (optional), "modes": {"file": "NAME.npy", "names": [...]}
    (optional: lip articulation modes, a [K, V, 3] float array of
    displacement fields in mm per unit coefficient, in a file beside the
    sidecar, one name per mode)}``;
    :data:`REQUIRED_GROUPS` must be there.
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
        a = _as_array(idx)
        if a is None or a.ndim != 1 or (a.size and (a.dtype.kind not in "iu" or a.min() < 0 or a.max() >= len(v))):
            raise LipcapError(f"{sidecar}: vertex group '{name}' is not a list of vertex indices below {len(v)}")
        out[str(name)] = a.astype(np.int64)
    for name in REQUIRED_GROUPS:
        if name not in out or not len(out[name]):
            raise LipcapError(f"{sidecar}: no vertex group '{name}'; a base mesh needs the groups "
                              f"{', '.join(REQUIRED_GROUPS)}")
    outline = side.get("lip_outline_mm")
    if outline is not None:
        outline = _as_array(outline, np.float64)
        if outline is None or outline.ndim != 2 or outline.shape[1:] != (3,) or len(outline) < 8 or not np.isfinite(outline).all():
            raise LipcapError(f"{sidecar}: 'lip_outline_mm' must be at least 8 finite [x, y, z] points")
    modes, names, modes_file = _read_modes(side.get("modes"), len(v), sidecar)
    return BaseMesh(np.asarray(v, np.float64), np.asarray(f, np.int64), out, outline, path, sidecar,
                    _read_jaw(side.get("jaw"), len(v), sidecar), modes, names, modes_file)


def _as_array(value, dtype=None) -> np.ndarray | None:
    """A JSON list as an array, or None where it is no list or a ragged or mixed one."""
    if not isinstance(value, list):
        return None
    try:
        a = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError, OverflowError):
        return None
    return a if a.dtype != object else None


def _read_jaw(jaw, n: int, sidecar: Path) -> dict | None:
    if jaw is None:
        return None
    bad = LipcapError(f"{sidecar}: 'jaw' must hold 'hinge_mm' and 'axis' (3 finite numbers each, the axis not 0) "
                      f"and 'weights' ({n} numbers from 0 to 1, one per vertex)")
    if not isinstance(jaw, dict) or not all(isinstance(jaw.get(k), list) for k in ("hinge_mm", "axis", "weights")):
        raise bad
    h, a, w = (_as_array(jaw[k], np.float64) for k in ("hinge_mm", "axis", "weights"))
    if h is None or a is None or w is None:
        raise bad
    if h.shape != (3,) or a.shape != (3,) or w.shape != (n,) or not (np.isfinite(h).all() and np.isfinite(a).all()
                                                                      and np.isfinite(w).all()):
        raise bad
    if np.linalg.norm(a) < 1e-9 or w.min() < 0 or w.max() > 1:
        raise bad
    slide = _as_array(jaw.get("slide_mm_per_deg", [0.0, 0.0, 0.0]), np.float64)
    if slide is None or slide.shape != (3,) or not np.isfinite(slide).all():
        raise LipcapError(f"{sidecar}: 'jaw' 'slide_mm_per_deg' must be 3 finite numbers (mm per degree of opening)")
    return {"hinge_mm": h, "axis": a / np.linalg.norm(a), "weights": w, "slide_mm_per_deg": slide}


def _read_modes(modes, n: int, sidecar: Path):
    """The sidecar's ``modes``: fields [K, n, 3] float64, their names, their file; or (None, (), None)."""
    from lipcap.atomic import load_npy

    if modes is None:
        return None, (), None
    bad = (f"{sidecar}: 'modes' must hold 'file' (an .npy file name beside the sidecar) and 'names' "
           "(one distinct name per mode)")
    if not isinstance(modes, dict) or not isinstance(modes.get("file"), str) or not isinstance(modes.get("names"), list):
        raise LipcapError(bad)
    names = modes["names"]
    if not names or not all(isinstance(x, str) and x for x in names) or len(set(names)) != len(names):
        raise LipcapError(bad)
    name = modes["file"]
    if Path(name).name != name or not name.endswith(".npy"):
        raise LipcapError(bad)
    path = sidecar.parent / name
    if not path.is_file():
        raise LipcapError(f"{path}: missing: the sidecar {sidecar.name} names it as its lip modes "
                          "(put it beside the sidecar, or remove 'modes')")
    a = load_npy(path)
    if a.shape != (len(names), n, 3) or a.dtype.kind != "f" or not np.isfinite(a).all():
        raise LipcapError(f"{path}: {a.dtype} array of shape {a.shape}, expected finite floats of shape "
                          f"[{len(names)}, {n}, 3] (one displacement field per mode named in {sidecar.name})")
    return a.astype(np.float64), tuple(names), path


def _read_obj(path: Path):
    """Vertices and triangles of an OBJ file, in the file's vertex order (polygons split into fans).

    Written here: Open3D's OBJ reader renumbers the vertices (the sidecar's
    groups index the file's order) and trimesh is not a dependency.
    """
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise LipcapError(f"{path}: cannot read the base mesh ({e.strerror})") from None
    verts, faces = [], []
    for no, line in enumerate(text.splitlines(), start=1):
        w = line.split()
        if not w:
            continue
        try:
            if w[0] == "v":
                verts.append([float(x) for x in w[1:4]] if len(w) >= 4 else None)
                if verts[-1] is None:
                    raise ValueError
            elif w[0] == "f":
                idx = [int(c.split("/")[0]) for c in w[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                if len(idx) < 3:
                    raise ValueError
                faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
        except ValueError:
            raise LipcapError(f"{path}: line {no} is not a valid OBJ vertex or face ({line.strip()[:60]!r})") from None
    v, f = np.asarray(verts, np.float64).reshape(-1, 3), np.asarray(faces, np.int64).reshape(-1, 3)
    if len(v) == 0 or len(f) == 0 or not np.isfinite(v).all():
        raise LipcapError(f"{path}: no triangle mesh with finite vertices in this OBJ file")
    if f.min() < 0 or f.max() >= len(v):
        raise LipcapError(f"{path}: a face names a vertex the file does not have ({len(v)} vertices)")
    return v, f


def _observe(take: Path, rig, frame: int, scene, pattern, merge_mm: float, rig_path=None, *, surface=None,
             stereo_gap_mm: float = 0.0, approach_mm: float = 0.0, faint: bool = False):
    """Point markers [n, 3] and lip-contour points [m, 3] of one frame, lifted onto its surface.

    With two colour cameras and ``stereo_gap_mm`` > 0, a dot both see
    (:func:`registration.take.stereo_dots`, rays within ``stereo_gap_mm``)
    is triangulated from the two views: at the edge of the reconstruction
    (grazing skin, where the speckle pairs match nothing) its ray misses the
    surface, or meets it far behind the dot. The other dots are lifted onto
    the surface and merged (:func:`_merge`).
    """
    colour = [c for c in rig.cameras.values() if c.kind == "colour"]
    if not colour:
        raise LipcapError(f"{rig_path or take / 'rig.yaml'}: no colour camera to detect the markers in")
    dots, lifted, contour, keys = [], [], [], {}
    for cam in colour:
        have = list_frames(Take(take).camera_dir(cam.name), pattern=pattern)
        if frame not in have:
            raise LipcapError(f"{missing_frame(take / 'images' / cam.name, have, frame)}: missing image of camera {cam.name}")
        keys[cam.name] = frame_file_key(have[frame])
        d = detect_frame({"path": have[frame], "detector": "faint" if faint else "strict"})
        dots.append(d["dots"])
        p = lift_to_surface(scene, cam, d["dots"]) if len(d["dots"]) else np.zeros((0, 3))
        miss = ~np.isfinite(p).all(1)
        if approach_mm > 0 and miss.any() and surface is not None:
            depth = np.linalg.norm(surface - cam.centre, axis=1)
            p[miss] = approach_surface(scene, cam, d["dots"][miss], max_mm=approach_mm,
                                       depth_mm=(float(depth.min()), float(depth.max())))
        lifted.append(p)
        if len(d["contour"]):
            c = lift_to_surface(scene, cam, d["contour"])
            contour.append(c[np.isfinite(c).all(1)])
    both = np.zeros((0, 3))
    if len(colour) == 2 and stereo_gap_mm > 0 and surface is not None:
        a, b, both = stereo_dots(colour[0], dots[0], colour[1], dots[1], gap_mm=stereo_gap_mm, surface=surface)
        for k, idx in ((0, a), (1, b)):
            keep = np.ones(len(lifted[k]), bool)
            keep[idx] = False
            lifted[k] = lifted[k][keep]
    per_cam = [p[np.isfinite(p).all(1)] for p in lifted]
    rest = _merge(per_cam, merge_mm)
    if len(both) and len(rest):
        # a dot one camera's detection split from its pair, or lifted twice: the triangulated one stands
        rest = rest[cKDTree(both).query(rest)[0] > merge_mm]
    return np.concatenate([both, rest]), (np.concatenate(contour) if contour else np.zeros((0, 3))), keys


def clean_markers(points: np.ndarray, contour: np.ndarray, *, spacing_mm: float, clearance_mm: float,
                  surface: np.ndarray | None = None) -> np.ndarray:
    """The lifted point markers less the pieces of the lip outline and the doubles.

    A blob of the painted lip line (a lip corner, where the outline breaks
    up) is read as a dot by the detector: a dot within ``clearance_mm`` of
    the lifted outline is dropped, since point markers are painted clear of
    it. One dot lifted twice (triangulated and lifted by one camera, or by
    the two cameras, farther apart than the merge distance at grazing skin)
    gives two points: dots closer than ``spacing_mm`` are one marker, the one
    nearest the surface kept (a false pair of rays triangulates off the skin).

    Parameters
    ----------
    points : array [n, 3]
    contour : array [m, 3]
        The lifted lip-outline points.
    spacing_mm, clearance_mm : float
        0 turns the rule off.
    surface : array [s, 3], optional
        The frame's surface points; without them the first of the doubles is kept.

    Returns
    -------
    array [k, 3]
        A subset of ``points``, in their order.
    """
    points = np.asarray(points, np.float64).reshape(-1, 3)
    keep = np.ones(len(points), bool)
    if clearance_mm > 0 and len(contour) and len(points):
        keep &= cKDTree(contour).query(points)[0] > clearance_mm
    if spacing_mm > 0 and len(points):
        off = cKDTree(surface).query(points)[0] if surface is not None and len(surface) else np.zeros(len(points))
        tree = cKDTree(points)
        for i in np.lexsort((np.arange(len(points)), off)):
            if keep[i]:
                for j in tree.query_ball_point(points[i], spacing_mm):
                    if j != i:
                        keep[j] = False
    return points[keep]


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


def _initial_pose(base: BaseMesh, sv: np.ndarray, sn: np.ndarray, rig) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation with ``rig ~ R base + t``: facing the cameras, nose on nose, then ICP.

    The base's face frame is turned to look at the IR cameras, upright as
    they are; its nose tip goes to the surface's point nearest the cameras;
    ICP (Open3D, point-to-plane) of the base skin that faces the cameras
    refines that.
    """
    import open3d as o3d

    R0, _ = _camera_frame(rig, sv)
    skin = _front_skin(base)
    nose = base.vertices[skin[np.argmax(base.vertices[skin, 2])]]
    # the surface's nose tip: the points nearest the cameras, among those within 50 mm of the surface's
    # median across the view (stray matches far out would otherwise win)
    rel = sv - np.median(sv, 0)
    fwd = rel @ R0[:, 2]
    near = np.linalg.norm(rel - fwd[:, None] * R0[:, 2], axis=1) < 50.0
    cand = sv[near] if near.sum() > 100 else sv
    f = cand @ R0[:, 2]
    s_nose = np.median(cand[f >= np.percentile(f, 99.9)], 0)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R0, s_nose - R0 @ nose
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(base.vertices[skin]))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sv))
    dst.normals = o3d.utility.Vector3dVector(sn)
    est = o3d.pipelines.registration
    crit = est.ICPConvergenceCriteria(max_iteration=40)
    for d in (15.0, 6.0):
        T = est.registration_icp(src, dst, d, T, est.TransformationEstimationPointToPlane(), crit).transformation
    # Open3D's threaded sums make the pose differ from run to run in its last bits (1e-13); on a grid of
    # 1e-9 (rad, mm) the same inputs give the same template, byte for byte, and so the same content key
    return np.round(np.asarray(T[:3, :3]), 9), np.round(np.asarray(T[:3, 3]), 9)


def _front_skin(base: BaseMesh) -> np.ndarray:
    """Base skin vertices (the cavity aside) that face forward, +z in the base's face frame."""
    skin = np.setdiff1d(base.groups["skin"], base.groups.get("cavity", []))
    return skin[vertex_normals(base.vertices, base.faces)[skin, 2] > 0.3]


def _fit_jaw(base: BaseMesh, s, R, t, tree: cKDTree, sn: np.ndarray, sv: np.ndarray, coefficients=None) -> float:
    """The jaw opening (degrees) of the base that best fits the surface, the head's pose held.

    Point-to-plane residuals (truncated at 2 mm, 3 mm where nothing lies
    within 3 mm) of the forward-facing skin that follows the jaw, over a
    grid of angles refined by SciPy's bounded scalar minimisation: an
    opened jaw slides the chin along itself, which the surface alone does
    not pin down in a non-rigid fit but this one degree of freedom does.
    """
    from scipy.optimize import minimize_scalar

    # the lips aside: speech closes and rounds them on their own, whatever the jaw does
    idx = np.setdiff1d(_front_skin(base), base.groups["lips"])
    idx = idx[base.jaw["weights"][idx] > 0.05]
    if len(idx) < 50:
        return 0.0

    def cost(a):
        X = s * base.posed(a, coefficients)[idx] @ R.T + t
        d, j = tree.query(X, distance_upper_bound=3.0)
        ok = np.isfinite(d)
        r = np.full(len(X), 3.0)
        r[ok] = np.minimum(np.abs(np.einsum("ij,ij->i", sn[j[ok]], X[ok] - sv[j[ok]])), 2.0)
        return float(np.mean(r**2))

    grid = np.arange(-5.0, 20.01, 0.5)
    a0 = float(grid[np.argmin([cost(a) for a in grid])])
    return float(minimize_scalar(cost, bounds=(a0 - 0.5, a0 + 0.5), method="bounded",
                                 options={"xatol": 0.01}).x)


def _fit_lip_modes(base: BaseMesh, s, R, t, jaw: float, c0, tree: cKDTree, sv, sn, contour, opts: TemplateOptions,
                   *, iterations: int = 10) -> np.ndarray:
    """Coefficients [K] of the base's lip modes that best fit the frame's surface and lifted lip contour.

    The head's pose and the jaw held, each iteration pairs the forward-facing
    skin the modes move with its nearest surface point (within
    ``lip_mode_gate_mm``; point-to-plane, weight ``lip_mode_surface_weight``)
    and the base's lip outline with its nearest lifted contour point (the
    offset's part along the skin, weight ``contour_weight``; each term a
    mean over its pairs), and solves the linearised residuals for the
    coefficients, bounded by ``lip_mode_bound`` and damped towards zero by
    ``lip_mode_damping`` (SciPy's ``lsq_linear``; the residuals are linear in
    the coefficients, so one solve per pairing).

    Written here: the base's lips keep their own posture (their closure,
    protrusion, height) through the alignment and the fit along the normals,
    and the subject's differ by a frame's articulation; the surface pins the
    lips' shape and the painted outline their height, which the modes span.
    """
    from scipy.optimize import lsq_linear

    use = _mode_subset(base, opts)
    M = base.modes[use]
    K = len(M)
    moved = np.linalg.norm(M, axis=2).max(0) > 0.05
    idx = np.flatnonzero(moved)
    idx = np.intersect1d(idx, _front_skin(base))
    o_tri = o_bary = None
    if base.lip_outline is not None and len(contour):
        o_tri, o_bary, _ = _closest_on_mesh(base.lip_outline, base.vertices, base.faces)
        M_o = np.einsum("mk,Kmkj->Kmj", o_bary, M[:, base.faces[o_tri]])  # the outline's modes [K, m, 3]
        ctree = cKDTree(contour)
    Ms = s * M[:, idx] @ R.T  # the modes in the rig frame [K, n, 3]
    full = np.zeros(len(base.modes)) if c0 is None else np.asarray(c0, np.float64).copy()
    c = full[use]
    bound, gate = opts.lip_mode_bound, opts.lip_mode_gate_mm
    for _ in range(iterations):
        full[use] = c
        V = base.posed(jaw, full)
        X = s * V[idx] @ R.T + t
        d, j = tree.query(X, distance_upper_bound=gate)
        ok = np.isfinite(d)
        if ok.sum() < 20:
            break
        n = sn[j[ok]]
        ws = np.sqrt(opts.lip_mode_surface_weight / ok.sum())
        A = [ws * np.einsum("ij,kij->ik", n, Ms[:, ok])]
        b = [-ws * np.einsum("ij,ij->i", n, X[ok] - sv[j[ok]])]
        if o_tri is not None:
            O = s * np.einsum("mk,mkj->mj", o_bary, V[base.faces[o_tri]]) @ R.T + t
            dc, jc = ctree.query(O, distance_upper_bound=gate)
            okc = np.isfinite(dc)
            if okc.sum() >= 4:
                w = np.sqrt(opts.contour_weight / okc.sum())
                # along the skin only: the subject's other shape moves the outline along the normals
                nc = sn[tree.query(contour[jc[okc]])[1]]
                P = np.eye(3)[None] - nc[:, :, None] * nc[:, None, :]
                Jc = np.einsum("mij,kmj->mik", P, s * M_o[:, okc] @ R.T).reshape(-1, K)
                A.append(w * Jc)
                b.append(w * np.einsum("mij,mj->mi", P, contour[jc[okc]] - O[okc]).ravel())
        A.append(np.sqrt(opts.lip_mode_damping) * np.eye(K))
        b.append(-np.sqrt(opts.lip_mode_damping) * c)
        dc_ = lsq_linear(np.vstack(A), np.concatenate(b), bounds=(-bound - c, bound - c)).x
        c = np.clip(c + dc_, -bound, bound)
        if np.abs(dc_).max() < 1e-3:
            break
    full[use] = c
    return full


def _mode_subset(base: BaseMesh, opts: TemplateOptions) -> np.ndarray:
    """Indices of the base's modes that ``lip_mode_names`` names (all of them when it names none).

    Names the base lacks are passed over with a warning (a base of one's own
    may carry other modes); none of them there is an error naming the sidecar.
    """
    if not opts.lip_mode_names:
        return np.arange(len(base.modes))
    use = [base.mode_names.index(n) for n in opts.lip_mode_names if n in base.mode_names]
    missing = [n for n in opts.lip_mode_names if n not in base.mode_names]
    if use and missing:  # stated, so that a misspelt name is seen
        import logging

        logging.getLogger("lipcap").warning(f"{base.sidecar}: lip modes {', '.join(missing)} are not there (its modes: "
                                            f"{', '.join(base.mode_names)}); fitting {len(use)} of them")
    if not use:
        raise LipcapError(f"{base.sidecar}: none of the lip modes {', '.join(opts.lip_mode_names)} is there (its modes: "
                          f"{', '.join(base.mode_names)}); set lip_mode_names to some of those, or lip_modes=false")
    return np.array(use)


def _rigid_part(base: BaseMesh) -> np.ndarray | None:
    """Forward-facing skin that moves with the skull: ``upper_face`` without ``nose``, or None without it."""
    if "upper_face" not in base.groups:
        return None
    idx = np.setdiff1d(np.intersect1d(_front_skin(base), base.groups["upper_face"]), base.groups.get("nose", []))
    return idx if len(idx) >= 200 else None


def _align(base: BaseMesh, sv, sn, contour, rig, opts: TemplateOptions):
    """Similarity (and jaw opening) of the base to the surface: ``rig ~ s R posed(jaw) + t``.

    :func:`_initial_pose`, then :func:`_similarity_icp` on the part of the
    face that moves with the skull (forehead, brow, nose bridge, upper
    cheeks: the head's pose, untouched by speech), alternated twice with
    :func:`_fit_jaw` where the base has a jaw. A base without an
    ``upper_face`` group is aligned by all its forward-facing skin with the
    lip outline held to the lifted contour.
    """
    R, t = _initial_pose(base, sv, sn, rig)
    rigid = _rigid_part(base)
    src = _front_skin(base) if rigid is None else rigid
    o_tri = o_bary = None
    if base.lip_outline is not None and rigid is None:
        o_tri, o_bary, _ = _closest_on_mesh(base.lip_outline, base.vertices, base.faces)
    tree = cKDTree(sv)
    s, jaw, c = 1.0, 0.0, None
    modes = base.modes is not None and opts.lip_modes
    for k in range(3 if base.jaw is not None or modes else 1):
        if k:
            if base.jaw is not None:
                jaw = _fit_jaw(base, s, R, t, tree, sn, sv, c)
            if modes:
                c = _fit_lip_modes(base, s, R, t, jaw, c, tree, sv, sn, contour, opts)
        V = base.posed(jaw, c)
        outline = None if o_tri is None else np.einsum("mk,mkj->mj", o_bary, V[base.faces[o_tri]])
        s, R, t = _similarity_icp(V[src], sv, sn, outline, contour, s, R, t, opts, tree=tree)
    return s, R, t, jaw, c


def _similarity_icp(src, sv, sn, outline, contour, s, R, t, opts, *, iterations: int = 30, tree=None):
    """Point-to-plane ICP of a similarity, with the base's lip outline held to the lifted contour points.

    Written here because Open3D's ICP takes one correspondence set; this one
    solves the linearised similarity (rotation, translation, scale) for the
    surface's point-to-plane terms and the outline's point-to-point terms
    together, each iteration one 7 x 7 normal system.
    """
    from scipy.spatial.transform import Rotation

    tree = cKDTree(sv) if tree is None else tree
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


def _ordered_arcs(points: np.ndarray, to_face, centre, *, bins: int = 120, max_gap_bins: int = 6) -> list[np.ndarray]:
    """Polylines through contour points, ordered by angle around ``centre`` (the base's mouth) in the face frame.

    Each angular bin's points give one vertex (their median), so the painted
    line's width and the two colour cameras' samples collapse onto its
    middle. Where more than ``max_gap_bins`` bins in a row hold nothing (paint
    not seen there), the outline is cut rather than bridged by a chord
    across the lips; a loop seen all round stays one closed polyline
    (returned with its first vertex repeated at its end).
    """
    p = to_face(points)
    c = np.asarray(centre, np.float64)
    ang = np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0])
    k = np.clip(((ang + np.pi) / (2 * np.pi) * bins).astype(int), 0, bins - 1)
    full = [b for b in range(bins) if (k == b).sum() >= 2]
    if not full:
        return []
    verts = {b: np.median(points[k == b], 0) for b in full}
    gaps = np.diff(np.r_[full, full[0] + bins])
    if (gaps <= max_gap_bins + 1).all():
        loop = _smooth(np.array([verts[b] for b in full]), closed=True)
        return [np.r_[loop, loop[:1]]]
    start = int(np.argmax(gaps)) + 1  # begin after the widest gap
    order = full[start:] + full[:start]
    arcs, cur = [], [order[0]]
    for a, b in zip(order[:-1], order[1:]):
        if (b - a) % bins > max_gap_bins + 1:
            arcs.append(cur)
            cur = []
        cur.append(b)
    arcs.append(cur)
    return [_smooth(np.array([verts[b] for b in arc]), closed=False) for arc in arcs if len(arc) >= 3]


def _smooth(line: np.ndarray, *, closed: bool) -> np.ndarray:
    """Two passes of [1, 2, 1] / 4 smoothing along a polyline (its ends kept when open)."""
    for _ in range(2):
        sm = 0.25 * np.roll(line, 1, 0) + 0.5 * line + 0.25 * np.roll(line, -1, 0)
        if not closed:
            sm[0], sm[-1] = line[0], line[-1]
        line = sm
    return line


def _resample(line: np.ndarray, spacing: float) -> np.ndarray:
    """Points every ``spacing`` mm along a polyline (a closed one repeats its first vertex at its end)."""
    s = np.r_[0, np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))]
    closed = bool(np.allclose(line[0], line[-1]))
    m = max(1, int(round(s[-1] / spacing)))
    t = np.arange(m) * s[-1] / m if closed else np.linspace(0, s[-1], m + 1)
    return np.stack([np.interp(t, s, line[:, k]) for k in range(3)], -1)


def lip_gap_mm(surface_face: np.ndarray, base: BaseMesh, *, band_mm: float = 3.0, bin_mm: float = 0.5,
               recess_mm: float = 3.0) -> float:
    """How far the lips stand open at the midline, from the surface in the base's face frame (mm).

    Along the midline strip ``|x| < band_mm``, each ``bin_mm`` height bin
    over the base's lips counts as open when the surface there is missing
    or lies more than ``recess_mm`` behind the base's front: the opening
    between the lips shows the mouth's inside, or nothing a stereo pair can
    match. The gap is the longest run of open bins; lips at rest (their gap
    is bridged by the reconstruction) give 0.
    """
    v = base.vertices
    lips = base.groups["lips"]
    mid = lips[np.abs(v[lips, 0]) < band_mm]
    if len(mid) < 2:
        return 0.0
    edges = np.arange(v[mid, 1].min(), v[mid, 1].max() + bin_mm, bin_mm)
    skin = base.groups["skin"]
    front_v = skin[np.abs(v[skin, 0]) < band_mm]
    order = np.argsort(v[front_v, 1])
    # the base's front along the midline, between its vertices
    z_base = np.interp(0.5 * (edges[:-1] + edges[1:]), v[front_v[order], 1], v[front_v[order], 2])
    strip = surface_face[np.abs(surface_face[:, 0]) < band_mm]
    b_surf = np.digitize(strip[:, 1], edges)
    run = best = 0
    for b in range(1, len(edges)):
        zs = strip[b_surf == b, 2]
        is_open = not len(zs) or zs.max() < z_base[b - 1] - recess_mm
        run = run + 1 if is_open else 0
        best = max(best, run)
    return best * bin_mm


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


def _normal_fit(rest: np.ndarray, faces: np.ndarray, scene, dv: np.ndarray, lam: float, h0: np.ndarray,
                gate_mm: float) -> tuple[np.ndarray, dict]:
    """Offsets ``h`` [V] along the rest normals that put the seen vertices on the surface, smoothly.

    Each seen vertex casts a ray along its rest normal (both ways, from
    ``gate_mm`` behind its current position) onto the surface (Open3D);
    the offsets solve ``sum_seen (h_i - h_hit_i)^2 + lam |L h|^2 + 1e-4 |h|^2``
    (SciPy's sparse solver; ``L`` the graph Laplacian), so skin no camera
    sees takes the offsets of the skin around it, fading out.

    Written here: an offset surface fitted along fixed normals keeps every
    vertex where the alignment put it along the skin (what a subject's
    other shape does not change), which closest-point fits do not.
    """
    import open3d as o3d
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    from registration.dense import _laplacian, edges_of

    n = len(rest)
    N = vertex_normals(rest, faces)
    P = rest + h0[:, None] * N
    o = P[dv] - gate_mm * N[dv]
    t = scene.cast_rays(o3d.core.Tensor(np.c_[o, N[dv]].astype(np.float32)))["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t) & (np.abs(t - gate_mm) < gate_mm)
    w = np.zeros(n)
    w[dv[hit]] = 1.0
    target = np.zeros(n)
    target[dv[hit]] = h0[dv[hit]] + t[hit] - gate_mm
    L = _laplacian(n, edges_of(faces))
    A = (sp.diags(w + 1e-4) + lam * (L.T @ L)).tocsc()
    h = spsolve(A, w * target)
    res = np.abs(h - target)[w > 0]
    return h, {"matched_fraction": float(hit.mean()) if len(hit) else 0.0,
               "rms_data_mm": float(np.sqrt(np.mean(res**2))) if len(res) else float("nan")}


def _lip_outline_fit(X: np.ndarray, base: BaseMesh, contour: np.ndarray, *, gate_mm: float, radius_mm: float,
                     smooth: float, rounds: int = 3) -> tuple[np.ndarray, dict]:
    """Slide the lips along the skin so that the base's lip outline lies on the lifted painted contour.

    Each round, every point of the base's outline (``lip_outline_mm``, on
    ``X`` by its barycentric coordinates) takes the nearest lifted contour
    point within ``gate_mm``; the outline's residuals, less their part along
    the skin's normal (the surface fit's business), are spread over the skin
    within ``radius_mm`` of the outline by a displacement field that solves
    ``sum_outline |B D - r|^2 + smooth |L D|^2 + sum_far |D_i|^2`` (SciPy's
    sparse LU), held at zero beyond ``radius_mm``.

    Written here: offsets along the normals cannot slide, so the lips keep
    the base's opening and height where the subject's differ (the frame's
    lip closure), and the outline is the one anatomical line the colour
    views give.
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    from registration.dense import _laplacian, edges_of

    tri, bary, _ = _closest_on_mesh(base.lip_outline, base.vertices, base.faces)
    n = len(X)
    faces = base.faces
    near = cKDTree(np.einsum("mk,mkj->mj", bary, X[faces[tri]])).query(X)[0] <= radius_mm
    far = (~near).astype(np.float64)
    L = _laplacian(n, edges_of(faces))
    tree = cKDTree(contour)
    info = {"outline_matched": 0, "outline_rms_mm": float("nan")}
    for _ in range(rounds):
        O = np.einsum("mk,mkj->mj", bary, X[faces[tri]])
        d, j = tree.query(O, distance_upper_bound=gate_mm)
        ok = np.isfinite(d)
        if ok.sum() < 4:
            break
        N = vertex_normals(X, faces)
        No = np.einsum("mk,mkj->mj", bary, N[faces[tri]])
        No /= np.linalg.norm(No, axis=1, keepdims=True)
        r = contour[j[ok]] - O[ok]
        r -= np.einsum("ij,ij->i", r, No[ok])[:, None] * No[ok]
        m = int(ok.sum())
        B = sp.coo_matrix((bary[ok].ravel(), (np.repeat(np.arange(m), 3), faces[tri[ok]].ravel())), shape=(m, n)).tocsr()
        A = (B.T @ B + smooth * (L.T @ L) + sp.diags(far + 1e-6)).tocsc()
        D = splu(A).solve(np.asarray(B.T @ r))
        D -= np.einsum("ij,ij->i", D, N)[:, None] * N  # along the skin only
        X = X + D
        info = {"outline_matched": m, "outline_rms_mm": float(np.sqrt(np.mean(np.sum(r**2, 1))))}
    return X, info


def _fit(rest: np.ndarray, base: BaseMesh, sv, sf, sn, contour: np.ndarray, cams, opts: TemplateOptions):
    """The non-rigid fit through the stiffness schedule; returns the vertices and the last stage's figures.

    ``opts.method`` ``"normal"``: :func:`_normal_fit` per stage, the seen
    skin judged on the current estimate; ``"arap"``:
    :func:`registration.dense.register_to_surface` with the lip outline held
    to the lifted contour.
    """
    allowed = np.zeros(len(rest), bool)
    allowed[base.groups["skin"]] = True
    allowed[base.groups.get("cavity", np.zeros(0, int))] = False
    lm_tri = lm_bary = None
    if base.lip_outline is not None and len(contour):
        lm_tri, lm_bary, _ = _closest_on_mesh(base.lip_outline, base.vertices, base.faces)
    tree = cKDTree(contour) if len(contour) else None
    scene = _scene(sv, sf) if opts.method == "normal" else None
    X, info, h = rest.copy(), {}, np.zeros(len(rest))
    normals = vertex_normals(rest, base.faces)
    for stage in (opts.normal_stages() if opts.method == "normal" else opts.arap_stage_list()):
        dv = _seen_vertices(X, base.faces, cams, allowed, opts.facing_cos)
        if opts.method == "normal":
            smooth, gate = stage
            h, info = _normal_fit(rest, base.faces, scene, dv, float(smooth), h, float(gate))
            X = rest + h[:, None] * normals
        else:
            s0, s1, iters, max_d, gate = stage
            lm = None
            if lm_tri is not None:
                cur = np.einsum("mk,mkj->mj", lm_bary, X[base.faces[lm_tri]])
                d, j = tree.query(cur, distance_upper_bound=gate)
                ok = np.isfinite(d)
                lm = Landmarks(lm_tri[ok], lm_bary[ok], contour[j[ok]])
            X, info = register_to_surface(rest, base.faces, sv, None, init=X, landmarks=lm, data_vertices=dv,
                                          iterations=int(iters), stiffness=(float(s0), float(s1)),
                                          landmark_weight=opts.contour_weight, max_distance_mm=float(max_d))
        info["data_vertices"] = int(len(dv))
    if opts.method == "normal" and lm_tri is not None and opts.lip_slide_radius_mm > 0:
        # the lips slid along the skin onto the painted outline, then put back on the surface along their normals
        X, more = _lip_outline_fit(X, base, contour, gate_mm=opts.lip_slide_gate_mm, radius_mm=opts.lip_slide_radius_mm,
                                   smooth=opts.lip_slide_smooth)
        dv = _seen_vertices(X, base.faces, cams, allowed, opts.facing_cos)
        smooth, gate = opts.normal_stages()[-1]
        h, info = _normal_fit(X, base.faces, scene, dv, float(smooth), np.zeros(len(X)), float(gate))
        X = X + h[:, None] * vertex_normals(X, base.faces)
        info.update(more, data_vertices=int(len(dv)))
    return X, info


def _wrap_frame(ws: Take, rig_, rig_path, frame: int, base_mesh: BaseMesh, pattern, opts: TemplateOptions, *,
                seen: bool = False, advise: bool = True) -> dict:
    """The base wrapped onto one frame: its vertices, the markers seen, the pose, the fit's figures and
    the frame's surface (with ``seen``, also the vertices the IR cameras see).

    Raises LipcapError where the frame is not a neutral frame with its markers seen; with
    ``advise``, the message ends in what to choose instead (``--frame``), for frame N itself."""
    take = ws.root

    def refuse(what: str, advice: str):
        return LipcapError(f"{what}; {advice}" if advise else what)

    surface = ws.surface(frame)
    if not surface.is_file():
        have = sorted(p.stem for p in ws.surfaces().glob("[0-9]*.ply")) if ws.surfaces().is_dir() else []
        hint = f"frames with surfaces: {have[0]} to {have[-1]}" if have else f"run 'lipcap reconstruct {take}' first"
        raise refuse(f"{surface}: no surface at frame {frame} ({hint})", "choose another --frame")
    sv, sf, sn = _read_surface(surface)
    scene = _scene(sv, sf)
    points, contour, image_keys = _observe(take, rig_, frame, scene, pattern, opts.merge_mm, rig_path, surface=sv,
                                           stereo_gap_mm=opts.stereo_gap_mm, approach_mm=opts.approach_mm,
                                           faint=opts.faint_markers)
    points = clean_markers(points, contour, spacing_mm=opts.marker_spacing_mm, clearance_mm=opts.contour_clearance_mm,
                           surface=sv)
    where = f"{ws.images} frame {frame}"
    if len(points) < opts.min_markers:
        raise refuse(f"{where}: {len(points)} point markers found, at least {opts.min_markers} needed",
                     "choose another --frame where the painted markers are seen")
    if len(contour) < 20:
        raise refuse(f"{where}: no painted lip contour found", "choose another --frame where the lip outline is seen")
    s, R, t, jaw, coef = _align(base_mesh, sv, sn, contour, rig_, opts)

    def to_face(p):
        return (np.asarray(p) - t) @ R / s

    gap = lip_gap_mm(to_face(sv), base_mesh)
    if gap > opts.max_lip_gap_mm:
        raise refuse(f"{surface}: the mouth is open at frame {frame} (lips {gap:.1f} mm apart at the midline, at most "
                     f"{opts.max_lip_gap_mm:g})", "choose another --frame where the lips are closed")
    # around the base's mouth: the contour's own median lies near whichever outline shows more paint
    mouth = base_mesh.posed(jaw, coef)[base_mesh.groups["inner_lips"]].mean(0)
    arcs = _ordered_arcs(contour, to_face, mouth)
    cams = [rig_[n] for pair in rig_.pairs for n in pair] or [c for c in rig_.cameras.values() if c.kind == "ir"]
    rest = s * base_mesh.posed(jaw, coef) @ R.T + t
    X, info = _fit(rest, base_mesh, sv, sf, sn, contour, cams, opts)
    out = {"X": X, "info": info, "points": points, "arcs": arcs, "pose": (s, R, t, jaw, coef), "gap": gap,
           "surface": surface, "image_keys": image_keys, "sv": sv, "sn": sn}
    if seen:
        allowed = np.zeros(len(X), bool)
        allowed[base_mesh.groups["skin"]] = True
        out["seen"] = _seen_vertices(X, base_mesh.faces, cams, allowed, opts.facing_cos)
    return out


def _average_neutral(ws: Take, rig_, rig_path, frame: int, base_mesh: BaseMesh, pattern, opts: TemplateOptions,
                     first: dict) -> dict:
    """Frame N's wrap averaged with those of the next ``neutral_frames - 1`` frames that are neutral too.

    Each further wrap is moved into frame N's head pose: the motion that
    puts frame N's ``upper_face`` (the part the IR cameras see) on the
    further frame's surface, point to plane
    (:func:`registration.pose.refine_pose`, started from no motion, or from
    the two frames' own alignments of the base where too little then meets
    the surface), undone. Two wraps' vertices slide along the
    skin differently; a surface does not, so the fit sees the head's motion
    alone. A frame joins when at least half that part finds the surface and
    its lips then lie within ``neutral_match_mm`` RMS of frame N's. The jaw
    angle and lip-mode coefficients are averaged with the vertices, so that
    the template's articulation describes the averaged mesh.

    Returns a dict: ``X`` (the vertices), ``jaw`` and ``coef`` (means),
    ``used`` (frames), ``left_out`` ({frame: why}), ``lip_rms_mm`` and
    ``motion`` ({frame: the motion from frame N's head pose to its,
    ``x -> R x + t``}).
    """
    from scipy.spatial.transform import Rotation

    from registration.pose import refine_pose

    X0 = first["X"]
    s0, R0, t0, jaw0, coef0 = first["pose"]
    out = {"used": [frame], "left_out": {}, "lip_rms_mm": {}, "motion": {}}
    if opts.neutral_frames <= 1:
        return {**out, "X": X0, "jaw": float(jaw0), "coef": None if coef0 is None else np.asarray(coef0, np.float64)}
    # the nose too (unlike _rigid_part, which aligns the generic base, whose nose is not the
    # subject's): both wraps fit this subject's nose, which pins the rotation that the smooth
    # forehead and cheeks leave loose (without it, 0.076 against 0.033 degrees off on the tests' take)
    if "upper_face" in base_mesh.groups:
        rigid = base_mesh.groups["upper_face"]
    else:  # a base without upper_face: its skin less what speech moves
        moving = np.concatenate([base_mesh.groups.get(g, np.zeros(0, int)) for g in ("lips", "jaw", "cavity")])
        rigid = np.setdiff1d(base_mesh.groups["skin"], moving)
    upper = np.intersect1d(rigid, first["seen"])
    lips = base_mesh.groups["lips"]
    wraps, jaws, coefs = [X0], [jaw0], [coef0]
    for f in range(frame + 1, frame + opts.neutral_frames):
        key = str(f)
        try:
            wf = _wrap_frame(ws, rig_, rig_path, f, base_mesh, pattern, opts, advise=False)
        except LipcapError as e:
            out["left_out"][key] = str(e)
            continue
        # started where frame N's head is (60 Hz frames: it has barely moved; on the tests' take the
        # other start gives the same motion to 0.001 degrees); where too little of it then meets
        # the surface, from frame N's alignment of the base carried to frame f's (x -> s R x + t)
        s1, R1, t1, jaw1, coef1 = wf["pose"]
        need = max(6, len(upper) // 2)
        none = np.zeros((0, 3))
        for Ri, ti in ((np.eye(3), np.zeros(3)), ((s1 / s0) * R1 @ R0.T, None)):
            ti = t1 - Ri @ t0 if ti is None else ti
            dR, dt, fit = refine_pose(X0[upper] @ Ri.T + ti, none, none, wf["sv"], wf["sn"], iterations=10)
            if fit["skin_pairs"] >= need:
                break
        if fit["skin_pairs"] < need:
            out["left_out"][key] = (f"{fit['skin_pairs']} of the {len(upper)} skull vertices frame {frame}'s cameras see "
                                    "meet its surface (at least half needed)")
            continue
        R, t = dR @ Ri, dR @ ti + dt
        Xf = (wf["X"] - t) @ np.linalg.inv(R).T  # x -> R x + t undone (R is a rotation unless the scale is fitted)
        out["motion"][key] = {"rotation": R.tolist(), "translation_vector_mm": t.tolist(),
                              "rotation_deg": float(np.degrees(Rotation.from_matrix(R / np.cbrt(np.linalg.det(R))).magnitude())),
                              "skin_pairs": fit["skin_pairs"]}
        d = float(np.sqrt(np.mean(np.sum((Xf[lips] - X0[lips]) ** 2, 1))))
        out["lip_rms_mm"][key] = d
        if not d <= opts.neutral_match_mm:
            out["left_out"][key] = f"its lips lie {d:.2f} mm RMS from frame {frame}'s (at most {opts.neutral_match_mm:g})"
            continue
        wraps.append(Xf)
        jaws.append(jaw1)
        coefs.append(coef1)
        out["used"].append(f)
    out["X"] = np.mean(wraps, axis=0)
    out["jaw"] = float(np.mean(jaws))
    out["coef"] = None if coef0 is None else np.mean(np.asarray(coefs, np.float64), axis=0)
    return out


def _frame_inputs(ws: Take, rig_path, frames, pattern: str | None) -> dict:
    """Content keys of some frames' surfaces and colour images, by frame: ``{f: {"surface", "images"}}``.

    A frame with no surface or image has the key None, so that a template
    goes stale when one appears."""
    cams = [c.name for c in read_rig(rig_path).cameras.values() if c.kind == "colour"]
    have = {c: list_frames(ws.camera_dir(c), pattern=pattern) for c in cams}
    return {f: {"surface": content_key(ws.surface(f)),
                "images": {c: frame_file_key(have[c][f]) if f in have[c] else None for c in cams}} for f in frames}


def wrap_template(take, out, *, frame: int, base=None, rig=None, pattern: str | None = None,
                  options: TemplateOptions = TemplateOptions(), overwrite: bool = False) -> Path:
    """Wrap the base mesh onto a take's surface at ``frame`` and write the registration template.

    Parameters
    ----------
    take : path-like
        A take with ``surfaces/<frame:06d>.ply`` (``lipcap reconstruct``) and
        the colour images of that frame.
    out : path-like
        The template folder (:func:`registration.layout.write_template`).
    frame : int
        A neutral frame: lips closed or nearly, markers visible. With the
        option ``neutral_frames`` above 1, the wraps of the frames after it
        that are neutral too are averaged with it (``template.json`` names
        the frames used and why any other was left out; its ``fit`` holds
        their mean jaw angle and lip modes, and frame N's other figures).
    base : path-like, optional
        A PLY or OBJ base mesh with its ``.json`` sidecar (:func:`read_base_mesh`);
        the shipped generic face by default.
    rig : path-like, optional
        The calibration (``TAKE/rig.yaml`` by default).
    pattern : str, optional
        Colour frame file names (:func:`lipcap.frames.parse_pattern`).
    options : TemplateOptions
        Every setting of the wrap (:mod:`registration.options`), recorded in ``template.json``.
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
    if not isinstance(options, TemplateOptions):
        raise TypeError(f"options must be a TemplateOptions, got {type(options).__name__}")
    opts = options
    if isinstance(frame, bool) or int(frame) != frame or frame < 0:
        raise ValueError(f"frame must be a non-negative integer, got {frame!r}")
    frame = int(frame)
    ws = Take(take)
    rig_path = ws.rig_file(rig)
    base_mesh = read_base_mesh(base)
    rig_ = read_rig(rig_path)
    # the seen vertices serve only the further frames' motion fit
    w = _wrap_frame(ws, rig_, rig_path, frame, base_mesh, pattern, opts, seen=opts.neutral_frames > 1)
    avg = _average_neutral(ws, rig_, rig_path, frame, base_mesh, pattern, opts, w)
    X = avg["X"]
    markers = _layout(X, base_mesh.faces, w["points"], w["arcs"], opts.contour_spacing_mm)
    s, R, t = w["pose"][:3]
    jaw, coef = avg["jaw"], avg["coef"]
    inputs = template_inputs(w["surface"], rig_path, base_mesh, w["image_keys"])
    if opts.neutral_frames > 1:
        further = _frame_inputs(ws, rig_path, range(frame + 1, frame + opts.neutral_frames), pattern)
        inputs["neutral"] = {str(f): k for f, k in further.items()}
    record = {"format": "lipcap-template", "version": 1, "source": "registration.wrap",
              "take": str(take), "frame": frame, "base": str(base_mesh.path), "rig": str(rig_path),
              "options": opts.to_dict(),
              "inputs": inputs,
              # the posture: the mean over the frames averaged; the figures after it: frame N's wrap
              "fit": {"scale": s, "jaw_open_deg": jaw,
                      "lip_modes": ({} if coef is None else dict(zip(base_mesh.mode_names, map(float, coef)))),
                      "neutral_frames_used": avg["used"], "neutral_frames_left_out": avg["left_out"],
                      "neutral_lip_rms_mm": avg["lip_rms_mm"], "neutral_motion": avg["motion"],
                      "lip_gap_mm": w["gap"], "point_markers": int(len(w["points"])),
                      "contour_samples": int(sum(m["kind"] == "contour" for m in markers)), **w["info"]}}
    return write_template(out, X, base_mesh.faces, {k: v.tolist() for k, v in base_mesh.groups.items()}, markers,
                          overwrite=overwrite, record=record, articulation=_articulation(base_mesh, s, R, t, jaw, coef))


def template_inputs(surface, rig_path, base: BaseMesh, image_keys: dict) -> dict:
    """The keys of what a template is wrapped from, as ``template.json`` records them under ``inputs``.

    Parameters
    ----------
    surface, rig_path : path-like
        Frame N's surface PLY and the rig file.
    base : BaseMesh
        The base mesh (its PLY or OBJ, sidecar and modes file).
    image_keys : dict
        Per colour camera, :func:`lipcap.frames.frame_file_key` of its image of frame N.

    Returns
    -------
    dict
        Content keys of the files and the images' keys; a file that cannot be
        read has the key None.
    """
    return {"surface": content_key(surface), "rig": content_key(rig_path),
            "base": content_key(base.path), "base_sidecar": content_key(base.sidecar),
            **({"base_modes": content_key(base.modes_file)} if base.modes_file else {}),
            "images": dict(image_keys)}


def current_template_inputs(take, frame: int, rig_path, *, base=None, pattern: str | None = None,
                            neutral_frames: int = TemplateOptions().neutral_frames) -> dict:
    """:func:`template_inputs` of a take's frame as its files are now, without wrapping (to tell a template is stale).

    A colour camera without an image of ``frame`` gets the key None. With
    ``neutral_frames`` above 1, the further frames' keys are under
    ``neutral``, as ``template.json`` records them.
    """
    ws = Take(Path(take))
    keys = _frame_inputs(ws, rig_path, range(frame, frame + max(neutral_frames, 1)), pattern)
    out = template_inputs(ws.surface(frame), rig_path, read_base_mesh(base), keys[frame]["images"])
    if neutral_frames > 1:
        out["neutral"] = {str(f): k for f, k in keys.items() if f != frame}
    return out


def _articulation(base: BaseMesh, s, R, t, jaw: float, coef) -> dict | None:
    """The base's jaw and lip modes in the rig frame the template was fitted in (``rig = s R base + t``)."""
    if base.jaw is None and base.modes is None:
        return None
    out = {"jaw": None, "jaw_weights": None, "mode_names": [], "coefficients": [], "modes": None}
    if base.jaw is not None:
        out["jaw"] = {"hinge_mm": (s * R @ base.jaw["hinge_mm"] + t).tolist(), "axis": (R @ base.jaw["axis"]).tolist(),
                      "slide_mm_per_deg": (s * R @ base.jaw["slide_mm_per_deg"]).tolist(), "open_deg": float(jaw)}
        out["jaw_weights"] = base.jaw["weights"]
    if base.modes is not None:
        out["mode_names"] = list(base.mode_names)
        out["coefficients"] = [0.0] * len(base.modes) if coef is None else [float(c) for c in coef]
        out["modes"] = s * base.modes @ R.T
    return out


def _layout(X, faces, points, arcs, spacing) -> list[dict]:
    """Markers on the template: each point marker and each contour sample at its closest triangle."""
    out = []
    if len(points):
        tri, w, _ = _closest_on_mesh(points, X, faces)
        order = np.lexsort((points[:, 0], -np.round(points[:, 1], 0)))  # top to bottom, then along x: stable ids
        for i, k in enumerate(order):
            out.append({"id": f"p{i:02d}", "kind": "point", "triangle": int(tri[k]), "bary": [float(b) for b in w[k]]})
    samp = np.concatenate([_resample(a, spacing) for a in arcs]) if arcs else np.zeros((0, 3))
    if not len(samp):
        return out
    tri, w, _ = _closest_on_mesh(samp, X, faces)
    for j in range(len(samp)):
        out.append({"id": f"lip_outline_{j:03d}", "kind": "contour", "contour": "lip_outline",
                    "triangle": int(tri[j]), "bary": [float(b) for b in w[j]]})
    return out
