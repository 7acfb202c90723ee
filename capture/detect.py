"""Calibration-board detection: ChArUco boards and plain chessboards.

Every detection is a set of board corner ids (indices into
:meth:`lipcap.board.BoardSpec.object_points`) and their sub-pixel image
positions. ChArUco boards may be partly out of view; a chessboard must be
seen whole.

Detection is tuned for real photographs as well as renders: images are read
in any bit depth, ArUco thresholding is adaptive over several window sizes,
and a view that fails on the raw image is retried after local contrast
equalisation (CLAHE), which rescues uneven lighting.
"""

from __future__ import annotations

import warnings
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lipcap.atomic import atomic_path
from lipcap.board import BoardSpec, parse_board
from lipcap.errors import LipcapError
from lipcap.frames import VIDEO_SUFFIXES, frame_number, list_frames, read_frame
from lipcap.parallel import raise_first_failure, run_tasks
from lipcap.take import frame_name

__all__ = [
    "Detection",
    "IMAGE_SUFFIXES",
    "read_gray",
    "detect_board",
    "detect_file",
    "find_camera_images",
    "view_name",
    "detect_session",
    "marker_hint",
    "GIVE_UP_AFTER",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


@dataclass
class Detection:
    """The board corners found in one image.

    Attributes
    ----------
    camera, view : str
        Camera name (its folder) and view name (:func:`view_name`: the frame
        number in the file name, so that ``camA_000003.png`` and
        ``camB_000003.png`` are one board pose; the stem where the name has
        no number).
    path : str
        The image file.
    size : (int, int)
        Image (width, height) in pixels.
    ids : ndarray [M] int32
        Board corner ids, rows of ``BoardSpec.object_points()``.
    corners : ndarray [M, 2] float64
        Corner positions, pixels (OpenCV convention: pixel centres at integers).
    note : str
        Why nothing was found (empty when corners were found).
    """

    camera: str
    view: str
    path: str
    size: tuple[int, int]
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    corners: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    note: str = ""

    @property
    def found(self) -> bool:
        return len(self.ids) > 0


def read_gray(path) -> np.ndarray:
    """Read an image as 8-bit greyscale (16-bit images are rescaled to their range).

    A photo's EXIF orientation tag is ignored: calibration is of the sensor's
    own pixel grid, which a rotation for display would change. Files are read
    by :func:`lipcap.frames.read_frame` (PNG, JPEG, TIFF at 8 or 16 bit).
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    img = read_frame(path)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = img.astype(np.float64)
        lo, hi = np.percentile(img, [0.1, 99.9])
        img = np.clip((img - lo) * (255.0 / max(hi - lo, 1e-9)), 0, 255).astype(np.uint8)
    return img


def _charuco_detector(board: BoardSpec):
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    params = cv2.aruco.DetectorParameters()
    # Several adaptive-threshold windows: small for distant boards, large for
    # close-ups and blur; OpenCV's defaults stop at 23 px.
    params.adaptiveThreshWinSizeMin = 3
    params.adaptiveThreshWinSizeMax = 53
    params.adaptiveThreshWinSizeStep = 10
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE  # charuco corners are refined themselves
    cp = cv2.aruco.CharucoParameters()
    cp.tryRefineMarkers = True  # recover markers missed at the first pass from the board layout
    cp.minMarkers = 2  # a corner counts only when both neighbouring markers agree
    return cv2.aruco.CharucoDetector(board.cv2_board(), cp, params)


def _detect_charuco(gray, board: BoardSpec):
    det = _charuco_detector(board)
    corners, ids, mcorners, mids = det.detectBoard(gray)
    n_markers = 0 if mids is None else len(mids)
    if ids is None or len(ids) == 0:
        return None, n_markers
    return (np.asarray(ids, np.int32).ravel(), np.asarray(corners, np.float64).reshape(-1, 2)), n_markers


def _marker_clearance_px(ids: np.ndarray, corners: np.ndarray, board: BoardSpec):
    """Per corner, the image distance (Chebyshev) to the nearest corner of its two markers, pixels.

    The board -> image mapping around each corner is the local derivative
    of the detected corner grid (differences to the neighbouring detected
    corners, so lens distortion is followed); a corner with no detected
    neighbour along a board axis falls back to the view's homography.
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    nxc, nyc = board.corners_shape
    grid = np.full((nyc, nxc, 2), np.nan)
    grid[ids // nxc, ids % nxc] = corners
    s = board.square_mm
    pad_x = np.full((nyc, 1, 2), np.nan)
    pad_y = np.full((1, nxc, 2), np.nan)
    step_x = np.diff(grid, axis=1) / s  # px per mm along board x, between neighbours
    step_y = np.diff(grid, axis=0) / s
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # corners with no neighbour: all-NaN means
        jx = np.nanmean(np.stack([np.concatenate([pad_x, step_x], 1), np.concatenate([step_x, pad_x], 1)]), axis=0)
        jy = np.nanmean(np.stack([np.concatenate([pad_y, step_y], 0), np.concatenate([step_y, pad_y], 0)]), axis=0)
    jx, jy = jx[ids // nxc, ids % nxc], jy[ids // nxc, ids % nxc]
    missing = ~(np.isfinite(jx).all(1) & np.isfinite(jy).all(1))
    if missing.any():
        obj = board.object_points()[ids, :2]
        H, _ = cv2.findHomography(obj, corners)
        if H is None:
            return None
        h = 1e-3 * s
        m = np.nonzero(missing)[0]
        p = obj[m]
        q = cv2.perspectiveTransform(np.concatenate([p, p + [h, 0.0], p + [0.0, h]]).reshape(-1, 1, 2), H).reshape(3, -1, 2)
        jx[m], jy[m] = (q[1] - q[0]) / h, (q[2] - q[0]) / h
    gap = 0.5 * (board.square_mm - board.marker_mm)
    d = [np.abs(jx * a + jy * b).max(axis=1) for a in (-gap, gap) for b in (-gap, gap)]
    return np.min(d, axis=0)


#: The second refinement may move OpenCV's corner by at most this much. On strongly blurred
#: images (Gaussian sigma 2 px) it otherwise drifts along the blurred marker edges: one
#: camera's 30 views calibrated to a whole-image distortion error of 0.75 px, 0.21 px with
#: the limit; on the rendered sessions (blur 0.7 px) the limit changes nothing.
MAX_REFINE_SHIFT_PX = 0.5


def _refine_charuco(gray, ids: np.ndarray, corners: np.ndarray, board: BoardSpec, *, margin_px: float = 1.0,
                    min_half: int = 3, max_half: int = 10, max_shift_px: float = MAX_REFINE_SHIFT_PX) -> np.ndarray:
    """Sub-pixel ChArUco corners with a refinement window that stays clear of the markers.

    Each corner's ``cv2.cornerSubPix`` half-window is the image distance
    (Chebyshev, as the window is square) from the corner to the nearest
    corner of its two markers, less ``margin_px``: a marker's edge lies only
    ``(square - marker) / 2`` from the chessboard corner, so a fixed window
    that suits a face-on board takes in marker edges on a foreshortened one
    and pulls the corner. Marker positions come from the local board -> image
    derivative of the detected corners (:func:`_marker_clearance_px`). Where that window would be
    smaller than ``min_half`` (small or distant boards), too few pixels are
    left to beat OpenCV's own refinement and its position is kept.

    Measured on rendered sessions (1280x1024, blur 0.7 px, noise): RMS error
    against the true projections 0.044 px against 0.061 px for OpenCV's own
    refinement; at 640x512 without anti-aliasing the two are equal.
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    if len(ids) < 4:
        return corners
    cheb = _marker_clearance_px(ids, corners, board)
    if cheb is None:
        return corners
    half = np.floor(cheb - margin_px).astype(int)
    use = half >= min_half
    half = np.minimum(half, max_half)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    out = corners.copy()
    for w in np.unique(half[use]):
        m = use & (half == w)
        r = cv2.cornerSubPix(gray, corners[m].astype(np.float32).reshape(-1, 1, 2), (int(w), int(w)), (-1, -1), crit)
        out[m] = r.reshape(-1, 2)
    # a corner the refinement carried far (onto another edge) keeps OpenCV's position
    far = np.linalg.norm(out - corners, axis=1) > np.minimum(0.5 * np.maximum(half, 1), max_shift_px)
    out[far] = corners[far]
    return out


def _subpix_window(corners: np.ndarray, grid: tuple[int, int]) -> int:
    """Half-window for ``cornerSubPix``: a third of the smallest corner spacing."""
    g = corners.reshape(grid[1], grid[0], 2)
    dx = np.linalg.norm(np.diff(g, axis=1), axis=-1).min() if grid[0] > 1 else np.inf
    dy = np.linalg.norm(np.diff(g, axis=0), axis=-1).min() if grid[1] > 1 else np.inf
    return int(np.clip(min(dx, dy) / 3.0, 2, 15))


def _detect_chessboard(gray, board: BoardSpec):
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    grid = board.corners_shape
    flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCornersSB(gray, grid, flags=flags)
    if not ok:
        # The classic detector copes with some cases the sector-based one
        # misses (strong perspective); it needs a sub-pixel pass of its own.
        ok, corners = cv2.findChessboardCorners(
            gray, grid, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok:
            return None
        corners = corners.reshape(-1, 2).astype(np.float32)
        w = _subpix_window(corners, grid)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
        corners = cv2.cornerSubPix(gray, corners.reshape(-1, 1, 2), (w, w), (-1, -1), crit)
    c = np.asarray(corners, np.float64).reshape(-1, 2)
    if _reversed(gray, c, board):
        c = c[::-1].copy()
    return np.arange(len(c), dtype=np.int32), c


def _reversed(gray, c, board: BoardSpec) -> bool:
    """Whether a chessboard's corners came numbered from the far end (the 180 degree ambiguity).

    With an odd number of squares along one side and an even one along the
    other, the squares beyond the first and the last inner corner differ in
    colour (the first is black on the printed pattern), so the order is
    read from the image. A symmetric board has no such clue: its first
    corner is put towards the image's top-left, and the rig calibration
    turns back any view that disagrees with the other cameras.
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    if (board.nx + board.ny) % 2 == 0:
        d = c[-1] - c[0]
        return bool(d[0] + d[1] < 0)
    obj = board.object_points()[:, :2]
    H, _ = cv2.findHomography(obj, c)
    if H is None:
        return False
    s = board.square_mm
    W, Hh = obj[:, 0].max(), obj[:, 1].max()
    off = np.stack(np.meshgrid([-0.2, 0.0, 0.2], [-0.2, 0.0, 0.2]), -1).reshape(-1, 2) * s
    first = cv2.perspectiveTransform((off + [-0.5 * s, -0.5 * s]).reshape(-1, 1, 2), H).reshape(-1, 2)
    last = cv2.perspectiveTransform((off + [W + 0.5 * s, Hh + 0.5 * s]).reshape(-1, 1, 2), H).reshape(-1, 2)

    def mean_at(p):
        p = np.clip(np.round(p).astype(int), 0, [gray.shape[1] - 1, gray.shape[0] - 1])
        return float(gray[p[:, 1], p[:, 0]].mean())

    return mean_at(first) > mean_at(last)


def detect_board(image, board: BoardSpec, *, equalise: bool = True):
    """Find the board's corners in one image.

    Parameters
    ----------
    image : ndarray [H, W] uint8
        Greyscale image.
    board : BoardSpec
        The board; ChArUco boards may be partly out of view.
    equalise : bool
        Retry with CLAHE-equalised contrast when the raw image yields
        nothing (uneven lighting in real photographs).

    Returns
    -------
    ids : ndarray [M] int32 or None
        Corner ids (rows of ``board.object_points()``); ``None`` when no board.
    corners : ndarray [M, 2] float64 or None
        Sub-pixel corner positions, pixels.
    note : str
        Why nothing was found, or ``""``.

    Notes
    -----
    ChArUco: ``cv2.aruco.CharucoDetector`` (marker detection, board-guided
    refinement of missed markers, corner interpolation and sub-pixel
    refinement), then each corner refined again with a window clear of the
    markers (:func:`_refine_charuco`). Chessboard: ``cv2.findChessboardCornersSB`` with
    ``CALIB_CB_EXHAUSTIVE | CALIB_CB_ACCURACY``, falling back to
    ``cv2.findChessboardCorners`` plus ``cv2.cornerSubPix``.
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    tries = [image]
    if equalise:
        tries.append(None)
    note = ""
    for img in tries:
        if img is None:
            img = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8)).apply(image)
        if board.kind == "charuco":
            res, n_markers = _detect_charuco(img, board)
            if res is not None and len(res[0]) >= 4:
                return res[0], _refine_charuco(image, res[0], res[1], board), ""
            note = f"{n_markers} ArUco markers of {board.dictionary} found, fewer than 4 board corners"
        else:
            res = _detect_chessboard(img, board)
            if res is not None:
                return res[0], res[1], ""
            note = f"no complete {board.nx}x{board.ny} chessboard found"
    return None, None, note


def detect_and_cache(task):
    """Picklable task: ``(path, board_spec_string, cache_dir, camera) -> dict``.

    :func:`detect_file`, then the result is cached by the worker as soon as
    it is found, so an interrupted run keeps every image already detected.
    """
    path, spec, cache, cam = task
    res = detect_file((path, spec))
    _cache_save(Path(cache), Path(path), cam, spec, res)
    return res


def detect_file(task):
    """Picklable task: ``(path, board_spec_string) -> dict`` for :func:`lipcap.parallel.run_tasks`.

    Returns ``{"size": (w, h), "ids": ndarray, "corners": ndarray, "note": str}``.
    """
    path, spec = task
    return _detect_gray(read_gray(path), parse_board(spec))


#: Long side (pixels) of the copy :func:`_looks_like_markers_only` gives ``cv2.checkChessboard``: it passes
#: most ChArUco renders at 640 x 512 (their squares are a chessboard's), some at 320, none seen at 240.
_CHECK_SIDE = 240


def _looks_like_markers_only(gray, board: BoardSpec) -> bool:
    """Whether a cheap look finds no chessboard but ArUco markers (some 0.1 s against seconds for a full search).

    ``cv2.checkChessboard`` misses some real boards, so this only ever counts
    an image towards giving up; the markers make sure the image is not a
    chessboard view the check missed.
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    scale = _CHECK_SIDE / max(gray.shape)
    small = cv2.resize(gray, (max(1, round(gray.shape[1] * scale)), max(1, round(gray.shape[0] * scale))),
                       interpolation=cv2.INTER_AREA) if scale < 1 else gray
    if cv2.checkChessboard(small, board.corners_shape):
        return False
    for name in _HINT_DICTIONARIES:  # the first dictionary that finds 4 markers settles it
        det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)),
                                      cv2.aruco.DetectorParameters())
        _, ids, _ = det.detectMarkers(gray)
        if ids is not None and len(ids) >= 4:
            return True
    return False


