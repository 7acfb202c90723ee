"""Rectification of a calibrated stereo pair (OpenCV), with valid-region masks.

A :class:`Rectification` maps both images of a pair onto a common image
plane in which epipolar lines are image rows, so that a surface point seen
at rectified pixel ``(x, y)`` in the reference (left) image is seen at
``(x - d, y)`` in the other, ``d`` being the disparity in pixels.

Conventions
-----------
* The *reference* camera of a pair is the one whose optical centre lies at
  negative x in the other's rectified frame ("left"); if ``rig.yaml`` lists
  the pair the other way round the roles are swapped and
  :attr:`Rectification.swapped` says so.
* ``x_rect = R1 @ x_cam_left`` (OpenCV's ``R1``); rectified pixel
  coordinates follow ``P1`` / ``P2`` (principal points may differ in x,
  ``flags=0``), and ``Q`` maps ``(x, y, d, 1)`` to homogeneous points in the
  rectified left frame, millimetres.
* The disparity range of a working volume (a box in rig coordinates) is
  found by projecting the box into both rectified cameras
  (:func:`disparity_range`); by default the box is head-sized and centred
  on the point nearest to all the rig's IR optical axes
  (:func:`working_volume`).

References
----------
Fusiello, A., Trucco, E., Verri, A. (2000). A compact algorithm for
rectification of stereo pairs. Machine Vision and Applications 12, 16-22.
Bouguet's rectification as implemented by OpenCV ``cv2.stereoRectify``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lipcap.errors import LipcapError
from lipcap.rigfile import Camera, Rig

__all__ = [
    "Rectification",
    "stereo_rectify",
    "working_volume",
    "disparity_range",
    "DEFAULT_VOLUME_MM",
]

#: Working volume (width, height, depth) in mm: a face (about 140 x 190 x 100)
#: with some 20 mm of head motion each way.
DEFAULT_VOLUME_MM = (180.0, 230.0, 140.0)


@dataclass
class Rectification:
    """Rectifying maps and matrices of one stereo pair (see the module notes).

    Attributes
    ----------
    left, right : Camera
        The reference and the other camera (after any swap).
    swapped : bool
        True when ``left`` is the pair's second camera in ``rig.yaml``.
    size : (int, int)
        Rectified image size (width, height).
    R1, R2 : array [3, 3]
        Rotations from each camera's frame to its rectified frame.
    P1, P2 : array [3, 4]
        Rectified projection matrices (in the rectified left frame).
    Q : array [4, 4]
        Disparity-to-depth matrix: ``Q @ (x, y, d, 1)``.
    maps : tuple of four float32 arrays [H, W]
        ``(map1x, map1y, map2x, map2y)`` for ``cv2.remap``.
    valid_left, valid_right : bool arrays [H, W]
        Rectified pixels whose source pixel lies inside the original image.
    """

    left: Camera
    right: Camera
    swapped: bool
    size: tuple[int, int]
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    maps: tuple = field(repr=False)
    valid_left: np.ndarray = field(repr=False)
    valid_right: np.ndarray = field(repr=False)

    @property
    def focal_px(self) -> float:
        """Rectified focal length, pixels."""
        return float(self.P1[0, 0])

    @property
    def baseline_mm(self) -> float:
        """Distance between the optical centres, mm."""
        return float(np.linalg.norm(self.left.centre - self.right.centre))

    @property
    def disparity_offset_px(self) -> float:
        """``cx1 - cx2``: the disparity of a point at infinity."""
        return float(self.P1[0, 2] - self.P2[0, 2])

    def rectify(self, left_image, right_image, *, interpolation=None):
        """Resample a pair onto the rectified grid; returns float32 images.

        Bicubic resampling by default: the speckle must keep its sub-pixel
        position (a bilinear resample adds fraction-dependent smoothing).
        """
        import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

        interp = cv2.INTER_CUBIC if interpolation is None else interpolation
        m1x, m1y, m2x, m2y = self.maps
        L = cv2.remap(np.asarray(left_image, np.float32), m1x, m1y, interp, borderMode=cv2.BORDER_CONSTANT)
        R = cv2.remap(np.asarray(right_image, np.float32), m2x, m2y, interp, borderMode=cv2.BORDER_CONSTANT)
        return L, R

    def depth_from_disparity(self, disparity):
        """Depth along the rectified left optical axis (mm) of a disparity (px)."""
        d = np.asarray(disparity, np.float64)
        f = self.focal_px
        with np.errstate(divide="ignore", invalid="ignore"):
            return f * self.baseline_mm / (d - self.disparity_offset_px)

    def disparity_from_depth(self, z):
        """Inverse of :meth:`depth_from_disparity`."""
        return self.focal_px * self.baseline_mm / np.asarray(z, np.float64) + self.disparity_offset_px

    def rect_to_rig(self, X_rect):
        """Points [..., 3] in the rectified left frame -> rig frame (mm)."""
        X = np.asarray(X_rect, np.float64)
        cam = X @ self.R1  # R1.T @ x for row vectors
        return (cam - self.left.t) @ self.left.R

    def rig_to_rect(self, X_rig):
        """Points [..., 3] in the rig frame -> rectified left frame (mm)."""
        X = np.asarray(X_rig, np.float64)
        # (contiguous copies of the transposes: matmul with a transposed view is slower)
        cam = X @ np.ascontiguousarray(self.left.R.T) + self.left.t
        return cam @ np.ascontiguousarray(self.R1.T)


def _relative_pose(a: Camera, b: Camera):
    R = b.R @ a.R.T
    T = b.t - R @ a.t
    return R, T


def stereo_rectify(cam_a: Camera, cam_b: Camera, *, alpha: float = 0.0) -> Rectification:
    """Rectify a calibrated pair with ``cv2.stereoRectify``.

    Parameters
    ----------
    cam_a, cam_b : Camera
        The pair as listed in ``rig.yaml``; roles are swapped if ``cam_b`` is
        on the left of ``cam_a``.
    alpha : float, keyword-only
        OpenCV's free scaling: 0 keeps only valid pixels, 1 keeps every
        source pixel.

    Returns
    -------
    Rectification

    Notes
    -----
    ``flags=0`` lets the principal points differ in x so that a converging
    pair keeps the working volume in view; the resulting disparity offset is
    in :attr:`Rectification.disparity_offset_px` and in ``Q``.
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    if cam_a.size != cam_b.size:
        raise LipcapError(f"pair ({cam_a.name}, {cam_b.name}): cameras have different image sizes {cam_a.size} and {cam_b.size}")
    R, T = _relative_pose(cam_a, cam_b)
    if abs(T[0]) < abs(T[1]):
        raise LipcapError(f"pair ({cam_a.name}, {cam_b.name}): baseline is vertical; only horizontal pairs are supported")
    swapped = T[0] > 0  # cam_b's centre is at -x of cam_a: cam_b is the left one
    left, right = (cam_b, cam_a) if swapped else (cam_a, cam_b)
    if swapped:
        R, T = _relative_pose(left, right)
    size = tuple(left.size)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        left.K, left.dist, right.K, right.dist, size, R, T.reshape(3, 1), flags=0, alpha=alpha
    )
    m1x, m1y = cv2.initUndistortRectifyMap(left.K, left.dist, R1, P1, size, cv2.CV_32FC1)
    m2x, m2y = cv2.initUndistortRectifyMap(right.K, right.dist, R2, P2, size, cv2.CV_32FC1)
    w, h = size

    def inside(mx, my):
        return (mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1)

    return Rectification(
        left=left, right=right, swapped=bool(swapped), size=size,
        R1=R1, R2=R2, P1=P1, P2=P2, Q=Q,
        maps=(m1x, m1y, m2x, m2y),
        valid_left=inside(m1x, m1y), valid_right=inside(m2x, m2y),
    )


