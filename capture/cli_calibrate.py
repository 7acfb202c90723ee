"""``lipcap calibrate`` and ``lipcap bench calibrate``: arguments in, :mod:`capture.calibrate` and
:mod:`capture.bench_calibrate` called.

The handlers import the library (NumPy, OpenCV, SciPy) when they run, not at the top, so that
``lipcap --help`` stays fast.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lipcap.argtypes import whole_number
from lipcap.cli_errors import as_command_line, in_flags
from lipcap.console import log
from lipcap.errors import LipcapError

__all__ = ["register", "register_bench"]


_at_least_3 = whole_number(3, "a camera's intrinsics need three views of a plane")


_not_negative = whole_number(0)


#: parameters of the calibration library whose names are not their flags' (``pairs`` is set by ``--pair``),
#: with those its messages advise changing
_FLAGS = {"min_views": "--min-views", "give_up_after": "--give-up-after", "pattern": "--pattern", "k3": "--k3",
          "reference": "--reference", "pairs": "--pair"}


def _in_flags(message: str) -> str:
    """A library message with the parameters it advises changing named by their flags (``lower --min-views``)."""
    return in_flags(message, _FLAGS)


def _as_command_line():
    """Library errors in the command line's words: a parameter misused is a usage error naming its flag."""
    return as_command_line(_FLAGS)


def _board_from(args):
    from lipcap.board import board_argument, read_board_file  # lazy: NumPy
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
    # lazy: NumPy, PyYAML, OpenCV and SciPy, kept off `lipcap --help`
    from lipcap.atomic import check_file_replaceable, check_replaceable, record_file
    from lipcap.rigfile import read_rig, write_rig

    from capture.calib_report import summary, write_report
    from capture.calibrate import calibrate_folder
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
    with _as_command_line():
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

def _bench(args) -> int:
    # lazy: the bench renders and calibrates (NumPy, OpenCV, SciPy), kept off `lipcap --help`
    from lipcap.benchutil import emit

    from capture.bench_calibrate import bench_calibrate

    emit(bench_calibrate(args.session, views=args.views, width=args.width, height=args.height, jobs=args.jobs,
                         progress=not args.json), args.json)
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
