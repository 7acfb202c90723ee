"""``lipcap bench register``: registered vertices against the rendered truth.

A benchmark judges against ``truth/``, so it may read it (the stages do
not): the exact template of the take comes from
:func:`sample_rigs.template.template_from_truth`.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from lipcap.atomic import load_json, load_npy
from lipcap.meshseq import MeshSequence
from lipcap.take import Take

__all__ = ["registration_errors", "seam_errors", "template_errors", "seen_skin", "true_dots_seen", "marker_placement"]


def registration_errors(registered, truth, frames, *, fps: float = 60.0) -> dict:
    """Vertex errors (mm) of a registered sequence against the true mesh of the same topology.

    Returns RMS over the skin, mean over frames of the per-frame maximum over
    the lips (the lip vertex error), the RMS over the lips, the 99th
    percentile of every skin vertex's error (seen by a camera or not; the
    mouth cavity aside) and, for takes of two seconds or more, the skin RMS
    of the first and of the last second.
    """
    reg = MeshSequence(registered)
    tru = MeshSequence(truth)
    V = np.asarray(reg.vertices, np.float64)
    T = np.asarray(tru.vertices, np.float64)[list(frames)]
    e = np.linalg.norm(V - T, axis=2)
    skin = tru.groups.get("skin", np.arange(V.shape[1]))
    lips = np.setdiff1d(tru.group("lips"), tru.groups.get("cavity", []))
    out = {
        "rms_vertex_error_mm": float(np.sqrt(np.mean(e[:, skin] ** 2))),
        "lip_rms_error_mm": float(np.sqrt(np.mean(e[:, lips] ** 2))),
        "lip_vertex_error_mm": float(np.mean(e[:, lips].max(1))),
        "p99_vertex_error_mm": float(np.percentile(e[:, skin], 99)),
    }
    n = int(round(fps))
    if len(e) >= 2 * n:
        out["first_second_rms_mm"] = float(np.sqrt(np.mean(e[:n, skin] ** 2)))
        out["last_second_rms_mm"] = float(np.sqrt(np.mean(e[-n:, skin] ** 2)))
    return out


def seam_errors(anchored, chained) -> dict:
    """How far a frame's fit depends on the side it is reached from: two registrations of one take compared.

    ``anchored`` fits every frame from the template posed by its own markers
    (the default, each frame an anchor); ``chained`` fits frame 0 so and each
    later frame from the result before it (``start=previous``), as the last
    frame of a segment warm-started from the anchor before it would be. Where
    such a segment meets the next anchor, the same frame is registered from
    both sides: the two should agree.

    Returns
    -------
    dict
        ``seam_rms_mm``: the RMS over every vertex of the frames after the
        first (frame 0 starts both runs alike); ``seam_rms_mm_max``: the
        worst frame's RMS; ``seam_rms_mm_last``: the last frame's, at the end
        of the longest chain; ``seam_frames``.
    """
    a = np.asarray(MeshSequence(anchored).vertices, np.float64)
    b = np.asarray(MeshSequence(chained).vertices, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"{anchored} and {chained} differ in shape: {a.shape} and {b.shape}")
    if len(a) < 2:
        return {"seam_frames": 0}
    d2 = np.sum((a[1:] - b[1:]) ** 2, axis=2)  # [frames - 1, V] squared distances
    per_frame = np.sqrt(d2.mean(axis=1))
    return {"seam_rms_mm": float(np.sqrt(d2.mean())), "seam_rms_mm_max": float(per_frame.max()),
            "seam_rms_mm_last": float(per_frame[-1]), "seam_frames": int(len(per_frame))}


def seen_skin(vertices, faces, groups, rig, *, facing_cos: float = 0.5) -> np.ndarray:
    """Skin vertices (indices) of a mesh that an IR camera sees, facing it within ``arccos(facing_cos)``."""
    from registration.wrap import _seen_vertices

    allowed = np.zeros(len(vertices), bool)
    allowed[groups.get("skin", np.arange(len(vertices)))] = True
    allowed[groups.get("cavity", np.zeros(0, int))] = False
    cams = [rig[n] for pair in rig.pairs for n in pair] or [c for c in rig.cameras.values() if c.kind == "ir"]
    return _seen_vertices(np.asarray(vertices, np.float64), np.asarray(faces), cams, allowed, facing_cos)


def template_errors(template, take, frame: int) -> dict:
    """A template wrapped from frame ``frame`` of a rendered take against the take's truth at that frame.

    Returns
    -------
    dict
        ``template_rms_mm``: per-vertex RMS over the skin the IR cameras see;
        ``template_all_skin_rms_mm``: over all skin; ``template_lip_rms_mm``:
        over the lips (the cavity aside); ``template_marker_median_mm``
        and ``template_marker_max_mm``: distances of the template's point
        markers to the true markers they are matched to (one-to-one, nearest
        overall; SciPy's assignment); ``template_markers_placed`` of
        ``template_markers_visible`` (true markers some colour camera sees
        in that frame, matched within 2 mm); ``template_contour_median_mm``:
        distance of the contour samples to the true lip outline samples'
        polyline.
    """
    from lipcap.rigfile import read_rig
    from registration.layout import read_template

    take = Path(take)
    tpl = read_template(template)
    tru = MeshSequence(take / "truth" / "mesh")
    V = np.asarray(tru.vertices[frame], np.float64)
    rig = read_rig(take / "truth" / "rig.yaml") if (take / "truth" / "rig.yaml").is_file() else read_rig(take / "rig.yaml")
    seen = seen_skin(V, tru.faces, tru.groups, rig)
    e = np.linalg.norm(tpl.vertices - V, axis=1)
    skin = np.setdiff1d(tru.groups.get("skin", np.arange(len(V))), tru.groups.get("cavity", []))
    truth = Take(take).truth
    kinds = np.array([m["kind"] for m in load_json(truth.markers)["markers"]])
    X = load_npy(truth.markers_3d)[frame]
    true_c = X[kinds == "contour"]
    dense = np.concatenate([np.linspace(a, b, 20, endpoint=False) for a, b in zip(true_c, np.roll(true_c, -1, 0))])
    dc, _ = cKDTree(dense).query(tpl.marker_positions()[tpl.contour])
    return {
        "template_rms_mm": float(np.sqrt(np.mean(e[seen] ** 2))),
        "template_all_skin_rms_mm": float(np.sqrt(np.mean(e[skin] ** 2))),
        "template_lip_rms_mm": float(np.sqrt(np.mean(e[np.setdiff1d(tru.group("lips"), tru.groups.get("cavity", []))] ** 2))),
        "template_p99_mm": float(np.percentile(e[skin], 99)),
        **marker_placement(tpl.marker_positions()[tpl.points], true_dots_seen(truth, rig, frame)),
        "template_contour_median_mm": float(np.median(dc)) if len(dc) else float("nan"),
    }


def true_dots_seen(truth, rig, frame: int) -> np.ndarray:
    """The true point markers [m, 3] that some colour camera of ``rig`` sees at ``frame``.

    ``truth``: a rendered take's :class:`lipcap.take.Truth` paths (its
    ``markers.json``, ``markers_3d.npy`` and ``markers_visible/``).
    """
    kinds = np.array([m["kind"] for m in load_json(truth.markers)["markers"]])
    seen = np.zeros(len(kinds), bool)
    for name, cam in rig.cameras.items():
        if cam.kind == "colour":
            seen |= load_npy(truth.markers_visible(name))[frame]
    return load_npy(truth.markers_3d)[frame][(kinds == "point") & seen]


def marker_placement(placed, true, *, within_mm: float = 2.0) -> dict:
    """How a template's point markers match the true dots, one to one.

    Parameters
    ----------
    placed : array [n, 3]
        The template's point markers (in the truth's frame).
    true : array [m, 3]
        The true dots seen in the template's frame (:func:`true_dots_seen`).
    within_mm : float
        A true dot counts as placed when its partner lies closer than this.

    Returns
    -------
    dict
        ``template_markers_visible`` (m), ``template_markers_placed`` (pairs
        closer than ``within_mm``), ``template_marker_median_mm`` and
        ``template_marker_max_mm`` over the pairs of the one-to-one assignment
        that minimises the summed distance (SciPy's ``linear_sum_assignment``;
        None without pairs).
    """
    from scipy.optimize import linear_sum_assignment

    placed, true = np.asarray(placed, np.float64).reshape(-1, 3), np.asarray(true, np.float64).reshape(-1, 3)
    out = {"template_markers_visible": int(len(true)), "template_markers_placed": 0,
           "template_marker_median_mm": None, "template_marker_max_mm": None}
    if not len(placed) or not len(true):
        return out
    D = np.linalg.norm(placed[:, None] - true[None], axis=2)
    d = D[linear_sum_assignment(D)]
    out.update(template_markers_placed=int((d < within_mm).sum()), template_marker_median_mm=float(np.median(d)),
               template_marker_max_mm=float(d.max()))
    return out


#: what a registration worker imports on its first tasks (open3d and SciPy's solvers inside the functions)
WORKER_MODULES = ("registration.take", "registration.dense", "open3d", "scipy.sparse.linalg", "scipy.spatial", "cv2")


def _first_frames(take: Path, count: int) -> str:
    """``"A:B"``: the first ``count`` reconstructed frames of a take."""
    from registration.take import _frames_with_surfaces

    frames = _frames_with_surfaces(take)[:count]
    return f"{frames[0]}:{frames[-1] + 1}"


def _same_files(a: Path, b: Path) -> bool:
    """Whether two mesh sequences hold the same files, byte for byte."""
    def files(d):
        return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(Path(d).rglob("*")) if p.is_file()}

    fa, fb = files(a), files(b)
    return bool(fa) and fa.keys() == fb.keys() and all(fa[k] == fb[k] for k in fa)


def _stage(argv: list[str], workdir: Path) -> None:
    """Run one ``lipcap`` verb on the bench's take; its refusal or failure stops the bench with its own message."""
    from lipcap.cli import build_parser
    from lipcap.errors import LipcapError

    a = build_parser().parse_args(argv)
    try:
        a.func(a)
    except LipcapError as e:
        # the take in --workdir is the bench's; point at the bench's option, not the verb's
        raise LipcapError(str(e).replace("choose another --out or delete it",
                                         f"choose another --workdir than {workdir}")) from None


