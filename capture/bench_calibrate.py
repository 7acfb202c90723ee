"""``lipcap bench calibrate``: rig calibration on a rendered board session, against its truth and OpenCV.

The session (:func:`sample_rigs.boards.render_board_session`) is rendered
once and kept; its ``truth/`` (rig and true corners) is read only here, to
judge. The baseline, measured in the same run on the same detections, is
OpenCV's per-camera ``cv2.calibrateCamera`` and pairwise
``cv2.stereoCalibrate`` without rejection or joint fit.
"""

from __future__ import annotations

import json
import resource
from pathlib import Path

import numpy as np

from capture.calib_report import distortion_error_px, epipolar_errors, image_coverage
from capture.calibrate import calibrate_folder
from capture.extrinsics import relative_pose
from lipcap.benchutil import PeakMemory, Timer
from lipcap.board import read_board_file
from lipcap.rigfile import read_rig
from lipcap.take import BoardSession
from sample_rigs.boards import render_board_session

__all__ = ["bench_calibrate", "opencv_baseline"]


def opencv_baseline(intr_flags, dets, board, pairs):
    """Per-camera ``cv2.calibrateCamera`` and pairwise ``cv2.stereoCalibrate`` (no rejection, no joint fit)."""
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    objp = board.object_points()
    out = {"K": {}, "dist": {}, "pairs": {}}
    for c, ds in dets.items():
        ok = [d for d in ds if len(d.ids) >= 6]
        obj = [objp[d.ids].astype(np.float32) for d in ok]
        img = [d.corners.astype(np.float32) for d in ok]
        _, K, dist, _, _ = cv2.calibrateCamera(obj, img, ok[0].size, None, None, flags=intr_flags)
        out["K"][c], out["dist"][c] = K, dist.ravel()[:5]
    for a, b in pairs:
        da = {d.view: d for d in dets[a] if len(d.ids) >= 6}
        db = {d.view: d for d in dets[b] if len(d.ids) >= 6}
        obj, ia, ib = [], [], []
        for v in sorted(set(da) & set(db)):
            common, ka, kb = np.intersect1d(da[v].ids, db[v].ids, return_indices=True)
            if len(common) < 6:
                continue
            obj.append(objp[common].astype(np.float32))
            ia.append(da[v].corners[ka].astype(np.float32))
            ib.append(db[v].corners[kb].astype(np.float32))
        rms, _, _, _, _, R, T, _, _ = cv2.stereoCalibrate(obj, ia, ib, out["K"][a], out["dist"][a], out["K"][b], out["dist"][b],
                                                          da[next(iter(da))].size, flags=cv2.CALIB_FIX_INTRINSIC)
        out["pairs"][(a, b)] = (R, T.ravel(), rms)
    return out


def _cpu_seconds() -> float:
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def _errors(truth, seen, Ks, dists, rel):
    """Largest focal (%), principal point (px), distortion (seen region, whole image; px), baseline (mm) and
    pair rotation (degrees) errors of a calibration against the truth."""
    fe = max(100 * abs(Ks[c][i, i] / truth[c].K[i, i] - 1) for c in truth.cameras for i in (0, 1))
    pe = max(float(np.abs(Ks[c][:2, 2] - truth[c].K[:2, 2]).max()) for c in truth.cameras)
    de = max(distortion_error_px(Ks[c], dists[c], truth[c].K, truth[c].dist, truth[c].size, region=seen[c])
             for c in truth.cameras)
    full = max(distortion_error_px(Ks[c], dists[c], truth[c].K, truth[c].dist, truth[c].size) for c in truth.cameras)
    be, re = 0.0, 0.0
    for a, b in truth.pairs:
        Rt, Tt = relative_pose(truth[a], truth[b])
        Re, Te = rel[(a, b)]
        be = max(be, abs(np.linalg.norm(Te) - np.linalg.norm(Tt)))
        re = max(re, float(np.degrees(np.arccos(np.clip((np.trace(Rt.T @ Re) - 1) / 2, -1, 1)))))
    return fe, pe, (de, full), be, re


def _rig_errors(truth, rig):
    """Largest rotation (degrees) and position (mm) error of every camera relative to the reference camera
    (the whole rig, not only the pairs)."""
    ref = truth.pairs[0][0]
    rig_rot = max(float(np.degrees(np.arccos(np.clip((np.trace(relative_pose(truth[ref], truth[c])[0].T
                                                                     @ relative_pose(rig[ref], rig[c])[0]) - 1) / 2, -1, 1))))
                  for c in truth.cameras)
    rig_pos = max(float(np.linalg.norm(relative_pose(truth[ref], truth[c])[1] - relative_pose(rig[ref], rig[c])[1]))
                  for c in truth.cameras)
    return rig_rot, rig_pos


def _detection_errors(session: Path, dets) -> np.ndarray:
    """Detection noise floor: detected corners against the true projections [n, 2], pixels."""
    derr = []
    for c, ds in dets.items():
        tc = np.load(BoardSession(session).truth.corners(c), allow_pickle=False)
        for d in ds:
            if d.found and d.view.isdigit():
                e = d.corners - tc[int(d.view)][d.ids]
                derr.append(e[np.isfinite(e).all(1)])
    return np.concatenate(derr)


