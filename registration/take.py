"""``lipcap register``: from a reconstructed take to one registered mesh sequence.

For every frame of a take with surfaces (``TAKE/surfaces/<frame>.ply``):

1. the blue markers are detected in each colour camera (per frame, through
   an executor);
2. point markers are tracked frame to frame with stable identities, each
   camera on its own, starting from the template's marker layout projected
   into the camera;
3. tracked markers and contour pixels are lifted to 3D by casting their
   camera rays onto the frame's reconstructed surface (Open3D);
4. the template is registered densely onto the surface (ARAP with the
   point markers as landmarks and the lip contour as a curve constraint),
   each frame starting from the template posed rigidly by its own markers.

Detection and lifting run per frame, the fit per run of frames, through an
executor: a frame posed by its own markers starts a run, and the frames
after it that start from the previous result (too few markers, or
``start=previous``) are fitted in order in the same task.

The result, ``TAKE/registered/``, is a mesh sequence in the template's
topology (the shared format), ready for the manifold. Each finished frame is
kept under ``TAKE/registered.work/`` with the key of what made it
(:func:`frame_key`), so that a rerun reuses the frames whose key still holds
and redoes the others, overwriting their files.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from lipcap import geometry
from lipcap.atomic import check_replaceable, load_json, load_npy, save_json, save_npy
from lipcap.console import log
from lipcap.errors import LipcapError
from lipcap.frames import list_frames, missing_frame, read_frame
from lipcap.lock import stage_lock
from lipcap.options import add_options, options_from_args
from lipcap.meshseq import MeshSequence, MeshSequenceWriter, attach_label_folder
from lipcap.benchutil import step
from lipcap.parallel import raise_first_failure, run_tasks, shared_executor
from lipcap.phones import read_phn
from lipcap.ply import read_ply_mesh
from lipcap.resume import ResumeTally, array_digest, content_key, digest, file_key, parse_frames, stale_reason
from lipcap.rigfile import Camera, read_rig
from lipcap.take import Take, frame_file, is_frame_name
from registration.dense import Landmarks, register_to_surface, vertex_normals
from registration.layout import Template, read_template
from registration.markers import detect_faint_markers, detect_markers, detect_take_markers
from registration.options import CONTOUR_GATE_MM, FACING_COS, LIFT_AGREE_MM, START, RegisterOptions  # noqa: F401 (the constants: their former home)
from registration.track import track_markers

__all__ = ["detect_frame", "fit_segment", "frame_key", "lift_frame", "lift_to_surface", "register_take", "rigid_fit",
           "stiffness_scale", "surface_noise", "visible_markers"]


def detect_frame(task: dict) -> dict:
    """Detect markers in one colour image (a picklable task).

    ``task`` holds ``path`` (an image file or a :class:`lipcap.frames.VideoFrame`)
    and optionally ``detector``: ``strict`` (the default,
    :func:`registration.markers.detect_markers`), ``faint``
    (:func:`registration.markers.detect_faint_markers`) or ``take``
    (:func:`registration.markers.detect_take_markers`: the strict outline
    carried on by the faint threshold, the strict dots); returns ``dots``
    [n, 2] and ``contour`` [m, 2] pixels.
    """
    p = task["path"]
    img = read_frame(p)
    if img.ndim != 3:
        raise LipcapError(f"{p}: not a colour image (the marker cameras must be colour)")
    if img.dtype == np.uint16:  # the marker detector works on the 8-bit scale
        img = np.round(img / 257.0).astype(np.uint8)
    rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    d = _DETECTORS[task.get("detector", "strict")](rgb)
    return {"dots": d.dots, "contour": d.contour_pixels}


_DETECTORS = {"strict": detect_markers, "faint": detect_faint_markers, "take": detect_take_markers}


def camera_rays(camera: Camera, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rig-frame ray origins and unit directions through distorted pixels [N, 2]."""
    return camera.rays(uv, iterations=50)


def lift_to_surface(scene, camera: Camera, uv: np.ndarray) -> np.ndarray:
    """3D points [N, 3] where the camera rays through ``uv`` meet the surface (NaN: miss)."""
    import open3d as o3d

    out = np.full((len(uv), 3), np.nan)
    ok = np.isfinite(uv).all(1)
    if not ok.any():
        return out
    o, d = camera_rays(camera, uv[ok])
    rays = o3d.core.Tensor(np.c_[o, d].astype(np.float32))
    t = scene.cast_rays(rays)["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t)
    pts = o + d * t[:, None]
    pts[~hit] = np.nan
    out[ok] = pts
    return out


def triangulate_rays(cam_a: Camera, uv_a: np.ndarray, cam_b: Camera, uv_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points [N, 3] nearest both rays of matched pixels [N, 2] of two cameras, and the rays' gap [N] (mm).

    The midpoint of the two rays' closest approach; the gap is their
    distance there (a wrong match has rays that pass each other far apart).
    """
    oa, da = camera_rays(cam_a, uv_a)
    ob, db = camera_rays(cam_b, uv_b)
    w = oa - ob
    b = np.einsum("ij,ij->i", da, db)
    d, e = np.einsum("ij,ij->i", da, w), np.einsum("ij,ij->i", db, w)
    den = np.maximum(1.0 - b * b, 1e-12)
    sa, sb = (b * e - d) / den, (e - b * d) / den
    pa, pb = oa + sa[:, None] * da, ob + sb[:, None] * db
    return 0.5 * (pa + pb), np.linalg.norm(pa - pb, axis=1)


def stereo_dots(cam_a: Camera, dots_a: np.ndarray, cam_b: Camera, dots_b: np.ndarray, *, gap_mm: float,
                surface: np.ndarray, near_mm: float = 3.0,
                ratio: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dots of two colour cameras matched by their rays: indices into each [K] and triangulated points [K, 3].

    Only pairs whose triangulated point lies within ``near_mm`` of a point of
    ``surface`` [P, 3] (the frame's reconstruction) count: dots along one
    epipolar line otherwise pair up far in front of or behind the face. A
    pair is kept when each dot is the other's nearest by ray gap, the gap
    is below ``gap_mm`` and the second-best gap of either dot is more than
    ``1 / ratio`` times larger (ambiguous dots stay unmatched rather than
    mismatched).
    """
    if not len(dots_a) or not len(dots_b):
        return np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3))
    ia, ib = np.meshgrid(np.arange(len(dots_a)), np.arange(len(dots_b)), indexing="ij")
    X, gap = triangulate_rays(cam_a, dots_a[ia.ravel()], cam_b, dots_b[ib.ravel()])
    G = gap.reshape(ia.shape)
    # both cameras in front: a point behind either is no match
    behind = ((X - cam_a.centre) @ cam_a.R[2] <= 0) | ((X - cam_b.centre) @ cam_b.R[2] <= 0)
    far = cKDTree(surface).query(X, distance_upper_bound=near_mm)[0] > near_mm
    G = np.where((behind | far).reshape(ia.shape), np.inf, G)
    ja, jb = np.argmin(G, 1), np.argmin(G, 0)
    a = np.flatnonzero((jb[ja] == np.arange(len(dots_a))) & (G[np.arange(len(dots_a)), ja] < gap_mm))
    b = ja[a]
    g = G[a, b]

    def second(M, i, j):  # the next-best gap of row i beside column j
        row = M[i].copy()
        row[j] = np.inf
        return row.min() if len(row) > 1 else np.inf

    ok = np.array([g[k] < ratio * min(second(G, a[k], b[k]), second(G.T, b[k], a[k])) for k in range(len(a))], bool)
    a, b = a[ok], b[ok]
    return a, b, X.reshape(*ia.shape, 3)[a, b]


