"""Calibration board specifications, shared by the board renderer and calibration.

A board is given as a spec string:

``charuco:SXxSY:SQUARE:MARKER:DICT``
    A ChArUco board of ``SX x SY`` squares, square and marker sides in mm,
    an OpenCV ArUco dictionary name, e.g. ``charuco:11x8:15:11:DICT_5X5_100``.
``chessboard:CXxCY:SQUARE``
    A chessboard with ``CX x CY`` inner corners, square side in mm,
    e.g. ``chessboard:9x6:25``.

Board coordinates: millimetres, origin at the board's first corner, x along
the rows, y down the columns, z = 0 on the board (OpenCV's convention).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from lipcap.errors import LipcapError

__all__ = ["BoardSpec", "parse_board", "DEFAULT_CHARUCO", "DEFAULT_CHESSBOARD"]

DEFAULT_CHARUCO = "charuco:11x8:15:11:DICT_5X5_100"
DEFAULT_CHESSBOARD = "chessboard:9x6:25"

_CHARUCO = re.compile(r"^charuco:(\d+)x(\d+):([\d.]+):([\d.]+):(DICT_\w+)$")
_CHESS = re.compile(r"^chessboard:(\d+)x(\d+):([\d.]+)$")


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
            return f"charuco:{self.nx}x{self.ny}:{self.square_mm:g}:{self.marker_mm:g}:{self.dictionary}"
        return f"chessboard:{self.nx}x{self.ny}:{self.square_mm:g}"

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
        import cv2

        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def cv2_board(self):
        """The OpenCV ``CharucoBoard`` (charuco only)."""
        import cv2

        if self.kind != "charuco":
            raise ValueError("only charuco boards have an OpenCV board object")
        return cv2.aruco.CharucoBoard((self.nx, self.ny), self.square_mm, self.marker_mm, self.cv2_dictionary())

    def pattern_image(self, px_per_mm: float, margin_mm: float = 0.0) -> np.ndarray:
        """The printed pattern as an 8-bit image, ``px_per_mm`` pixels per mm.

        Pixel ``(u, v)`` covers pattern coordinates ``((u + 0.5) / px_per_mm - margin_mm, ...)``
        in mm from the pattern's top-left; board coordinates are those minus
        :attr:`pattern_origin_mm`.
        """
        import cv2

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


def parse_board(spec: str) -> BoardSpec:
    """Parse a board spec string; one-line error naming what is wrong."""
    import cv2

    s = spec.strip()
    m = _CHARUCO.match(s)
    if m:
        nx, ny, sq, mk, d = int(m[1]), int(m[2]), float(m[3]), float(m[4]), m[5]
        if nx < 3 or ny < 3:
            raise LipcapError(f"board {spec!r}: a ChArUco board needs at least 3x3 squares")
        if not 0 < mk < sq:
            raise LipcapError(f"board {spec!r}: the marker side ({mk:g} mm) must be smaller than the square ({sq:g} mm)")
        if not hasattr(cv2.aruco, d):
            raise LipcapError(f"board {spec!r}: unknown ArUco dictionary {d!r}")
        return BoardSpec("charuco", nx, ny, sq, mk, d)
    m = _CHESS.match(s)
    if m:
        nx, ny, sq = int(m[1]), int(m[2]), float(m[3])
        if nx < 3 or ny < 3 or sq <= 0:
            raise LipcapError(f"board {spec!r}: a chessboard needs at least 3x3 inner corners and a positive square size")
        return BoardSpec("chessboard", nx, ny, sq)
    raise LipcapError(
        f"board {spec!r}: expected 'charuco:SXxSY:SQUARE_MM:MARKER_MM:DICT' (e.g. {DEFAULT_CHARUCO}) or 'chessboard:CXxCY:SQUARE_MM' (e.g. {DEFAULT_CHESSBOARD})"
    )
