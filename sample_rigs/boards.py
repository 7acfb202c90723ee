"""Rendered calibration-board sessions with exact truth.

A planar board (ChArUco or chessboard, :mod:`lipcap.board`) is moved and
tilted through the rig's working volume; every camera images every view.
Each pixel is rendered exactly: ``s x s`` sub-pixel samples are traced back
through the OpenCV lens model (:func:`sample_rigs.render.undistort_normalised`),
intersected analytically with the board plane and looked up in a high-
resolution texture of the printed pattern (bilinear, so an edge's 50 % level
lies exactly on the printed edge), then box-filtered.

Session layout (see ``docs/take.md``)::

    DIR/board.txt                     the board spec string
    DIR/images/<camera>/<view:06d>.png
    DIR/truth/rig.yaml                the true calibration
    DIR/truth/board_poses.npy         [N, 4, 4] float64, board -> rig (mm)
    DIR/truth/corners/<camera>.npy    [N, C, 2] float64 true corner projections, NaN if unseen
    DIR/truth/session.json            views, seed, sizes, supersampling, sensor settings
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from lipcap.atomic import atomic_path, load_json, load_npy, save_json, save_npy, save_text
from lipcap.board import BoardSpec, parse_board
from lipcap.errors import LipcapError
from lipcap.rigfile import Camera, Rig, read_rig, write_rig

__all__ = [
    "board_poses",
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
    from sample_rigs.rig import TARGET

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


def true_corners(camera: Camera, spec: BoardSpec, pose) -> np.ndarray:
    """True image positions [C, 2] of ``spec.object_points()`` (distortion included).

    NaN where the corner is outside the image (``[-0.5, W - 0.5] x [-0.5, H - 0.5]``),
    behind the camera, on a board facing away from the camera, or where the
    lens model folds back (a point outside the lens's valid field).
    """
    from sample_rigs.render import undistort_normalised

    obj = spec.object_points()
    X = obj @ pose[:3, :3].T + pose[:3, 3]
    uv = camera.project(X)
    xc = X @ camera.R.T + camera.t
    w, h = camera.size
    ok = (xc[:, 2] > 1e-6) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
    # printed side towards the camera: board z (into the board) points away from the camera
    n = pose[:3, 2]
    ok &= ((X - camera.centre) @ n) > 0
    pin = xc[:, :2] / np.where(xc[:, 2:3] > 1e-6, xc[:, 2:3], 1.0)
    back = undistort_normalised(uv, camera)
    ok &= np.linalg.norm(back - pin, axis=1) < 1e-6
    uv[~ok] = np.nan
    return uv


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
    texture lookup is ``cv2.remap`` (bilinear) in a mip level of the
    20 texels/mm pattern chosen so that a texel spans about one sub-sample.
    """
    import cv2

    from sample_rigs.render import pixel_grid, undistort_normalised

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
    R, t = pose[:3, :3], pose[:3, 3]
    n = R[:, 2]
    o = camera.centre
    img = np.empty((h, w), np.float32)
    for r0 in range(0, h, chunk_rows):
        r1 = min(h, r0 + chunk_rows)
        uv = pixel_grid((w, h), supersample, rows=(r0, r1))
        xy = undistort_normalised(uv, camera)
        d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], -1) @ camera.R  # rig directions
        nd = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            s = ((t - o) @ n) / nd
        P = o + d * s[..., None]
        b = (P - t) @ R  # board coordinates
        # texel coordinates of board point (bx, by): pattern mm + margin, times px/mm, minus half a texel
        tu = ((b[..., 0] + ox + margin) * ppm - 0.5).astype(np.float32)
        tv = ((b[..., 1] + oy + margin) * ppm - 0.5).astype(np.float32)
        on = (s > 0) & (b[..., 0] >= -ox - margin) & (b[..., 0] <= ext_w - ox + margin) & (b[..., 1] >= -oy - margin) & (b[..., 1] <= ext_h - oy + margin)
        front = nd > 0
        tu2, tv2 = tu.reshape(tu.shape[0], -1), tv.reshape(tv.shape[0], -1)
        alb = cv2.remap(tex, tu2, tv2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(tu.shape)
        alb = np.where(front, alb, 0.12)
        cos = np.abs(nd) / np.linalg.norm(d, axis=-1)
        val = np.where(on, alb * (0.25 + 0.75 * cos), background)
        img[r0:r1] = val.mean(axis=-1)
    if camera.kind == "colour":
        img = np.stack([img * 1.0, img * 0.97, img * 0.93], -1)
    img = np.clip(img, 0, 1).astype(np.float32)
    if sensor is not None:
        return sensor.apply(img, rng=rng, camera=camera)
    return img


def _write_png(path, img):
    import cv2

    if img.ndim == 3:
        img = img[..., ::-1]  # RGB -> BGR for OpenCV
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(img)):
            raise LipcapError(f"{path}: could not write the PNG")