def approach_surface(scene, camera: Camera, uv: np.ndarray, *, max_mm: float, depth_mm: tuple[float, float],
                     step_mm: float = 0.25) -> np.ndarray:
    """Where the camera rays through ``uv`` pass nearest the surface, if within ``max_mm`` of it (NaN: not).

    For a ray that misses the surface (a dot just beyond the edge of the
    reconstruction, on grazing skin): the ray is sampled every ``step_mm``
    over ``depth_mm`` (distances from the camera) and the sample nearest the
    surface (Open3D's distance query) is taken.
    """
    import open3d as o3d

    out = np.full((len(uv), 3), np.nan)
    if not len(uv):
        return out
    o, d = camera_rays(camera, uv)
    t = np.arange(depth_mm[0], depth_mm[1], step_mm)
    P = o[:, None] + d[:, None] * t[None, :, None]
    dist = scene.compute_distance(o3d.core.Tensor(P.reshape(-1, 3).astype(np.float32))).numpy().reshape(P.shape[:2])
    k = np.argmin(dist, 1)
    ok = dist[np.arange(len(uv)), k] <= max_mm
    out[ok] = P[np.flatnonzero(ok), k[ok]]
    return out


def _scene(vertices, faces):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)), o3d.core.Tensor(np.asarray(faces, np.uint32)))
    return scene


def ray_scene(vertices, faces, cameras, uvs, *, cell_px: float = 8.0, max_cells: int = 4_000_000):
    """A ray-casting scene of the triangles that rays through ``uvs`` may hit: same first hits, less to build.

    Parameters
    ----------
    vertices, faces : arrays [N, 3], [F, 3]
        The surface.
    cameras : list of Camera
        The cameras whose rays will be cast (:func:`lift_to_surface`).
    uvs : list of arrays [n, 2]
        Per camera the (distorted) pixels whose rays will be cast (NaN rows ignored).
    cell_px : float, keyword-only
        Side of the grid cells, px of the pinhole image (positive).
    max_cells : int, keyword-only
        A grid larger than this (queried pixels scattered over a huge image plane) gives the
        scene of the whole surface instead.

    Returns
    -------
    open3d.t.geometry.RaycastingScene

    Notes
    -----
    A ray meets a triangle only where the triangle's pinhole image (the
    camera without its lens distortion, in which triangles stay triangles)
    covers the ray's point there, found from the ray itself
    (:func:`camera_rays`, as the lifting casts it). A triangle whose image
    spans at most ``cell_px / 2`` on both axes then has all its corners
    within half a cell of the point, so in the point's cell or a
    neighbouring one: it is kept if a corner lies in such a cell, and any
    larger triangle (or one reaching behind the camera) is kept. A frame's
    surface has some 200,000 triangles, of which a few hundred lie under
    the markers; the bounding-volume hierarchy Open3D builds on the first
    cast takes about 0.13 s for the whole surface.
    """
    if not cell_px > 0:
        raise ValueError(f"cell_px must be positive, got {cell_px}")
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    keep = np.zeros(len(F), bool)
    for cam, uv in zip(cameras, uvs):
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        uv = uv[np.isfinite(uv).all(1)]
        if not len(uv):
            continue
        R, t, K = np.asarray(cam.R, np.float64), np.asarray(cam.t, np.float64).reshape(3), np.asarray(cam.K, np.float64)
        _, d = camera_rays(cam, uv)
        dc = d @ R.T  # the rays' directions in the camera frame
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.c_[(K[0, 0] * dc[:, 0] + K[0, 1] * dc[:, 1]) / dc[:, 2] + K[0, 2], K[1, 1] * dc[:, 1] / dc[:, 2] + K[1, 2]]
        if not (np.isfinite(q).all() and (dc[:, 2] > 0).all()):
            return _scene(V, F)  # a ray parallel to the image plane or behind it: no pinhole image
        qc = np.floor(q / cell_px).astype(np.int64)
        lo, hi = qc.min(0) - 1, qc.max(0) + 1
        if np.prod(hi - lo + 1) > max_cells:
            return _scene(V, F)
        grid = np.zeros(tuple(hi - lo + 1), bool)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                grid[qc[:, 0] + dx - lo[0], qc[:, 1] + dy - lo[1]] = True
        Xc = V @ R.T + t
        z = Xc[:, 2]
        front = z > 1e-6
        zs = np.where(front, z, 1.0)
        pu = (K[0, 0] * Xc[:, 0] + K[0, 1] * Xc[:, 1]) / zs + K[0, 2]
        pv = K[1, 1] * Xc[:, 1] / zs + K[1, 2]
        cu, cv_ = np.floor(pu / cell_px), np.floor(pv / cell_px)
        inside = front & (cu >= lo[0]) & (cu <= hi[0]) & (cv_ >= lo[1]) & (cv_ <= hi[1])
        near = np.zeros(len(V), bool)
        near[inside] = grid[cu[inside].astype(np.int64) - lo[0], cv_[inside].astype(np.int64) - lo[1]]
        fu, fv = pu[F], pv[F]
        ext_u = np.maximum(np.maximum(fu[:, 0], fu[:, 1]), fu[:, 2]) - np.minimum(np.minimum(fu[:, 0], fu[:, 1]), fu[:, 2])
        ext_v = np.maximum(np.maximum(fv[:, 0], fv[:, 1]), fv[:, 2]) - np.minimum(np.minimum(fv[:, 0], fv[:, 1]), fv[:, 2])
        nf = near[F]
        half = cell_px / 2
        keep |= nf[:, 0] | nf[:, 1] | nf[:, 2] | ~(ext_u <= half) | ~(ext_v <= half) | ~front[F].all(1)
    return _scene(V, F[keep] if keep.any() else F[:1])


