"""A camera's frames: which files hold them, which frame number each is, and reading one.

Every module that needs a frame image of a take asks here; none globs
frame file names itself (the names lipcap writes are :mod:`lipcap.take`'s).

A camera's frames are either

- an image sequence in ``images/<camera>/``: PNG, JPEG or TIFF, 8 or 16 bit,
  grey or colour. The frame number is the last run of digits in the file's
  stem, zero-padded or not, after any prefix: ``000000.png``,
  ``frame_0001.png``, ``camA_000000.jpg``, ``12.tif`` and ``img-0007.jpeg``
  are frames 0, 1, 0, 12 and 7. Files of other kinds, hidden files and
  images without a digit in their stem are ignored; two images with the
  same number (``1.png`` and ``0001.png``, or ``000003.png`` and
  ``000003.jpg``) are an error naming both. A ``pattern`` such as
  ``cam0_{frame:04d}.png`` or ``{camera}_{frame}.tif`` (see
  :func:`parse_pattern`) replaces the automatic naming; or
- one video file: ``images/<camera>.mp4`` or ``.mkv``, or
  ``images/<camera>/video.mp4`` or ``.mkv``. Frame ``k`` of the video
  (counting from 0) is frame ``k`` of the take. Videos are decoded with
  imageio's ffmpeg plugin (imageio-ffmpeg's own ffmpeg binary), 16-bit
  grey streams (``gray16le``, e.g. FFV1) as 16 bit.
"""

from __future__ import annotations

import re
import string
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipcap.errors import LipcapError
from lipcap.resume import file_key
from lipcap.take import frame_file

__all__ = [
    "IMAGE_SUFFIXES",
    "VIDEO_SUFFIXES",
    "VideoFrame",
    "camera_sources",
    "camera_video",
    "frame_file_key",
    "frame_number",
    "list_frames",
    "missing_frame",
    "parse_pattern",
    "read_frame",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".mkv")
VIDEO_STEM = "video"  # images/<camera>/video.mp4
MAX_DIGITS = 9  # frame numbers stay within int32 (the registered sequence's take_frame)

_DIGITS = re.compile(r"\d+")


@dataclass(frozen=True)
class VideoFrame:
    """Frame ``index`` (from 0) of a video file."""

    video: Path
    index: int

    @property
    def name(self) -> str:
        return f"{self.video.name} frame {self.index}"

    def __str__(self) -> str:
        return f"{self.video} frame {self.index}"


def frame_number(name: str) -> int | None:
    """The frame number of an image file name: the last run of digits in its stem (None: no digit).

    Raises
    ------
    LipcapError
        When that run has more than 9 digits.
    """
    runs = _DIGITS.findall(Path(name).stem)
    if not runs:
        return None
    if len(runs[-1]) > MAX_DIGITS:
        raise LipcapError(f"{name}: frame number {runs[-1][:12]}{'...' if len(runs[-1]) > 12 else ''} has more than "
                          f"{MAX_DIGITS} digits; number the frames from 0 or give pattern")
    return int(runs[-1])


def parse_pattern(pattern: str, camera: str = "") -> re.Pattern:
    """The regular expression of a frame-name ``pattern`` for one camera's frame files.

    A pattern is a file name in Python's format syntax with one ``{frame}``
    field, which may carry an integer format (``{frame:04d}``: at least four
    digits, zero-padded) and, optionally, ``{camera}`` (the camera's name).
    ``cam0_{frame:04d}.png`` matches ``cam0_0012.png`` as frame 12;
    ``{{`` and ``}}`` are literal braces.

    Raises
    ------
    TypeError
        When ``pattern`` is not a string.
    ValueError
        On a pattern that is not of that form; the message starts with ``pattern``.
    """
    if not isinstance(pattern, str):
        raise TypeError(f"pattern must be a str, not {type(pattern).__name__}")
    what = f"pattern {pattern!r}"
    if not pattern:
        raise ValueError(f"{what}: empty pattern (give e.g. 'cam0_{{frame:04d}}.png')")
    if "/" in pattern or "\\" in pattern:
        raise ValueError(f"{what}: a file name, not a path (the camera's folder is images/<camera>/)")
    try:
        parts = list(string.Formatter().parse(pattern))
    except ValueError as e:
        raise ValueError(f"{what}: {e} (give e.g. 'cam0_{{frame:04d}}.png')") from None
    rx, frames = [], 0
    for literal, field, spec, conv in parts:
        rx.append(re.escape(literal))
        if field is None:
            continue
        if conv:
            raise ValueError(f"{what}: conversion !{conv} is not allowed")
        if field == "camera" and not spec:
            rx.append(re.escape(camera))
        elif field == "frame":
            frames += 1
            m = re.fullmatch(r"(0?)(\d*)d?", spec or "")
            if m is None:
                raise ValueError(f"{what}: {{frame:{spec}}} is not an integer format (use {{frame}} or {{frame:04d}})")
            width = int(m.group(2) or 0)
            if width > MAX_DIGITS:
                raise ValueError(f"{what}: {{frame:{spec}}} is wider than {MAX_DIGITS} digits")
            rx.append(rf"(\d{{{max(width, 1)},{MAX_DIGITS}}})" if m.group(1) else r"(\d{1,%d})" % MAX_DIGITS)
        else:
            raise ValueError(f"{what}: unknown field {{{field}{':' + spec if spec else ''}}} (only {{frame}} and {{camera}})")
    if frames != 1:
        raise ValueError(f"{what}: needs exactly one {{frame}} field, has {frames}")
    return re.compile("".join(rx))


