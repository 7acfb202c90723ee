"""``lipcap reconstruct``, ``lipcap disparity`` and ``lipcap bench reconstruct``."""

from __future__ import annotations

import numpy as np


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
    p.add_argument("--matcher", choices=("ours", "sgbm"), default="ours",
                   help="ours: coarse-to-fine ZNCC + SGM + Lucas-Kanade sub-pixel; sgbm: OpenCV StereoSGBM baseline")
    p.add_argument("--stride", type=int, default=2,
                   help="mesh grid step in pixels (default 2: about 0.55 mm at 0.5 m; depth maps stay full resolution)")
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
    d.add_argument("--grow", type=int, default=0, metavar="PASSES",
                   help="passes of slanted-window growth into the holes (obliquely seen surfaces; default 0, "
                        "lipcap reconstruct uses 10)")
    d.add_argument("--confidence", metavar="CONF.pfm", help="also write the per-pixel confidence (0..1)")
    d.add_argument("--overwrite", action="store_true", help="replace output files lipcap did not write")
    d.add_argument("--json", action="store_true", help="print one JSON object (files, size, matched fraction)")
    d.set_defaults(func=_disparity)


def register_bench(bench_sub) -> None:
    b = bench_sub.add_parser(
        "reconstruct", help="speed and accuracy of the speckle matcher against truth and StereoSGBM",
        description="Render (or use) a take, reconstruct it with ours and with OpenCV StereoSGBM, and "
                    "report seconds per frame and depth/surface errors against the rendered truth.")
    b.add_argument("--take", help="an existing rendered take (default: render one into a temporary folder)")
    b.add_argument("--width", type=int, default=1280)
    b.add_argument("--height", type=int, default=1024)
    b.add_argument("--frames", type=int, default=2, help="frames to reconstruct (default 2)")
    b.add_argument("--sweep-planes", type=int, default=4,
                   help="rendered slanted planes for the sub-pixel bias per fractional disparity (0: skip)")
    b.add_argument("--repeats", type=int, default=2,
                   help="timed passes over the frames, each frame timed with both matchers back to back (default 2)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=_bench)


def _reconstruct(args) -> int:
    import json
    import sys

    from pathlib import Path

    from capture.reconstruct import reconstruct_take
    from lipcap.console import progress_enabled

    summary = reconstruct_take(args.take, frames=args.frames, jobs=args.jobs, matcher=args.matcher,
                               save_depth=args.save_depth, stride=args.stride, volume_mm=args.volume, redo=args.redo,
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

    from capture.match import match_stereo
    from capture.pfm import write_pfm
    from capture.reconstruct import read_image
    from capture.sgbm import sgbm_disparity
    from lipcap.errors import LipcapError, UsageError

    import cv2

    def load(path):
        if not Path(path).is_file():
            raise LipcapError(f"{path}: image missing")
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            return read_image(path)  # raises the one-line error
        if img.ndim == 3:
            img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
        if img.dtype == np.uint16:
            img = img.astype(np.float32) / 257.0
        return img

    for out in (args.output, args.confidence):
        if out and Path(out).suffix.lower() != ".pfm":  # OpenCV picks the codec by the suffix
            raise LipcapError(f"{out}: the disparity and confidence files are PFM: name them *.pfm")
        if out:
            check_file_replaceable(out, overwrite=args.overwrite)
    L, R = load(args.left), load(args.right)
    if L.shape != R.shape:
        raise LipcapError(f"{args.right}: image is {R.shape[1]}x{R.shape[0]} but {args.left} is {L.shape[1]}x{L.shape[0]}")
    n = args.num_disparities or max(16, L.shape[1] // 4)
    if n < 1:
        raise UsageError(f"--num-disparities {n}: must be at least 1")
    if args.matcher == "ours":
        if args.grow < 0:
            raise UsageError(f"--grow {args.grow}: must be 0 or more")
        res = match_stereo(L, R, min_disparity=args.min_disparity, num_disparities=n, grow=args.grow)
        d, conf = res.disparity, res.confidence
    else:
        d = sgbm_disparity(L, R, min_disparity=args.min_disparity, num_disparities=n)
        conf = np.isfinite(d).astype(np.float32)
    write_pfm(args.output, d)
    record_file(args.output)
    if args.confidence:
        write_pfm(args.confidence, conf)
        record_file(args.confidence)
    summary = {"output": str(args.output), "confidence": args.confidence, "width": int(L.shape[1]),
               "height": int(L.shape[0]), "matched_fraction": float(np.isfinite(d).mean()),
               "min_disparity": args.min_disparity, "num_disparities": int(n), "matcher": args.matcher}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{args.output}: {L.shape[1]}x{L.shape[0]}, {np.isfinite(d).mean():.1%} matched, "
              f"disparities {args.min_disparity}..{args.min_disparity + n - 1}")
    return 0


def _bench(args) -> int:
    from lipcap.benchutil import emit

    emit(run_bench(take=args.take, width=args.width, height=args.height, frames=args.frames,
                   sweep_planes=args.sweep_planes, repeats=max(1, args.repeats)), args.json)
    return 0


# -- the benchmark ------------------------------------------------------------------------------
def _render_take(width, height, frames):
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from lipcap.errors import LipcapError

    root = Path(tempfile.mkdtemp(prefix="lipcap-bench-reconstruct-"))
    take = root / "take"
    cmd = [sys.executable, "-m", "lipcap.cli", "rig", "render", "--seconds", f"{frames / 60.0:.6f}", "--out", str(take),
           "--width", str(width), "--height", str(height), "--seed", "0"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        tail = (r.stderr.strip().splitlines() or ["no output"])[-1]
        raise LipcapError(f"could not render a take with 'lipcap rig render' ({tail}); pass --take TAKE")
    return take


def _truth_mesh(take, frame):
    from lipcap.meshseq import MeshSequence
    from lipcap.take import Take

    seq = MeshSequence(Take(take).truth.mesh)
    return np.asarray(seq.vertices[frame], np.float64), np.asarray(seq.faces)


def _accuracy(take, rig, frames, depth_dir, surf_dir):
    from capture.reconstruct import depth_errors, seen_by_both, surface_errors
    from lipcap.take import Take

    ws = Take(take)
    errs, surf = [], []
    for f in frames:
        for a, b in rig.pairs:
            za = np.load(ws.truth.depth(a, f))
            zb = np.load(ws.truth.depth(b, f))
            m = seen_by_both(za, rig[a], zb, rig[b])
            z = np.load(ws.depth_map(depth_dir, a, f))
            errs.append((z - za)[m])
        if ws.truth.mesh.is_dir() and ws.surface(f, surf_dir).is_file():
            V, F = _truth_mesh(take, f)
            surf.append(surface_errors(ws.surface(f, surf_dir), V, F))
    e = np.concatenate(errs)
    out = depth_errors(e, np.zeros_like(e), np.ones(e.shape, bool))
    out["depth_error_p99_mm"] = float(np.nanpercentile(np.abs(e), 99))
    if surf:
        out["surface_rms_mm"] = float(np.sqrt(np.mean([s["surface_rms_mm"] ** 2 for s in surf])))
        out["surface_median_mm"] = float(np.median([s["surface_median_mm"] for s in surf]))
        out["surface_vertices"] = int(np.mean([s["vertices"] for s in surf]))
    else:
        out["surface_rms_mm"] = None
    return out


def _time_frames(take, frames, runs, repeats=1):
    """Seconds per frame of the production path for each matcher, measured alternately.

    ``runs`` maps a matcher to its (surfaces folder, depth folder). Each is warmed by an
    untimed first frame (rectification maps and kernels loaded); then every frame is timed
    with one matcher and straight after with the other, so that a change of load on a
    shared machine falls on both alike. An untimed pass then writes the depth maps the
    accuracy figures need. Returns {matcher: [seconds per frame]} (``repeats`` times each frame).
    """
    import time

    from capture.reconstruct import reconstruct_frame
    from lipcap.take import Take

    def task(f, matcher, save):
        out, depth_out = runs[matcher]
        return {"take": str(take), "rig": str(Take(take).truth.rig), "frame": f, "matcher": matcher, "save_depth": save, "stride": 2,
                "out": out, "depth_out": depth_out, "confidence_out": depth_out + "_confidence"}

    for m in runs:
        reconstruct_frame(task(frames[0], m, False))  # warm-up
    secs = {m: [] for m in runs}
    for f in [f for _ in range(repeats) for f in frames]:
        for m in runs:
            t0 = time.perf_counter()
            reconstruct_frame(task(f, m, False))
            secs[m].append(time.perf_counter() - t0)
    for m in runs:
        for f in frames:
            reconstruct_frame(task(f, m, True))
    return secs


def _numba_speedup():
    """SGM path aggregation: the numba kernel against the same code in plain Python."""
    import time

    from capture import match

    rng = np.random.default_rng(0)
    C = rng.random((32, 96, 32)).astype(np.float32)
    S1, S2 = np.zeros_like(C), np.zeros_like(C)
    match._sgm_rows(C, np.float32(0.1), np.float32(0.6), S1)  # compiled (cached)
    t0 = time.perf_counter()
    for _ in range(20):
        match._sgm_rows(C, np.float32(0.1), np.float32(0.6), S1)
    t_nb = (time.perf_counter() - t0) / 20
    t0 = time.perf_counter()
    match._sgm_rows.py_func(C, np.float32(0.1), np.float32(0.6), S2)
    t_py = time.perf_counter() - t0
    return {"sgm_rows_numba_seconds": t_nb, "sgm_rows_python_seconds": t_py, "numba_speedup": t_py / t_nb}


def _plane_sweep(width, height, planes):
    """Mean disparity error per fractional bin on rendered slanted planes (left pod)."""
    from capture.match import match_stereo
    from capture.rectify import stereo_rectify
    from capture.sgbm import sgbm_disparity
    from sample_rigs.render import render_ir
    from sample_rigs.rig import default_rig
    from sample_rigs.sensor import Sensor

    rig, projectors = default_rig(width, height)
    a, b = rig.pairs[0]
    rect = stereo_rectify(rig[a], rig[b])
    rng = np.random.default_rng(0)
    w, h = rect.size
    f = rect.focal_px
    bins = {"ours": [[] for _ in range(10)], "sgbm": [[] for _ in range(10)]}
    for k in range(planes):
        z0 = 470.0 + 60.0 * k / max(1, planes - 1)
        slope = 0.05 + 0.05 * k / max(1, planes - 1)  # dz/dx of the plane, rectified frame
        s = 400.0
        corners = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]], np.float64)
        corners[:, 2] = z0 + slope * corners[:, 0]
        Vr = corners
        V = rect.rect_to_rig(Vr)
        F = np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]], np.int32)
        ia, _ = render_ir(rect.left, V, F, projectors.values(), supersample=3, sensor=Sensor(), rng=rng)
        ib, _ = render_ir(rect.right, V, F, projectors.values(), supersample=3, sensor=Sensor(), rng=rng)
        L, R = rect.rectify(ia, ib)
        # truth: the ray through (x, y) meets z = z0 + slope * X
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
        rx = (xx - rect.P1[0, 2]) / f
        z = z0 / (1.0 - slope * rx)
        dt = rect.disparity_from_depth(z)
        d0 = int(np.floor(np.nanmin(dt))) - 8
        n = int(np.ceil(np.nanmax(dt))) - d0 + 9
        frac = dt - np.floor(dt)
        centre = np.zeros((h, w), bool)
        centre[h // 4: 3 * h // 4, w // 4: 3 * w // 4] = True
        for name, d in (("ours", match_stereo(L, R, min_disparity=d0, num_disparities=n).disparity),
                        ("sgbm", sgbm_disparity(L, R, min_disparity=d0, num_disparities=n))):
            e = d - dt
            ok = centre & np.isfinite(e) & (np.abs(e) < 1)
            for i in range(10):
                sel = ok & (frac >= i / 10) & (frac < (i + 1) / 10)
                bins[name][i].append(e[sel])
    out = {}
    for name, bb in bins.items():
        means = [float(np.mean(np.concatenate(x))) if sum(len(y) for y in x) else None for x in bb]
        out[name] = {"bias_per_fraction_bin_px": means,
                     "max_abs_bias_px": float(np.nanmax(np.abs([m for m in means if m is not None])))}
    return out


def run_bench(*, take=None, width=1280, height=1024, frames=2, sweep_planes=4, repeats=2):
    """Speed and accuracy of ``ours`` and ``sgbm`` on one take, against its truth."""
    import os
    from pathlib import Path

    import numba

    from capture.reconstruct import list_frames
    from lipcap.benchutil import PeakMemory
    from lipcap.rigfile import read_rig
    from lipcap.take import Take

    take = Path(take) if take else _render_take(width, height, frames)
    rig_path = Take(take).truth.rig  # a benchmark judges against the rendered truth, so uses its rig
    rig = read_rig(rig_path)
    chosen = list_frames(take, rig=rig_path)[:frames]
    _numba = _numba_speedup()  # also loads the compiled kernels before timing
    with PeakMemory() as mem:
        timed = _time_frames(take, chosen, {"ours": ("bench_surfaces", "bench_depth"),
                                            "sgbm": ("bench_surfaces_sgbm", "bench_depth_sgbm")}, repeats)
    secs, secs_sgbm = timed["ours"], timed["sgbm"]
    result = {
        "take": str(take), "image_size_px": list(rig[rig.pairs[0][0]].size), "frames": len(chosen),
        "cpu_threads": numba.get_num_threads(), "cpus": os.cpu_count(),
        "seconds_per_frame": float(np.mean(secs)), "seconds_per_frame_max": float(np.max(secs)),
        "peak_memory_mb": mem.peak_mb,
        **_accuracy(take, rig, chosen, "bench_depth", "bench_surfaces"),
        **_numba,
    }
    sg = {"seconds_per_frame": float(np.mean(secs_sgbm)), **_accuracy(take, rig, chosen, "bench_depth_sgbm", "bench_surfaces_sgbm")}
    result["sgbm"] = sg
    # frame by frame, each pair timed back to back (robust to a shared machine's changing load)
    result["seconds_ratio_to_sgbm"] = float(np.median(np.asarray(secs) / np.asarray(secs_sgbm)))
    if result["rms_depth_error_mm"] and sg["rms_depth_error_mm"]:
        result["rms_ratio_to_sgbm"] = result["rms_depth_error_mm"] / sg["rms_depth_error_mm"]
    if sweep_planes:
        try:
            sweep = _plane_sweep(*rig[rig.pairs[0][0]].size, sweep_planes)
        except ImportError as e:  # the renderer is not installed
            sweep = {"skipped": f"plane sweep needs sample_rigs.render ({e})"}
        if "ours" in sweep:
            result["subpixel_bias_max_abs_px"] = sweep["ours"]["max_abs_bias_px"]
            result["subpixel_bias_per_bin_px"] = sweep["ours"]["bias_per_fraction_bin_px"]
            sg["subpixel_bias_max_abs_px"] = sweep["sgbm"]["max_abs_bias_px"]
            sg["subpixel_bias_per_bin_px"] = sweep["sgbm"]["bias_per_fraction_bin_px"]
        else:
            result["subpixel_bias"] = sweep
    return result
