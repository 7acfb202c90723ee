"""The geometry of the virtual capture rig: two pods of cameras and speckle projectors.

The rig imitates a commercial two-pod face-capture rig (3dMD/DI4D-like). Each
pod, left and right of the face and converging on it from about 0.5 m,
holds a horizontal stereo pair of monochrome IR cameras (``<pod>_ir0`` on the
left of the image, ``<pod>_ir1`` on the right, 140 mm apart), a colour
camera above them and an IR speckle projector between them.

Coordinates: the rig frame is the face frame at rest (mm; x towards the
subject's left, y up, z out of the face towards the cameras). Cameras follow
OpenCV: ``x_cam = R @ X_rig + t``, camera x right, y down, z forward.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lipcap.atomic import atomic_path
from lipcap.errors import LipcapError
from lipcap.rigfile import Camera, Rig, load_opencv_yaml, matrix_values

__all__ = [
    "Projector",
    "IR_CAMERAS",
    "COLOUR_CAMERAS",
    "CAMERA_NAMES",
    "PAIRS",
    "look_at",
    "default_rig",
    "colour_size",
    "write_projectors",
    "read_projectors",
]

IR_CAMERAS = ("left_ir0", "left_ir1", "right_ir0", "right_ir1")
COLOUR_CAMERAS = ("left_colour", "right_colour")
CAMERA_NAMES = ("left_ir0", "left_ir1", "left_colour", "right_ir0", "right_ir1", "right_colour")
PAIRS = [("left_ir0", "left_ir1"), ("right_ir0", "right_ir1")]

#: where the cameras converge (rig mm): the middle of the face (the mouth is at the origin)
TARGET = np.array([0.0, 47.0, -15.0])
#: distance of a pod's centre from the target (mm)
STANDOFF_MM = 500.0
#: pod azimuth either side of the face's forward axis (degrees)
POD_AZIMUTH_DEG = 28.0
#: IR pair baseline (mm)
BASELINE_MM = 140.0


@dataclass
class Projector:
    """An IR dot projector: a pinhole with a random dot pattern in its image plane.

    ``x_proj = R @ X_rig + t``; pattern pixel ``(u, v)`` is lit by the ray
    through ``K^-1 [u, v, 1]``. The pattern (see :mod:`sample_rigs.speckle`)
    is a deterministic function of ``seed``, ``size``, ``dot_sigma_px`` and
    ``density``.
    """

    name: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]  # (width, height) of the pattern, pixels
    seed: int = 0
    dot_sigma_px: float = 0.9
    density: float = 0.09  # dots per pattern pixel
    power: float = 1.0  # radiance scale at the reference distance, on a surface facing it
    ref_distance_mm: float = STANDOFF_MM

    def __post_init__(self):
        self.K = np.asarray(self.K, np.float64).reshape(3, 3)
        self.R = np.asarray(self.R, np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, np.float64).reshape(3)
        self.size = (int(self.size[0]), int(self.size[1]))

    @property
    def centre(self) -> np.ndarray:
        """Centre of projection in rig coordinates (mm)."""
        return -self.R.T @ self.t

    def project(self, X) -> np.ndarray:
        """Pattern pixel coordinates [N, 2] of rig points [N, 3] (no distortion)."""
        X = np.asarray(X, np.float64).reshape(-1, 3)
        R, t, K = self.R, self.t, self.K
        c = [R[i, 0] * X[:, 0] + R[i, 1] * X[:, 1] + R[i, 2] * X[:, 2] + t[i] for i in range(3)]
        xn, yn = c[0] / c[2], c[1] / c[2]
        return np.stack([K[0, 0] * xn + K[0, 1] * yn + K[0, 2], K[1, 1] * yn + K[1, 2]], -1)


def look_at(centre, target, up=(0.0, 1.0, 0.0)):
    """Rotation and translation of an OpenCV camera at ``centre`` looking at ``target``.

    Parameters
    ----------
    centre, target : array_like (3,)
        Rig coordinates (mm).
    up : array_like (3,)
        The rig direction that appears upwards in the image.

    Returns
    -------
    R : ndarray (3, 3)
    t : ndarray (3,)
        ``x_cam = R @ X + t``.
    """
    centre = np.asarray(centre, np.float64)
    z = np.asarray(target, np.float64) - centre
    z /= np.linalg.norm(z)
    down = -np.asarray(up, np.float64)
    y = down - z * (down @ z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.stack([x, y, z])
    return R, -R @ centre


def colour_size(width: int, height: int) -> tuple[int, int]:
    """The colour cameras' image size for an IR size: three quarters, rounded to even."""
    return (max(2, int(round(width * 0.75 / 2)) * 2), max(2, int(round(height * 0.75 / 2)) * 2))


