"""``lipcap reconstruct``, ``lipcap disparity`` and ``lipcap bench reconstruct``: arguments to options and calls.

Every setting of both verbs is an option of :mod:`capture.options`
(``--set KEY=VALUE``, ``--show-options``); ``--method``, ``--stride`` and
``--volume`` are shorthands for ``method``, ``fuse.stride`` and ``volume_mm``.
The benchmark itself is :mod:`capture.bench`.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from capture.options import METHODS, DisparityOptions, ReconstructOptions
from lipcap.options import add_options, describe, options_from_args


def _add_method(parser) -> None:
    """``--method`` (``--matcher`` and ``ours`` are accepted as the old names of ``--method`` and ``zncc-sgm``)."""
    parser.add_argument("--method", "--matcher", dest="method", choices=METHODS + ("ours",), default=None,
                        metavar="{" + ",".join(METHODS) + "}",
                        help="zncc-sgm (default): coarse-to-fine ZNCC + SGM + Lucas-Kanade sub-pixel; sgbm: OpenCV "
                             "StereoSGBM baseline (--matcher and ours: deprecated names of --method and zncc-sgm)")


def _shorthands(args, **paths) -> dict:
    """Option path -> value of the shorthand flags given (``dest=path``)."""
    out = {path: getattr(args, dest) for dest, path in paths.items() if getattr(args, dest, None) is not None}
    if out.get("method") == "ours":
        out["method"] = "zncc-sgm"
    if "volume_mm" in out:
        out["volume_mm"] = tuple(out["volume_mm"])
    return out


def register(sub) -> None:
    p = sub.add_parser(
        "reconstruct", help="speckle stereo: a fused 3D surface for every frame of a take",
        description="Rectify and match both stereo pairs of every frame, triangulate and fuse them into "
                    "TAKE/surfaces/<frame>.ply with per-frame quality figures (surfaces/<frame>.json, "
                    "surfaces/quality.json). A frame finished with the same images, rig and options is reused, "
                    "so an interrupted run resumes; any other is redone. The rig is TAKE/rig.yaml, or the --rig file.")
    p.add_argument("take", metavar="TAKE",
                   help="take folder (images/<camera>/ with numbered PNG, JPEG or TIFF frames, "
                        "or images/<camera>.mp4/.mkv; and rig.yaml unless --rig is given)")
    p.add_argument("--rig", metavar="RIG.yaml",
                   help="the rig's calibration (lipcap calibrate -o RIG.yaml; default TAKE/rig.yaml): its cameras "
                        "must be the take's camera folders, at their image sizes")
    p.add_argument("--pattern", metavar="NAME",
                   help="frame file names, e.g. 'cam_{frame:04d}.png' or '{camera}_{frame}.tif' (default: any image "
                        "whose name ends in its frame number)")
    p.add_argument("-o", "--output", metavar="DIR",
                   help="the surfaces folder (default TAKE/surfaces, where lipcap register looks for it)")
    p.add_argument("--frames", metavar="A:B", help="frame numbers A <= f < B (default: all)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all CPUs)")
    _add_method(p)
    p.add_argument("--stride", type=int, default=None,
                   help="mesh grid step in pixels, the option fuse.stride (default 2: about 0.55 mm at 0.5 m; depth "
                        "maps stay full resolution)")
    p.add_argument("--save-depth", action="store_true",
                   help="also write depth/<camera>/<frame>.npy and confidence/<camera>/<frame>.npy")
    p.add_argument("--volume", type=float, nargs=3, metavar=("W", "H", "D"), default=None,
                   help="working volume (mm) around the rig's convergence point, the option volume_mm; sets the "
                        "disparity range")
    p.add_argument("--redo", action="store_true", help="recompute finished frames")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_options(p, ReconstructOptions)
    p.set_defaults(func=_reconstruct)

    d = sub.add_parser(
        "disparity", help="disparity of an already rectified stereo pair, as Middlebury PFM", add_help=False,
        description="Match a rectified pair and write a left-referenced disparity map in Middlebury PFM (inf "
                    "where no match). zncc-sgm and sgbm are the matching step of lipcap reconstruct (the same "
                    "options and defaults), for speckle and textured pairs; census-sgm (AD-census, 8-path SGM, "
                    "occlusion-aware fills) is for ordinary photographs: dense, matched in colour.",
        epilog="lipcap disparity --method M --help lists the options of method M; --show-options lists all.")
    d.add_argument("-h", "--help", action=_MethodHelp, nargs=0, default=argparse.SUPPRESS,
                   help="show this help and exit (after --method M: with the options of M)")
    d.add_argument("left", metavar="LEFT")
    d.add_argument("right", metavar="RIGHT")
    d.add_argument("-o", "--output", required=True, metavar="OUT.pfm")
    d.add_argument("--min-disparity", type=int, default=0, metavar="D0")
    d.add_argument("--num-disparities", type=int, default=None, metavar="N",
                   help="candidates D0 .. D0+N-1 (default: a quarter of the image width)")
    d.add_argument("--method", "--matcher", dest="method", choices=DisparityOptions.METHODS + ("ours",),
                   default=None, metavar="{" + ",".join(DisparityOptions.METHODS) + "}",
                   help="zncc-sgm (default): coarse-to-fine ZNCC + SGM + Lucas-Kanade sub-pixel; sgbm: OpenCV "
                        "StereoSGBM baseline; census-sgm: AD-census cost, 8-path SGM and occlusion-aware fills, "
                        "for photographs (options photo.*) (--matcher and ours: deprecated names of --method and "
                        "zncc-sgm)")
    d.add_argument("--mask", metavar="MASK.png",
                   help="pixels of LEFT to match (non-zero; e.g. the rectification's valid region)")
    d.add_argument("--confidence", metavar="CONF.pfm", help="also write the per-pixel confidence (0..1)")
    d.add_argument("--overwrite", action="store_true", help="replace output files lipcap did not write")
    d.add_argument("--json", action="store_true", help="print one JSON object (files, size, matched fraction)")
    add_options(d, DisparityOptions)
    d.set_defaults(func=_disparity)


#: each method of lipcap disparity -> the group of its own options
_METHOD_OPTIONS = {"zncc-sgm": "match", "ours": "match", "sgbm": "sgbm", "census-sgm": "photo"}


def _word(value) -> str:
    """An option's value as ``--set`` takes it."""
    return "none" if value is None else str(value).lower() if isinstance(value, bool) else str(value)


