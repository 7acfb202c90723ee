"""``rig.yaml``: the calibration of a capture rig, as OpenCV FileStorage YAML.

Layout (a public format, also written by other calibration tools)::

    %YAML:1.0
    cameras: [ "ir_left_0", ... ]          # names, in order
    ir_left_0:
       K: !!opencv-matrix 3x3              # intrinsics, pixels
       dist: !!opencv-matrix 1x5           # k1 k2 p1 p2 k3 (OpenCV order)
       R: !!opencv-matrix 3x3              # rig -> camera rotation
       t: !!opencv-matrix 3x1              # rig -> camera translation, mm
       size: [ 1280, 1024 ]                # width, height
       kind: "ir"                          # "ir" or "colour"
    pairs: [ "ir_left_0", "ir_left_1", ... ]   # stereo pairs, flattened two by two

A rig point ``X`` (mm) is ``x_cam = R @ X + t`` in a camera's frame. The
file is written atomically and read back with ``cv2.FileStorage``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lipcap.atomic import atomic_path
from lipcap.errors import LipcapError

__all__ = ["Camera", "Rig", "read_rig", "write_rig"]


@dataclass
class Camera:
    """One calibrated camera (OpenCV pinhole model with 5-term distortion)."""

    name: str
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]  # (width, height)
    kind: str = "ir"

    def __post_init__(self):
        self.K = np.asarray(self.K, np.float64).reshape(3, 3)
        self.dist = np.asarray(self.dist, np.float64).reshape(-1)
        if self.dist.size < 5:
            self.dist = np.concatenate([self.dist, np.zeros(5 - self.dist.size)])
        self.R = np.asarray(self.R, np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, np.float64).reshape(3)
        self.size = (int(self.size[0]), int(self.size[1]))

    @property
    def centre(self) -> np.ndarray:
        """Optical centre in rig coordinates (mm)."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix (undistorted)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    def project(self, X, *, distort: bool = True) -> np.ndarray:
        """Project rig points [N, 3] (mm) to pixels [N, 2] with OpenCV's model."""
        import cv2

        X = np.asarray(X, np.float64).reshape(-1, 3)
        rvec, _ = cv2.Rodrigues(self.R)
        d = self.dist if distort else np.zeros(5)
        uv, _ = cv2.projectPoints(X, rvec, self.t, self.K, d)
        return uv.reshape(-1, 2)


@dataclass
class Rig:
    """Cameras by name, and the stereo pairs among them."""

    cameras: dict[str, Camera] = field(default_factory=dict)
    pairs: list[tuple[str, str]] = field(default_factory=list)

    def __getitem__(self, name: str) -> Camera:
        try:
            return self.cameras[name]
        except KeyError:
            raise LipcapError(f"rig has no camera {name!r} (has {', '.join(self.cameras)})") from None

    @property
    def names(self) -> list[str]:
        return list(self.cameras)


def write_rig(path, rig: Rig, *, comment: str | None = None) -> None:
    """Write ``rig`` as ``rig.yaml`` (OpenCV FileStorage YAML), atomically."""
    import cv2

    with atomic_path(Path(path).with_suffix(".yaml") if Path(path).suffix not in (".yaml", ".yml") else path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        if comment:
            fs.writeComment(comment)
        fs.startWriteStruct("cameras", cv2.FILE_NODE_SEQ)
        for name in rig.cameras:
            fs.write("", name)
        fs.endWriteStruct()
        for name, c in rig.cameras.items():
            fs.startWriteStruct(name, cv2.FILE_NODE_MAP)
            fs.write("K", c.K)
            fs.write("dist", c.dist.reshape(1, -1))
            fs.write("R", c.R)
            fs.write("t", c.t.reshape(3, 1))
            fs.startWriteStruct("size", cv2.FILE_NODE_SEQ | cv2.FILE_NODE_FLOW)
            fs.write("", int(c.size[0]))
            fs.write("", int(c.size[1]))
            fs.endWriteStruct()
            fs.write("kind", c.kind)
            fs.endWriteStruct()
        fs.startWriteStruct("pairs", cv2.FILE_NODE_SEQ)
        for a, b in rig.pairs:
            fs.write("", a)
            fs.write("", b)
        fs.endWriteStruct()
        fs.release()


def _mat(node, path, cam, key, shape):
    n = node.getNode(key)
    if n.empty():
        raise LipcapError(f"{path}: camera {cam!r} has no {key}")
    m = n.mat()
    if m is None:
        raise LipcapError(f"{path}: camera {cam!r}: {key} is not a matrix")
    m = np.asarray(m, np.float64)
    if m.size != int(np.prod(shape)) and not (key == "dist" and m.size in (4, 5, 8, 12, 14)):
        raise LipcapError(f"{path}: camera {cam!r}: {key} has {m.size} values, expected {int(np.prod(shape))}")
    return m


def read_rig(path) -> Rig:
    """Read ``rig.yaml``; one-line error naming the file for anything malformed."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise LipcapError(f"{path}: file not found")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:  # OpenCV 5 raises SystemError on some malformed files
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        raise LipcapError(f"{path}: not an OpenCV YAML file ({msg})") from None
    if not fs.isOpened():
        raise LipcapError(f"{path}: cannot be opened as OpenCV YAML")
    names_node = fs.getNode("cameras")
    if names_node.empty() or not names_node.isSeq():
        raise LipcapError(f"{path}: no 'cameras' sequence")
    names = [names_node.at(i).string() for i in range(names_node.size())]
    rig = Rig()
    for name in names:
        node = fs.getNode(name)
        if node.empty():
            raise LipcapError(f"{path}: camera {name!r} is listed but has no node")
        size_node = node.getNode("size")
        if size_node.empty() or size_node.size() != 2:
            raise LipcapError(f"{path}: camera {name!r} has no size [width, height]")
        size = (int(size_node.at(0).real()), int(size_node.at(1).real()))
        kind = node.getNode("kind").string() if not node.getNode("kind").empty() else "ir"
        if kind not in ("ir", "colour"):
            raise LipcapError(f"{path}: camera {name!r} has kind {kind!r}, expected 'ir' or 'colour'")
        rig.cameras[name] = Camera(
            name=name,
            K=_mat(node, path, name, "K", (3, 3)),
            dist=_mat(node, path, name, "dist", (1, 5)).ravel()[:5],
            R=_mat(node, path, name, "R", (3, 3)),
            t=_mat(node, path, name, "t", (3, 1)),
            size=size,
            kind=kind,
        )
    pairs_node = fs.getNode("pairs")
    if not pairs_node.empty():
        flat = [pairs_node.at(i).string() for i in range(pairs_node.size())]
        if len(flat) % 2:
            raise LipcapError(f"{path}: 'pairs' has an odd number of names")
        for a, b in zip(flat[::2], flat[1::2]):
            if a not in rig.cameras or b not in rig.cameras:
                raise LipcapError(f"{path}: pair ({a}, {b}) names a camera that is not in 'cameras'")
            rig.pairs.append((a, b))
    fs.release()
    return rig
