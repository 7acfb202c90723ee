"""``lipcap calibrate`` and ``lipcap bench calibrate``."""

from __future__ import annotations

from pathlib import Path

from lipcap.argtypes import whole_number
from lipcap.console import log

__all__ = ["calibrate_folder", "register", "register_bench"]


_at_least_3 = whole_number(3, "a camera's intrinsics need three views of a plane")


_not_negative = whole_number(0)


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
    """
    import cv2

    from capture.detect import GIVE_UP_AFTER, detect_session
    from capture.extrinsics import calibrate_rig
    from capture.intrinsics import calibrate_intrinsics

    import time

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


def _board_from(args):
    from lipcap.board import board_argument, read_board_file
    from lipcap.errors import LipcapError
    from lipcap.take import BoardSession

    d = Path(args.folder)
    if not d.is_dir():
        raise LipcapError(f"{d}: no such folder")
    if args.board:
        return board_argument(args.board)
    for cand in (BoardSession(d).board_txt, BoardSession(d.parent).board_txt):
        if cand.is_file():
            return read_board_file(cand)
    raise LipcapError(f"{d}: no --board given and no board.txt beside the images (e.g. --board charuco:11x8:15:11:DICT_5X5_100)")


def _calibrate(args) -> int:
    import json
    import sys

    from lipcap.atomic import check_file_replaceable, check_replaceable, record_file
    from lipcap.errors import LipcapError
    from lipcap.rigfile import read_rig, write_rig

    from capture.calib_report import summary, write_report
    from capture.extrinsics import align_rig

    board = _board_from(args)
    pairs = [tuple(p) for p in args.pair] if args.pair else None
    out = Path(args.output)
    if out.suffix not in (".yaml", ".yml"):
        raise LipcapError(f"{out}: the calibration is written as OpenCV YAML; give a .yaml name")
    check_file_replaceable(out, overwrite=args.overwrite)  # a rig file of the user's is never replaced unasked
    if args.report:  # refuse a report folder that would replace the user's files, before the work
        rep = Path(args.report)
        if rep.resolve() == Path(args.folder).resolve() or rep.resolve() in Path(args.folder).resolve().parents:
            raise LipcapError(f"{rep}: the report folder is the image folder or holds it; give a separate --report folder")
        check_replaceable(rep, "calibration report", overwrite=args.overwrite)
    ref_rig = read_rig(args.align_to) if args.align_to else None
    dets, intr, result = calibrate_folder(args.folder, board, pairs=pairs, reference=args.reference,
                                          refine_intrinsics=not args.fixed_intrinsics, fix_k3=args.fix_k3, k3=args.k3,
                                          min_views=args.min_views, jobs=args.jobs, cache=args.cache,
                                          give_up_after=args.give_up_after, pattern=args.pattern,
                                          progress=not args.json and sys.stderr.isatty())
    if ref_rig is not None:
        result.rig = align_rig(result.rig, ref_rig)
        result.frame = f"aligned to the rig frame of {args.align_to}"
    if args.report:
        images = {c: {d.view: d.path for d in ds} for c, ds in dets.items()}
        s = write_report(args.report, result, intr, board=str(board), images=images, overwrite=args.overwrite)
    else:
        s = summary(result, intr, board=str(board))
    write_rig(out, result.rig, comment=f"lipcap calibrate: board {board}, RMS {result.rms_px:.3f} px; rig frame: {result.frame}")
    record_file(out)
    for w in s["warnings"]:
        log.warning(f"{w}")
    if args.json:
        print(json.dumps(s))
    else:
        print(f"rig: {len(result.rig.cameras)} cameras, RMS {result.rms_px:.3f} px over {s['observations']} corners -> {out}")
        for n, c in s["cameras"].items():
            print(f"  {n:16s} RMS {c['rms_px']:.3f} px  f {c['K'][0][0]:.2f} {c['K'][1][1]:.2f}  "
                  f"c {c['K'][0][2]:.2f} {c['K'][1][2]:.2f}  {len(c['views_used'])} views, {len(c['views_rejected'])} rejected  "
                  f"coverage {c['coverage']['cells_pct']:.0f} %, image corners {c['coverage']['image_corners_covered']}/4")
        for p, q in s["pairs"].items():
            print(f"  {p:33s} RMS {q['rms_px']:.3f} px  baseline {q['baseline_mm']:.3f} +/- {q['baseline_std_mm']:.3f} mm  "
                  f"epipolar RMS {q['epipolar_rms_px']:.3f} px")
        for r in s["rejected"]:
            print(f"  rejected {r['camera']}/{r['view']}: {r['reason']}")
        if args.report:
            print(f"report: {args.report}")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "calibrate", help="calibrate camera pairs and the whole rig from board images",
        description="Detect a ChArUco board or chessboard in DIR/<camera>/*.png (or .jpg, .tif), calibrate each camera, "
                    "then every camera's pose in one rig frame with a joint bundle adjustment; write rig.yaml. Views "
                    "are matched across cameras by the last number in each image's name (camA_000003.png and "
                    "camB_000003.png are one board pose).")
    p.add_argument("folder", metavar="DIR", help="folder of <camera>/ sub-folders of board images")
    p.add_argument("--board", metavar="SPEC", help="board spec, e.g. charuco:11x8:15:11:DICT_5X5_100 or chessboard:9x6:25, "
                                                   "or @FILE: the spec in a file, e.g. @boards/board.txt as lipcap rig "
                                                   "boards writes it (default: DIR/board.txt or its parent's)")
    p.add_argument("-o", "--output", required=True, metavar="RIG.yaml", help="calibration to write (OpenCV YAML)")
    p.add_argument("--report", metavar="OUT", help="write figures, per-view errors and PNGs to this folder")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an -o file lipcap did not write, and write the --report into a folder lipcap cannot "
                        "prove it wrote, beside the files there (none of those is replaced)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    p.add_argument("--pair", nargs=2, action="append", metavar=("A", "B"),
                   help="a stereo pair (repeatable; default: <name>0 with <name>1)")
    p.add_argument("--reference", metavar="CAMERA", help="camera whose frame is the rig frame (default: first of the first pair)")
    p.add_argument("--align-to", metavar="RIG.yaml", help="express the result in this rig's frame (fitted over shared camera names)")
    p.add_argument("--k3", choices=("auto", "free", "fixed"), default="auto",
                   help="the r^6 distortion term: auto (default) holds it at 0 for a camera whose views do not "
                        "determine it (fitted value within 3 standard deviations of 0); free; fixed (= --fix-k3)")
    p.add_argument("--fix-k3", action="store_true", help="keep k3 = 0")
    p.add_argument("--fixed-intrinsics", action="store_true", help="do not refine intrinsics in the joint adjustment")
    p.add_argument("--min-views", type=_at_least_3, default=4, metavar="N", help="fewest usable views per camera (default 4, at least 3)")
    p.add_argument("--cache", metavar="DIR", help="keep each image's detection here; a rerun or an interrupted run "
                                                  "detects only what is missing or changed")
    p.add_argument("--give-up-after", type=_not_negative, default=None, metavar="N",
                   help="stop when none of a camera's first N images shows the chessboard (default 8; 0: look at "
                        "every image); a ChArUco board is looked for in every image")
    p.add_argument("--pattern", metavar="NAME",
                   help="board image names with the view number, e.g. 'cam0_{frame:04d}.png' or '{camera}_{frame}.jpg' "
                        "(default: any image, numbered by the last number in its name)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes for detection (default: all CPUs)")
    p.set_defaults(func=_calibrate)


# --------------------------------------------------------------------------- benchmark

def _opencv_baseline(intr_flags, dets, board, pairs):
    """Per-camera ``cv2.calibrateCamera`` and pairwise ``cv2.stereoCalibrate`` (no rejection, no joint fit)."""
    import cv2
    import numpy as np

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


def _bench(args) -> int:
    import json

    import numpy as np

    from lipcap.benchutil import PeakMemory, Timer, emit
    from lipcap.board import read_board_file
    from lipcap.rigfile import read_rig
    from lipcap.take import BoardSession

    from capture.calib_report import distortion_error_px, epipolar_errors, image_coverage
    from capture.extrinsics import relative_pose

    session = Path(args.session) if args.session else Path(".lipcap_bench") / f"calibrate_cover_{args.views}v_{args.width}x{args.height}"
    from sample_rigs.boards import render_board_session

    sdir = BoardSession(session)
    info = sdir.truth.session
    # a new session covers the image (sample_rigs.boards.covering_poses); an existing one keeps its own plan
    poses = json.loads(info.read_text()).get("poses", "random") if info.is_file() else "cover"
    with Timer() as t_render:  # resumable: a finished session is only checked
        render_board_session(session, views=args.views, board="charuco", width=args.width, height=args.height,
                             supersample=2, jobs=args.jobs, progress=not args.json, poses=poses)
    board = read_board_file(sdir.board_txt)
    truth = read_rig(sdir.truth.rig)
    import resource

    def cpu():
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    stages = {}
    c0 = cpu()
    with PeakMemory() as mem, Timer() as t_all:
        dets, intr, res = calibrate_folder(session / "images", board, pairs=truth.pairs, jobs=args.jobs,
                                           progress=not args.json, timings=stages)
    cpu_seconds = cpu() - c0
    rig = res.rig

    def errs(Ks, dists, rel):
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

    seen = {c: np.concatenate([d.corners for d in ds if d.found]) for c, ds in dets.items()}
    fe, pe, de, be, re = errs({c: rig[c].K for c in rig.cameras}, {c: rig[c].dist for c in rig.cameras},
                              {p: relative_pose(rig[p[0]], rig[p[1]]) for p in truth.pairs})
    # every camera relative to the reference camera (the whole rig, not only the pairs)
    ref = truth.pairs[0][0]
    rig_rot = max(float(np.degrees(np.arccos(np.clip((np.trace(relative_pose(truth[ref], truth[c])[0].T
                                                                     @ relative_pose(rig[ref], rig[c])[0]) - 1) / 2, -1, 1))))
                  for c in truth.cameras)
    rig_pos = max(float(np.linalg.norm(relative_pose(truth[ref], truth[c])[1] - relative_pose(rig[ref], rig[c])[1]))
                  for c in truth.cameras)
    # detection noise floor: detected corners against the true projections
    derr = []
    for c, ds in dets.items():
        tc = np.load(sdir.truth.corners(c), allow_pickle=False)
        for d in ds:
            if d.found and d.view.isdigit():
                e = d.corners - tc[int(d.view)][d.ids]
                derr.append(e[np.isfinite(e).all(1)])
    derr = np.concatenate(derr)
    with Timer() as t_base:
        base = _opencv_baseline(0, dets, board, truth.pairs)
    bfe, bpe, bde, bbe, bre = errs(base["K"], base["dist"], {p: v[:2] for p, v in base["pairs"].items()})
    cover = {c: image_coverage(np.concatenate([o[1] for k, o in res.observations.items() if k[0] == c]), rig[c].size)
             for c in rig.cameras}
    per_cam_full = {c: round(distortion_error_px(rig[c].K, rig[c].dist, truth[c].K, truth[c].dist, truth[c].size), 4)
                    for c in truth.cameras}
    result = {
        "cameras": len(rig.cameras),
        "session_poses": poses,
        "views": args.views,
        "image_size_px": [args.width, args.height],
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
    emit(result, args.json)
    return 0


def register_bench(bench_sub) -> None:
    p = bench_sub.add_parser(
        "calibrate", help="time and accuracy of rig calibration on a rendered board session",
        description="Calibrate a rendered 6-camera board session and compare with its truth and with an OpenCV "
                    "per-camera + pairwise baseline. The session is rendered once and kept (resumable); a new one "
                    "covers every camera's image corners, an existing one is used with its own board poses.")
    p.add_argument("--session", metavar="DIR", help="board session to use or render (default .lipcap_bench/calibrate_...)")
    p.add_argument("--views", type=int, default=30, help="board views (default 30)")
    p.add_argument("--width", type=int, default=1280, help="IR image width (default 1280)")
    p.add_argument("--height", type=int, default=1024, help="IR image height (default 1024)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all CPUs)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)