def _rot_y(deg):
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


# Per-camera lens and sensor variations (fraction of the image size for the
# principal point offsets); fixed so that every rig is the same rig.
_LENSES = {
    "left_ir0": dict(f=1.0000, cx=+0.012, cy=-0.009, dist=(-0.118, 0.092, 0.0006, -0.0004, -0.012)),
    "left_ir1": dict(f=1.0035, cx=-0.008, cy=+0.011, dist=(-0.124, 0.101, -0.0005, 0.0007, -0.015)),
    "left_colour": dict(f=0.9960, cx=+0.006, cy=+0.007, dist=(-0.082, 0.051, 0.0004, 0.0003, -0.006)),
    "right_ir0": dict(f=0.9978, cx=-0.011, cy=-0.006, dist=(-0.121, 0.088, -0.0007, -0.0003, -0.010)),
    "right_ir1": dict(f=1.0021, cx=+0.009, cy=+0.013, dist=(-0.115, 0.095, 0.0003, -0.0006, -0.013)),
    "right_colour": dict(f=1.0044, cx=-0.007, cy=-0.010, dist=(-0.079, 0.048, -0.0003, 0.0005, -0.005)),
}

#: focal length as a multiple of the image width: the face (about 190 mm
#: chin to brow) fills about two thirds of the frame height at 0.5 m
FOCAL_PER_WIDTH = 1.48


def default_rig(width: int = 1280, height: int = 1024, *, seed: int = 0) -> tuple[Rig, dict[str, Projector]]:
    """The standard two-pod rig at a given IR image size.

    Parameters
    ----------
    width, height : int
        IR image size in pixels (1280x1024 is the real rig). Colour cameras
        get :func:`colour_size` and the same field of view; intrinsics scale
        with the size, so every size sees the same scene.
    seed : int
        Seeds the projectors' dot patterns.

    Returns
    -------
    rig : lipcap.rigfile.Rig
        Cameras ``left_ir0, left_ir1, left_colour, right_ir0, right_ir1,
        right_colour``; pairs ``(left_ir0, left_ir1)``, ``(right_ir0, right_ir1)``.
    projectors : dict of str to Projector
        ``left_projector`` and ``right_projector``.

    Notes
    -----
    Pods sit at +/-28 degrees azimuth, 500 mm from a target on the lower face,
    slightly above it (looking 8 degrees down). In a pod the IR cameras are
    70 mm either side of the pod centre, the projector at the centre and the
    colour camera 75 mm above it; every device converges on the target.
    Distortion (k1 k2 p1 p2 k3) and principal points differ per camera.
    """
    if width < 16 or height < 16:
        raise LipcapError(f"image size {width}x{height} is too small (at least 16x16)")
    rig = Rig()
    projectors: dict[str, Projector] = {}
    cw, ch = colour_size(width, height)
    for pod, sign in (("left", -1.0), ("right", +1.0)):
        # the 'left' pod is on the camera operator's left = the subject's right (-x)
        Rpod = _rot_y(sign * POD_AZIMUTH_DEG)
        elev = np.deg2rad(8.0)
        fwd = Rpod @ np.array([0.0, np.sin(elev), np.cos(elev)])
        pod_centre = TARGET + STANDOFF_MM * fwd
        right = np.cross(np.array([0.0, 1.0, 0.0]), fwd)  # image right as seen from the pod
        right /= np.linalg.norm(right)
        up = np.cross(fwd, right)
        spots = {
            f"{pod}_ir0": pod_centre - right * BASELINE_MM / 2,
            f"{pod}_ir1": pod_centre + right * BASELINE_MM / 2,
            f"{pod}_colour": pod_centre + up * 75.0,
        }
        for name, c in spots.items():
            lens = _LENSES[name]
            w, h = (cw, ch) if name.endswith("colour") else (width, height)
            f = FOCAL_PER_WIDTH * w * lens["f"]
            K = np.array([[f, 0, w / 2 - 0.5 + lens["cx"] * w], [0, f, h / 2 - 0.5 + lens["cy"] * h], [0, 0, 1]])
            R, t = look_at(c, TARGET)
            rig.cameras[name] = Camera(name, K, np.array(lens["dist"]), R, t, (w, h), "colour" if name.endswith("colour") else "ir")
        R, t = look_at(pod_centre, TARGET)
        # the dot pattern: about one dot per 11 IR pixels at any IR size, slightly wider field
        pw, ph = width, height
        fp = 0.86 * FOCAL_PER_WIDTH * pw
        Kp = np.array([[fp, 0, pw / 2 - 0.5], [0, fp, ph / 2 - 0.5], [0, 0, 1]])
        projectors[f"{pod}_projector"] = Projector(f"{pod}_projector", Kp, R, t, (pw, ph), seed=seed * 2 + (sign > 0))
    order = ["left_ir0", "left_ir1", "left_colour", "right_ir0", "right_ir1", "right_colour"]
    rig.cameras = {n: rig.cameras[n] for n in order}
    rig.pairs = list(PAIRS)
    return rig, projectors