class _MethodHelp(argparse.Action):
    """``lipcap disparity --help``; after ``--method M`` (or ``--set method=M``) with M's options listed."""

    def __call__(self, parser, namespace, values, option_string=None):
        method = getattr(namespace, "method", None)
        for item in getattr(namespace, "set_options", None) or []:
            key, _, value = item.partition("=")
            method = value.strip() if key.strip() == "method" else method
        text = parser.format_help()
        group = _METHOD_OPTIONS.get(method)
        if group:
            rows = [r for r in describe(DisparityOptions()) if r["name"].startswith(group + ".")]
            width = max(len(r["name"]) for r in rows)
            text += f"\noptions of --method {method} (--set KEY=VALUE):\n" + "".join(
                f"  {r['name']:<{width}} = {_word(r['value'])}  [{r['type']}: {r['allowed']}]  {r['help']}\n"
                for r in rows)
        sys.stdout.write(text)  # where argparse's own --help prints
        parser.exit()


def register_bench(bench_sub) -> None:
    b = bench_sub.add_parser(
        "reconstruct", help="speed and accuracy of the speckle matcher against truth and StereoSGBM",
        description="Render (or use) a take, reconstruct it with zncc-sgm and with OpenCV StereoSGBM (the same "
                    "options otherwise), and report seconds per frame and depth/surface errors against the "
                    "rendered truth.")
    b.add_argument("--take", help="an existing rendered take (default: render one into a temporary folder)")
    b.add_argument("--width", type=int, default=1280)
    b.add_argument("--height", type=int, default=1024)
    b.add_argument("--frames", type=int, default=2, help="frames to reconstruct (default 2)")
    b.add_argument("--sweep-planes", type=int, default=4,
                   help="rendered slanted planes for the sub-pixel bias per fractional disparity (0: skip)")
    b.add_argument("--repeats", type=int, default=2,
                   help="timed passes over the frames, each frame timed with both matchers back to back (default 2)")
    from lipcap.argtypes import whole_number

    b.add_argument("--workers", type=whole_number(1), default=None,
                   help="worker processes of the take's run on the pool, one segment each (default: all CPUs)")
    b.add_argument("--effects", action="store_true",
                   help="also render takes with each IR realism effect alone on, all on and all off, and report "
                        "the accuracy of each under 'effects' (seven more takes: slow)")
    b.add_argument("--json", action="store_true")
    add_options(b, ReconstructOptions)
    b.set_defaults(func=_bench)


