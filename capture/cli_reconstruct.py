"""``lipcap reconstruct``, ``lipcap disparity`` and ``lipcap bench reconstruct``."""

from __future__ import annotations

import argparse


def register(sub) -> None:
    p = sub.add_parser(
        "reconstruct", help="speckle stereo: a fused 3D surface for every frame of a take",
        description="Rectify and match both stereo pairs of every frame, triangulate and fuse them into "
                    "TAKE/surfaces/<frame>.ply with per-frame quality figures (surfaces/<frame>.json, "
                    "surfaces/quality.json). Finished frames are skipped, so an interrupted run resumes.")
    p.add_argument("take", metavar="TAKE", help="take folder (rig.yaml, images/<camera>/<frame>.png)")
    p.add_argument("--frames", metavar="A:B", help="frame numbers A <= f < B (default: all)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all CPUs)")
    p.add_argument("--matcher", choices=("ours", "sgbm"), default="ours",
                   help="ours: coarse-to-fine ZNCC + SGM + Lucas-Kanade sub-pixel; sgbm: OpenCV StereoSGBM baseline")
    p.add_argument("--stride", type=int, default=1, help="mesh grid step in pixels (default 1)")
    p.add_argument("--save-depth", action="store_true",
                   help="also write depth/<camera>/<frame>.npy and confidence/<camera>/<frame>.npy")
    p.add_argument("--volume", type=float, nargs=3, metavar=("W", "H", "D"), default=None,
                   help="working volume (mm) around the rig's convergence point; sets the disparity range")
    p.add_argument("--redo", action="store_true", help="recompute finished frames")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_reconstruct)

    d = sub.add_parser(
        "disparity", help="disparity of an already rectified stereo pair, as Middlebury PFM",
        description="Match a rectified pair (speckle or ordinary textured photographs) and write a "
                    "left-referenced disparity map in Middlebury PFM (inf where no match).")
    d.add_argument("left", metavar="LEFT")
    d.add_argument("right", metavar="RIGHT")
    d.add_argument("-o", "--output", required=True, metavar="OUT.pfm")
    d.add_argument("--min-disparity", type=int, default=0, metavar="D0")
    d.add_argument("--num-disparities", type=int, default=None, metavar="N",
                   help="candidates D0 .. D0+N-1 (default: a quarter of the image width)")
    d.add_argument("--matcher", choices=("ours", "sgbm"), default="ours")
    d.add_argument("--confidence", metavar="CONF.pfm", help="also write the per-pixel confidence (0..1)")
    d.set_defaults(func=_disparity)


def _register_bench_later(bench_sub) -> None:
    b = bench_sub.add_parser(
        "reconstruct", help="speed and accuracy of the speckle matcher against truth and StereoSGBM",
        description="Render (or use) a take, reconstruct it with ours and with OpenCV StereoSGBM, and "
                    "report seconds per frame and depth/surface errors against the rendered truth.")
    b.add_argument("--take", help="an existing rendered take (default: render one into a temporary folder)")
    b.add_argument("--width", type=int, default=1280)
    b.add_argument("--height", type=int, default=1024)
    b.add_argument("--frames", type=int, default=2, help="frames to reconstruct (default 2)")
    b.add_argument("--sweep-steps", type=int, default=20, help="fractional disparities in the plane sweep (0: skip)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=_bench)


def _reconstruct(args) -> int:
    import json
    import sys

    from capture.reconstruct import reconstruct_take

    if args.stride < 1:
        from lipcap.errors import LipcapError

        raise LipcapError(f"--stride {args.stride}: must be at least 1")
    summary = reconstruct_take(args.take, frames=args.frames, jobs=args.jobs, matcher=args.matcher,
                               save_depth=args.save_depth, stride=args.stride, volume_mm=args.volume, redo=args.redo)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"reconstructed {len(summary['done'])} frame(s), {len(summary['skipped'])} already finished; "
              f"quality figures in {summary['quality_path']}")
    for f in summary["failures"]:
        print(f"lipcap: frame {f['frame']} failed: {f['error']}", file=sys.stderr)
    if summary["failures"]:
        print(f"lipcap: {len(summary['failures'])} frame(s) failed; rerun to retry them", file=sys.stderr)
        return 1
    return 0


def _disparity(args) -> int:
    import numpy as np

    from capture.match import match_stereo
    from capture.pfm import write_pfm
    from capture.reconstruct import read_image
    from capture.sgbm import sgbm_disparity
    from lipcap.errors import LipcapError

    import cv2

    def load(path):
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            return read_image(path)  # raises the one-line error
        if img.ndim == 3:
            img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
        if img.dtype == np.uint16:
            img = img.astype(np.float32) / 257.0
        return img

    L, R = load(args.left), load(args.right)
    if L.shape != R.shape:
        raise LipcapError(f"{args.right}: image is {R.shape[1]}x{R.shape[0]} but {args.left} is {L.shape[1]}x{L.shape[0]}")
    n = args.num_disparities or max(16, L.shape[1] // 4)
    if n < 1:
        raise LipcapError(f"--num-disparities {n}: must be at least 1")
    if args.matcher == "ours":
        res = match_stereo(L, R, min_disparity=args.min_disparity, num_disparities=n)
        d, conf = res.disparity, res.confidence
    else:
        d = sgbm_disparity(L, R, min_disparity=args.min_disparity, num_disparities=n)
        conf = np.isfinite(d).astype(np.float32)
    write_pfm(args.output, d)
    if args.confidence:
        write_pfm(args.confidence, conf)
    print(f"{args.output}: {L.shape[1]}x{L.shape[0]}, {np.isfinite(d).mean():.1%} matched, "
          f"disparities {args.min_disparity}..{args.min_disparity + n - 1}")
    return 0


def _bench(args) -> int:
    from capture.bench import run_bench
    from lipcap.benchutil import emit

    emit(run_bench(take=args.take, width=args.width, height=args.height, frames=args.frames,
                   sweep_steps=args.sweep_steps), args.json)
    return 0