def camera_video(camera_dir) -> Path | None:
    """The video file of a camera (``<camera>.mp4``/``.mkv`` beside its folder or ``video.*`` in it), or None.

    Raises
    ------
    LipcapError
        When a camera has more than one video.
    """
    d = Path(camera_dir)
    found = [d.with_name(d.name + s) for s in VIDEO_SUFFIXES] + [d / (VIDEO_STEM + s) for s in VIDEO_SUFFIXES]
    found = [p for p in found if p.is_file()]
    if len(found) > 1:
        raise LipcapError(f"camera {d.name}: two videos, {found[0]} and {found[1]}; keep one")
    return found[0] if found else None


def camera_sources(images_dir) -> dict[str, Path]:
    """Every camera of a take's ``images/`` folder: its name -> its folder or video file.

    Hidden entries are skipped. A camera given both as a folder and as
    ``<camera>.mp4`` is listed once (its frames are resolved by
    :func:`list_frames`, which refuses the ambiguity).
    """
    images_dir = Path(images_dir)
    out = {}
    for p in sorted(_listdir(images_dir)):
        if p.name.startswith("."):
            continue
        if p.is_dir():
            out[p.name] = p
        elif p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES:
            out.setdefault(p.stem, p)
    return out


def list_frames(camera_dir, *, pattern: str | None = None) -> dict[int, Path | VideoFrame]:
    """A camera's frames: frame number -> image file (or :class:`VideoFrame`), sorted by number.

    Parameters
    ----------
    camera_dir : path
        ``images/<camera>``: the camera's folder of images, or the folder
        beside which (or in which) its video lies.
    pattern : str, optional
        Frame file names (:func:`parse_pattern`) instead of the automatic
        naming; files that do not match are ignored. Not for videos.

    Returns
    -------
    dict int -> Path or VideoFrame
        Empty when the folder holds no frame.

    Raises
    ------
    LipcapError
        Two files with the same frame number (both named); a camera with both
        a video and images, or two videos; an unreadable video.
    ValueError
        A bad ``pattern``, or one given for a camera that is a video.
    """
    d = Path(camera_dir)
    video = camera_video(d)
    rx = parse_pattern(pattern, d.name) if pattern is not None else None
    images = {}
    if d.is_dir():
        for p in _listdir(d):
            if p.name.startswith(".") or not p.is_file():
                continue
            if rx is not None:
                m = rx.fullmatch(p.name)
                n = int(m.group(1)) if m else None
            elif p.suffix.lower() in IMAGE_SUFFIXES:
                n = frame_number(p.name)
            else:
                n = None
            if n is None:
                continue
            if n in images:
                a, b = sorted([images[n], p])
                raise LipcapError(f"{a} and {b} are both frame {n} of camera {d.name}; keep one "
                                  f"(or give pattern to say which files are frames)")
            images[n] = p
    if video is not None:
        if images:
            raise LipcapError(f"camera {d.name} has both a video ({video}) and images in {d}; keep one")
        if rx is not None:
            raise ValueError(f"pattern {pattern!r}: camera {d.name} is a video ({video}); a pattern names image files")
        return {k: VideoFrame(video, k) for k in range(_video_length(video))}
    return dict(sorted(images.items()))