def _view_task(task):
    """Render every camera of one view; inputs and outputs are files under the session folder."""
    from sample_rigs.sensor import Sensor

    root = Path(task["dir"])
    i = int(task["view"])
    info = load_json(root / "truth" / "session.json")
    spec = parse_board((root / "board.txt").read_text().strip())
    rig = read_rig(root / "truth" / "rig.yaml")
    pose = load_npy(root / "truth" / "board_poses.npy")[i]
    sensors = {"ir": Sensor(**info["sensor"]), "colour": Sensor(**info["colour_sensor"])}
    for ci, (name, cam) in enumerate(rig.cameras.items()):
        path = root / "images" / name / f"{i:06d}.png"
        if path.exists():
            continue
        rng = np.random.default_rng([int(info["seed"]), i, ci])
        img = render_board_view(cam, spec, pose, supersample=int(info["supersample"]), sensor=sensors[cam.kind], rng=rng)
        _write_png(path, img)
    return i


def render_board_session(out, *, views: int = 40, board: str = "charuco", width: int = 1280, height: int = 1024,
                         seed: int = 0, sensor=None, colour_sensor=None, supersample: int = 3, jobs=None, executor=None,
                         progress: bool = True, rig: Rig | None = None) -> Path:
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

    Returns
    -------
    Path of the session folder.
    """
    from lipcap.board import DEFAULT_CHARUCO, DEFAULT_CHESSBOARD
    from lipcap.parallel import run_tasks
    from sample_rigs.rig import default_rig
    from sample_rigs.sensor import Sensor

    if views < 1:
        raise LipcapError(f"--views must be at least 1, not {views}")
    spec = parse_board({"charuco": DEFAULT_CHARUCO, "chessboard": DEFAULT_CHESSBOARD}.get(board, board))
    sensor = Sensor() if sensor is None else sensor
    if colour_sensor is None:
        colour_sensor = Sensor(**{**sensor.to_dict(), "bits": 8})
    rig = default_rig(width, height)[0] if rig is None else rig
    out = Path(out)
    info = {"format": "lipcap-board-session", "version": 1, "board": str(spec), "views": int(views), "seed": int(seed),
            "supersample": int(supersample), "sensor": sensor.to_dict(), "colour_sensor": colour_sensor.to_dict(), "cameras": rig.names,
            "sizes": {n: list(c.size) for n, c in rig.cameras.items()}}
    sess = out / "truth" / "session.json"
    if sess.exists():
        old = load_json(sess)
        if old != info:
            diff = sorted(k for k in set(old) | set(info) if old.get(k) != info.get(k))
            raise LipcapError(f"{out}: holds a board session with other settings ({', '.join(diff)}); choose another --out or delete it")
    else:
        if out.exists() and any(out.iterdir()):
            raise LipcapError(f"{out}: exists and is not a board session; choose an empty or new folder")
        poses = board_poses(views, spec, seed=seed)
        save_text(out / "board.txt", str(spec) + "\n")
        write_rig(out / "truth" / "rig.yaml", rig, comment="true calibration of a rendered lipcap board session")
        save_npy(out / "truth" / "board_poses.npy", poses)
        for name, cam in rig.cameras.items():
            save_npy(out / "truth" / "corners" / f"{name}.npy", np.stack([true_corners(cam, spec, p) for p in poses]))
        save_json(sess, info)  # written last: the truth is complete
    for name in rig.names:
        (out / "images" / name).mkdir(parents=True, exist_ok=True)
    todo = [{"dir": str(out), "view": i} for i in range(views)
            if not all((out / "images" / n / f"{i:06d}.png").exists() for n in rig.names)]
    results = run_tasks(_view_task, todo, executor=executor, jobs=jobs, desc="board views", progress=progress)
    failed = [(t, e) for t, _, e in results if e is not None]
    if failed:
        t, e = failed[0]
        if isinstance(e, LipcapError):
            raise e
        raise LipcapError(f"{out}: view {t['view']} failed to render ({type(e).__name__}: {e}); rerun to resume") from e
    return out