def _reconstruct(args) -> int:
    import json
    import sys

    from pathlib import Path

    from capture.reconstruct import reconstruct_take
    from lipcap.console import progress_enabled

    options = options_from_args(args, ReconstructOptions,
                                values=_shorthands(args, method="method", stride="fuse.stride", volume="volume_mm"))
    summary = reconstruct_take(args.take, options=options, frames=args.frames, jobs=args.jobs,
                               save_depth=args.save_depth, redo=args.redo,
                               pattern=args.pattern, progress=progress_enabled(args), rig=args.rig,
                               out=str(Path(args.output).resolve()) if args.output else "surfaces")
    if args.json:
        print(json.dumps(summary))
    else:
        why = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in summary["redone"].items())
        print(f"reconstructed {len(summary['done'])} frame(s){f' ({why})' if why else ''}, "
              f"{summary['reused']} finished frame(s) reused; quality figures in {summary['quality_path']}")
    for f in summary["failures"]:
        print(f"lipcap: frame {f['frame']} failed: {f['error']}", file=sys.stderr)
    if summary["failures"]:
        print(f"lipcap: {len(summary['failures'])} frame(s) failed; rerun to retry them", file=sys.stderr)
        return 1
    return 0


def _disparity(args) -> int:
    import json

    from lipcap.atomic import check_file_replaceable, record_file
    from pathlib import Path

    import numpy as np

    from capture.pfm import write_pfm
    from capture.reconstruct import match_rectified, read_image
    from lipcap.errors import LipcapError, UsageError

    import cv2

    def load(path, colour=False):
        if not Path(path).is_file():
            raise LipcapError(f"{path}: image missing")
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            return read_image(path)  # raises the one-line error
        if img.ndim == 3:
            img = img[..., :3] if colour else cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
        if img.dtype == np.uint16:
            img = img.astype(np.float32) / 257.0
        return img

    options = options_from_args(args, DisparityOptions, values=_shorthands(args, method="method"))
    # census-sgm matches in colour (its cost, segments and weighted median use it); the others in grey
    photo = options.method == "census-sgm"
    for out in (args.output, args.confidence):
        if out and Path(out).suffix.lower() != ".pfm":  # OpenCV picks the codec by the suffix
            raise LipcapError(f"{out}: the disparity and confidence files are PFM: name them *.pfm")
        if out:
            check_file_replaceable(out, overwrite=args.overwrite)
    L, R = load(args.left, photo), load(args.right, photo)
    if L.ndim != R.ndim:  # one colour, one grey: match in grey
        L, R = (cv2.cvtColor(a, cv2.COLOR_BGR2GRAY) if a.ndim == 3 else a for a in (L, R))
    if L.shape != R.shape:
        raise LipcapError(f"{args.right}: image is {R.shape[1]}x{R.shape[0]} but {args.left} is {L.shape[1]}x{L.shape[0]}")
    if photo and min(L.shape[:2]) < 8:
        raise LipcapError(f"{args.left}: image is {L.shape[1]}x{L.shape[0]}; census-sgm needs at least 8x8 pixels")
    n = args.num_disparities or max(16, L.shape[1] // 4)
    if n < 1:
        raise UsageError(f"--num-disparities {n}: must be at least 1")
    mask = None
    if args.mask:
        mask = load(args.mask) > 0
        if mask.shape != L.shape[:2]:
            raise LipcapError(f"{args.mask}: mask is {mask.shape[1]}x{mask.shape[0]} but {args.left} is "
                              f"{L.shape[1]}x{L.shape[0]}")
    d, conf, _ = match_rectified(L, R, args.min_disparity, n, options=options, mask=mask)
    write_pfm(args.output, d)
    record_file(args.output)
    if args.confidence:
        write_pfm(args.confidence, conf)
        record_file(args.confidence)
    summary = {"output": str(args.output), "confidence": args.confidence, "width": int(L.shape[1]),
               "height": int(L.shape[0]), "matched_fraction": float(np.isfinite(d).mean()),
               "min_disparity": args.min_disparity, "num_disparities": int(n), "method": options.method,
               "options": options.to_dict()}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{args.output}: {L.shape[1]}x{L.shape[0]}, {np.isfinite(d).mean():.1%} matched, "
              f"disparities {args.min_disparity}..{args.min_disparity + n - 1}")
    return 0


def _bench(args) -> int:
    from capture.bench import run_bench
    from lipcap.benchutil import emit

    options = options_from_args(args, ReconstructOptions)
    emit(run_bench(take=args.take, width=args.width, height=args.height, frames=args.frames,
                   sweep_planes=args.sweep_planes, repeats=max(1, args.repeats), options=options,
                   effects=args.effects, workers=args.workers), args.json)
    return 0