def visible_points(points: np.ndarray, scene, camera: Camera, *, tolerance_mm: float = 1.0) -> np.ndarray:
    """Which of ``points`` (on the surface of ``scene``) the camera sees: in frame and not occluded."""
    uv = camera.project(points)
    w, h = camera.size
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    hit = lift_to_surface(scene, camera, uv)
    with np.errstate(invalid="ignore"):
        near = np.linalg.norm(hit - points, axis=1) < tolerance_mm
    return inside & near


def visible_markers(template: Template, vertices: np.ndarray, camera: Camera, *, tolerance_mm: float = 1.0) -> np.ndarray:
    """Which markers of ``template`` at ``vertices`` the camera sees (not occluded, in frame)."""
    return visible_points(template.marker_positions(vertices), _scene(vertices, template.faces), camera, tolerance_mm=tolerance_mm)


def rigid_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation with ``dst ~ src @ R.T + t`` (Kabsch), NaN rows ignored."""
    ok = np.isfinite(src).all(1) & np.isfinite(dst).all(1)
    return geometry.rigid_fit(src[ok], dst[ok])


def _read_surface(path: Path):
    # strictly: Open3D's reader returns a truncated file's remains without failing
    v, f, n = read_ply_mesh(path)
    return v, f, (n if n is not None else vertex_normals(v, f))


#: ``surfaces/<frame>.ply``: the frame number as reconstruct writes it (at least six digits).
_SURFACE_RE = re.compile(r"^\d{6,}$")


def _frames_with_surfaces(take: Path, warnings: list | None = None, d: Path | None = None) -> list[int]:
    d = Take(take).surfaces() if d is None else d
    if not d.is_dir():
        raise LipcapError(f"{d}: no surfaces: run 'lipcap reconstruct {take}' first")
    frames = []
    for p in sorted(d.glob("*.ply")):
        if p.name.startswith("."):  # lipcap's own files being written
            continue
        if not _SURFACE_RE.match(p.stem) or not is_frame_name(p.stem):
            if warnings is not None:
                warnings.append(f"{p}: ignored (not a surface of reconstruct, which are named <frame:06d>.ply)")
            continue
        if (d / f"{p.stem}.json").is_file():
            frames.append(int(p.stem))
    if not frames:
        raise LipcapError(f"{d}: no finished surface (a .ply with its .json)")
    return frames


def _template_key(tpl: Template) -> str:
    art = tpl.articulation
    art_key = None if art is None else {
        "jaw": None if art["jaw"] is None else {k: float(v) if k == "open_deg" else list(map(float, v))
                                                for k, v in art["jaw"].items()},
        "arrays": array_digest(*[np.asarray(art[k]) for k in ("jaw_weights", "modes", "coefficients")
                                 if art[k] is not None]), "names": list(art["mode_names"])}
    return digest({"articulation": art_key, "arrays": array_digest(tpl.vertices, tpl.faces, tpl.triangles, tpl.bary),
                   "ids": list(tpl.ids), "kinds": [str(k) for k in tpl.kinds],
                   "groups": {k: array_digest(np.asarray(v)) for k, v in sorted(tpl.groups.items())}})


def frame_key(*, settings: dict, template: str, rig: str, surface: str, observations: str, previous: str | None,
              stiffness_scale: float = 1.0) -> dict:
    """The key of one registered frame.

    Parameters
    ----------
    settings : dict
        Every option that changes the result.
    template, rig, surface : str
        Content keys of the template (as read), the rig file used and the frame's surface PLY.
    observations : str
        The key of the frame's lifted markers and contour points (they carry
        the colour images, the tracking and the surface).
    previous : str or None
        The key of the previous frame's result where that is the start of
        this frame's registration (a frame with fewer than four markers,
        ``start=previous``, or the geometry-only baseline): a change there redoes this frame and,
        through its result, the frames after it. ``None`` for a frame started
        from the template posed by its own markers.
    stiffness_scale : float
        The factor of the frame's stiffnesses (:func:`stiffness_scale`).

    Returns
    -------
    dict
        ``settings``, ``inputs`` and ``previous`` (see :func:`lipcap.resume.stale_reason`).
    """
    inputs = {"template": template, "rig": rig, "surface": surface, "observations": observations,
              "stiffness_scale": stiffness_scale}
    if settings.get("start") == "previous":
        # such a frame keeps its articulated shape as the rest shape, and starts from the previous result moved
        # as that shape moved: one fitted otherwise is redone
        inputs["rest"] = "articulated"
        inputs["start"] = "previous, moved with the articulated shape"
    return {"settings": settings, "inputs": inputs, "previous": previous}


def register_take(take, template, *, out=None, jobs=None, executor=None, progress: bool = True,
                  options: RegisterOptions = RegisterOptions(), frames=None, pattern: str | None = None,
                  overwrite: bool = False, surfaces=None, rig=None, redo: bool = False) -> dict:
    """Register the template to every reconstructed frame of a take.

    Parameters
    ----------
    take : path-like
        A take folder with ``images/<colour camera>/``, ``surfaces/`` and ``rig.yaml`` (or ``rig``).
    template : path-like
        A template folder (:mod:`registration.layout`).
    out : path-like, optional
        The registered mesh sequence (``TAKE/registered`` by default). A
        folder lipcap cannot prove it wrote is refused before any work.
    overwrite : bool
        Write into such a folder anyway, beside the files there
        (:func:`lipcap.atomic.replace_dir`).
    surfaces : path-like, optional
        The reconstructed surfaces (``TAKE/surfaces`` by default, as
        ``lipcap reconstruct -o`` wrote them).
    jobs, executor
        Marker detection (per image), lifting (per frame) and the fit (per
        run of dependent frames, :func:`fit_segment`) run through
        ``executor`` (a local pool of ``jobs`` processes by default, started
        once for the three). The registered files are the same whatever
        the executor and its size.
    options : RegisterOptions
        Every setting of the registration (:mod:`registration.options`);
        recorded in ``registered/meta.json`` and in each frame's key.
    frames : str, optional
        ``"A:B"``: only the frames ``A <= f < B`` (:func:`lipcap.resume.parse_frames`).
    pattern : str, optional
        Colour frame file names (``cam_{frame:04d}.png``; see
        :func:`lipcap.frames.parse_pattern`) instead of the automatic naming.
    rig : path-like, optional
        The rig file (``lipcap calibrate -o``; default ``TAKE/rig.yaml``): the
        one the surfaces were reconstructed with. Its content is part of each
        frame's key.
    redo : bool
        Fit every frame again, whether or not it is finished (counted as
        ``redo``): what a benchmark times.

    Returns
    -------
    dict
        ``frames``, ``out``, ``per_frame`` (``rms_data_mm``, ``landmark_rms_mm``,
        the number of markers tracked), ``reused`` and ``redone`` (frames by
        reason: ``new``, ``settings``, ``inputs``, ``previous``, ``missing``,
        ``no_key``, ``redo``) and ``warnings``.
    """
    if not isinstance(options, RegisterOptions):
        raise TypeError(f"options must be a RegisterOptions, got {type(options).__name__}")
    take = Path(take).resolve()  # the tasks' paths are absolute: workers may run in another directory
    if not take.is_dir():
        raise LipcapError(f"{take}: take folder not found")
    with stage_lock(take, "register"):
        return _register_take(take, template, out=out, jobs=jobs, executor=executor, progress=progress,
                              options=options, frames=frames, pattern=pattern,
                              overwrite=overwrite, surfaces=surfaces, rig=rig, redo=redo)


def _register_take(take: Path, template, *, out, jobs, executor, progress, options: RegisterOptions, frames, pattern=None,
                   overwrite=False, surfaces=None, rig=None, redo=False) -> dict:
    ws = Take(take)
    out = ws.registered(out)
    check_replaceable(out, "mesh sequence", overwrite=overwrite)  # before the work, not after it
    rig_path = ws.rig_file(rig)
    rig = read_rig(rig_path)
    tpl = read_template(template)
    warnings = []
    surf_dir = ws.surfaces() if surfaces is None else Path(surfaces)
    frames = parse_frames(frames, _frames_with_surfaces(take, warnings, surf_dir), what=str(surf_dir))
    colour = [c for c in rig.cameras.values() if c.kind == "colour"]
    ir = [rig[n] for pair in rig.pairs for n in pair] or [c for c in rig.cameras.values() if c.kind == "ir"]
    if not colour:
        raise LipcapError(f"{rig_path}: no colour camera to track markers in")
    work = ws.registered_work(out)
    work.mkdir(parents=True, exist_ok=True)
    # per-frame keys (frame_key) decide what is reused: a frame made otherwise is redone and
    # its work files overwritten, the others are kept
    settings = options.to_dict()
    keys = {"settings": settings, "template": _template_key(tpl), "rig": content_key(rig_path)}

    # one pool for every step (its workers start once), unless an executor was given
    with shared_executor(executor, jobs) as ex:
        # 1 + 2. detection (per frame and camera, through the executor) and tracking
        tracked = {}
        have_all = {cam.name: list_frames(ws.camera_dir(cam.name), pattern=pattern) for cam in colour}
        ws.check_rig_cameras(rig_path, rig, have_all)
        for cam in colour:
            with step("detection"):
                dets = _detect(_colour_images(take, cam, frames, pattern, have_all[cam.name]), cam, executor=ex,
                               progress=progress, faint_outline=options.faint_outline)
            with step("tracking"):
                tracked[cam.name] = (_track(tpl, cam, [d["dots"] for d in dets], options.gate_px),
                                     [d["contour"] for d in dets])
                save_npy(work / f"markers_uv_{cam.name}.npy", tracked[cam.name][0])

        # 3 - 5. lifting, visibility and the fit, resuming from finished frames
        stats, markers3d, tally = _register_frames(tpl, Path(template).resolve(), frames, surf_dir.resolve(), colour,
                                                   ir, tracked, work.resolve(), keys, options, executor=ex,
                                                   progress=progress, redo=redo)

    # 6. the registered mesh sequence, published whole
    with step("write"):
        _write_sequence(take, out, tpl, frames, work, markers3d, tally, overwrite, rig_path, options)
    return {"frames": frames, "out": str(out), "per_frame": stats, **tally.as_dict(), "warnings": warnings}


def _colour_images(take: Path, cam: Camera, frames, pattern, have=None) -> list:
    """The colour images of ``frames`` seen by ``cam`` (paths or video frames)."""
    folder = Take(take).camera_dir(cam.name)
    have = list_frames(folder, pattern=pattern) if have is None else have
    for f in frames:
        if f not in have:
            raise LipcapError(f"{missing_frame(folder, have, f)}: missing image of camera {cam.name}")
    return [have[f] for f in frames]


def _detect(images: list, cam: Camera, *, executor, progress, faint_outline: bool) -> list[dict]:
    """Step 1: markers detected in each image of one colour camera, through the executor."""
    detector = "take" if faint_outline else "strict"
    res = run_tasks(detect_frame, [{"path": p, "detector": detector} for p in images], executor=executor,
                    desc=f"markers {cam.name}", progress=progress)
    raise_first_failure(res, lambda t, n: f"{t['path']}: marker detection failed in camera {cam.name} "
                                          f"({n} image(s) failed)")
    return [r for _, r, _ in res]


def _track(tpl: Template, cam: Camera, dots: list, gate_px) -> np.ndarray:
    """Step 2: point-marker identities from the layout projected at rest, tracked frame to frame."""
    pts = tpl.points
    init = cam.project(tpl.marker_positions()[pts])
    init[~visible_markers(tpl, tpl.vertices, cam)[pts]] = np.nan
    g = gate_px if gate_px else max(3.0, 0.012 * cam.K[0, 0])
    return track_markers(dots, init, gate_px=g)


def _lift(scene, colour: list, tracked: dict, k: int, n_markers: int, agree_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Step 3: the tracked point markers [M, 3] (NaN: unseen) and the contour points [m, 3] of frame ``k``."""
    lifted, curve = [], []
    for cam in colour:
        uv, contours = tracked[cam.name]
        lifted.append(lift_to_surface(scene, cam, uv[k]))
        if len(contours[k]):
            curve.append(lift_to_surface(scene, cam, contours[k]))
    stack = np.stack(lifted) if lifted else np.full((1, n_markers, 3), np.nan)
    seen = np.isfinite(stack).all(2)
    if len(stack) == 2:
        # two cameras that lift one marker to places apart hold two identities for it: a dot of
        # another marker was taken in one of them, and which one is unknown, so neither is used
        apart = seen.all(0) & (np.linalg.norm(stack[0] - stack[1], axis=1) > agree_mm)
        seen[:, apart] = False
    P3 = np.where(seen.any(0)[:, None], np.nansum(np.where(seen[..., None], stack, 0), 0) / np.maximum(seen.sum(0), 1)[:, None], np.nan)
    curve = np.concatenate(curve) if curve else np.zeros((0, 3))
    return P3, curve[np.isfinite(curve).all(1)]


