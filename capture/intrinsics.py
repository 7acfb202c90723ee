"""Per-camera intrinsic calibration with outlier rejection.

One camera's detections are calibrated with OpenCV's pinhole model and
5-term distortion (``k1 k2 p1 p2 k3``). Bad data is rejected and reported,
never silently kept:

* a view with too few corners, or corners all on one line, is rejected
  before the fit;
* a corner whose residual is far beyond the robust spread of all residuals
  (a misdetection) is dropped; a view with many such corners is rejected;
* a view whose board is seen too obliquely (its normal more than
  ``max_obliquity_deg`` from the line of sight) is rejected: foreshortened
  squares bring the ArUco markers' edges into the corner refinement window
  and bias the corners by tenths of a pixel (measured on renders: 0.04 px
  median error up to 60 degrees, a tenth of the corners off by more than
  0.2 px beyond 65);
* a view whose RMS reprojection error stands out from the others is rejected
  and the camera recalibrated without it.

The sixth-order radial term ``k3`` is held at 0 when the views do not
determine it (``k3="auto"``): left free it trades off against ``k1``, ``k2``
and swings the model at the image corners.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lipcap.board import BoardSpec
from lipcap.errors import LipcapError

__all__ = ["K3_CHOICES", "Intrinsics", "calibrate_intrinsics", "reprojection_residuals", "robust_sigma", "view_obliquity_deg"]

#: the values of ``k3`` of :func:`calibrate_intrinsics`
K3_CHOICES = ("auto", "free", "fixed")


@dataclass
class Intrinsics:
    """The calibration of one camera.

    Attributes
    ----------
    camera : str
    size : (int, int)
        Image (width, height), pixels.
    K : ndarray [3, 3]
        Camera matrix, pixels.
    dist : ndarray [5]
        ``k1 k2 p1 p2 k3``.
    rms_px : float
        RMS reprojection error (2D distance) over the kept corners.
    std_K_px : ndarray [4]
        Standard deviations of ``fx fy cx cy`` from the fit's covariance.
    observations : dict view -> (ids [M] int32, corners [M, 2] float64)
        The corners kept, per kept view.
    poses : dict view -> (rvec [3], tvec [3])
        Board -> camera pose of each kept view (mm).
    view_rms_px : dict view -> float
        RMS reprojection error per kept view.
    rejected : dict view -> str
        Views not used, with the reason.
    dropped_corners : dict view -> int
        Corners dropped as outliers in kept views.
    std_dist : ndarray [5]
        Standard deviations of ``k1 k2 p1 p2 k3`` from the fit's covariance.
    fixed_k3 : bool
        Whether ``k3`` was held at 0 (asked for, or chosen by ``k3="auto"``).
    k3_note : str
        Why, in words.
    """

    camera: str
    size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    std_K_px: np.ndarray
    std_dist: np.ndarray = field(default_factory=lambda: np.full(5, np.nan))
    observations: dict = field(default_factory=dict)
    poses: dict = field(default_factory=dict)
    view_rms_px: dict = field(default_factory=dict)
    rejected: dict = field(default_factory=dict)
    dropped_corners: dict = field(default_factory=dict)
    fixed_k3: bool = False
    k3_note: str = ""


def robust_sigma(x) -> float:
    """Scale of ``x`` from its median absolute deviation (Gaussian-consistent)."""
    x = np.asarray(x, np.float64)
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if x.size else 0.0


def reprojection_residuals(obj, img, rvec, tvec, K, dist) -> np.ndarray:
    """Image residuals ``projected - observed`` [M, 2], pixels."""
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    uv, _ = cv2.projectPoints(np.asarray(obj, np.float64).reshape(-1, 1, 3), np.asarray(rvec, np.float64),
                              np.asarray(tvec, np.float64), K, dist)
    return uv.reshape(-1, 2) - np.asarray(img, np.float64).reshape(-1, 2)


def view_obliquity_deg(obj, rvec, tvec) -> float:
    """Angle between a board's normal and the line of sight to its points, degrees.

    ``obj`` [M, 3] board points (mm), ``rvec``/``tvec`` the board -> camera
    pose. 0 is face-on, 90 edge-on.
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    R = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3))[0]
    X = R @ np.asarray(obj, np.float64).reshape(-1, 3).mean(0) + np.asarray(tvec, np.float64).reshape(3)
    c = abs(float(R[:, 2] @ X)) / max(float(np.linalg.norm(X)), 1e-12)
    return float(np.degrees(np.arccos(min(c, 1.0))))