def run_bench(args) -> dict:
    """Render, reconstruct, wrap the template from the data, register; judge against the truth.

    The main figures register from the wrapped template (``lipcap template``);
    ``truth_template`` registers the same take from the exact template and
    ``geometry_only`` from the wrapped one without markers, both in the same run.
    ``seam_rms_mm`` (:func:`seam_errors`) compares the main run with a run
    whose frames each start from the previous frame's result
    (``start=previous``; its errors, and its seconds a frame on one core, in ``chained``).

    ``seconds_per_frame`` is the wall time of :func:`registration.take.register_take`
    over the take's frames on a pool of all CPUs, every worker started with the
    stage's modules imported first (``pool_start_seconds``) and warmed on two
    frames per worker, every frame fitted anew; ``steps_seconds`` splits it
    (detection, tracking, lifting, solve, write). ``seconds_per_frame_1_worker``
    registers the same frames in this process alone; ``outputs_identical`` compares
    the two runs' files byte for byte.
    """
    from lipcap.benchutil import PeakMemory, Timer, record_steps, warm_pool
    from lipcap.parallel import default_jobs, shared_executor
    from registration.options import RegisterOptions
    from registration.take import register_take
    from sample_rigs.template import template_from_truth

    import contextlib
    import sys

    root = Path(args.workdir or tempfile.mkdtemp(prefix="lipcap-bench-register-"))
    take = root / "take"
    frame = int(getattr(args, "frame", 0))
    # the stages' own messages go to stderr: stdout carries the one JSON object
    with contextlib.redirect_stdout(sys.stderr):
        # always asked for: a finished take with these settings is kept, an unfinished one resumes,
        # one with other settings (another --width) is refused; reconstruct reuses its finished frames
        _stage(["rig", "render", "--seconds", str(args.seconds), "--width", str(args.width), "--height",
                str(args.height), "--seed", "5", "--out", str(take)], root)
        # judged against the truth, so reconstructed with the true calibration
        _stage(["reconstruct", str(take), "--rig", str(Take(take).truth.rig)], root)
        with Timer() as t_wrap:
            _stage(["template", str(take), "--frame", str(frame), "--rig", str(Take(take).truth.rig),
                    "-o", str(root / "template"), "--overwrite"], root)
    tpl = root / "template"
    res = {"frames": 0, "template_frame": frame, "template_seconds": t_wrap.seconds}
    res.update(template_errors(tpl, take, frame))
    rig = Take(take).truth.rig
    jobs = default_jobs()
    # one pool for every timed run, each of its workers started with the stage's modules imported
    # (pool_start_seconds), then warmed on two frames each: the steady state of a take, not the seconds
    # a fresh pool takes to start
    with shared_executor(jobs=jobs) as ex:
        res["pool_start_seconds"] = warm_pool(ex, jobs, WORKER_MODULES) if jobs > 1 else 0.0
        register_take(take, tpl, out=root / "registered_warm", executor=ex, progress=False, rig=rig, redo=True,
                      frames=_first_frames(take, 2 * jobs))
        # every frame fitted again on every run (redo): the seconds are of the work, not of a resume
        with PeakMemory() as mem, Timer() as t, record_steps() as steps:
            s = register_take(take, tpl, out=root / "registered", executor=ex, progress=False, rig=rig, redo=True)
        exact = template_from_truth(take, root / "template_truth", overwrite=True)
        with Timer() as t1:
            s1 = register_take(take, exact, out=root / "registered_truth_template", executor=ex, progress=False,
                               rig=rig, redo=True)
        with Timer() as t0:
            s0 = register_take(take, tpl, out=root / "registered_geometry_only", executor=ex, progress=False,
                               options=RegisterOptions(use_markers=False), rig=rig, redo=True)
        # the seam: every frame fitted from the previous frame's result as well (one chain, in order)
        with Timer() as t_chain:
            register_take(take, tpl, out=root / "registered_chained", executor=ex, progress=False, rig=rig, redo=True,
                          options=RegisterOptions(start="previous"))
    n = len(s["frames"])
    res["frames"] = n
    res["workers"] = jobs
    res["seconds_per_frame"] = t.seconds / n
    # the registration of an 8-minute session (28,800 frames) at this pace, on this machine's workers
    res["hours_for_8_minutes_2_cores"] = 28800 * res["seconds_per_frame"] / 3600.0
    res["steps_seconds"] = {k: steps.get(k, 0.0) for k in ("detection", "tracking", "lifting", "solve", "write")}
    # the same frames in this process alone (one worker): the baseline of the pool, and its files the same
    with Timer() as t_one:
        register_take(take, tpl, out=root / "registered_1_worker", jobs=1, progress=False, rig=rig, redo=True)
    res["seconds_per_frame_1_worker"] = t_one.seconds / n
    res["speedup_workers"] = t_one.seconds / t.seconds
    res["outputs_identical"] = _same_files(root / "registered", root / "registered_1_worker")
    res.update(registration_errors(root / "registered", take / "truth" / "mesh", s["frames"]))
    res.update(seam_errors(root / "registered", root / "registered_chained"))
    res["peak_rss_mb"] = mem.peak_mb
    base = registration_errors(root / "registered_truth_template", take / "truth" / "mesh", s1["frames"])
    base["seconds_per_frame"] = t1.seconds / len(s1["frames"])
    res["truth_template"] = base
    base = registration_errors(root / "registered_geometry_only", take / "truth" / "mesh", s0["frames"])
    base["seconds_per_frame"] = t0.seconds / len(s0["frames"])
    res["geometry_only"] = base
    base = registration_errors(root / "registered_chained", take / "truth" / "mesh", s["frames"])
    base["seconds_per_frame"] = t_chain.seconds / n
    res["chained"] = base
    rest = np.asarray(MeshSequence(tpl / "mesh").vertices[0], np.float64)
    tru = MeshSequence(take / "truth" / "mesh")
    e = np.linalg.norm(np.asarray(tru.vertices, np.float64)[s["frames"]] - rest, axis=2)
    res["template_unregistered"] = {"rms_vertex_error_mm": float(np.sqrt(np.mean(e[:, tru.groups.get("skin", slice(None))] ** 2)))}
    res["width"], res["height"] = args.width, args.height
    return res


def register_bench(bench_sub) -> None:
    p = bench_sub.add_parser("register", help="registration error against the rendered truth, with and without markers",
                             description="Render a take, reconstruct it, wrap the template from its frame --frame "
                                         "(lipcap template), register it to every frame, and compare the template and the "
                                         "registered vertices with the true mesh; the registration from the exact (truth) "
                                         "template and the geometry-only one are baselines measured in the same run; "
                                         "seam_rms_mm compares every frame's fit from its own markers with its fit "
                                         "from the previous frame's result (start=previous).")
    p.add_argument("--seconds", type=float, default=0.25)
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=1024)
    p.add_argument("--frame", type=int, default=0, help="the neutral frame the template is wrapped from (default 0)")
    p.add_argument("--workdir", help="keep the rendered take here (reused when present)")
    p.add_argument("--json", action="store_true")

    def run(a):
        from lipcap.benchutil import emit

        emit(run_bench(a), a.json)
        return 0

    p.set_defaults(func=run)
