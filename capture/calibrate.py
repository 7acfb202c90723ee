"""Calibrate a rig from a folder of board images: detection, each camera, then the whole rig.

The library entry point behind ``lipcap calibrate``: :func:`calibrate_folder`
runs :func:`capture.detect.detect_session`,
:func:`capture.intrinsics.calibrate_intrinsics` on every camera and
:func:`capture.extrinsics.calibrate_rig` on all of them.
"""

from __future__ import annotations

import time

from capture.detect import GIVE_UP_AFTER, detect_session
from capture.extrinsics import calibrate_rig
from capture.intrinsics import K3_CHOICES, calibrate_intrinsics

__all__ = ["calibrate_folder"]


def calibrate_folder(folder, board, *, pairs=None, reference=None, refine_intrinsics=True, fix_k3=False, k3="auto",
                     min_views=4, jobs=None, progress=True, timings: dict | None = None, cache=None, give_up_after=None,
                     pattern=None):
    """Detect, calibrate each camera, then the rig.

    Parameters
    ----------
    folder : path
        ``<camera>/*.png`` (see :func:`capture.detect.find_camera_images`).
    board : lipcap.board.BoardSpec
    pairs, reference, refine_intrinsics : see :func:`capture.extrinsics.calibrate_rig`.
    fix_k3 : bool
        Keep ``k3 = 0`` (the same as ``k3="fixed"``).
    k3 : {"auto", "free", "fixed"}
        See :func:`capture.intrinsics.calibrate_intrinsics`: by default ``k3``
        is held at 0 for a camera whose views do not determine it.
    min_views : int
        Fewest usable views each camera needs.
    timings : dict, optional
        Filled with the wall-clock seconds of ``detect``, ``intrinsics`` and ``rig``.
    cache : path, optional
        Detection cache folder (see :func:`capture.detect.detect_session`).
    give_up_after : int, optional
        See :func:`capture.detect.detect_session` (default
        :data:`capture.detect.GIVE_UP_AFTER`).
    pattern : str, optional
        Board image names with the view number (``cam0_{frame:04d}.png``;
        see :func:`lipcap.frames.parse_pattern`); by default views are
        matched by the last number in each image's name.

    Returns
    -------
    detections, intrinsics, result
        dict camera -> list of Detection, dict camera -> Intrinsics,
        :class:`capture.extrinsics.RigCalibration`.

    Raises
    ------
    ValueError
        ``k3`` is not one of :data:`capture.intrinsics.K3_CHOICES` (before any image is read).
    LipcapError
        From detection and calibration: what is wrong with the images, naming the camera and view.
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    if k3 not in K3_CHOICES:  # checked before the detection, which takes minutes
        raise ValueError(f"k3 must be 'auto', 'free' or 'fixed', not {k3!r}")
    timings = {} if timings is None else timings
    t0 = time.perf_counter()
    dets = detect_session(folder, board, jobs=jobs, progress=progress, min_views=min_views, cache=cache,
                          give_up_after=GIVE_UP_AFTER if give_up_after is None else give_up_after, pattern=pattern)
    t1 = time.perf_counter()
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    intr = {c: calibrate_intrinsics(d, board, camera=c, flags=flags, min_views=min_views, k3=k3) for c, d in dets.items()}
    t2 = time.perf_counter()
    result = calibrate_rig(intr, board, pairs=pairs, reference=reference, refine_intrinsics=refine_intrinsics)
    timings.update(detect=t1 - t0, intrinsics=t2 - t1, rig=time.perf_counter() - t2)
    return dets, intr, result