def write_projectors(path, projectors: dict[str, Projector]) -> None:
    """Write projector poses and intrinsics as OpenCV FileStorage YAML, atomically.

    Layout mirrors ``rig.yaml``: a ``projectors`` sequence of names, then per
    projector ``K``, ``R``, ``t`` (rig -> projector, mm), ``size`` and the dot
    pattern parameters ``seed``, ``dot_sigma_px``, ``density``, ``power``,
    ``ref_distance_mm``.
    """
    import cv2

    with atomic_path(path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        fs.startWriteStruct("projectors", cv2.FILE_NODE_SEQ)
        for name in projectors:
            fs.write("", name)
        fs.endWriteStruct()
        for name, p in projectors.items():
            fs.startWriteStruct(name, cv2.FILE_NODE_MAP)
            fs.write("K", p.K)
            fs.write("R", p.R)
            fs.write("t", p.t.reshape(3, 1))
            fs.startWriteStruct("size", cv2.FILE_NODE_SEQ | cv2.FILE_NODE_FLOW)
            fs.write("", int(p.size[0]))
            fs.write("", int(p.size[1]))
            fs.endWriteStruct()
            fs.write("seed", int(p.seed))
            fs.write("dot_sigma_px", float(p.dot_sigma_px))
            fs.write("density", float(p.density))
            fs.write("power", float(p.power))
            fs.write("ref_distance_mm", float(p.ref_distance_mm))
            fs.endWriteStruct()
        fs.release()


def read_projectors(path) -> dict[str, Projector]:
    """Read ``projectors.yaml`` written by :func:`write_projectors`.

    Parsed with the rig file's safe YAML reader (never by OpenCV, which hangs
    or aborts on some malformed files) and checked.

    Parameters
    ----------
    path : str or Path
        The projector file.

    Returns
    -------
    dict of str to Projector
        The projectors in the order of ``projectors``.

    Raises
    ------
    LipcapError
        One line naming the file (and the projector, key and line) for
        anything missing, malformed or implausible.
    """
    path = Path(path)
    doc = load_opencv_yaml(path, "projector file")
    names = doc.get("projectors")
    if not isinstance(names, list) or not names:
        raise LipcapError(f"{path}: no 'projectors' sequence of names")
    out = {}
    for name in names:
        if not isinstance(name, str) or not name:
            raise LipcapError(f"{path}: 'projectors' holds {str(name)[:20]!r}, which is not a projector name")
        if name in out:
            raise LipcapError(f"{path}: projector {name!r} is listed twice in 'projectors'")
        where = f"{path}: projector {name!r}"
        n = doc.get(name)
        if not isinstance(n, dict):
            raise LipcapError(f"{where} is listed but has no node (a mapping of K, R, t, size, ...)")
        K = matrix_values(n, where, "K", (9,)).reshape(3, 3)
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise LipcapError(f"{where}: K has focal lengths that are not positive")
        R = matrix_values(n, where, "R", (9,)).reshape(3, 3)
        if np.abs(R.T @ R - np.eye(3)).max() > 5e-5 or np.linalg.det(R) < 0:
            raise LipcapError(f"{where}: R is not a rotation")
        t = matrix_values(n, where, "t", (3,))
        size = n.get("size")
        if not (isinstance(size, list) and len(size) == 2
                and all(type(v) is int and 1 <= v <= 1 << 16 for v in size)):
            raise LipcapError(f"{where}: size is not [width, height] in whole pixels from 1 to {1 << 16}")
        seed = n.get("seed", 0)
        if type(seed) is not int or not 0 <= seed < 2**63:
            raise LipcapError(f"{where}: seed is not a whole number from 0 to 2^63 - 1")
        numbers = {}
        for key, lo, hi in (("dot_sigma_px", 0, 100), ("density", 0, 1), ("power", 0, 1e6),
                            ("ref_distance_mm", 0, 1e6)):
            v = n.get(key, getattr(Projector, key))
            if type(v) not in (int, float) or not lo < v <= hi:
                raise LipcapError(f"{where}: {key} is {str(v)[:20]!r}, expected a number in ({lo:g}, {hi:g}]")
            numbers[key] = float(v)
        out[name] = Projector(name, K, R, t, (size[0], size[1]), seed=seed, **numbers)
    return out
