"""Middlebury PFM disparity files (Portable Float Map).

A PFM file is a text header followed by raw little- or big-endian float32
samples::

    Pf                 # one channel ("PF" for three)
    <width> <height>
    <scale>            # negative: little-endian; |scale| is a free factor
    <float32 * width * height, rows from the BOTTOM of the image upwards>

The Middlebury stereo convention stores disparity in pixels with
``inf`` where there is no match; :func:`write_pfm` writes NaN as ``inf``
and :func:`read_pfm` returns ``inf`` as NaN when ``nan_for_inf`` is set.

References
----------
Scharstein, D. et al. (2014). High-resolution stereo datasets with
subpixel-accurate ground truth. GCPR. (The ``vision.middlebury.edu/stereo``
file format description.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lipcap.atomic import atomic_path
from lipcap.errors import LipcapError

__all__ = ["read_pfm", "write_pfm"]


def write_pfm(path, image, *, scale: float = 1.0) -> None:
    """Write a float image as PFM, atomically.

    Parameters
    ----------
    path : path-like
    image : array [H, W] or [H, W, 3]
        Disparity in pixels; NaN (no match) is written as ``inf``.
    scale : float, keyword-only
        The header's scale factor (written negative: little-endian).
    """
    a = np.asarray(image, dtype=np.float32)
    if a.ndim == 2:
        tag = b"Pf"
    elif a.ndim == 3 and a.shape[2] == 3:
        tag = b"PF"
    else:
        raise ValueError(f"PFM holds [H, W] or [H, W, 3] images, got shape {a.shape}")
    a = np.where(np.isnan(a), np.float32(np.inf), a)
    h, w = a.shape[:2]
    data = np.ascontiguousarray(a[::-1]).astype("<f4", copy=False)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(tag + b"\n" + f"{w} {h}\n".encode() + f"{-abs(float(scale)):g}\n".encode())
        f.write(data.tobytes())


def read_pfm(path, *, nan_for_inf: bool = False) -> np.ndarray:
    """Read a PFM file into a float32 array [H, W] (or [H, W, 3]), top row first.

    Parameters
    ----------
    path : path-like
    nan_for_inf : bool, keyword-only
        Return no-match samples (``inf``) as NaN.
    """
    path = Path(path)
    if not path.is_file():
        raise LipcapError(f"{path}: file not found")
    with open(path, "rb") as f:
        raw = f.read()
    fields, pos = [], 0
    try:
        while len(fields) < 4:  # tag, width, height, scale: whitespace separated
            while raw[pos : pos + 1].isspace():
                pos += 1
            end = pos
            while end < len(raw) and not raw[end : end + 1].isspace():
                end += 1
            fields.append(raw[pos:end].decode("ascii"))
            pos = end
        pos += 1  # the single whitespace byte after the scale
        tag, w, h, scale = fields[0], int(fields[1]), int(fields[2]), float(fields[3])
    except (ValueError, UnicodeDecodeError, IndexError):
        raise LipcapError(f"{path}: not a PFM file (bad header)") from None
    if tag not in ("Pf", "PF") or w <= 0 or h <= 0 or scale == 0:
        raise LipcapError(f"{path}: not a PFM file (header {' '.join(fields)!r})")
    ch = 1 if tag == "Pf" else 3
    n = w * h * ch
    if len(raw) - pos < 4 * n:
        raise LipcapError(f"{path}: truncated PFM ({(len(raw) - pos) // 4} of {n} samples)")
    a = np.frombuffer(raw, dtype="<f4" if scale < 0 else ">f4", count=n, offset=pos).astype(np.float32)
    a = a.reshape((h, w) if ch == 1 else (h, w, 3))[::-1].copy()
    if nan_for_inf:
        a[np.isinf(a)] = np.nan
    return a
