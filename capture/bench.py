"""``lipcap bench reconstruct``: speed and accuracy of the reconstruction stage against truth and StereoSGBM.

:func:`run_bench` renders a take (or uses one), reconstructs it with the
``zncc-sgm`` matcher as in production (each frame matched from the one
before), with the full search on every frame (the baseline) and with OpenCV
StereoSGBM (``sgbm``) under the same
:class:`capture.options.ReconstructOptions` (only the method or the temporal
band differs), timing them frame by frame in the same run with a per-step
table (:func:`lipcap.benchutil.record_steps`), and measures depth and surface
errors against the rendered truth, the sub-pixel bias on rendered slanted
planes and the numba kernels' speed-up. The options are recorded in the
result (``options``).
"""

from __future__ import annotations

import numpy as np

from capture.options import ReconstructOptions
from lipcap.atomic import load_json
from lipcap.take import Take

__all__ = ["run_bench"]


def _render_take(width, height, frames):
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from lipcap.errors import LipcapError

    root = Path(tempfile.mkdtemp(prefix="lipcap-bench-reconstruct-"))
    take = root / "take"
    cmd = [sys.executable, "-m", "lipcap.cli", "rig", "render", "--seconds", f"{frames / 60.0:.6f}", "--out", str(take),
           "--width", str(width), "--height", str(height), "--seed", "0",
           # the clean renders this bench has always measured; --effects measures the realism effects
           "--no-realism"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        tail = (r.stderr.strip().splitlines() or ["no output"])[-1]
        raise LipcapError(f"could not render a take with 'lipcap rig render' ({tail}); pass --take TAKE")
    return take


def _truth_mesh(take, frame):
    from lipcap.meshseq import MeshSequence

    seq = MeshSequence(Take(take).truth.mesh)
    return np.asarray(seq.vertices[frame], np.float64), np.asarray(seq.faces)


def _accuracy(take, rig, frames, depth_dir, surf_dir, surfaces=True):
    from capture.reconstruct import depth_errors, mesh_scene, near_depth_steps, pixel_surface_distances, seen_by_both, \
        surface_errors

    ws = Take(take)
    errs, surf, near, bands = [], [], [], []
    judge_3d = surfaces and ws.truth.mesh.is_dir()
    for f in frames:
        V = F = scene = None
        if judge_3d:
            V, F = _truth_mesh(take, f)
            scene = mesh_scene(V, F)
        for a, b in rig.pairs:
            za = np.load(ws.truth.depth(a, f))
            zb = np.load(ws.truth.depth(b, f))
            m = seen_by_both(za, rig[a], zb, rig[b])
            z = np.load(ws.depth_map(depth_dir, a, f))
            errs.append((z - za)[m])
            if judge_3d:  # in 3D: the same pixels (truth in both views, an estimate), in the same row-major order
                near.append(pixel_surface_distances(z, rig[a], V, F, m, scene=scene))
                bands.append(near_depth_steps(za)[m & np.isfinite(z)])
        if judge_3d and ws.surface(f, surf_dir).is_file():
            surf.append(surface_errors(ws.surface(f, surf_dir), V, F))
    e = np.concatenate(errs)
    out = depth_errors(e, np.zeros_like(e), np.ones(e.shape, bool))
    out["depth_error_p99_mm"] = float(np.nanpercentile(np.abs(e), 99))
    out.update(_pixel_figures(e, np.concatenate(near) if judge_3d else None,
                              np.concatenate(bands) if judge_3d else None))
    if surf:
        out["surface_rms_mm"] = float(np.sqrt(np.mean([s["surface_rms_mm"] ** 2 for s in surf])))
        out["surface_median_mm"] = float(np.median([s["surface_median_mm"] for s in surf]))
        out["surface_vertices"] = int(np.mean([s["vertices"] for s in surf]))
    else:
        out["surface_rms_mm"] = None
    return out


def _pixel_figures(errors, distances, near_steps) -> dict:
    """The judged pixels' figures in 3D and by the true depth steps.

    ``errors``: depth errors over the judged pixels, NaN where there is no
    estimate; ``distances`` and ``near_steps``: over the pixels with an
    estimate, in the same order (None: not judged, the figures None).
    """
    keys = ("point_to_surface_rms_mm", "point_to_surface_median_mm", "rms_depth_error_away_from_depth_steps_mm",
            "squared_depth_error_share_near_depth_steps", "pixels_near_depth_steps_fraction")
    out = dict.fromkeys(keys)
    e = np.asarray(errors, np.float64)
    e = e[np.isfinite(e)]
    if distances is None or not e.size:
        return out
    d, band = np.asarray(distances, np.float64), np.asarray(near_steps, bool)
    if not len(d) == len(band) == len(e):
        raise ValueError(f"{len(e)} depth errors, {len(d)} distances and {len(band)} band flags: not the same pixels")
    sq = e**2
    out["point_to_surface_rms_mm"] = float(np.sqrt(np.mean(d**2)))
    out["point_to_surface_median_mm"] = float(np.median(d))
    # a band around the true depth steps and silhouettes: the windows there straddle two surfaces
    out["rms_depth_error_away_from_depth_steps_mm"] = float(np.sqrt(np.mean(sq[~band]))) if (~band).any() else None
    out["squared_depth_error_share_near_depth_steps"] = float(sq[band].sum() / sq.sum()) if sq.sum() > 0 else None
    out["pixels_near_depth_steps_fraction"] = float(np.mean(band))
    return out


def _task(take, f, options, out, depth_out, save, prior_frame=None, sources=None):
    """A frame's task as ``reconstruct_take`` makes it (``sources``: the take's listed images, else listed here)."""
    from capture.reconstruct import frame_sources

    t = {"take": str(take), "rig": str(Take(take).truth.rig), "frame": f, "options": options.to_dict(),
         "save_depth": save, "out": out, "depth_out": depth_out, "confidence_out": depth_out + "_confidence",
         "prior_frame": prior_frame}
    if sources is not None:
        t["images"] = frame_sources(take, sources, f)
    return t


def _time_frames(take, frames, runs, repeats=1, steps=None):
    """Seconds per frame of the production path for each run, measured alternately.

    ``runs`` maps a name to its (options, surfaces folder, depth folder, chained): a chained run
    matches each frame from the previous frame's disparities (its first frame, and the first of
    each repeat, with the full search), as ``lipcap reconstruct`` does within a segment. Each run
    is warmed by an untimed first frame (rectification maps and kernels loaded); then every
    frame is done with one run and straight after with the other, so that a change of load on a
    shared machine falls on all alike; each writes the depth maps the accuracy figures need.
    Returns {name: [seconds per frame]} (``repeats`` passes over ``frames``) and fills
    ``steps`` {name: [per frame {step: seconds}]}.
    """
    import time

    from capture.reconstruct import _reconstruct_frame, take_frames
    from lipcap.benchutil import record_steps

    # listed once, as reconstruct_take does (the pods' colour cameras with them: the opening check reads them)
    sources = take_frames(take, rig=Take(take).truth.rig, colour=True)
    for m, (o, out, dout, _) in runs.items():
        _reconstruct_frame(_task(take, frames[0], o, out, dout, False, sources=sources), None)  # warm-up
    secs = {m: [] for m in runs}
    steps = {} if steps is None else steps
    for m in runs:
        steps[m] = []
    for _ in range(repeats):
        priors = {m: None for m in runs}
        for i, f in enumerate(frames):
            for m, (o, out, dout, chained) in runs.items():
                prev = frames[i - 1] if chained and i and frames[i - 1] == f - 1 else None
                rec = {}
                t0 = time.perf_counter()
                with record_steps(rec):
                    _, disp = _reconstruct_frame(_task(take, f, o, out, dout, True, prev, sources),
                                                 priors[m] if prev is not None else None)
                secs[m].append(time.perf_counter() - t0)
                steps[m].append(rec)
                priors[m] = disp if chained else None
    return secs


def _warm_worker(seconds: float) -> int:
    """A pool task: load the matcher's compiled kernels and Open3D in this worker (as the bench's
    untimed first frame does in its own process), then wait, so that each worker takes one."""
    import os
    import time

    import cv2
    import open3d  # noqa: F401 - imported for its load time

    from capture.match import match_stereo

    t0 = time.perf_counter()
    L = cv2.GaussianBlur(np.random.default_rng(0).random((96, 128)).astype(np.float32) * 255, (0, 0), 0.8)
    R = np.roll(L, -8, axis=1)
    first = match_stereo(L, R, min_disparity=0, num_disparities=24)
    match_stereo(L, R, min_disparity=0, num_disparities=24, prior=first.disparity)  # the temporal band's kernels
    time.sleep(max(0.0, seconds - (time.perf_counter() - t0)))
    return os.getpid()


def _time_take_on_pool(take, frames, options: ReconstructOptions, rig_path, workers: int) -> dict:
    """The take's frames reconstructed as ``lipcap reconstruct`` runs them: segments on a process pool.

    ``reconstruct_take`` over ``frames`` on a pool of ``workers`` processes
    (started and warmed before the clock starts: each has loaded the kernels), the
    frames split into one segment per worker (``temporal_segment``: at most the
    options', at least 2), each worker on ``cpus // workers`` threads
    (``capture.reconstruct.task_threads``). Per frame, the seconds and process
    CPU seconds inside its worker (``surfaces/<frame>.json``) while the other
    workers run theirs. Returns the wall seconds of the whole run (the pool's
    start included), the segment length and, for the frames matched from a
    prior (``steady``) and the first frames of the segments (``first``), the
    lists of per-frame seconds and CPU seconds.
    """
    import time

    from capture.reconstruct import reconstruct_take
    from lipcap.errors import LipcapError
    from lipcap.parallel import make_executor

    seg = max(2, min(options.temporal_segment, -(-len(frames) // max(1, workers))))
    o = options.replace(temporal_segment=seg)
    ex = make_executor(workers)
    try:
        t0 = time.perf_counter()
        list(ex.map(_warm_worker, [2.0] * workers))
        start = time.perf_counter() - t0
        t0 = time.perf_counter()
        r = reconstruct_take(take, options=o, frames=list(frames), executor=ex, redo=True, progress=False,
                             save_depth=True, out="bench_surfaces_pool", depth_out="bench_depth_pool",
                             confidence_out="bench_depth_pool_confidence", rig=rig_path)
        wall = time.perf_counter() - t0
    finally:
        ex.shutdown()
    if r["failures"]:
        f = r["failures"][0]
        raise LipcapError(f"frame {f['frame']} failed on the pool: {f['error']}")
    out = {"wall_seconds": wall, "start_seconds": start, "segment": seg, "options": o,
           "steady": {"seconds": [], "cpu_seconds": []}, "first": {"seconds": [], "cpu_seconds": []}}
    for f in frames:
        q = load_json(Take(take).surface_record(f, "bench_surfaces_pool"))
        part = out["first" if q.get("prior_frame") is None else "steady"]
        part["seconds"].append(float(q["seconds"]))
        part["cpu_seconds"].append(float(q["cpu_seconds"]))
    return out


def _fast_frames(take, frames, count):
    """The ``count`` frames whose true surface moves most from the frame before (99th percentile of
    the vertices' displacement, mm): the lips opening and closing, the jaw."""
    from lipcap.meshseq import MeshSequence

    seq = MeshSequence(Take(take).truth.mesh)
    speed = {}
    for f in frames:
        if f - 1 in frames:
            dv = np.linalg.norm(np.asarray(seq.vertices[f], np.float64) - np.asarray(seq.vertices[f - 1], np.float64),
                                axis=1)
            speed[f] = float(np.percentile(dv, 99))
    fast = sorted(speed, key=lambda f: -speed[f])[:count]
    return sorted(fast), speed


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


def _plane_sweep(width, height, planes, options: ReconstructOptions):
    """Mean disparity error per fractional bin on rendered slanted planes (left pod), both methods."""
    from capture.rectify import stereo_rectify
    from capture.reconstruct import match_rectified
    from sample_rigs.render import render_ir
    from sample_rigs.rig import default_rig
    from sample_rigs.sensor import Sensor

    rig, projectors = default_rig(width, height)
    a, b = rig.pairs[0]
    rect = stereo_rectify(rig[a], rig[b])
    rng = np.random.default_rng(0)
    w, h = rect.size
    f = rect.focal_px
    methods = {m: options.replace(method=m).matching() for m in ("zncc-sgm", "sgbm")}
    bins = {m: [[] for _ in range(10)] for m in methods}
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
        for name, o in methods.items():
            e = match_rectified(L, R, d0, n, options=o)[0] - dt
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


def _mean_steps(per_frame: list) -> dict:
    """Mean seconds per frame of each step (a step absent from a frame counts 0)."""
    names = sorted({k for r in per_frame for k in r})
    return {k: float(np.mean([r.get(k, 0.0) for r in per_frame])) for k in names}


def run_bench(*, take=None, width=1280, height=1024, frames=2, sweep_planes=4, repeats=2,
              options: ReconstructOptions | None = None, sgbm_frames: int = 2, effects: bool = False,
              workers: int | None = None):
    """Speed and accuracy of the ``zncc-sgm`` and ``sgbm`` methods on one take, against its truth.

    Parameters
    ----------
    take : path-like, optional
        A rendered take (with ``truth/``); default: one rendered into a temporary folder.
    width, height : int
        Size of the rendered take and planes, px.
    frames : int
        Frames reconstructed.
    sweep_planes : int
        Rendered slanted planes for the sub-pixel bias (0: skip).
    repeats : int
        Timed passes over the frames (each starts with the full search).
    options : capture.options.ReconstructOptions, optional
        The settings of the runs (their ``method`` is set to each in turn).
    sgbm_frames : int
        Frames of the StereoSGBM baseline (the first ones).
    workers : int, optional
        Worker processes of the take's run on the pool (default: all CPUs).

    Returns
    -------
    dict
        The figures of the production run, the take reconstructed on the
        process pool in segments, each frame matched from the previous one's
        disparities (``seconds_per_frame``: the steady state's throughput,
        ``seconds_first_frame``, ``seconds_per_frame_take``,
        ``cpu_seconds_per_frame``, ``rms_depth_error_mm``, ...);
        ``frame_by_frame`` the same frames timed one after another in this
        process (all threads), with ``steps_seconds``; ``full_search`` the
        full search on every frame, timed frame by frame back to back with
        them; ``temporal_rms_ratio_fast_frames`` the depth RMS ratio of the
        two on the fastest-moving frames, ``sgbm`` the OpenCV baseline's.
        The same pixels judged in 3D (:func:`capture.reconstruct.pixel_surface_distances`):
        ``point_to_surface_rms_mm`` and ``_median_mm``, each pixel's point to
        the nearest point of the true mesh (the points' shape, not each
        pixel's depth: a point on a nearer surface than its pixel's scores
        near 0); ``rms_depth_error_away_from_depth_steps_mm``, the depth
        RMS farther than 4 px from a true depth step of 2 mm or the surface's
        edge (:func:`capture.reconstruct.near_depth_steps`), and
        ``squared_depth_error_share_near_depth_steps``, the share of the
        squared depth error within that band (``pixels_near_depth_steps_fraction``).
    """
    import os
    from pathlib import Path

    import numba

    from capture.reconstruct import list_frames
    from lipcap.benchutil import PeakMemory
    from lipcap.parallel import default_jobs
    from lipcap.rigfile import read_rig

    options = ReconstructOptions() if options is None else options
    zs, sg_opts = options.replace(method="zncc-sgm"), options.replace(method="sgbm")
    if zs.temporal_segment == 1:  # the temporal prior is opt-in: the bench measures it against the full search
        zs = zs.replace(temporal_segment=30)
    full = zs.replace(match=zs.match.replace(temporal_band=None))
    take = Path(take) if take else _render_take(width, height, frames)
    rig_path = Take(take).truth.rig  # a benchmark judges against the rendered truth, so uses its rig
    rig = read_rig(rig_path)
    chosen = list_frames(take, rig=rig_path)[:frames]
    _numba = _numba_speedup()  # also loads the compiled kernels before timing
    workers = default_jobs() if workers in (None, 0) else int(workers)
    pool = _time_take_on_pool(take, chosen, zs, rig_path, workers)
    steps = {}
    with PeakMemory() as mem:
        timed = _time_frames(take, chosen, {"zncc-sgm": (zs, "bench_surfaces", "bench_depth", zs.uses_prior()),
                                            "full": (full, "bench_surfaces_full", "bench_depth_full", False)},
                             repeats, steps)
    sg_frames = chosen[:max(1, min(sgbm_frames, len(chosen)))]
    secs_sgbm = _time_frames(take, sg_frames, {"sgbm": (sg_opts, "bench_surfaces_sgbm", "bench_depth_sgbm", False)},
                             1)["sgbm"]
    secs, secs_full = np.asarray(timed["zncc-sgm"]), np.asarray(timed["full"])
    n = len(chosen)
    first = np.asarray([i % n == 0 for i in range(len(secs))])
    steady = ~first if (~first).any() else first
    prior_steps = [s for s, f in zip(steps["zncc-sgm"], first) if not f] or steps["zncc-sgm"]
    busy = min(workers, len({f // pool["segment"] for f in chosen}))  # workers with a segment of their own
    st, fi = pool["steady"] if pool["steady"]["seconds"] else pool["first"], pool["first"]
    result = {
        "take": str(take), "image_size_px": list(rig[rig.pairs[0][0]].size), "frames": len(chosen),
        "cpus": os.cpu_count(), "workers": busy, "threads_per_worker": max(1, default_jobs() // busy),
        "segment_frames": pool["segment"],
        # the pool's throughput: a frame's seconds inside its worker, while the other workers run
        # theirs, over the workers side by side; steady state: the frames matched from a prior
        "seconds_per_frame": float(np.mean(st["seconds"])) / busy,
        "seconds_first_frame": float(np.mean(fi["seconds"])) / busy,
        "seconds_per_frame_take": pool["wall_seconds"] / len(chosen),
        "pool_start_seconds": pool["start_seconds"],
        "cpu_seconds_per_frame": float(np.mean(st["cpu_seconds"])),
        "cpu_seconds_first_frame": float(np.mean(fi["cpu_seconds"])),
        **_accuracy(take, rig, chosen, "bench_depth_pool", "bench_surfaces_pool"),
        "options": pool["options"].to_dict(),
        "peak_memory_mb": mem.peak_mb,
        **_numba,
        # per step: from the frame-by-frame run (the pool's workers record none)
        "steps_seconds": _mean_steps(prior_steps),
        "frame_by_frame": {
            "cpu_threads": numba.get_num_threads(),
            "seconds_per_frame": float(np.mean(secs[steady])), "seconds_per_frame_max": float(np.max(secs[steady])),
            "seconds_first_frame": float(np.mean(secs[first])),
            "options": zs.to_dict(),
            **_accuracy(take, rig, chosen, "bench_depth", "bench_surfaces", surfaces=False),
        },
    }
    result["hours_for_8_minutes_2_cores"] = 28800 * result["seconds_per_frame"] / 3600.0
    fs = {"seconds_per_frame": float(np.mean(secs_full)), "steps_seconds": _mean_steps(steps["full"]),
          **_accuracy(take, rig, chosen, "bench_depth_full", "bench_surfaces_full")}
    result["full_search"] = fs
    # frame by frame, each timed back to back with the full search (robust to a changing load)
    result["speedup_vs_full_search"] = float(np.median(secs_full[steady] / secs[steady]))
    fast, speed = _fast_frames(take, chosen, max(1, len(chosen) // 6))
    result["fast_frames"] = fast
    result["fast_frames_p99_motion_mm"] = [speed[f] for f in fast]
    if fast:
        a = _accuracy(take, rig, fast, "bench_depth", "bench_surfaces", surfaces=False)
        b = _accuracy(take, rig, fast, "bench_depth_full", "bench_surfaces_full", surfaces=False)
        result["temporal_rms_ratio_fast_frames"] = a["rms_depth_error_mm"] / b["rms_depth_error_mm"]
    rec = [load_json(Take(take).surface_record(f, "bench_surfaces")) for f in chosen]
    tiles = [(p["temporal"].get("tiles_searched_fully", 0), p["temporal"].get("tiles", 0))
             for q in rec for p in q["pairs"].values() if p["temporal"].get("prior")]
    if tiles:
        result["tiles_searched_fully_fraction"] = float(sum(a for a, _ in tiles) / max(1, sum(b for _, b in tiles)))
    sg = {"seconds_per_frame": float(np.mean(secs_sgbm)), "frames": len(sg_frames),
          **_accuracy(take, rig, sg_frames, "bench_depth_sgbm", "bench_surfaces_sgbm")}
    result["sgbm"] = sg
    zs_first = [secs_full[i] for i, f in enumerate(chosen * repeats) if f in sg_frames]
    result["seconds_ratio_to_sgbm"] = float(np.mean(zs_first) / np.mean(secs_sgbm))
    if result["rms_depth_error_mm"] and sg["rms_depth_error_mm"]:
        result["rms_ratio_to_sgbm"] = result["rms_depth_error_mm"] / sg["rms_depth_error_mm"]
    if sweep_planes:
        try:
            sweep = _plane_sweep(*rig[rig.pairs[0][0]].size, sweep_planes, zs)
        except ImportError as e:  # the renderer is not installed
            sweep = {"skipped": f"plane sweep needs sample_rigs.render ({e})"}
        if "zncc-sgm" in sweep:
            result["subpixel_bias_max_abs_px"] = sweep["zncc-sgm"]["max_abs_bias_px"]
            result["subpixel_bias_per_bin_px"] = sweep["zncc-sgm"]["bias_per_fraction_bin_px"]
            sg["subpixel_bias_max_abs_px"] = sweep["sgbm"]["max_abs_bias_px"]
            sg["subpixel_bias_per_bin_px"] = sweep["sgbm"]["bias_per_fraction_bin_px"]
        else:
            result["subpixel_bias"] = sweep
    if effects:  # each realism effect's cost: the accuracy with it alone on, all on and all off
        from sample_rigs.bench_realism import effects_costs

        result["effects"] = effects_costs(width, height, max(2, frames))
    return result
