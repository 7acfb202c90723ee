"""Calibration board specifications, shared by the board renderer and calibration.

A board is given as a spec string:

``charuco:SXxSY:SQUARE:MARKER:DICT``
    A ChArUco board of ``SX x SY`` squares, square and marker sides in mm,
    an OpenCV ArUco dictionary name, e.g. ``charuco:11x8:15:11:DICT_5X5_100``.
``chessboard:CXxCY:SQUARE``
    A chessboard with ``CX x CY`` inner corners, square side in mm,
    e.g. ``chessboard:9x6:25``.

A board file (``board.txt``, as ``lipcap rig boards`` writes beside its
images) holds one spec string; ``lipcap calibrate --board @FILE`` reads it
(:func:`board_argument`).

Board coordinates: millimetres, origin at the board's first corner, x along
the rows, y down the columns, z = 0 on the board (OpenCV's convention).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipcap.errors import LipcapError

__all__ = ["BoardSpec", "parse_board", "read_board_file", "board_argument", "dictionary_size", "DEFAULT_CHARUCO", "DEFAULT_CHESSBOARD", "CHARUCO_FORM", "CHESSBOARD_FORM"]

DEFAULT_CHARUCO = "charuco:11x8:15:11:DICT_5X5_100"
DEFAULT_CHESSBOARD = "chessboard:9x6:25"

CHARUCO_FORM = "charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT"
CHESSBOARD_FORM = "chessboard:COLSxROWS:SQUARE_MM"
#: squares (ChArUco) or inner corners (chessboard) along one side: no printed board has more
MAX_SQUARES = 100
#: the range of square and marker sides, mm, and the largest printed pattern, mm
MIN_SIZE_MM, MAX_SQUARE_MM = 0.01, 1000.0
MAX_EXTENT_MM = 10_000.0

_GRID = re.compile(r"([0-9]+)[xX]([0-9]+)", re.ASCII)
# a plain decimal number: no sign, no underscores, no 'inf' or 'nan' (which float() would take)
_NUMBER = re.compile(r"(?:[0-9]{1,12}\.?[0-9]{0,12}|\.[0-9]{1,12})(?:[eE][-+]?[0-9]{1,3})?", re.ASCII)


def _fmt(x: float) -> str:
    """The shortest text that parses back to ``x`` exactly (``15`` rather than ``15.0``)."""
    r = repr(float(x))
    return r[:-2] if r.endswith(".0") else r


@dataclass(frozen=True)
class BoardSpec:
    """A parsed board spec; ``kind`` is ``"charuco"`` or ``"chessboard"``."""

    kind: str
    nx: int  # squares (charuco) or inner corners (chessboard) along x
    ny: int
    square_mm: float
    marker_mm: float = 0.0
    dictionary: str = ""

    def __str__(self) -> str:
        if self.kind == "charuco":
            return f"charuco:{self.nx}x{self.ny}:{_fmt(self.square_mm)}:{_fmt(self.marker_mm)}:{self.dictionary}"
        return f"chessboard:{self.nx}x{self.ny}:{_fmt(self.square_mm)}"

    @property
    def corners_shape(self) -> tuple[int, int]:
        """Inner-corner grid (columns, rows)."""
        return (self.nx - 1, self.ny - 1) if self.kind == "charuco" else (self.nx, self.ny)

    @property
    def size_mm(self) -> tuple[float, float]:
        """Extent of the printed pattern (width, height) in mm."""
        if self.kind == "charuco":
            return self.nx * self.square_mm, self.ny * self.square_mm
        return (self.nx + 1) * self.square_mm, (self.ny + 1) * self.square_mm

    def object_points(self) -> np.ndarray:
        """3D board coordinates [N, 3] (mm) of the inner corners, in OpenCV's id order."""
        cx, cy = self.corners_shape
        g = np.stack(np.meshgrid(np.arange(cx), np.arange(cy)), -1).reshape(-1, 2).astype(np.float64)
        pts = (g + (1.0 if self.kind == "charuco" else 0.0)) * self.square_mm
        return np.c_[pts, np.zeros(len(pts))]

    @property
    def pattern_origin_mm(self) -> tuple[float, float]:
        """Where board coordinate (0, 0) lies on the printed pattern, in mm from its top-left.

        ChArUco: the pattern's corner (OpenCV's convention). Chessboard: the
        first inner corner, one square in from the pattern's corner.
        """
        return (0.0, 0.0) if self.kind == "charuco" else (self.square_mm, self.square_mm)

    def cv2_dictionary(self):
        import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def cv2_board(self):
        """The OpenCV ``CharucoBoard`` (charuco only)."""
        import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

        if self.kind != "charuco":
            raise ValueError("only charuco boards have an OpenCV board object")
        return cv2.aruco.CharucoBoard((self.nx, self.ny), self.square_mm, self.marker_mm, self.cv2_dictionary())

    def pattern_image(self, px_per_mm: float, margin_mm: float = 0.0) -> np.ndarray:
        """The printed pattern as an 8-bit image, ``px_per_mm`` pixels per mm.

        Pixel ``(u, v)`` covers pattern coordinates ``((u + 0.5) / px_per_mm - margin_mm, ...)``
        in mm from the pattern's top-left; board coordinates are those minus
        :attr:`pattern_origin_mm`.
        """
        w, h = self.size_mm
        W, H = int(round((w + 2 * margin_mm) * px_per_mm)), int(round((h + 2 * margin_mm) * px_per_mm))
        m = int(round(margin_mm * px_per_mm))
        if self.kind == "charuco":
            img = self.cv2_board().generateImage((W, H), marginSize=m, borderBits=1)
            return img
        img = np.full((H, W), 255, np.uint8)
        s = self.square_mm * px_per_mm
        for j in range(self.ny + 1):
            for i in range(self.nx + 1):
                if (i + j) % 2 == 0:
                    img[int(round(m + j * s)) : int(round(m + (j + 1) * s)), int(round(m + i * s)) : int(round(m + (i + 1) * s))] = 0
        return img