def _skull_markers(tpl: Template) -> np.ndarray:
    """Point markers [M] bool on skin that moves with the skull: the jaw's weight below 0.05 at its triangle.

    All of them when the template carries no jaw or fewer than six markers are clear of it.
    """
    art = tpl.articulation
    if art is None or art.get("jaw_weights") is None:
        return np.ones(len(tpl.points), bool)
    skull = (art["jaw_weights"][tpl.faces[tpl.triangles[tpl.points]]] < 0.05).all(1)
    return skull if skull.sum() >= 6 else np.ones(len(tpl.points), bool)


def _rigid_pose(tpl: Template, P3: np.ndarray, *, skull_only: bool = False) -> np.ndarray | None:
    """The template posed by :func:`_rigid_transform` (its vertices moved), or None."""
    Rt = _rigid_transform(tpl, P3, skull_only=skull_only)
    return None if Rt is None else tpl.vertices @ Rt[0].T + Rt[1]


def _rigid_transform(tpl: Template, P3: np.ndarray, *, skull_only: bool = False):
    """The template's rigid pose ``(R, t, used)`` from a frame's point markers (Kabsch), or None with fewer than four.

    Markers far off the pose (a misidentified dot, or skin moving with the
    jaw) are left out and the pose refitted: beyond ``max(3 mm, 3 x the
    median residual)``, three times over. With ``skull_only``, only the
    markers that move with the skull (:func:`_skull_markers`) pose it, when
    four or more of them are seen: the jaw's opening is then left for the
    articulation to fit rather than tilting the head. ``used``: the markers
    [M] bool that posed it.
    """
    ok = np.isfinite(P3).all(1)
    if skull_only:
        skull = ok & _skull_markers(tpl)
        if skull.sum() >= 4:
            ok = skull
    if ok.sum() < 4:
        return None
    src = tpl.marker_positions()[tpl.points]
    for _ in range(3):
        used = ok
        R, t = rigid_fit(np.where(ok[:, None], src, np.nan), P3)
        r = np.linalg.norm(src @ R.T + t - P3, axis=1)
        keep = ok & (r <= max(3.0, 3.0 * float(np.nanmedian(r[ok]))))
        if keep.sum() < 4 or (keep == ok).all():
            break
        ok = keep
    return R, t, used


