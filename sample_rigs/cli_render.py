"""``lipcap rig render``, ``lipcap rig boards`` and ``lipcap bench render``."""

from __future__ import annotations

import argparse
import json
import time

from lipcap.atomic import load_json
from lipcap.console import progress_enabled
from lipcap.take import BoardSession, Take


def _sensor_args(p, *, noise_default=True):
    g = p.add_argument_group("sensor realism (each switchable)")
    g.add_argument("--noise", action=argparse.BooleanOptionalAction, default=noise_default,
                   help="shot and read noise (default: on)")
    g.add_argument("--blur", type=float, default=0.7, metavar="SIGMA_PX",
                   help="Gaussian defocus blur, pixels (0 = off; default 0.7)")
    g.add_argument("--vignetting", type=float, default=0.25, metavar="FRACTION",
                   help="brightness fall-off at the image corner (0 = off; default 0.25)")
    g.add_argument("--ir-bits", type=int, choices=(8, 16), default=8, help="IR image bit depth (colour is 8-bit)")
    g.add_argument("--supersample", type=int, default=None, metavar="S",
                   help="S x S samples per pixel for anti-aliasing (default: 3 for boards, 1 for takes, whose "
                        "speckle and paint edges are band-limited already)")


def _sensors(args):
    from sample_rigs.sensor import Sensor

    if args.blur < 0 or not 0 <= args.vignetting < 1:
        from lipcap.errors import LipcapError, UsageError

        raise UsageError("--blur must be >= 0 and --vignetting in [0, 1)")
    base = dict(noise=args.noise, blur_sigma_px=args.blur, vignetting=args.vignetting)
    return Sensor(**base, bits=args.ir_bits), Sensor(**base, bits=8)


def _realism_args(p):
    g = p.add_argument_group("skin and camera realism of the IR images (docs/take.md)")
    g.add_argument("--realism", action="append", default=[], metavar="KEY=VALUE",
                   help="change one setting of sample_rigs.realism.Realism, e.g. motion_blur=off, shutter_ms=2, "
                        "skin_scatter_mm=0.6 (repeatable; default: every effect on at real-capture values)")
    g.add_argument("--no-realism", action="store_true",
                   help="every effect off (the clean renders; --realism then switches single effects on)")


def _realism(args):
    from lipcap.errors import UsageError
    from sample_rigs.realism import Realism

    base = Realism.off() if args.no_realism else Realism()
    try:
        return base.with_overrides(args.realism)
    except (TypeError, ValueError) as e:
        raise UsageError(f"--realism {e}") from None


def _boards(args) -> int:
    from lipcap.errors import LipcapError, UsageError
    from sample_rigs.boards import render_board_session

    if args.supersample is not None and args.supersample < 1:
        raise UsageError("--supersample must be at least 1")
    ir, colour = _sensors(args)
    t0 = time.perf_counter()
    out = render_board_session(args.out, views=args.views, board=args.board, width=args.width, height=args.height,
                               seed=args.seed, sensor=ir, colour_sensor=colour, supersample=args.supersample or 3,
                               jobs=args.jobs, progress=progress_enabled(args))
    board_txt = BoardSession(out).board_txt
    summary = {"out": str(out), "views": args.views, "board": board_txt.read_text().strip()
               if board_txt.is_file() else args.board, "board_file": str(board_txt), "width": args.width, "height": args.height,
               "wall_seconds": round(time.perf_counter() - t0, 2)}
    print(json.dumps(summary) if args.json else out)
    return 0


def _render(args) -> int:
    from lipcap.errors import LipcapError, UsageError
    from sample_rigs.take import render_take

    if args.seconds <= 0:
        raise UsageError(f"--seconds must be positive, not {args.seconds}")
    if args.supersample is not None and args.supersample < 1:
        raise UsageError("--supersample must be at least 1")
    if args.subject < 0:
        raise UsageError(f"--subject must be a non-negative integer, not {args.subject}")
    ir, colour = _sensors(args)
    realism = _realism(args)
    t0 = time.perf_counter()
    out = render_take(args.out, seconds=args.seconds, width=args.width, height=args.height, seed=args.seed,
                      subject=args.subject, ir_sensor=ir, colour_sensor=colour, n_markers=args.markers, jobs=args.jobs,
                      supersample=args.supersample or 1, mesh=args.mesh, progress=progress_enabled(args),
                      realism=realism)
    info = load_json(Take(out).take_json)
    summary = {"out": str(out), "frames": info.get("frames"), "sentences": info.get("sentences"),
               "width": args.width, "height": args.height, "wall_seconds": round(time.perf_counter() - t0, 2)}
    print(json.dumps(summary) if args.json else out)
    return 0