def working_volume(rig: Rig, *, size_mm=DEFAULT_VOLUME_MM, centre=None):
    """A box in rig coordinates: the volume the rig is set up to capture.

    Parameters
    ----------
    rig : Rig
    size_mm : (float, float, float), keyword-only
        Width, height, depth of the box along the rig axes.
    centre : array [3], optional
        Default: the least-squares point nearest to the optical axes of all
        the rig's IR cameras (where the rig converges).

    Returns
    -------
    array [8, 3]
        The box corners, mm, rig frame.
    """
    if centre is None:
        cams = [c for c in rig.cameras.values() if c.kind == "ir"] or list(rig.cameras.values())
        A = np.zeros((3, 3))
        b = np.zeros(3)
        for c in cams:
            d = c.R[2]  # optical axis in rig coordinates
            M = np.eye(3) - np.outer(d, d)
            A += M
            b += M @ c.centre
        if len(cams) < 2 or np.linalg.cond(A) > 1e8:
            c = cams[0]
            centre = c.centre + 500.0 * c.R[2]
        else:
            centre = np.linalg.solve(A, b)
    centre = np.asarray(centre, np.float64)
    half = np.asarray(size_mm, np.float64) / 2
    s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], np.float64)
    return centre + s * half


def disparity_range(rect: Rectification, volume, *, margin_px: float = 4.0, samples: int = 9):
    """Disparities a working volume can produce in a rectified pair.

    Parameters
    ----------
    rect : Rectification
    volume : array [8, 3]
        Box corners in rig coordinates (:func:`working_volume`).
    margin_px : float, keyword-only
    samples : int, keyword-only
        Points per box edge sampled through the box.

    Returns
    -------
    (int, int)
        ``(min_disparity, num_disparities)``: candidates
        ``min_disparity ... min_disparity + num_disparities - 1``.
    """
    V = np.asarray(volume, np.float64)
    lo, hi = V.min(0), V.max(0)
    g = [np.linspace(lo[i], hi[i], samples) for i in range(3)]
    X = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
    Xr = rect.rig_to_rect(X)
    z = Xr[:, 2]
    Xr = Xr[z > 1e-6]
    if not len(Xr):
        raise LipcapError(f"pair ({rect.left.name}, {rect.right.name}): the working volume is behind the cameras")
    xl = rect.P1[0, 0] * Xr[:, 0] / Xr[:, 2] + rect.P1[0, 2]
    d = rect.disparity_from_depth(Xr[:, 2])
    w = rect.size[0]
    keep = (xl >= 0) & (xl < w)
    d = d[keep] if keep.any() else d
    d0 = int(np.floor(d.min() - margin_px))
    d1 = int(np.ceil(d.max() + margin_px))
    d0 = max(d0, int(np.floor(rect.disparity_offset_px)))
    return d0, max(1, d1 - d0 + 1)