def surface_noise(record) -> float | None:
    """A frame's surface noise: the spread of the two pods' separation where they overlap (mm), or None.

    Read from the frame's record beside its PLY (``surfaces/<frame>.json``,
    ``fusion.overlap_rms_separation_mm`` with the median separation
    ``overlap_median_separation_mm`` taken out, written by ``lipcap
    reconstruct``); None where the record cannot be read or holds no such
    finite figure (another tool's record, a frame whose pods did not overlap).
    """
    try:
        fusion = json.loads(Path(record).read_text())["fusion"]
        rms, median = fusion["overlap_rms_separation_mm"], fusion.get("overlap_median_separation_mm", 0.0)
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in (rms, median)):
            return None
        rms, median = float(rms), float(median)
    except (OSError, ValueError, KeyError, TypeError, AttributeError, OverflowError, RecursionError):
        return None
    if not (math.isfinite(rms) and math.isfinite(median)) or rms <= abs(median):
        return None
    # the spread about the median: an offset between the pods (their calibration) is not noise
    spread = math.sqrt((rms - median) * (rms + median))
    return spread if math.isfinite(spread) and spread > 0 else None


def stiffness_scale(noise_mm: float | None, reference_mm: float | None) -> float:
    """The factor of a frame's ARAP stiffnesses: ``(noise / reference)^2`` within 1/4 and 16, to 3 digits.

    The fit's closest-point terms are unit-weighted squared distances; for
    the same balance of data and rigidity on noisier surfaces (a camera of
    fewer pixels, a face farther away) the rigidity weight grows with the
    noise's variance. 1 without a noise figure or without a reference.
    """
    if noise_mm is None or reference_mm is None:
        return 1.0
    ratio = float(noise_mm) / float(reference_mm)
    if math.isnan(ratio):
        return 1.0
    ratio = min(max(ratio, 0.5), 4.0)  # clamped before squaring: no overflow
    return float(f"{ratio * ratio:.3g}")


def _refined_pose(tpl: Template, R: np.ndarray, t: np.ndarray, used: np.ndarray, P3: np.ndarray, dv: np.ndarray,
                  sv, sn, tree, surface_weight: float):
    """The skull pose ``(R, t)`` refined on the skull's seen skin and markers (:func:`registration.pose.refine_pose`).

    ``used``: the markers [M] bool that posed it (:func:`_rigid_transform`), so a
    dot it left out as another marker's stays out. The skin and the markers
    are those nothing of the articulation moves (the jaw's weight and every
    lip mode's displacement under 0.05, at their triangle for a marker), when
    four or more such markers remain. Returns ``(R, t, info)``.
    """
    from registration.articulate import moving_vertices
    from registration.pose import refine_pose

    still = ~moving_vertices(tpl.articulation, len(tpl.vertices))
    skin = np.intersect1d(np.asarray(dv, np.int64), np.flatnonzero(still))
    markers = used & still[tpl.faces[tpl.triangles[tpl.points]]].all(1)
    if markers.sum() < 4:
        markers = used
    posed = tpl.vertices @ R.T + t
    dR, dt, info = refine_pose(posed[skin], tpl.marker_positions(posed)[tpl.points][markers], P3[markers], sv, sn,
                               tree=tree, surface_weight=surface_weight)
    info["markers"] = int(markers.sum())
    return dR @ R, dR @ t + dt, info


def _outlying_markers(tpl: Template, X: np.ndarray, P3: np.ndarray) -> np.ndarray:
    """Point markers [M] bool whose lifted position the fit could not follow: a dot of another marker.

    Beyond ``max(1.5 mm, 4 x the median)`` of the markers' residuals on the fitted mesh.
    """
    r = np.linalg.norm(tpl.marker_positions(X)[tpl.points] - P3, axis=1)
    ok = np.isfinite(r)
    if not ok.any():
        return np.zeros(len(r), bool)
    with np.errstate(invalid="ignore"):
        return ok & (r > max(1.5, 4.0 * float(np.median(r[ok]))))


def _data_vertices(tpl: Template, pose: np.ndarray, ir: list, candidates: np.ndarray, facing_cos: float) -> np.ndarray:
    """Step 4: the candidates an IR camera sees, facing it within ``arccos(facing_cos)``.

    Unseen skin (under the chin, the sides) would otherwise snap onto the
    nearest surface it does not belong to. Visibility is judged on the
    template posed rigidly by this frame's markers, not on the running
    estimate, so a vertex that has started to slide does not turn towards
    the cameras and pull itself further from frame to frame.
    """
    est = _scene(pose, tpl.faces)
    seen = np.zeros(len(pose), bool)
    vn = vertex_normals(pose, tpl.faces)
    for cam in ir:
        to_cam = cam.centre - pose
        facing = np.einsum("ij,ij->i", vn, to_cam) > facing_cos * np.linalg.norm(to_cam, axis=1)
        seen |= facing & visible_points(pose, est, cam, tolerance_mm=1.5)
    return candidates[seen[candidates]]