def probe_file(task):
    """Picklable task for a chessboard session's first images: ``(path, spec, cache or None, camera) -> dict``.

    Where :func:`_looks_like_markers_only`, a provisional "no board" (``"provisional": True``, not cached)
    that counts towards giving up; otherwise :func:`detect_file`'s result, cached when ``cache`` is given.
    """
    path, spec, cache, cam = task
    gray = read_gray(path)
    if _looks_like_markers_only(gray, parse_board(spec)):
        return {"size": (int(gray.shape[1]), int(gray.shape[0])), "ids": np.zeros(0, np.int32),
                "corners": np.zeros((0, 2)), "note": "ArUco markers and no chessboard", "provisional": True}
    res = detect_file((path, spec))  # reads the image again: milliseconds against the search's seconds
    if cache is not None:
        _cache_save(Path(cache), Path(path), cam, spec, res)
    return res


def _detect_gray(gray, board: BoardSpec) -> dict:
    ids, corners, note = detect_board(gray, board)
    size = (int(gray.shape[1]), int(gray.shape[0]))
    if ids is None:
        return {"size": size, "ids": np.zeros(0, np.int32), "corners": np.zeros((0, 2)), "note": note}
    return {"size": size, "ids": ids, "corners": corners, "note": ""}


def view_name(path, pattern_number: int | None = None) -> str:
    """The view a board image shows: its frame number as :func:`lipcap.take.frame_name` (or its stem where its name has no digit).

    Views are matched across cameras by this name, so ``camA_000003.png``,
    ``camB_3.jpg`` and ``000003.tif`` are one board pose.
    """
    n = frame_number(Path(path).name) if pattern_number is None else pattern_number
    return Path(path).stem if n is None else frame_name(n)