def _dictionary_names() -> list[str]:
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and isinstance(getattr(cv2.aruco, n), int))


def dictionary_size(name: str) -> int:
    """The number of markers in the OpenCV ArUco dictionary ``name`` (e.g. 100 for ``DICT_5X5_100``)."""
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    return int(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0])


def parse_board(spec: str) -> BoardSpec:
    """Parse a board spec string.

    Parameters
    ----------
    spec : str
        ``charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT`` or
        ``chessboard:COLSxROWS:SQUARE_MM`` (see the module's description).

    Returns
    -------
    BoardSpec

    Raises
    ------
    LipcapError
        One line naming the spec, what is wrong with it and the expected form:
        a wrong number of fields, a grid that is not ``COLSxROWS`` or has
        fewer than 3 or more than :data:`MAX_SQUARES` along a side, a size that
        is not a positive finite number of mm (at most :data:`MAX_SQUARE_MM`),
        a marker not smaller than its square, an unknown ArUco dictionary or
        one with fewer markers than the board needs.
    """
    if not isinstance(spec, str):
        raise LipcapError(f"board spec: expected a string, '{CHARUCO_FORM}' or '{CHESSBOARD_FORM}', not a {type(spec).__name__}")
    shown = spec if len(spec) <= 80 else spec[:70] + "..."  # the message stays one readable line
    fields = spec.strip().split(":")
    kind = fields[0].strip().lower()
    if kind == "charuco":
        form, example, n_fields = CHARUCO_FORM, DEFAULT_CHARUCO, 5
    elif kind == "chessboard":
        form, example, n_fields = CHESSBOARD_FORM, DEFAULT_CHESSBOARD, 3
    else:
        raise LipcapError(
            f"board {shown!r}: unknown board kind {fields[0][:40]!r}; expected '{CHARUCO_FORM}' (e.g. {DEFAULT_CHARUCO}) "
            f"or '{CHESSBOARD_FORM}' (e.g. {DEFAULT_CHESSBOARD})")

    def bad(what: str) -> LipcapError:
        return LipcapError(f"board {shown!r}: {what}; expected '{form}', e.g. {example}")

    if len(fields) != n_fields:
        raise bad(f"{len(fields)} ':'-separated fields, not {n_fields}")
    fields = [f.strip() for f in fields]
    what = "squares" if kind == "charuco" else "inner corners"
    g = _GRID.fullmatch(fields[1])
    if g is None:
        raise bad(f"the grid {fields[1][:40]!r} is not COLSxROWS (two whole numbers of {what}, e.g. 9x6)")
    # (int() refuses numbers of thousands of digits; any over 6 digits is too many anyway)
    nx, ny = (int(t) if len(t) <= 6 else 10**7 for t in (g[1], g[2]))
    if min(nx, ny) < 3 or max(nx, ny) > MAX_SQUARES:
        raise bad(f"a {g[1][:12]}x{g[2][:12]} board; it needs 3 to {MAX_SQUARES} {what} along each side")

    def size(i: int, name: str) -> float:
        t = fields[i]
        v = float(t) if _NUMBER.fullmatch(t) else float("nan")
        if not (np.isfinite(v) and MIN_SIZE_MM <= v <= MAX_SQUARE_MM):
            raise bad(f"the {name} side {t[:40]!r} is not a number of mm from {MIN_SIZE_MM:g} to {MAX_SQUARE_MM:g}")
        return v

    sq = size(2, "square")
    cols = nx if kind == "charuco" else nx + 1
    rows = ny if kind == "charuco" else ny + 1
    if max(cols, rows) * sq > MAX_EXTENT_MM:
        raise bad(f"a pattern {_fmt(cols * sq)} x {_fmt(rows * sq)} mm, larger than {MAX_EXTENT_MM:g} mm")
    if kind == "chessboard":
        return BoardSpec("chessboard", nx, ny, sq)
    mk = size(3, "marker")
    if not mk < sq:
        raise bad(f"the marker side ({_fmt(mk)} mm) must be smaller than the square ({_fmt(sq)} mm)")
    names = _dictionary_names()
    d = fields[4]
    if d not in names:
        folded = {n.upper(): n for n in names}
        if d.upper() not in folded:
            raise bad(f"unknown ArUco dictionary {d[:40]!r} (OpenCV's are {', '.join(n for n in names if n == folded[n.upper()])})")
        d = folded[d.upper()]
    need, have = (nx * ny) // 2, dictionary_size(d)
    if need > have:
        raise bad(f"a {nx}x{ny} ChArUco board needs {need} markers but {d} has only {have}")
    return BoardSpec("charuco", nx, ny, sq, mk, d)