def _collinear(obj: np.ndarray, tol: float) -> bool:
    c = obj[:, :2] - obj[:, :2].mean(0)
    s = np.linalg.svd(c, compute_uv=False)
    return s.size < 2 or s[1] < tol * np.sqrt(len(obj))


@dataclass
class _Fit:
    """One ``cv2.calibrateCameraExtended`` over a set of views, with every view's residuals."""

    names: list
    K: np.ndarray
    dist: np.ndarray
    rvecs: list
    tvecs: list
    std: np.ndarray  # fx fy cx cy k1 k2 p1 p2 k3 ..., flat
    res: dict  # view -> residuals [M, 2]


def _fit(views: dict, objp: np.ndarray, size, flags: int, camera: str, K0=None, d0=None) -> _Fit:
    """Calibrate on ``views`` (view -> (ids, corners)) and take every view's reprojection residuals."""
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    names = list(views)
    obj = [objp[views[v][0]].astype(np.float32).reshape(-1, 1, 3) for v in names]
    img = [views[v][1].astype(np.float32).reshape(-1, 1, 2) for v in names]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    try:
        _, K, dist, rvecs, tvecs, std, _, _ = cv2.calibrateCameraExtended(obj, img, size, K0, d0, flags=flags,
                                                                         criteria=crit)
    except cv2.error as e:
        raise LipcapError(f"camera {camera}: calibration failed ({str(e).strip().splitlines()[-1]})") from None
    res = {v: reprojection_residuals(objp[views[v][0]], views[v][1], rvecs[i], tvecs[i], K, dist)
           for i, v in enumerate(names)}
    return _Fit(names, K, dist, rvecs, tvecs, np.asarray(std, np.float64).ravel(), res)


def _usable_views(detections, board: BoardSpec, objp: np.ndarray, min_corners: int, rejected: dict) -> tuple[dict, int]:
    """The views worth a fit (view -> (ids, corners)) and how many images had a detection; others go to ``rejected``."""
    views: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    n_found = 0
    for d in detections:
        if not d.found:
            rejected[d.view] = f"no board found ({d.note})" if d.note else "no board found"
            continue
        n_found += 1
        if len(d.ids) < min_corners:
            rejected[d.view] = f"only {len(d.ids)} corners (at least {min_corners} needed)"
            continue
        if _collinear(objp[d.ids], 0.25 * board.square_mm):
            rejected[d.view] = "corners lie on one line (no homography)"
            continue
        views[d.view] = (np.asarray(d.ids, np.int32), np.asarray(d.corners, np.float64))
    return views, n_found


def _reject_oblique(views: dict, fit: _Fit, objp: np.ndarray, rejected: dict, max_obliquity_deg: float,
                    min_views: int) -> bool:
    """Reject the views whose fitted board is seen too obliquely (while more than ``min_views`` are left)."""
    changed = False
    for i, v in enumerate(fit.names):
        a = view_obliquity_deg(objp[views[v][0]], fit.rvecs[i], fit.tvecs[i])
        if a > max_obliquity_deg and len(views) > min_views:
            rejected[v] = (f"board seen {a:.1f} degrees from face-on (more than {max_obliquity_deg:g}: "
                           "foreshortened corners are biased)")
            del views[v]
            changed = True
    return changed


def _drop_outlying_corners(views: dict, fit: _Fit, rejected: dict, dropped: dict, *, sigmas: float, min_px: float,
                           max_fraction: float, min_corners: int) -> bool:
    """Drop corners far beyond the robust spread of all residuals; reject views with many of them."""
    allres = np.concatenate(list(fit.res.values()))
    sigma = robust_sigma(allres.ravel())
    thr = max(sigmas * sigma, min_px)
    changed = False
    for v in fit.names:
        bad = np.linalg.norm(fit.res[v], axis=1) > thr
        if bad.mean() > max_fraction:
            rejected[v] = (f"{int(bad.sum())} of {bad.size} corners off by more than {thr:.2f} px "
                           "(a misdetected board)")
            del views[v]
            changed = True
        elif bad.any():
            ids, c = views[v]
            views[v] = (ids[~bad], c[~bad])
            dropped[v] = dropped.get(v, 0) + int(bad.sum())
            changed = True
            if len(views[v][0]) < min_corners:
                rejected[v] = f"only {len(views[v][0])} corners left after dropping outliers"
                del views[v]
    return changed