def _camera_views(d: Path, imgs: list[Path], pattern) -> list[Path]:
    """A camera's images in view order; two images of one view are an error naming both."""
    if pattern is not None:
        return [p for p in list_frames(d, pattern=pattern).values()]
    seen = {}
    for p in imgs:
        v = view_name(p)
        if v in seen:
            a, b = sorted([seen[v], p])
            raise LipcapError(f"{a} and {b} are both view {v.lstrip('0') or '0'} of camera {d.name}; keep one "
                              f"(or give pattern to say which files are views)")
        seen[v] = p
    # by number, then the unnumbered ones by name
    return sorted(imgs, key=lambda p: (0, frame_number(p.name), "") if frame_number(p.name) is not None else (1, 0, p.name))


def _view_names(imgs: list[Path], pattern) -> dict[Path, str]:
    if pattern is None:
        return {p: view_name(p) for p in imgs}
    return {p: view_name(p, n) for n, p in list_frames(imgs[0].parent, pattern=pattern).items()}


def find_camera_images(folder, *, exclude=(), pattern: str | None = None) -> dict[str, list[Path]]:
    """Images of each camera under ``folder``, in view order.

    ``folder`` holds one sub-folder per camera with its images
    (``<camera>/*.png``, ``.jpg``, ``.tif``, ...); a session folder whose
    images lie under ``images/`` is accepted too, and so is a folder of
    images of one camera (named after the folder). Views are matched across
    cameras by the frame number in their names (:func:`view_name`).

    Parameters
    ----------
    folder : path
    exclude : iterable of path
        Sub-folders that are not cameras (e.g. a detection cache kept in
        ``folder``). Hidden folders, calibration reports
        (``calibration.json``) and detection caches are never cameras.
    pattern : str, optional
        Image file names with the view number (``cam0_{frame:04d}.png``; see
        :func:`lipcap.frames.parse_pattern`); other files are ignored.

    Raises
    ------
    LipcapError
        When there is no such folder or no image in it, or when one camera
        folder has no images while others have: a camera left out of the
        calibration without a word would be missing from the rig; two
        images of one view in a camera.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise LipcapError(f"{folder}: no such folder")
    if (folder / "images").is_dir() and not _images(folder):
        others = [d for d in _listdir(folder) if d.is_dir() and d.name != "images" and _images(d)]
        if not others:
            folder = folder / "images"
    videos = [p for p in _listdir(folder) if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES]
    if videos:  # never a camera silently left out
        raise LipcapError(f"{videos[0]}: calibration reads board images, not video; extract the frames into "
                          f"{folder / videos[0].stem}/ (e.g. ffmpeg -i {videos[0].name} {videos[0].stem}/%06d.png)")
    skip = {Path(e).resolve() for e in exclude}
    cams, empty = {}, []
    for d in sorted(p for p in _listdir(folder) if p.is_dir() and not p.name.startswith(".")
                    and not (p / "calibration.json").is_file() and p.resolve() not in skip):
        imgs = _camera_views(d, _images(d), pattern)
        if imgs:
            cams[d.name] = imgs
        elif not _is_detection_cache(d):
            empty.append(d)
    if not cams:
        imgs = _camera_views(folder, _images(folder), pattern)
        if imgs:
            cams[folder.name] = imgs
            empty = []  # a folder of one camera's images: its sub-folders are not cameras
    if not cams:
        raise LipcapError(f"{folder}: no images found (expected {folder}/<camera>/*.png or *.jpg)")
    if empty:
        d = empty[0]
        files = [p for p in _listdir(d) if not p.name.startswith(".")]
        what = ("the folder is empty" if not files else
                f"none of its {len(files)} entries is named {pattern!r}, e.g. {sorted(files)[0].name}" if pattern is not None else
                f"none of its {len(files)} entries is a {', '.join(IMAGE_SUFFIXES[:-1])} or {IMAGE_SUFFIXES[-1]} "
                f"image, e.g. {sorted(files)[0].name}")
        more = f" (and {len(empty) - 1} more such folders)" if len(empty) > 1 else ""
        raise LipcapError(f"{d}: no board images ({what}){more}; remove the folder or add images")
    return cams


def _listdir(d: Path) -> list[Path]:
    try:
        return list(d.iterdir())
    except OSError as e:
        raise LipcapError(f"{d}: cannot be listed ({e.strerror or e})") from None


def _images(d: Path) -> list[Path]:
    return sorted(p for p in _listdir(d) if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith("."))


def _is_detection_cache(d: Path) -> bool:
    """Whether ``d`` looks like a ``--cache`` folder: ``<camera>/<image>.npz`` files."""
    return any(f.suffix == ".npz" for sub in _listdir(d) if sub.is_dir() for f in _listdir(sub))


#: a chessboard in none of a camera's first this many images stops :func:`detect_session`
GIVE_UP_AFTER = 8

#: bumped whenever detection changes, so that cached detections of an older detector are redone
_DETECTOR_VERSION = 5


def _cache_file(cache, path: Path, camera: str) -> Path:
    return Path(cache) / camera / f"{path.name}.npz"


def _cache_load(cache, path: Path, camera: str, spec: str, board: BoardSpec | None = None):
    """A cached detection of ``path`` if it was made for this board and this very file.

    An entry is the user's file as much as the image is: anything wrong with
    it (unreadable, truncated, another layout, arrays of the wrong shape or
    type, corner ids off the board) makes it a miss, and the image is
    detected again.
    """
    f = _cache_file(cache, path, camera)
    if not f.is_file():
        return None
    try:
        st = path.stat()
        with np.load(f, allow_pickle=False) as z:
            if (str(z["spec"][()]) != spec or int(z["mtime_ns"][()]) != st.st_mtime_ns or int(z["bytes"][()]) != st.st_size
                    or int(z["detector"][()]) != _DETECTOR_VERSION):
                return None
            size, ids, corners, note = z["size"], z["ids"], z["corners"], z["note"]
            n_corners = None if board is None else len(board.object_points())
            if not (size.shape == (2,) and size.dtype.kind in "iu" and (size > 0).all()
                    and ids.ndim == 1 and ids.dtype.kind in "iu" and corners.shape == (len(ids), 2)
                    and corners.dtype.kind == "f" and np.isfinite(corners).all() and note.shape == () and note.dtype.kind == "U"
                    and (n_corners is None or ((ids >= 0) & (ids < n_corners)).all())):
                return None
            return {"size": tuple(int(v) for v in size), "ids": ids.astype(np.int32),
                    "corners": corners.astype(np.float64), "note": str(note[()])}
    except (OSError, ValueError, KeyError, IndexError, TypeError, AttributeError, EOFError, MemoryError,
            zipfile.BadZipFile, zlib.error):
        return None  # unreadable or from another version: detect again


def _cache_save(cache, path: Path, camera: str, spec: str, res) -> None:
    st = path.stat()
    with atomic_path(_cache_file(cache, path, camera)) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, spec=np.array(spec), detector=np.array(_DETECTOR_VERSION, np.int64), mtime_ns=np.array(st.st_mtime_ns, np.int64), bytes=np.array(st.st_size, np.int64),
                 size=np.array(res["size"], np.int64), ids=np.asarray(res["ids"], np.int32),
                 corners=np.asarray(res["corners"], np.float64).reshape(-1, 2), note=np.array(res["note"]))


#: dictionaries tried for :func:`marker_hint`; the smaller ones of each family are prefixes of these
_HINT_DICTIONARIES = ("DICT_4X4_1000", "DICT_5X5_1000", "DICT_6X6_1000", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
                      "DICT_APRILTAG_36h11", "DICT_ARUCO_MIP_36h12")


def marker_hint(gray) -> tuple[str, int] | None:
    """The ArUco dictionary whose markers an image shows most of, if any.

    For telling a user who gave the wrong board spec what the images hold
    (about 0.4 s for a 640 x 512 image, so only when detection has failed).

    Returns
    -------
    (dictionary, count) or None
        The smallest predefined dictionary holding every id seen (OpenCV's
        ``DICT_NXN_50/100/250`` are the first markers of ``DICT_NXN_1000``),
        and the number of markers; ``None`` below 4 markers.
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    best = None
    for name in _HINT_DICTIONARIES:
        det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)),
                                      cv2.aruco.DetectorParameters())
        _, ids, _ = det.detectMarkers(gray)
        n = 0 if ids is None else len(ids)
        if n >= 4 and (best is None or n > best[1]):
            best = (name, n, int(np.max(ids)))
    if best is None:
        return None
    name, n, top = best
    if name.endswith("_1000"):
        name = name[:-4] + str(next(k for k in (50, 100, 250, 1000) if top < k))
    return name, n


