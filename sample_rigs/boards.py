"""Rendered calibration-board sessions with exact truth.

A planar board (ChArUco or chessboard, :mod:`lipcap.board`) is moved and
tilted through the rig's working volume; every camera images every view.
Each pixel is rendered exactly: ``s x s`` sub-pixel samples are traced back
through the OpenCV lens model (:func:`sample_rigs.render.undistort_normalised`),
intersected analytically with the board plane and looked up in a high-
resolution texture of the printed pattern (bilinear, so an edge's 50 % level
lies exactly on the printed edge), then box-filtered.

Session layout (see ``docs/take.md``; paths from :class:`lipcap.take.BoardSession`)::

    DIR/board.txt                     the board spec as printed on it, for ``lipcap calibrate --board @DIR/board.txt``
    DIR/images/<camera>/<view>.png
    DIR/truth/rig.yaml                the true calibration
    DIR/truth/board_poses.npy         [N, 4, 4] float64, board -> rig (mm)
    DIR/truth/corners/<camera>.npy    [N, C, 2] float64 true corner projections, NaN if unseen
    DIR/truth/session.json            views, seed, sizes, supersampling, sensor settings, pose plan

Board poses: by default a *covering* session (:func:`covering_poses`), shot
the way calibration guides ask: a few face-on-to-tilted views that every
camera sees whole, then views chosen one by one to bring board corners into
the image areas of every camera still least covered, its image corners
first, each board tilted and seen by no camera more obliquely than the
calibration accepts. ``poses="random"`` gives the older random walk through
the working volume (:func:`board_poses`).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from lipcap.atomic import atomic_path, load_json, load_npy, save_json, save_npy, save_text
from lipcap.board import DEFAULT_CHARUCO, DEFAULT_CHESSBOARD, BoardSpec, parse_board
from lipcap.errors import LipcapError
from lipcap.parallel import raise_first_failure, run_tasks
from lipcap.rigfile import Camera, Rig, read_rig, write_rig
from lipcap.take import BoardSession
from sample_rigs.render import pixel_grid, undistort_normalised
from sample_rigs.rig import TARGET, default_rig
from sample_rigs.sensor import Sensor

__all__ = [
    "board_poses",
    "covering_poses",
    "detectable_corners",
    "true_corners",
    "render_board_view",
    "render_board_session",
    "TEXTURE_PX_PER_MM",
]

#: resolution of the board texture (about 5 texels per image pixel at full size)
TEXTURE_PX_PER_MM = 20.0
#: board albedo of the printed black and white
BLACK, WHITE = 0.05, 0.85


def _margin_mm(spec: BoardSpec) -> float:
    # a white border one square wide (OpenCV's chessboard detector needs a quiet zone)
    return spec.square_mm


@functools.lru_cache(maxsize=4)
def _texture(spec_str: str, ppm: float):
    spec = parse_board(spec_str)
    m = _margin_mm(spec)
    img = spec.pattern_image(ppm, m).astype(np.float32) / 255.0
    return BLACK + (WHITE - BLACK) * img, m


@functools.lru_cache(maxsize=16)
def _mip(spec_str: str, level: int):
    """Texture mip level: 2x2 box averages of the level below (texel edges stay aligned)."""
    if level == 0:
        return _texture(spec_str, TEXTURE_PX_PER_MM)[0]
    a = _mip(spec_str, level - 1)
    h, w = a.shape[0] // 2 * 2, a.shape[1] // 2 * 2
    a = a[:h, :w]
    return 0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2])


def _rot(axis, deg):
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def board_poses(n: int, spec: BoardSpec, *, seed: int = 0, out_of_frame: float = 0.2) -> np.ndarray:
    """Board -> rig poses [n, 4, 4] moving the board through the working volume.

    Parameters
    ----------
    n : int
        Number of views.
    spec : BoardSpec
    seed : int
    out_of_frame : float
        Fraction of views pushed towards the edge of the field so that the
        board is partly out of frame.

    Notes
    -----
    The board's centre is drawn in a box of 160 x 140 x 160 mm around the
    rig's target (the middle of the face) and in front of it, its printed side facing the
    cameras (+z) with tilts about x and y of up to +/-35 degrees and a roll
    of up to +/-25 degrees. Board z points into the board (OpenCV).
    """
    rng = np.random.default_rng(seed)
    w, h = spec.size_mm
    ox, oy = spec.pattern_origin_mm
    centre_b = np.array([w / 2 - ox, h / 2 - oy, 0.0])
    base = np.diag([1.0, -1.0, -1.0])  # board x -> rig x, board y -> rig down, board z -> into the face
    poses = np.zeros((n, 4, 4))
    for i in range(n):
        c = TARGET + np.array([rng.uniform(-80, 80), rng.uniform(-70, 70), rng.uniform(-20, 140)])
        if rng.random() < out_of_frame:
            ax = rng.integers(2)
            c[ax] = TARGET[ax] + np.sign(rng.uniform(-1, 1)) * (rng.uniform(120, 170) if ax == 0 else rng.uniform(110, 150))
        R = _rot(2, rng.uniform(-25, 25)) @ _rot(1, rng.uniform(-35, 35)) @ _rot(0, rng.uniform(-35, 35)) @ base
        poses[i, :3, :3] = R
        poses[i, :3, 3] = c - R @ centre_b
        poses[i, 3, 3] = 1
    return poses


def _project_board(camera: Camera, spec: BoardSpec, poses: np.ndarray, *, offset=(0.0, 0.0), pad: float = 0.5) -> np.ndarray:
    """Image positions [P, C, 2] of the board corners (shifted by ``offset`` mm on the board) for poses [P, 4, 4].

    NaN where a point is outside ``[-pad, W - 1 + pad] x [-pad, H - 1 + pad]``,
    behind the camera, on a board facing away from it, or where the lens model
    folds back. Vectorised over poses.
    """
    obj = spec.object_points() + [offset[0], offset[1], 0.0]
    poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    X = np.einsum("pij,cj->pci", poses[:, :3, :3], obj) + poses[:, None, :3, 3]
    Xf = X.reshape(-1, 3)
    uv = camera.project(Xf)
    xc = Xf @ camera.R.T + camera.t
    w, h = camera.size
    ok = ((xc[:, 2] > 1e-6) & (uv[:, 0] >= -pad) & (uv[:, 0] <= w - 1 + pad)
          & (uv[:, 1] >= -pad) & (uv[:, 1] <= h - 1 + pad))
    # printed side towards the camera: board z (into the board) points away from the camera
    n = np.repeat(poses[:, :3, 2], len(obj), axis=0)
    ok &= np.einsum("ni,ni->n", Xf - camera.centre, n) > 0
    pin = xc[:, :2] / np.where(xc[:, 2:3] > 1e-6, xc[:, 2:3], 1.0)
    back = np.full_like(pin, np.inf)
    back[ok] = undistort_normalised(uv[ok], camera)
    ok &= np.linalg.norm(back - pin, axis=1) < 1e-6
    uv[~ok] = np.nan
    return uv.reshape(len(poses), len(obj), 2)


def _obliquity_deg(camera: Camera, spec: BoardSpec, poses: np.ndarray) -> np.ndarray:
    poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    centre = poses[:, :3, :3] @ spec.object_points().mean(0) + poses[:, :3, 3]
    los = centre - camera.centre
    c = np.abs(np.einsum("pi,pi->p", los, poses[:, :3, 2])) / np.maximum(np.linalg.norm(los, axis=1), 1e-12)
    return np.degrees(np.arccos(np.minimum(c, 1.0)))


def view_obliquity_deg(camera: Camera, spec: BoardSpec, pose) -> float:
    """Angle between the board's normal and the camera's line of sight to its centre, degrees (0 = face-on)."""
    return float(_obliquity_deg(camera, spec, pose)[0])


def _detectable(camera, spec, poses, uv, max_obliquity_deg, border_squares):
    ok = np.isfinite(uv[..., 0])
    ok &= (_obliquity_deg(camera, spec, poses) <= max_obliquity_deg)[:, None]
    d = border_squares * spec.square_mm
    for dx in (-d, d):
        for dy in (-d, d):
            ok &= np.isfinite(_project_board(camera, spec, poses, offset=(dx, dy), pad=0.0)[..., 0])
    return ok


def detectable_corners(camera: Camera, spec: BoardSpec, pose, *, max_obliquity_deg: float = 58.0,
                       border_squares: float = 0.5) -> np.ndarray:
    """Which board corners [C] bool a detector can be expected to find in this camera's image.

    A corner counts when it is seen (:func:`true_corners`) with the board
    around it, ``border_squares`` of a square each way, in the image too,
    and the board is seen no more than ``max_obliquity_deg`` from face-on.
    On rendered sessions this model agrees with the ChArUco detector on all
    but 1 in 10 000 detected corners (it misses about 7 % of them, all in
    strongly oblique or dim views).
    """
    pose = np.asarray(pose, np.float64)[None]
    return _detectable(camera, spec, pose, _project_board(camera, spec, pose), max_obliquity_deg, border_squares)[0]


def _random_poses(rng, m, centre_b, base, *, box, tilt_deg, roll_deg):
    u = rng.uniform(-1.0, 1.0, (m, 6))
    c = TARGET + np.c_[box[0] * u[:, 0], box[1] * u[:, 1], box[2] + (box[3] - box[2]) * (u[:, 2] + 1) / 2]
    T = np.zeros((m, 4, 4))
    for i in range(m):
        R = _rot(2, roll_deg * u[i, 3]) @ _rot(1, tilt_deg * u[i, 4]) @ _rot(0, tilt_deg * u[i, 5]) @ base
        T[i, :3, :3] = R
        T[i, :3, 3] = c[i] - R @ centre_b
        T[i, 3, 3] = 1.0
    return T


def covering_poses(n: int, spec: BoardSpec, rig: Rig, *, seed: int = 0, pool: int = 800, grid=(8, 6),
                   anchors: int | None = None, min_corners: int = 12, max_obliquity_deg: float = 58.0,
                   tilt_deg: float = 45.0, roll_deg: float = 30.0) -> np.ndarray:
    """Board -> rig poses [n, 4, 4] that cover every camera's image, its corners included.

    Parameters
    ----------
    n : int
        Number of views.
    spec : BoardSpec
    rig : lipcap.rigfile.Rig
        The cameras to cover.
    seed : int
    pool : int
        Candidate poses drawn at random, of which ``n`` are chosen.
    grid : (int, int)
        Coverage cells across and down each image.
    anchors : int, optional
        Views every camera sees whole that come first (default ``n // 5``,
        at least 1), chosen to differ most in orientation.
    min_corners : int
        Fewest detectable corners for a view to count in a camera.
    max_obliquity_deg : float
        No camera that sees a candidate may see it more obliquely than this
        (the calibration rejects views beyond 60 degrees:
        :func:`capture.intrinsics.calibrate_intrinsics`).
    tilt_deg, roll_deg : float
        Largest tilts about the board's x and y axes, and roll about its normal.

    Returns
    -------
    ndarray [n, 4, 4]
        Board -> rig (mm), anchors first.

    Notes
    -----
    Candidates are centred in a 460 x 380 x 240 mm box around the rig's
    target, from 40 mm behind it to 200 mm in front, so that boards reach
    beyond every image edge. Each candidate's detectable corners
    (:func:`detectable_corners`) are binned into ``grid`` cells per camera;
    after the anchors, views are picked greedily by the gain in
    ``sum w_cell sqrt(count)`` over all cameras and cells (diminishing
    returns, so that every cell fills before any one is crowded), with
    border cells weighted 2 and the four image corners 3: the corners are
    where a lens model otherwise extrapolates. This is a coverage-driven
    next-best-view choice in the spirit of [1]_.

    References
    ----------
    .. [1] P. Rojtberg, A. Kuijper, "Efficient pose selection for
       interactive camera calibration", IEEE ISMAR 2018.
    """
    if n < 1:
        raise ValueError(f"n must be at least 1, not {n}")
    rng = np.random.default_rng(seed)
    w, h = spec.size_mm
    ox, oy = spec.pattern_origin_mm
    centre_b = np.array([w / 2 - ox, h / 2 - oy, 0.0])
    base = np.diag([1.0, -1.0, -1.0])
    cams = list(rig.cameras.values())
    gx, gy = grid
    cands, occ, whole = [], [], []
    while sum(len(c) for c in cands) < pool:
        T = _random_poses(rng, pool, centre_b, base, box=(230.0, 190.0, -40.0, 200.0), tilt_deg=tilt_deg,
                          roll_deg=roll_deg)
        valid = np.ones(len(T), bool)
        uvs = []
        for cam in cams:
            uv = _project_board(cam, spec, T)
            # a camera that sees the board at all must see it no more obliquely than the calibration accepts
            valid &= ~(np.isfinite(uv[..., 0]).any(1) & (_obliquity_deg(cam, spec, T) > max_obliquity_deg))
            uvs.append(uv)
        T = T[valid]
        o = np.zeros((len(T), len(cams), gy, gx))
        full = np.ones(len(T), bool)
        for j, cam in enumerate(cams):
            uv = uvs[j][valid]
            ok = _detectable(cam, spec, T, uv, max_obliquity_deg, 0.5)
            full &= ok.all(1)
            ok &= (ok.sum(1) >= min_corners)[:, None]
            p, k = np.nonzero(ok)
            cw, ch = cam.size
            np.add.at(o, (p, j, np.clip((uv[p, k, 1] * gy / ch).astype(int), 0, gy - 1),
                          np.clip((uv[p, k, 0] * gx / cw).astype(int), 0, gx - 1)), 1.0)
        seen = o.any(axis=(1, 2, 3))
        cands.append(T[seen])
        occ.append(o[seen])
        whole.append(full[seen])
    cands, occ, whole = np.concatenate(cands)[:pool], np.concatenate(occ)[:pool], np.concatenate(whole)[:pool]
    wcell = np.ones((gy, gx))
    wcell[[0, -1], :] += 1.0
    wcell[:, [0, -1]] += 1.0  # border cells 2, image corners 3
    chosen: list[int] = []
    total = np.zeros(occ.shape[1:])
    normals = cands[:, :3, 2]
    pick = np.nonzero(whole)[0]
    for _ in range(min(max(1, n // 5) if anchors is None else anchors, len(pick), n)):
        if chosen:  # the orientation furthest from those chosen
            cos = np.clip(normals[pick] @ normals[chosen].T, -1.0, 1.0)
            i = int(pick[np.argmax(np.degrees(np.arccos(cos)).min(axis=1))])
        else:  # the most face-on to the rig
            i = int(pick[np.argmax(-normals[pick, 2])])
        chosen.append(i)
        total += occ[i]
    while len(chosen) < min(n, len(cands)):
        gain = (wcell * (np.sqrt(total[None] + occ) - np.sqrt(total[None]))).sum(axis=(1, 2, 3))
        gain[chosen] = -np.inf
        i = int(np.argmax(gain))
        chosen.append(i)
        total += occ[i]
    return cands[chosen]


def true_corners(camera: Camera, spec: BoardSpec, pose) -> np.ndarray:
    """True image positions [C, 2] of ``spec.object_points()`` (distortion included).

    NaN where the corner is outside the image (``[-0.5, W - 0.5] x [-0.5, H - 0.5]``),
    behind the camera, on a board facing away from the camera, or where the
    lens model folds back (a point outside the lens's valid field).
    """
    return _project_board(camera, spec, np.asarray(pose, np.float64)[None])[0]


def render_board_view(camera: Camera, spec: BoardSpec, pose, *, supersample: int = 3, sensor=None, rng=None,
                      background: float = 0.08, chunk_rows: int = 64) -> np.ndarray:
    """Render one camera's image of the board at ``pose``.

    Parameters
    ----------
    camera : lipcap.rigfile.Camera
    spec : BoardSpec
    pose : ndarray [4, 4]
        Board -> rig (mm).
    supersample : int
        ``s x s`` samples per pixel, box-filtered.
    sensor : sample_rigs.sensor.Sensor, optional
        ``None``: the ideal linear image (float32, 0..1).
    rng : numpy.random.Generator, optional

    Returns
    -------
    ndarray [H, W] (IR) or [H, W, 3] RGB (colour)

    Notes
    -----
    Shading: a light at the camera (an on-axis ring illuminator), radiance
    ``albedo * (0.25 + 0.75 cos)``; the back of the board is dark grey. The
    texture lookup is bilinear in a mip level of the 20 texels/mm pattern
    chosen so that a texel spans about one sub-sample. The sub-samples'
    undistorted coordinates are computed once per camera and cached.
    """
    _, margin = _texture(str(spec), TEXTURE_PX_PER_MM)
    ox, oy = spec.pattern_origin_mm
    # Pre-filter (mip-map) so that a texel is at least one sub-sample wide where the board
    # is seen: bilinear lookup is then a tent filter as wide as the sample spacing, and the
    # box average of the samples is exact in the edge position (tents at the sample spacing
    # sum to one) instead of quantised to 1/supersample px.
    ext_w, ext_h = spec.size_mm
    centre = pose[:3, :3] @ np.array([ext_w / 2 - ox, ext_h / 2 - oy, 0.0]) + pose[:3, 3]
    z = max(float((camera.R @ centre + camera.t)[2]), 1.0)
    footprint_texels = z / camera.K[0, 0] / supersample * TEXTURE_PX_PER_MM
    level = max(0, int(np.ceil(np.log2(max(footprint_texels, 1e-9)))))
    tex = _mip(str(spec), level)
    ppm = TEXTURE_PX_PER_MM / 2**level
    w, h = camera.size
    img = np.empty((h, w), np.float32)
    xy = _sample_xy(camera, supersample)
    _board_kernel()(xy, camera.R, camera.centre, np.ascontiguousarray(pose[:3, :3]), np.ascontiguousarray(pose[:3, 3]),
                    tex, float(ppm), float(ox), float(oy), float(margin), float(ext_w), float(ext_h), float(background), img)
    if camera.kind == "colour":
        img = np.stack([img * 1.0, img * 0.97, img * 0.93], -1)
    img = np.clip(img, 0, 1).astype(np.float32)
    if sensor is not None:
        return sensor.apply(img, rng=rng, camera=camera)
    return img


def _camera_key(camera: Camera, supersample: int):
    return (camera.K.tobytes(), camera.dist.tobytes(), tuple(camera.size), int(supersample))


@functools.lru_cache(maxsize=1)
def _sample_xy_cached(key):
    K, dist, size, s = key
    cam = Camera("c", np.frombuffer(K).reshape(3, 3), np.frombuffer(dist), np.eye(3), np.zeros(3), size)
    xy = np.empty((size[1], size[0], s * s, 2), np.float32)
    for r0 in range(0, size[1], 128):
        r1 = min(size[1], r0 + 128)
        xy[r0:r1] = undistort_normalised(pixel_grid(size, s, rows=(r0, r1)), cam)
    xy.setflags(write=False)
    return xy


def _sample_xy(camera: Camera, supersample: int) -> np.ndarray:
    """Normalised pinhole coordinates [H, W, S, 2] float32 of every sub-sample (cached: one camera at a time)."""
    return _sample_xy_cached(_camera_key(camera, supersample))


@functools.lru_cache(maxsize=1)
def _board_kernel():
    import numba  # lazy: numba takes ~0.5 s to load and compiles the kernel; only rendering needs it

    @numba.njit(cache=True, nogil=True)
    def kernel(xy, Rc, C, Rb, tb, tex, ppm, ox, oy, margin, ext_w, ext_h, background, out):  # pragma: no cover
        # Per sub-sample: ray R^T (x, y, 1) from the camera centre, intersected with the board
        # plane, board coordinates, bilinear texel lookup, on-axis shading; box average per pixel.
        # Written by hand (one pass, no temporaries: 10x the vectorised NumPy version).
        H, W, S = xy.shape[0], xy.shape[1], xy.shape[2]
        th, tw = tex.shape
        n0, n1, n2 = Rb[0, 2], Rb[1, 2], Rb[2, 2]
        num = (tb[0] - C[0]) * n0 + (tb[1] - C[1]) * n1 + (tb[2] - C[2]) * n2
        for i in range(H):
            for j in range(W):
                acc = 0.0
                for k in range(S):
                    x = np.float64(xy[i, j, k, 0])
                    y = np.float64(xy[i, j, k, 1])
                    d0 = Rc[0, 0] * x + Rc[1, 0] * y + Rc[2, 0]
                    d1 = Rc[0, 1] * x + Rc[1, 1] * y + Rc[2, 1]
                    d2 = Rc[0, 2] * x + Rc[1, 2] * y + Rc[2, 2]
                    nd = d0 * n0 + d1 * n1 + d2 * n2
                    val = background
                    if nd != 0.0:
                        s = num / nd
                        if s > 0:
                            p0 = C[0] + d0 * s - tb[0]
                            p1 = C[1] + d1 * s - tb[1]
                            p2 = C[2] + d2 * s - tb[2]
                            bx = Rb[0, 0] * p0 + Rb[1, 0] * p1 + Rb[2, 0] * p2
                            by = Rb[0, 1] * p0 + Rb[1, 1] * p1 + Rb[2, 1] * p2
                            if -ox - margin <= bx <= ext_w - ox + margin and -oy - margin <= by <= ext_h - oy + margin:
                                if nd > 0:  # the printed side
                                    tu = (bx + ox + margin) * ppm - 0.5
                                    tv = (by + oy + margin) * ppm - 0.5
                                    u0 = int(np.floor(tu))
                                    v0 = int(np.floor(tv))
                                    fu = tu - u0
                                    fv = tv - v0
                                    ua = min(max(u0, 0), tw - 1)
                                    ub = min(max(u0 + 1, 0), tw - 1)
                                    va = min(max(v0, 0), th - 1)
                                    vb = min(max(v0 + 1, 0), th - 1)
                                    alb = ((1 - fv) * ((1 - fu) * tex[va, ua] + fu * tex[va, ub])
                                           + fv * ((1 - fu) * tex[vb, ua] + fu * tex[vb, ub]))
                                else:
                                    alb = 0.12
                                cos = abs(nd) / np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                                val = alb * (0.25 + 0.75 * cos)
                    acc += val
                out[i, j] = acc / S

    return kernel


def _write_png(path, img):
    import cv2  # lazy: OpenCV takes ~0.1 s to load

    if img.ndim == 3:
        img = img[..., ::-1]  # RGB -> BGR for OpenCV
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(img)):
            raise LipcapError(f"{path}: could not write the PNG")


def _camera_task(task):
    """Render the missing views of one camera; inputs and outputs are files under the session folder.

    One camera per task so that its sub-sample rays are computed once.
    """
    root = BoardSession(task["dir"])
    name = task["camera"]
    info = load_json(root.truth.session)
    spec = parse_board(root.board_txt.read_text().strip())
    rig = read_rig(root.truth.rig)
    poses = load_npy(root.truth.board_poses)
    sensors = {"ir": Sensor(**info["sensor"]), "colour": Sensor(**info["colour_sensor"])}
    ci = rig.names.index(name)
    cam = rig[name]
    for i in task["views"]:
        path = root.image(name, i)
        if path.exists():
            continue
        rng = np.random.default_rng([int(info["seed"]), i, ci])
        img = render_board_view(cam, spec, poses[i], supersample=int(info["supersample"]), sensor=sensors[cam.kind], rng=rng)
        _write_png(path, img)
    return name


def render_board_session(out, *, views: int = 40, board: str = "charuco", width: int = 1280, height: int = 1024,
                         seed: int = 0, sensor=None, colour_sensor=None, supersample: int = 3, jobs=None, executor=None,
                         progress: bool = True, rig: Rig | None = None, poses: str = "cover") -> Path:
    """Render a calibration-board session into ``out`` (resumable).

    Parameters
    ----------
    out : path-like
        Session folder; an unfinished session with the same settings is
        resumed (finished images are kept), one with other settings is an error.
    views : int
        Board poses.
    board : str
        ``charuco``, ``chessboard`` (the defaults of :mod:`lipcap.board`) or a full spec.
    width, height : int
        IR image size (colour cameras scale with it).
    seed : int
    sensor, colour_sensor : sample_rigs.sensor.Sensor, optional
        For the IR and the colour cameras. Default: :class:`~sample_rigs.sensor.Sensor`
        with its defaults; the colour sensor defaults to the IR one at 8 bits.
    supersample : int
    jobs, executor : parallelism over views (:func:`lipcap.parallel.run_tasks`).
    rig : lipcap.rigfile.Rig, optional
        Default :func:`sample_rigs.rig.default_rig` at ``width x height``.
    poses : {"cover", "random"}
        ``cover``: :func:`covering_poses` (boards reach every camera's image
        corners); ``random``: :func:`board_poses`.

    Returns
    -------
    Path of the session folder.
    """
    if views < 1:
        raise ValueError(f"views must be at least 1, not {views}")
    if poses not in ("cover", "random"):
        raise ValueError(f"poses must be 'cover' or 'random', not {poses!r}")
    spec = parse_board({"charuco": DEFAULT_CHARUCO, "chessboard": DEFAULT_CHESSBOARD}.get(board, board))
    sensor = Sensor() if sensor is None else sensor
    if colour_sensor is None:
        colour_sensor = Sensor(**{**sensor.to_dict(), "bits": 8})
    rig = default_rig(width, height)[0] if rig is None else rig
    out = Path(out)
    sdir = BoardSession(out)
    info = {"format": "lipcap-board-session", "version": 1, "board": str(spec), "views": int(views), "seed": int(seed),
            "supersample": int(supersample), "sensor": sensor.to_dict(), "colour_sensor": colour_sensor.to_dict(), "cameras": rig.names,
            "sizes": {n: list(c.size) for n, c in rig.cameras.items()}, "poses": poses}
    sess = sdir.truth.session
    if sess.exists():
        old = load_json(sess)
        old.setdefault("poses", "random")  # sessions from before the pose plan was recorded used the random walk
        if old != info:
            diff = sorted(k for k in set(old) | set(info) if old.get(k) != info.get(k))
            raise LipcapError(f"{out}: holds a board session with other settings ({', '.join(diff)}); set out to another folder or delete it")
    else:
        if out.exists() and any(out.iterdir()):
            raise LipcapError(f"{out}: exists and is not a board session; choose an empty or new folder")
        T = covering_poses(views, spec, rig, seed=seed) if poses == "cover" else board_poses(views, spec, seed=seed)
        # what a user reads off the printed board, in the syntax of lipcap calibrate --board
        save_text(sdir.board_txt, str(spec) + "\n")
        write_rig(sdir.truth.rig, rig, comment="true calibration of a rendered lipcap board session")
        save_npy(sdir.truth.board_poses, T)
        for name, cam in rig.cameras.items():
            save_npy(sdir.truth.corners(name), np.stack([true_corners(cam, spec, p) for p in T]))
        save_json(sess, info)  # written last: the truth is complete
    for name in rig.names:
        sdir.camera_dir(name).mkdir(parents=True, exist_ok=True)
    todo = []
    for n in rig.names:
        missing = [i for i in range(views) if not sdir.image(n, i).exists()]
        if missing:
            todo.append({"dir": str(out.resolve()), "camera": n, "views": missing})
    results = run_tasks(_camera_task, todo, executor=executor, jobs=jobs, desc="board cameras", progress=progress)
    raise_first_failure(results, lambda t, n: f"{out}: camera {t['camera']} failed to render; rerun to resume")
    return out