def bench_calibrate(session=None, *, views: int = 30, width: int = 1280, height: int = 1024, jobs=None,
                    progress: bool = True) -> dict:
    """Calibrate a rendered 6-camera board session; figures against its truth and the OpenCV baseline.

    Parameters
    ----------
    session : path, optional
        Board session to use or render (default
        ``.lipcap_bench/calibrate_cover_<views>v_<width>x<height>``). A new
        session covers every camera's image corners; an existing one keeps
        its own board poses.
    views, width, height : int
        Board views and IR image size of a new session.
    jobs : int, optional
        Worker processes (default: all CPUs).
    progress : bool
        Progress bars.

    Returns
    -------
    dict
        The figures, each name with its unit (``_seconds``, ``_mb``, ``_px``, ``_mm``, ``_deg``, ``_pct``).
    """
    session = Path(session) if session else Path(".lipcap_bench") / f"calibrate_cover_{views}v_{width}x{height}"
    sdir = BoardSession(session)
    info = sdir.truth.session
    # a new session covers the image (sample_rigs.boards.covering_poses); an existing one keeps its own plan
    poses = json.loads(info.read_text()).get("poses", "random") if info.is_file() else "cover"
    with Timer() as t_render:  # resumable: a finished session is only checked
        render_board_session(session, views=views, board="charuco", width=width, height=height,
                             supersample=2, jobs=jobs, progress=progress, poses=poses)
    board = read_board_file(sdir.board_txt)
    truth = read_rig(sdir.truth.rig)
    stages = {}
    c0 = _cpu_seconds()
    with PeakMemory() as mem, Timer() as t_all:
        dets, intr, res = calibrate_folder(session / "images", board, pairs=truth.pairs, jobs=jobs,
                                           progress=progress, timings=stages)
    cpu_seconds = _cpu_seconds() - c0
    rig = res.rig
    seen = {c: np.concatenate([d.corners for d in ds if d.found]) for c, ds in dets.items()}
    fe, pe, de, be, re = _errors(truth, seen, {c: rig[c].K for c in rig.cameras}, {c: rig[c].dist for c in rig.cameras},
                                 {p: relative_pose(rig[p[0]], rig[p[1]]) for p in truth.pairs})
    rig_rot, rig_pos = _rig_errors(truth, rig)
    derr = _detection_errors(session, dets)
    with Timer() as t_base:
        base = opencv_baseline(0, dets, board, truth.pairs)
    bfe, bpe, bde, bbe, bre = _errors(truth, seen, base["K"], base["dist"], {p: v[:2] for p, v in base["pairs"].items()})
    cover = {c: image_coverage(np.concatenate([o[1] for k, o in res.observations.items() if k[0] == c]), rig[c].size)
             for c in rig.cameras}
    per_cam_full = {c: round(distortion_error_px(rig[c].K, rig[c].dist, truth[c].K, truth[c].dist, truth[c].size), 4)
                    for c in truth.cameras}
    return {
        "cameras": len(rig.cameras),
        "session_poses": poses,
        "views": views,
        "image_size_px": [width, height],
        "observations": int(sum(len(r) for r in res.residuals.values())),
        "seconds": round(t_all.seconds, 3),
        "cpu_seconds": round(cpu_seconds, 3),
        "detect_seconds": round(stages["detect"], 3),
        "intrinsics_seconds": round(stages["intrinsics"], 3),
        "rig_seconds": round(stages["rig"], 3),
        "render_seconds": round(t_render.seconds, 3),
        "peak_mb": round(mem.peak_mb, 1),
        "max_focal_error_pct": round(fe, 5),
        "max_principal_point_error_px": round(pe, 4),
        "max_distortion_error_px": round(de[0], 4),
        "max_distortion_error_full_image_px": round(de[1], 4),
        "distortion_error_full_image_px": per_cam_full,
        "min_image_corners_covered": min(v["image_corners_covered"] for v in cover.values()),
        "min_coverage_cells_pct": min(v["cells_pct"] for v in cover.values()),
        "cameras_k3_held": sorted(c for c, i in intr.items() if i.fixed_k3),
        "max_baseline_error_mm": round(be, 5),
        "max_rotation_error_deg": round(re, 5),
        "max_rig_rotation_error_deg": round(rig_rot, 5),
        "max_rig_position_error_mm": round(rig_pos, 4),
        "rms_px": round(res.rms_px, 4),
        "detection_error_rms_px": round(float(np.sqrt(np.mean(np.sum(derr**2, 1)))), 4),
        "max_epipolar_rms_px": round(max(epipolar_errors(rig, p, res.observations)["rms_px"] for p in rig.pairs), 4),
        "views_rejected": int(sum(len(i.rejected) for i in intr.values()) + len(res.rejected)),
        "baseline_method": "OpenCV calibrateCamera per camera + stereoCalibrate per pair (CALIB_FIX_INTRINSIC), no rejection",
        "baseline_seconds": round(t_base.seconds, 3),
        "baseline_max_focal_error_pct": round(bfe, 5),
        "baseline_max_principal_point_error_px": round(bpe, 4),
        "baseline_max_distortion_error_px": round(bde[0], 4),
        "baseline_max_distortion_error_full_image_px": round(bde[1], 4),
        "baseline_max_baseline_error_mm": round(bbe, 5),
        "baseline_max_rotation_error_deg": round(bre, 5),
        "baseline_max_pair_rms_px": round(max(v[2] for v in base["pairs"].values()), 4),
    }