def _hint(path: Path, board: BoardSpec) -> str:
    """``" (the images look like ...)"`` from the markers in one image, or ``""``."""
    try:
        found = marker_hint(read_gray(path))
    except LipcapError:
        return ""
    if found is None:
        return ""
    d, n = found
    where = f"{path.parent.name}/{path.name}"
    family = d.rsplit("_", 1)
    if family[-1] in ("50", "100", "250"):  # the ids seen fit the smallest; a board may use a larger one
        d = f"{d} or a larger {family[0].removeprefix('DICT_')} dictionary"
    if board.kind == "charuco" and d.split("_")[:2] == board.dictionary.split("_")[:2]:
        return (f" ({n} markers of {board.dictionary} in {where}: check the board's squares {board.nx}x{board.ny} "
                f"and the square and marker sides)")
    return f" (the images look like a ChArUco board: {n} ArUco markers of {d} in {where})"


def _camera_detections(cam: str, imgs: list[Path], views: dict, by_path: dict, board: BoardSpec,
                       min_views: int) -> list[Detection]:
    """One camera's detections in view order, checked: one image size, at least ``min_views`` with the board."""
    dets = []
    first = None
    for p in imgs:
        r = by_path[str(p)]
        if first is None:
            first = (p, r["size"])
        elif tuple(r["size"]) != tuple(first[1]):
            raise LipcapError(
                f"camera {cam}: {p.name} is {r['size'][0]}x{r['size'][1]} but {first[0].name} is "
                f"{first[1][0]}x{first[1][1]}; all images of one camera must have the same size")
        dets.append(Detection(cam, views[p], str(p), tuple(r["size"]), r["ids"], r["corners"], r["note"]))
    n = sum(d.found for d in dets)
    if n == 0:
        raise LipcapError(f"no board of spec {board} found in any of {len(dets)} images of camera {cam}"
                          f"{_hint(imgs[0], board)}; is the board spec right?")
    if n < min_views:
        raise LipcapError(
            f"camera {cam}: the board was found in only {n} of {len(dets)} images; at least {min_views} views are "
            f"needed (add views of the board from this camera or lower min_views)")
    return dets