def _landmarks(tpl: Template, X: np.ndarray, P3: np.ndarray, curve: np.ndarray, gate_mm: float) -> Landmarks:
    """The point markers and, within ``gate_mm``, the contour samples' closest contour points."""
    tri, bary, pos = [tpl.triangles[tpl.points]], [tpl.bary[tpl.points]], [P3]
    ids = tpl.contour
    if len(curve) and len(ids):
        dist, j = cKDTree(curve).query(tpl.marker_positions(X)[ids], distance_upper_bound=gate_mm)
        ok = np.isfinite(dist)
        tri.append(tpl.triangles[ids][ok])
        bary.append(tpl.bary[ids][ok])
        pos.append(curve[j[ok]])
    return Landmarks(np.concatenate(tri), np.concatenate(bary), np.concatenate(pos))


def _fit_frame(tpl: Template, start: np.ndarray, sv, sn, P3, curve, dv, fit: RegisterOptions,
               rest: np.ndarray | None = None, tree=None, scale: float = 1.0) -> tuple[np.ndarray, dict]:
    """Step 5: the template registered densely to one frame's surface from ``start``.

    After each round, point markers the fit could not follow
    (:func:`_outlying_markers`) are dropped for the rounds after it. With
    ``rest`` (the frame's articulated start), that shape is the one the
    as-rigid-as-possible term keeps, at ``articulated_stiffness``; without
    it, the template's, at ``stiffness``; either times ``scale`` (:func:`stiffness_scale`). ``tree``: a
    k-d tree of ``sv``, if the caller has one.
    """
    X, info = start, {}
    use_markers, iterations, rounds = fit.use_markers, fit.iterations, fit.rounds
    # the rounds fit the same surface: one k-d tree, and the preconditioners of each stiffness, for all
    tree, kept = cKDTree(sv) if tree is None else tree, {}
    tracked = int(np.isfinite(P3).all(1).sum())
    P3 = P3.copy()
    dropped = 0
    for k in range(rounds if use_markers else 1):
        if use_markers and k:
            bad = _outlying_markers(tpl, X, P3)
            P3[bad] = np.nan
            dropped += int(bad.sum())
        lm = _landmarks(tpl, X, P3, curve, fit.contour_gate_mm) if use_markers else None
        X, info = register_to_surface(tpl.vertices if rest is None else rest, tpl.faces, sv, sn, init=X, landmarks=lm,
                                      data_vertices=dv,
                                      landmark_weight=fit.landmark_weight,
                                      stiffness=tuple(scale * w for w in (fit.stiffness if rest is None
                                                                          else fit.articulated_stiffness)),
                                      iterations=max(2, iterations // rounds) if use_markers else iterations,
                                      tree=tree, preconditioners=kept, rtol=fit.solver_tolerance)
    info["markers_tracked"] = tracked
    info["markers_dropped"] = dropped
    info["stiffness_scale"] = scale
    return X, info


def lift_frame(task: dict) -> dict:
    """Step 3 for one frame (a picklable task): its tracked markers and contour lifted onto its surface.

    Parameters
    ----------
    task : dict
        ``surface`` (the frame's PLY, an absolute path), ``cameras`` (the
        colour :class:`lipcap.rigfile.Camera` objects, in the rig's order),
        ``uv`` (per camera the tracked point markers [M, 2], NaN: not
        tracked), ``contours`` (per camera the contour pixels [m, 2]),
        ``n_markers`` and ``agree_mm`` (:attr:`RegisterOptions.lift_agree_mm`).

    Returns
    -------
    dict
        ``P3`` [M, 3] (NaN: unseen), ``curve`` [m, 3] and ``surface_key``
        (the content key of the PLY read).
    """
    surface = Path(task["surface"])
    sv, sf, _ = _read_surface(surface)
    tracked = {c.name: ([task["uv"][c.name]], [task["contours"][c.name]]) for c in task["cameras"]}
    scene = ray_scene(sv, sf, task["cameras"], [np.concatenate([np.reshape(task["uv"][c.name], (-1, 2)),
                                                                np.reshape(task["contours"][c.name], (-1, 2))])
                                                for c in task["cameras"]])
    P3, curve = _lift(scene, task["cameras"], tracked, 0, task["n_markers"], task["agree_mm"])
    return {"P3": P3, "curve": curve, "surface_key": content_key(surface)}


def fit_segment(task: dict) -> list[dict]:
    """Steps 4 and 5 for a run of frames in order (a picklable task): visibility and the dense fit.

    The first frame starts from the template posed by its markers, or from
    ``task["start"]`` (the previous frame's result); each later frame of the
    run depends on the one before it (it has too few markers, or
    ``start=previous``), so the run is fitted in one task. Each frame's
    result is written to the work folder with its key (the later frames'
    keys hold the digest of the result before them, known only here); a
    later frame whose key still holds there is reused, not fitted.

    Parameters
    ----------
    task : dict
        ``template`` (folder) and ``template_key``; ``work`` (folder);
        ``ir`` (the IR cameras); ``options`` (:meth:`RegisterOptions.to_dict`);
        ``keys`` (the template, rig and settings keys); ``redo`` (fit every
        frame, finished or not); ``start`` ([V, 3]
        or None) and ``before`` (the frame whose result ``start`` is, as in
        ``frames``, or None); ``frames``: per frame ``frame``, ``surface``
        (absolute path), ``surface_key``, ``P3``, ``curve``, and for the
        first one ``key`` (decided by the caller, which found it to be
        redone).

    Returns
    -------
    list of dict
        Per frame ``frame``, ``why`` (the reason it was fitted, None if
        reused) and ``info`` (:func:`_fit_frame`'s figures).
    """
    tpl, tkey = _task_template(task["template"])
    if tkey != task["template_key"]:
        raise LipcapError(f"{task['template']}: the template changed while the take was being registered; run again")
    fit = RegisterOptions.from_dict(task["options"])
    work, keys, candidates = Path(task["work"]), task["keys"], _candidates(tpl)
    hidden = np.setdiff1d(np.arange(len(tpl.vertices)), candidates)  # never a closest-point term: the inner mouth
    X, out = task["start"], []
    # the frame before, whose result X is, and its articulated shape (False: not worked out here yet)
    before, before_rest = task.get("before"), False
    for i, fr in enumerate(task["frames"]):
        f, P3, curve = fr["frame"], fr["P3"], fr["curve"]
        if i == 0:
            key, why = fr["key"], fr["why"]
        else:  # depends on the frame before it, fitted here: its key holds that frame's result
            key = frame_key(settings=keys["settings"], template=keys["template"], rig=keys["rig"],
                            surface=fr["surface_key"], observations=array_digest(P3, curve), previous=array_digest(X),
                            stiffness_scale=fr["stiffness_scale"])
            why, reused = ("redo", None) if task.get("redo") else _work_state(work, f, key, tpl.vertices.shape)
            if why is None:
                X, info = reused
                out.append({"frame": f, "why": None, "info": info})
                before, before_rest = fr, False
                continue
        st = _frame_start(tpl, fr, fit, task["ir"], candidates, X)
        rest = st["rest"]
        # the articulated shape is the rest shape, so its jaw and lips are not pulled back to the template's, and
        # the start, unless the fit starts from the previous result (start=previous): that result, moved as the
        # articulated shape moved since the frame before, with the vertices no data term may hold (the inner
        # mouth, anything not skin) put back on this frame's own shape, so that nothing accumulates along a run;
        # the same rest shape and weights from another start (bench register's seam_rms_mm measures the difference)
        if X is None:
            start = rest if rest is not None else st["posed"] if st["posed"] is not None else tpl.vertices.copy()
        else:
            start = X
            if rest is not None and before is not None:
                if before_rest is False:
                    before_rest = _frame_start(tpl, before, fit, task["ir"], candidates, None)["rest"]
                if before_rest is not None:
                    start = X + (rest - before_rest)
                    start[hidden] = rest[hidden]
        X, info = _fit_frame(tpl, start, st["sv"], st["sn"], P3, curve, st["dv"], fit, rest=rest, tree=st["tree"],
                             scale=fr["stiffness_scale"])
        if st["articulation"] is not None:
            info["articulation"] = st["articulation"]
        save_npy(Take.work_frame(work, f), X)
        save_json(Take.work_frame(work, f, ".json"), {"key": key, "info": info})  # last: the frame is finished
        out.append({"frame": f, "why": why, "info": info})
        before, before_rest = fr, rest
    return out


def _frame_start(tpl: Template, fr: dict, fit: RegisterOptions, ir: list, candidates: np.ndarray, X) -> dict:
    """What a frame's dense fit needs besides its start: its surface, its seen skin and its articulated shape.

    ``fr`` is one of :func:`fit_segment`'s frames; ``X`` the previous frame's
    result (or None), which only judges visibility where the frame's markers
    cannot pose the template. Returns ``sv``, ``sn``, ``tree`` (of ``sv``),
    ``dv`` (the data vertices), ``posed`` (the template posed rigidly by the
    markers, or None), ``rest`` (the articulated shape, or None) and
    ``articulation`` (its figures, or None).
    """
    P3, curve = fr["P3"], fr["curve"]
    pose = _rigid_pose(tpl, P3)
    posed = pose if fit.use_markers else None
    sv, _, sn = _read_surface(Path(fr["surface"]))
    tree = cKDTree(sv)  # for the articulation and the dense fit alike
    seen_from = pose if pose is not None else (X if X is not None else tpl.vertices)
    dv = _data_vertices(tpl, seen_from, ir, candidates, fit.facing_cos)
    rest = art_info = None
    if posed is not None and fit.articulate and tpl.articulation is not None:
        from registration.articulate import fit_articulation

        Rp, tp, used = _rigid_transform(tpl, P3, skull_only=True)
        refined = None
        if fit.refine_pose:
            Rp, tp, refined = _refined_pose(tpl, Rp, tp, used, P3, dv, sv, sn, tree, fit.pose_surface_weight)
        rest, art_info = fit_articulation(tpl, tpl.vertices @ Rp.T + tp, Rp, tp, P3, curve, sv, sn,
                                          data_vertices=dv, bound=fit.articulation_bound, tree=tree)
        if refined is not None:
            art_info["pose_refinement"] = refined
    return {"sv": sv, "sn": sn, "tree": tree, "dv": dv, "posed": posed, "rest": rest, "articulation": art_info}


_TASK_TEMPLATE: dict = {}


def _task_template(path) -> tuple[Template, str]:
    """A fit task's template and its key, read once per process while its files stay as they were.

    Each anchored frame is a task of its own: reading the template for each
    would cost a frame 9 ms of its 0.4 s. The files' sizes and modification
    times, checked on every call, tell a changed template."""
    root = Path(path)
    stamp = tuple(sorted((p.relative_to(root).as_posix(), *(file_key(p) or ())) for p in root.rglob("*")
                         if p.is_file()))
    hit = _TASK_TEMPLATE.get(str(root))
    if hit is not None and hit[0] == stamp:
        return hit[1], hit[2]
    tpl = read_template(root)
    key = _template_key(tpl)
    _TASK_TEMPLATE.clear()
    _TASK_TEMPLATE[str(root)] = (stamp, tpl, key)
    return tpl, key


def _candidates(tpl: Template) -> np.ndarray:
    """The vertices that may get a closest-point term: the skin, less the inner mouth cavity the IR pairs never see."""
    skin = tpl.groups.get("skin")
    excluded = tpl.groups.get("cavity", np.zeros(0, int))
    return np.setdiff1d(skin if skin is not None else np.arange(len(tpl.vertices)), excluded)


def _register_frames(tpl: Template, template_dir: Path, frames, surf_dir: Path, colour, ir, tracked, work: Path,
                     keys: dict, fit: RegisterOptions, *, executor, progress: bool, redo: bool = False):
    """Steps 3 to 5 for every frame (lift, visibility, fit) through ``executor``, reusing the frames whose key holds.

    The frames are lifted one task each. A frame started from the template
    posed by its own markers (an anchored frame) does not depend on the one
    before it; any other (too few markers, ``start=previous``, geometry
    only) starts from the previous frame's result. So the frames to fit
    split into runs, each an anchored frame (or the first) and the dependent
    frames after it, fitted in order in one task (:func:`fit_segment`);
    runs are independent, and the result is the same whatever the executor.
    """
    with step("lifting"):
        lifts = run_tasks(lift_frame, [
            {"surface": str(surf_dir / frame_file(f, ".ply")), "cameras": colour,
             "uv": {c.name: tracked[c.name][0][k] for c in colour},
             "contours": {c.name: tracked[c.name][1][k] for c in colour},
             "n_markers": len(tpl.points), "agree_mm": fit.lift_agree_mm} for k, f in enumerate(frames)],
            executor=executor, desc="lift", progress=progress)
        raise_first_failure(lifts, lambda t, n: f"{t['surface']}: lifting the markers failed ({n} frame(s) failed)")
    markers3d = np.full((len(frames), len(tpl.ids), 3), np.nan)
    tally, stats, tasks = ResumeTally(), [None] * len(frames), []
    index = {f: k for k, f in enumerate(frames)}
    # the previous frame's result where known here; the task fitting the previous frame; the previous frame
    X, run, previous_entry = None, None, None
    for k, f in enumerate(frames):
        lifted = lifts[k][1]
        P3, curve = lifted["P3"], lifted["curve"]
        markers3d[k, tpl.points] = P3
        # a frame started from the template posed by its own markers does not depend on the previous one;
        # the geometry-only baseline (and a frame with too few markers) starts from the previous result
        anchored = fit.use_markers and fit.start == "template" and _rigid_transform(tpl, P3) is not None
        from_previous = k > 0 and not anchored
        entry = {"frame": f, "surface": str(surf_dir / frame_file(f, ".ply")), "surface_key": lifted["surface_key"],
                 "P3": P3, "curve": curve,
                 "stiffness_scale": stiffness_scale(surface_noise(surf_dir / frame_file(f, ".json")),
                                                    fit.noise_reference_mm)}
        before, previous_entry = previous_entry, entry
        if from_previous and run is not None:  # its start is fitted in that task: its key is known only there
            run["frames"].append(entry)
            continue
        key = frame_key(settings=keys["settings"], template=keys["template"], rig=keys["rig"],
                        surface=lifted["surface_key"], observations=array_digest(P3, curve),
                        previous=array_digest(X) if from_previous else None, stiffness_scale=entry["stiffness_scale"])
        why, reused = ("redo", None) if redo else _work_state(work, f, key, tpl.vertices.shape)
        if why is None:
            tally.add(None)
            X, stats[k] = reused
            run = None
            continue
        run = {"template": str(template_dir), "template_key": keys["template"], "work": str(work), "ir": ir, "redo": redo,
               "options": keys["settings"], "keys": keys, "start": X if from_previous else None,
               "before": before if from_previous else None, "frames": [{**entry, "key": key, "why": why}]}
        tasks.append(run)
        X = None
    with step("solve"):
        results = run_tasks(fit_segment, tasks, executor=executor, desc="register", progress=progress)
        raise_first_failure(results, lambda t, n: f"{t['frames'][0]['surface']}: registration failed "
                                                  f"({n} run(s) of frames failed)")
    for _, res, _ in results:
        for r in res:
            tally.add(r["why"])
            stats[index[r["frame"]]] = r["info"]
    return stats, markers3d, tally


def _write_sequence(take: Path, out: Path, tpl: Template, frames, work: Path, markers3d, tally, overwrite: bool,
                    rig_path: Path, options: RegisterOptions) -> None:
    """Step 6: the registered mesh sequence from the finished frames, published whole, with the take's phones."""
    ws = Take(take)
    take_meta = load_json(ws.take_json) if ws.take_json.is_file() else {}
    fps = float(take_meta.get("fps", 60.0))
    sid = (take_meta.get("sentences") or [take.name])[0]
    phn = ws.phones(sid)
    meta = {"source": str(take), "stage": "registration", "rig": str(rig_path), "resume": tally.as_dict(),
            "options": options.to_dict()}
    with MeshSequenceWriter(out, tpl.faces, tpl.groups, fps=fps, meta=meta, overwrite=overwrite) as w:
        w.begin_sentence(sid, phones=read_phn(phn) if phn.is_file() else ())
        for k, f in enumerate(frames):
            w.append(load_npy(Take.work_frame(work, f)), take_frame=np.int32(f), markers_3d=markers3d[k].astype(np.float32))
    # every sentence of the take with its phones, for the manifold
    attach_label_folder(out, ws.phones_dir, fps=fps, order=take_meta.get("sentences"), frame_numbers=frames)


def _work_state(work: Path, frame: int, key: dict, shape):
    """``(reason, None)`` if frame ``frame`` must be (re)done, else ``(None, (X, info))`` from its work files."""
    npy, js = Take.work_frame(work, frame), Take.work_frame(work, frame, ".json")
    if not (npy.is_file() and js.is_file()):
        return "new", None
    try:
        rec = load_json(js)
    except LipcapError:
        return "missing", None
    why = stale_reason(rec.get("key") if isinstance(rec, dict) else None, key)
    if why is not None:
        return why, None
    try:
        X = load_npy(npy)
    except LipcapError:
        return "missing", None
    if X.shape != tuple(shape) or not np.isfinite(X).all():
        return "missing", None
    return None, (X, rec.get("info", {}))


def register(sub) -> None:
    """Add ``lipcap register``."""
    p = sub.add_parser("register", help="track the markers and register the template to every reconstructed frame",
                       description="Track the blue markers in the colour cameras with stable identities, lift them onto "
                                   "each frame's reconstructed surface, and register the template mesh densely to every "
                                   "frame: TAKE/registered/ (a mesh sequence in the template's topology). A frame "
                                   "finished with the same surface, markers, template, options and start (the "
                                   "previous frame's result) is reused; any other is redone.")
    p.add_argument("take", help="take folder with images/, surfaces/ and rig.yaml (unless --rig is given)")
    p.add_argument("--rig", metavar="RIG.yaml",
                   help="the rig's calibration the surfaces were reconstructed with (default TAKE/rig.yaml)")
    p.add_argument("--template", required=True, help="template folder (mesh/ + markers.json)")
    p.add_argument("-o", "--output", "--out", dest="out", help="output mesh sequence (default TAKE/registered)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a folder lipcap cannot prove it wrote, beside the files there; none of them is replaced")
    p.add_argument("--surfaces", metavar="DIR", help="the reconstructed surfaces (default TAKE/surfaces)")
    p.add_argument("--jobs", type=int, help="worker processes for marker detection, lifting and the fit")
    p.add_argument("--no-markers", action="store_true",
                   help="geometry only (a baseline); the option use_markers=false")
    p.add_argument("--frames", metavar="A:B", help="frame numbers A <= f < B (default: every reconstructed frame)")
    p.add_argument("--pattern", metavar="NAME",
                   help="colour frame file names, e.g. 'cam_{frame:04d}.png' (default: any image whose name ends in "
                        "its frame number; or images/<camera>.mp4/.mkv)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_options(p, RegisterOptions)

    def run(a):
        from lipcap.console import progress_enabled

        options = options_from_args(a, RegisterOptions, values={"use_markers": False} if a.no_markers else None)
        s = register_take(a.take, a.template, out=a.out, jobs=a.jobs, options=options, frames=a.frames,
                          pattern=a.pattern, overwrite=a.overwrite, progress=progress_enabled(a), surfaces=a.surfaces,
                          rig=a.rig)
        for w in s["warnings"]:
            log.warning(f"{w}")
        if a.json:
            print(json.dumps(s))
        else:
            why = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in s["redone"].items())
            print(f"registered {len(s['frames'])} frames to {s['out']}: {sum(s['redone'].values())} computed"
                  f"{f' ({why})' if why else ''}, {s['reused']} finished frame(s) reused")
        return 0

    p.set_defaults(func=run)