def _reject_outlying_views(views: dict, fit: _Fit, rejected: dict, factor: float, min_px: float) -> bool:
    """Reject the views whose RMS stands out from the median view's."""
    vrms = {v: _rms(r) for v, r in fit.res.items()}
    med = float(np.median(list(vrms.values())))
    lim = max(factor * med, med + min_px)
    changed = False
    for v, e in vrms.items():
        if e > lim:
            rejected[v] = f"reprojection RMS {e:.2f} px, {e / med:.1f}x the median view's {med:.2f} px"
            del views[v]
            changed = True
    return changed


def _rms(r: np.ndarray) -> float:
    """RMS of the 2D distances of residuals [M, 2]."""
    return float(np.sqrt(np.mean(np.sum(r**2, axis=1))))


def calibrate_intrinsics(
    detections,
    board: BoardSpec,
    *,
    camera: str = "",
    size: tuple[int, int] | None = None,
    flags: int = 0,
    min_corners: int = 8,
    min_views: int = 4,
    corner_outlier_sigmas: float = 6.0,
    corner_outlier_min_px: float = 1.0,
    max_outlier_fraction: float = 0.2,
    view_outlier_factor: float = 2.5,
    view_outlier_min_px: float = 0.3,
    max_rounds: int = 4,
    max_obliquity_deg: float | None = 60.0,
    k3: str = "auto",
    k3_min_sigmas: float = 3.0,
) -> Intrinsics:
    """Calibrate one camera from its board detections.

    Parameters
    ----------
    detections : list of Detection
        All images of the camera (those where nothing was found are reported
        as rejected).
    board : BoardSpec
    camera : str
        Name used in messages (default: the detections' camera).
    size : (w, h), optional
        Image size (default: the detections').
    flags : int
        ``cv2.calibrateCamera`` flags, e.g. ``cv2.CALIB_FIX_K3``.
    min_corners : int
        Fewest corners a view needs.
    min_views : int
        Fewest kept views; fewer is an error that says how many were found.
    corner_outlier_sigmas, corner_outlier_min_px : float
        A corner is an outlier when its residual exceeds
        ``max(corner_outlier_sigmas * sigma, corner_outlier_min_px)``,
        ``sigma`` the robust per-axis spread of all residuals.
    max_outlier_fraction : float
        A view with a larger fraction of outlying corners is rejected.
    view_outlier_factor, view_outlier_min_px : float
        A view is rejected when its RMS exceeds both ``view_outlier_factor``
        times the median view RMS and the median plus ``view_outlier_min_px``.
    max_rounds : int
        Rejection/recalibration rounds.
    max_obliquity_deg : float or None
        A view whose fitted board normal is further than this from the line
        of sight to the board's detected corners is rejected (``None``: keep
        every view). Judged only from the fit, so it needs no truth.
    k3 : {"auto", "free", "fixed"}
        The sixth-order radial term. ``"auto"``: fitted, then held at 0 and the
        camera refitted when the fitted value lies within ``k3_min_sigmas``
        standard deviations of 0 (the views do not determine it; a wide-angle
        lens with strong ``k3`` keeps it). ``"fixed"`` is ``cv2.CALIB_FIX_K3``
        (also implied by that flag).
    k3_min_sigmas : float

    Returns
    -------
    Intrinsics

    Notes
    -----
    Zhang's planar calibration [1]_ as implemented by
    ``cv2.calibrateCameraExtended`` (homography initialisation, then
    Levenberg-Marquardt over intrinsics, distortion and board poses),
    wrapped in a rejection loop.

    References
    ----------
    .. [1] Z. Zhang, "A flexible new technique for camera calibration",
       IEEE TPAMI 22(11), 2000.
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    if k3 not in K3_CHOICES:
        raise ValueError(f"k3 must be 'auto', 'free' or 'fixed', not {k3!r}")
    if k3 == "fixed":
        flags |= cv2.CALIB_FIX_K3
    detections = list(detections)
    if not detections:
        raise LipcapError(f"camera {camera}: no images")
    camera = camera or detections[0].camera
    size = tuple(size or detections[0].size)
    objp = board.object_points()
    rejected: dict[str, str] = {}
    views, n_found = _usable_views(detections, board, objp, min_corners, rejected)

    def need(n_kept):
        if n_kept < min_views:
            raise LipcapError(
                f"camera {camera}: {n_kept} usable views of the board ({n_found} of {len(detections)} images with a "
                f"detection, {len(rejected)} rejected); at least {min_views} are needed")

    need(len(views))
    dropped: dict[str, int] = {}
    for _ in range(max_rounds):
        fit = _fit(views, objp, size, flags, camera)
        if max_obliquity_deg is not None and _reject_oblique(views, fit, objp, rejected, max_obliquity_deg, min_views):
            need(len(views))
            continue
        changed = _drop_outlying_corners(views, fit, rejected, dropped, sigmas=corner_outlier_sigmas,
                                         min_px=corner_outlier_min_px, max_fraction=max_outlier_fraction,
                                         min_corners=min_corners)
        if not changed:
            changed = _reject_outlying_views(views, fit, rejected, view_outlier_factor, view_outlier_min_px)
        if not changed:
            break
        need(len(views))
    else:
        # the last round changed the data: refit once more on what is left
        fit = _fit(views, objp, size, flags, camera)
    fit, fixed_k3, k3_note = _settle_k3(views, fit, objp, size, flags, camera, k3, k3_min_sigmas)
    return _intrinsics(camera, size, views, fit, rejected, dropped, fixed_k3, k3_note)


def _settle_k3(views: dict, fit: _Fit, objp: np.ndarray, size, flags: int, camera: str, k3: str,
               k3_min_sigmas: float) -> tuple[_Fit, bool, str]:
    """The final fit, whether ``k3`` is held at 0 and why: refitted with ``k3 = 0`` where ``k3="auto"`` and the
    views do not determine it."""
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    fixed_k3 = bool(flags & cv2.CALIB_FIX_K3)
    k3_note = "held at 0 (requested)" if fixed_k3 else f"fitted: {float(fit.dist.ravel()[4]):.4f} +/- {fit.std[8]:.4f}"
    if k3 == "auto" and not fixed_k3:
        k3v, s3 = float(np.asarray(fit.dist).ravel()[4]), float(fit.std[8])
        if not abs(k3v) > k3_min_sigmas * s3:
            # k3 (r^6) is barely constrained where the board was seen; left free it
            # trades off against k1, k2 and swings the model at the image corners
            d0 = np.zeros(5)
            d0[:4] = np.asarray(fit.dist, np.float64).ravel()[:4]
            fit = _fit(views, objp, size, flags | cv2.CALIB_FIX_K3 | cv2.CALIB_USE_INTRINSIC_GUESS, camera,
                       K0=np.asarray(fit.K, np.float64).copy(), d0=d0)
            fixed_k3 = True
            k3_note = (f"held at 0: fitted free it was {k3v:.4f} +/- {s3:.4f}, within {k3_min_sigmas:g} standard "
                       "deviations of 0 (not determined by these views)")
    return fit, fixed_k3, k3_note


def _intrinsics(camera: str, size, views: dict, fit: _Fit, rejected: dict, dropped: dict, fixed_k3: bool,
                k3_note: str) -> Intrinsics:
    """The :class:`Intrinsics` of the last fit over the kept ``views``."""
    names = list(views)
    allres = np.concatenate([fit.res[v] for v in names])
    return Intrinsics(
        camera=camera,
        size=size,
        K=np.asarray(fit.K, np.float64),
        dist=np.asarray(fit.dist, np.float64).ravel()[:5],
        rms_px=_rms(allres),
        std_K_px=fit.std[:4],
        std_dist=fit.std[4:9],
        observations={v: views[v] for v in names},
        poses={v: (np.asarray(fit.rvecs[i], np.float64).ravel(), np.asarray(fit.tvecs[i], np.float64).ravel())
               for i, v in enumerate(names)},
        view_rms_px={v: _rms(fit.res[v]) for v in names},
        rejected=rejected,
        dropped_corners=dropped,
        fixed_k3=fixed_k3,
        k3_note=k3_note,
    )
