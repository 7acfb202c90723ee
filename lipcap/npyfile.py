"""Reading ``.npy`` files from user folders without trusting their headers.

A header may declare any shape; :func:`numpy.load` allocates that much
memory before it notices the file is too short. :func:`read_header` reads
the header alone and compares it with the file's size, so that
:func:`lipcap.atomic.load_npy`, which calls it first, turns a corrupt or
truncated file into a one-line :class:`~lipcap.errors.LipcapError`, never a
memory error.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from lipcap.errors import LipcapError

__all__ = ["read_header"]


def read_header(path):
    """The shape, Fortran order, dtype and data offset of an ``.npy`` file.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    shape : tuple of int
    fortran_order : bool
    dtype : numpy.dtype
    offset : int
        Byte offset of the data.

    Raises
    ------
    LipcapError
        If the file is missing, not an ``.npy`` file, holds Python objects,
        or is shorter than its header says.
    """
    path = Path(path)
    if not path.is_file():
        raise LipcapError(f"{path}: file not found")
    try:
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            if version not in ((1, 0), (2, 0), (3, 0)):
                raise ValueError(f"unknown .npy format version {version}")
            reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, fortran, dtype = reader(f)
            offset = f.tell()
    except (ValueError, OSError, SyntaxError, TypeError, EOFError, UnicodeDecodeError) as e:
        raise LipcapError(f"{path}: not a valid .npy array file ({' '.join(str(e).split())})") from None
    if dtype.hasobject:
        raise LipcapError(f"{path}: holds Python objects (pickles are never read)")
    need = offset + math.prod(shape) * dtype.itemsize
    have = os.path.getsize(path)
    if have < need:
        raise LipcapError(f"{path}: truncated: {have} bytes, {need} expected for a {dtype} array of shape {tuple(shape)}")
    return tuple(int(s) for s in shape), bool(fortran), dtype, int(offset)