#: the most of a board file that is read: a spec is one short line
BOARD_FILE_MAX_BYTES = 4096


def read_board_file(path) -> BoardSpec:
    """Read a board file: one spec string (:func:`parse_board`), surrounding white space ignored.

    Raises
    ------
    LipcapError
        One line naming the file: missing, unreadable, not UTF-8 text, or
        not a valid spec.
    """
    p = Path(path)
    if not p.is_file():
        raise LipcapError(f"{p}: no such board file (it holds one spec, e.g. {DEFAULT_CHARUCO})")
    try:
        with open(p, "rb") as fh:
            raw = fh.read(BOARD_FILE_MAX_BYTES + 1)
        if len(raw) > BOARD_FILE_MAX_BYTES:
            raise LipcapError(f"{p}: over {BOARD_FILE_MAX_BYTES} bytes, not a board file (one spec, e.g. {DEFAULT_CHARUCO})")
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise LipcapError(f"{p}: cannot be read as a board spec ({type(e).__name__}: {str(e)[:80]}); "
                          f"give board=SPEC") from None
    try:
        return parse_board(text.strip())
    except LipcapError as e:
        raise LipcapError(f"{p}: {e}") from None


def board_argument(value: str) -> BoardSpec:
    """The board of a command line's board value: a spec string, or ``@FILE`` for a board file (:func:`read_board_file`)."""
    if isinstance(value, str) and value.startswith("@"):
        return read_board_file(value[1:])
    return parse_board(value)
