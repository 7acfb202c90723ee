"""Middlebury PFM disparity files (Portable Float Map), through OpenCV.

A PFM file is a text header followed by raw little- or big-endian float32
samples::

    Pf                 # one channel ("PF" for three, stored R, G, B)
    <width> <height>
    <scale>            # negative: little-endian; positive: big-endian
    <float32 * width * height, rows from the BOTTOM of the image upwards>

OpenCV's PFM codec (``cv2.imread`` / ``cv2.imwrite``) implements this
layout: it reads either byte order, flips the rows to top-first, and writes
little-endian with scale ``-1``. On reading it divides the samples by
``|scale|``, which is 1 in Middlebury files. Its header parser wants a line
break after the tag and one whitespace byte after each number, as
Middlebury's files have.

This module adds what OpenCV leaves out: a one-line
:class:`~lipcap.errors.LipcapError` for a missing, corrupt or truncated
file (checked before OpenCV decodes, so that OpenCV neither logs nor
decodes another format that it recognises in the content), R, G, B channel
order for ``PF`` files (OpenCV returns B, G, R), the channel count a caller
expects, and atomic writes.

The Middlebury stereo convention stores disparity in pixels with ``inf``
where there is no match; :func:`write_pfm` writes NaN as ``inf`` and
:func:`read_pfm` returns ``inf`` as NaN when ``nan_for_inf`` is set.

References
----------
Scharstein, D. et al. (2014). High-resolution stereo datasets with
subpixel-accurate ground truth. GCPR. (The ``vision.middlebury.edu/stereo``
file format description.)
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import cv2
import numpy as np

from lipcap.atomic import atomic_path
from lipcap.errors import LipcapError

__all__ = ["read_pfm", "write_pfm"]

_HEADER_MAX = 256  # bytes searched for the four header fields
# tag (at the first byte, where OpenCV looks for it) and a line break; width, height and scale, each
# followed by one whitespace byte (OpenCV's parser takes no more), then the samples
_HEAD = re.compile(rb"(Pf|PF)\n(\S+)\s(\S+)\s(\S+)\s")


def write_pfm(path, image) -> None:
    """Write a float image as a little-endian PFM, atomically.

    Parameters
    ----------
    path : path-like
        The ``.pfm`` file to write (OpenCV picks the codec by the suffix).
    image : array [H, W] or [H, W, 3]
        Disparity in pixels (or R, G, B); NaN (no match) is written as ``inf``.

    Raises
    ------
    ValueError
        If ``image`` is not [H, W] or [H, W, 3] (a caller's bug, not a user's file).
    LipcapError
        If the file cannot be written.
    """
    path = Path(path)
    a = np.asarray(image, dtype=np.float32)
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)) or 0 in a.shape:
        raise ValueError(f"PFM holds non-empty [H, W] or [H, W, 3] images, got shape {a.shape}")
    if path.suffix.lower() != ".pfm":
        raise LipcapError(f"{path}: a PFM file must end in .pfm")
    a = np.where(np.isnan(a), np.float32(np.inf), a)
    if a.ndim == 3:
        a = a[..., ::-1]  # OpenCV writes B, G, R as the file's R, G, B
    with atomic_path(path) as tmp:
        try:
            ok = cv2.imwrite(str(tmp), np.ascontiguousarray(a))
        except cv2.error:
            ok = False
        if not ok:
            raise LipcapError(f"{path}: OpenCV could not write the PFM file")


def _header(path: Path) -> tuple[int, int, int, int]:
    """Check the header; return (channels, width, height, bytes of samples present)."""
    try:
        with open(path, "rb") as f:
            head = f.read(_HEADER_MAX)
            size = f.seek(0, 2)
    except OSError as e:
        raise LipcapError(f"{path}: cannot read ({e.strerror})") from None
    m = _HEAD.match(head)
    if m is None:
        raise LipcapError(f"{path}: not a PFM file (it must start 'Pf' or 'PF', a line break, then width, "
                          "height and scale, each followed by one space or line break)")
    fields = m.group(1, 2, 3, 4)
    shown = b" ".join(fields).decode("ascii", "replace")
    try:
        if not (fields[1].isdigit() and fields[2].isdigit()):  # OpenCV reads plain digits only
            raise ValueError
        w, h, scale = int(fields[1]), int(fields[2]), float(fields[3])
    except ValueError:
        raise LipcapError(f"{path}: not a PFM file (bad header {shown!r})") from None
    if w <= 0 or h <= 0 or scale == 0 or not math.isfinite(scale):
        raise LipcapError(f"{path}: not a PFM file (header {shown!r}: width and height must be positive, "
                          "the scale finite and non-zero)")
    return (1 if fields[0] == b"Pf" else 3), w, h, size - m.end()


def read_pfm(path, *, nan_for_inf: bool = False, channels: int | None = None) -> np.ndarray:
    """Read a PFM file into a float32 array [H, W] (or [H, W, 3]), top row first.

    Parameters
    ----------
    path : path-like
    nan_for_inf : bool, keyword-only
        Return no-match samples (``inf``) as NaN.
    channels : {None, 1, 3}, keyword-only
        The channel count the caller expects (1 for a disparity map);
        ``None`` accepts either.

    Returns
    -------
    array [H, W] or [H, W, 3], float32
        Samples in the file's R, G, B order for three channels.

    Raises
    ------
    LipcapError
        One line naming the file: missing, not PFM, truncated, or not the
        expected channel count.
    """
    path = Path(path)
    if not path.is_file():
        raise LipcapError(f"{path}: file not found")
    ch, w, h, present = _header(path)
    if channels is not None and ch != channels:
        raise LipcapError(f"{path}: PFM has {ch} channel{'s' * (ch > 1)}, expected {channels}"
                          + (" (a disparity map is one-channel 'Pf')" if channels == 1 else ""))
    n = w * h * ch
    if present < 4 * n:
        raise LipcapError(f"{path}: truncated PFM ({max(present, 0) // 4} of {n} samples for {w}x{h})")
    try:
        a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error as e:  # e.g. more pixels than OpenCV's CV_IO_MAX_IMAGE_PIXELS
        raise LipcapError(f"{path}: OpenCV cannot read this PFM ({str(e).strip().splitlines()[-1]})") from None
    # the header checks above accept only what OpenCV's parser reads alike; this guards the rest
    if a is None or a.dtype != np.float32 or a.shape[:2] != (h, w) or (a.ndim == 3) != (ch == 3):
        raise LipcapError(f"{path}: OpenCV cannot read this PFM")
    if a.ndim == 3:
        a = np.ascontiguousarray(a[..., ::-1])
    if nan_for_inf:
        a[np.isinf(a)] = np.nan
    return a