def detect_session(folder, board: BoardSpec, *, jobs: int | None = None, executor=None, progress: bool = True,
                   min_views: int = 4, cache=None, give_up_after: int = GIVE_UP_AFTER,
                   pattern: str | None = None) -> dict[str, list[Detection]]:
    """Detect the board in every image of every camera.

    Parameters
    ----------
    folder : path
        See :func:`find_camera_images`.
    board : BoardSpec
    jobs, executor : see :func:`lipcap.parallel.run_tasks`.
    progress : bool
        Show a progress bar (on a terminal only).
    min_views : int
        Fewest images with a detection each camera needs.
    cache : path, optional
        Folder keeping each image's detection (``<camera>/<image>.npz``: ids,
        corners, image size, the board spec and the image's size and time
        stamp). A rerun, or a run resumed after an interruption, detects only
        the images without a valid entry; a damaged entry is detected again.
    give_up_after : int
        Chessboards: stop as soon as the first ``give_up_after`` images of a
        camera (of more) show no board; 0 looks at every image.
    pattern : str, optional
        See :func:`find_camera_images`.

    Returns
    -------
    dict camera -> list of Detection
        One entry per image (``found`` False where nothing was detected), by view name.

    Raises
    ------
    LipcapError
        No images; a camera folder without images; an unreadable image;
        images of one camera of different sizes; no board of this spec in any
        image of a camera (or in its first ``give_up_after``); fewer than
        ``min_views`` views with a detection. Where the images hold ArUco
        markers, the message says which dictionary's.

    Notes
    -----
    Looking for a chessboard in an image without one takes the detector
    longest (about 1.3 s for a 640 x 512 image of a ChArUco board against
    0.4 s to find one), so a wrong spec is caught on a few images rather
    than after all of them; and on those first images an image where
    ``cv2.checkChessboard`` on a small copy finds no board and the ArUco
    detector finds markers counts as showing none without the full search
    (about 0.1 s). Such an image is searched in full if the camera turns out
    to show the board. A ChArUco detection fails as quickly as it
    succeeds, and every image is looked at.
    """
    folder, cache = Path(folder).resolve(), cache if cache is None else Path(cache).resolve()  # absolute in the tasks
    cams = find_camera_images(folder, exclude=[cache] if cache is not None else [], pattern=pattern)
    views = {cam: _view_names(imgs, pattern) for cam, imgs in cams.items()}
    spec = str(board)
    by_path, camera_of = {}, {}
    for cam, imgs in cams.items():
        for p in imgs:
            camera_of[str(p)] = cam
            if cache is not None:
                hit = _cache_load(cache, p, cam, spec, board)
                if hit is not None:
                    by_path[str(p)] = hit
    # a camera's first images, while none of them is known to show the board
    probe = {}
    if board.kind == "chessboard" and give_up_after > 0:
        probe = {cam: [str(p) for p in imgs[:give_up_after]] for cam, imgs in cams.items() if len(imgs) > give_up_after}

    def check_probe(cam):
        done = [by_path[p] for p in probe[cam] if p in by_path]
        if any(len(r["ids"]) for r in done):
            del probe[cam]
        elif len(done) == len(probe[cam]):
            raise LipcapError(
                f"no {board} found in the first {len(done)} images of camera {cam} ({Path(probe[cam][0]).parent}); is the board spec "
                f"right?{_hint(Path(probe[cam][0]), board)} (to look at every image, give give_up_after=0)")

    def on_result(i, task, res, exc):
        if exc is None:
            by_path[task[0]] = res
            if camera_of[task[0]] in probe:
                check_probe(camera_of[task[0]])

    for cam in list(probe):  # decided by the cache alone
        check_probe(cam)
    # the first images first, with a cheap look that can count an image of markers as showing no chessboard
    first_tasks = [(p, spec, None if cache is None else str(cache), cam) for cam in probe for p in probe[cam]
             if p not in by_path]
    if first_tasks:
        results = run_tasks(probe_file, first_tasks, executor=executor, jobs=jobs, desc="detect board (first images)",
                            progress=progress, on_result=on_result)
        raise_first_failure(results, lambda task, n: f"{task[0]}: board detection failed")
        # the camera shows the board after all: its provisional images get the full search
        for p in [p for p, r in by_path.items() if r.get("provisional")]:
            del by_path[p]
    tasks = [(str(p), spec) if cache is None else (str(p), spec, str(cache), cam)
             for cam, imgs in cams.items() for p in imgs if str(p) not in by_path]
    fn = detect_file if cache is None else detect_and_cache
    results = run_tasks(fn, tasks, executor=executor, jobs=jobs, desc="detect board", progress=progress,
                        on_result=on_result) if tasks else []
    by_path.update((task[0], res) for task, res, exc in results if exc is None)  # (cached by the worker)
    # the others are cached already, so a rerun resumes
    raise_first_failure(results, lambda task, n: f"{task[0]}: board detection failed")
    return {cam: _camera_detections(cam, imgs, views[cam], by_path, board, min_views) for cam, imgs in cams.items()}