def missing_frame(camera_dir, frames: dict, frame: int) -> Path:
    """The file that would hold ``frame`` of a camera whose other frames are ``frames`` (for messages).

    Named like the camera's other frames: the last run of digits of its
    nearest frame's name replaced by ``frame`` at the same width
    (:func:`lipcap.take.frame_file` when the camera has none).
    """
    d = Path(camera_dir)
    near = [v for v in frames.values() if isinstance(v, Path)]
    if not near:
        return d / frame_file(frame, ".png")
    ref = min(frames, key=lambda k: abs(k - frame))
    p = frames[ref] if isinstance(frames[ref], Path) else near[0]
    runs = list(_DIGITS.finditer(p.stem))
    if not runs:
        return d / frame_file(frame, p.suffix)
    r = runs[-1]
    width = len(r.group()) if r.group().startswith("0") or len(r.group()) > 1 else 1
    return d / f"{p.stem[:r.start()]}{frame:0{width}d}{p.stem[r.end():]}{p.suffix}"


def read_frame(frame) -> np.ndarray:
    """Read one frame as stored: 2-D grey or ``[H, W, 3]`` BGR (OpenCV's order), uint8 or uint16.

    A 32-bit float TIFF comes back as float32 (the board detector rescales
    it; the stereo matcher refuses it).

    Parameters
    ----------
    frame : path or VideoFrame
        An image file (PNG, JPEG, TIFF, ... at 8 or 16 bit; read with
        ``cv2.IMREAD_UNCHANGED``, EXIF orientation ignored) or a video frame.
        An alpha channel is dropped.

    Raises
    ------
    LipcapError
        A missing, corrupt or truncated file, or a frame past a video's end.
    """
    if isinstance(frame, VideoFrame):
        return _read_video_frame(frame)
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    path = Path(frame)
    if not path.is_file():
        raise LipcapError(f"{path}: image missing")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)  # as stored: no EXIF rotation
    if img is None or img.size == 0:
        raise LipcapError(f"{path}: not a readable image (corrupt, truncated or of an unknown kind)")
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        raise LipcapError(f"{path}: {img.dtype} pixels; images must be 8 or 16 bit")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    elif img.ndim == 3 and img.shape[2] == 4:
        img = np.ascontiguousarray(img[..., :3])
    elif img.ndim != 2 and not (img.ndim == 3 and img.shape[2] == 3):
        raise LipcapError(f"{path}: an image of shape {img.shape} (not grey or colour)")
    return img


def frame_file_key(frame) -> list:
    """What a rerun compares to tell a frame's input changed: the file's size and time stamp (and video index)."""
    if isinstance(frame, VideoFrame):
        return [*file_key(frame.video), frame.index]
    return file_key(frame)


# -- video -----------------------------------------------------------------------------------------
_LENGTHS: dict = {}


def _video_length(video: Path) -> int:
    """Number of frames of a video, counted by decoding (a container's own count is not to be trusted)."""
    import imageio_ffmpeg  # lazy: only a camera given as a video needs ffmpeg

    st = video.stat()
    key = (str(video.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _LENGTHS:
        try:
            n, _ = imageio_ffmpeg.count_frames_and_secs(str(video))
        except (RuntimeError, OSError, ValueError, IndexError) as e:
            raise LipcapError(f"{video}: not a readable video ({_first_line(e)})") from None
        if len(_LENGTHS) > 64:
            _LENGTHS.clear()
        _LENGTHS[key] = int(n)
    return _LENGTHS[key]


def _read_video_frame(frame: VideoFrame) -> np.ndarray:
    import imageio.v3 as iio  # lazy: imageio loads its plugins slowly; only videos need it

    v = frame.video
    if not v.is_file():
        raise LipcapError(f"{v}: video missing")
    try:
        pix = str(iio.immeta(v, plugin="FFMPEG").get("pix_fmt", ""))
        m = re.search(r"(\d+)(le|be)$", pix.split("(")[0])  # gray16le, yuv420p10le, rgb48le; gray, gbrp: 8 bit
        bits = int(m.group(1)) if m else 8
        img = iio.imread(v, index=int(frame.index), plugin="FFMPEG", dtype="uint16" if bits > 8 else "uint8")
    except IndexError:
        raise LipcapError(f"{frame}: the video ends before this frame") from None
    except (RuntimeError, OSError, ValueError, StopIteration) as e:
        raise LipcapError(f"{frame}: cannot be decoded ({_first_line(e)})") from None
    img = np.asarray(img)
    if img.ndim == 3 and pix.startswith("gray"):
        return np.ascontiguousarray(img[..., 0])
    return np.ascontiguousarray(img[..., ::-1]) if img.ndim == 3 else img  # RGB -> BGR, as cv2.imread


def _first_line(e: BaseException) -> str:
    s = str(e).strip()
    return s.splitlines()[0] if s else type(e).__name__


def _listdir(d: Path) -> list[Path]:
    try:
        return list(d.iterdir())
    except FileNotFoundError:
        return []
    except OSError as e:
        raise LipcapError(f"{d}: cannot be listed ({e.strerror or e})") from None