def register(sub) -> None:
    p = sub.add_parser("boards", help="render a calibration-board session with true poses and corners",
                       description="Render a board moved and tilted through the rig's working volume, seen by every "
                                   "camera: DIR/images/<camera>/, DIR/board.txt (the board's spec, for lipcap calibrate "
                                   "--board @DIR/board.txt) and the true calibration, board poses and corner projections "
                                   "in DIR/truth/.")
    p.add_argument("--views", type=int, default=40, help="board poses (default 40)")
    p.add_argument("--board", default="charuco",
                   help="charuco | chessboard (lipcap.board defaults) or a full spec, e.g. charuco:11x8:15:11:DICT_5X5_100")
    p.add_argument("-o", "--output", "--out", dest="out", required=True, metavar="DIR",
                   help="session folder (an unfinished one is resumed)")
    p.add_argument("--width", type=int, default=1280, help="IR image width (default 1280)")
    p.add_argument("--height", type=int, default=1024, help="IR image height (default 1024)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all CPUs)")
    _sensor_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object (the session folder, views, board)")
    p.set_defaults(func=_boards)

    p = sub.add_parser("render", help="render a talking-face take through the rig, with truth",
                       description="Generate a talking face and render every frame through the two-pod rig: IR speckle "
                                   "and colour images, phones and truth/ (the true calibration truth/rig.yaml, mesh, depth, "
                                   "markers, projectors). The take has no rig.yaml of its own: calibrate the rig from a "
                                   "board session and pass --rig to the stages (or --rig TAKE/truth/rig.yaml to judge "
                                   "them against the truth). An unfinished take with the same settings is resumed.")
    p.add_argument("--seconds", type=float, required=True, help="take length in seconds (60 frames each)")
    p.add_argument("-o", "--output", "--out", dest="out", required=True, metavar="TAKE", help="take folder")
    p.add_argument("--width", type=int, default=1280, help="IR image width (default 1280; colour scales with it)")
    p.add_argument("--height", type=int, default=1024, help="IR image height (default 1024)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--subject", type=int, default=1, metavar="SEED",
                   help="the talker's identity (default 1; 0 is the base face that templates are wrapped from)")
    p.add_argument("--markers", type=int, default=36, help="point markers on the lower face (default 36)")
    p.add_argument("--mesh", default=None, metavar="SEQ",
                   help="render this mesh sequence (shared format, face frame) instead of generating one")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all CPUs)")
    _sensor_args(p)
    _realism_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object (the take folder, frames, sentences)")
    p.set_defaults(func=_render)


def register_bench(bench_sub) -> None:
    p = bench_sub.add_parser("render", help="seconds per frame set (six cameras) and peak memory",
                             description="Render frame sets of the talking face at full resolution; report seconds "
                                         "per frame set at two supersamplings, the numba lens inversion against its NumPy baseline, and peak memory.")
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=1024)
    p.add_argument("--frames", type=int, default=3, help="frame sets to time (default 3)")
    p.add_argument("--supersample", type=int, default=1, help="samples per pixel side timed (default 1, as lipcap rig render)")
    p.add_argument("--compare-supersample", type=int, default=2, help="also time this supersampling (0 = skip)")
    p.add_argument("--take", type=float, default=0.0, metavar="SECONDS",
                   help="also render a real take of this length and time it (e.g. 1; default: skip)")
    p.add_argument("--jobs", type=int, default=None, help="processes for --take (default: all CPUs)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)


def _bench(args) -> int:
    from sample_rigs.take import bench_render

    from lipcap.benchutil import emit

    emit(bench_render(width=args.width, height=args.height, frames=args.frames, supersample=args.supersample,
                      compare_supersample=args.compare_supersample, take_seconds=args.take, jobs=args.jobs), args.json)
    return 0
