"""``lipcap bench chain``: the captured chain on a long rendered session, each stage judged against truth.

The stages run as a user runs them (their own ``lipcap`` commands) on a take
folder that holds only what a real capture holds: the images, the phone
labels and ``take.json``, linked from the rendered take. While they run, the
rendered take's and the board session's ``truth/`` folders are moved away
(renamed) and put back for judging, so a stage that reached for the truth
would fail. Renders are kept in ``--workdir`` and reused; the work the bench
names (calibration, reconstruction, template, registration, the manifold and
the held-out synthesis) is done and timed on every run.

Judging (after the truth is back):

- calibration: focal lengths and stereo baselines against the true rig;
- surfaces: distance of the fused vertices to the true mesh, with the
  calibrated rig's frame put onto the true rig's by the camera centres;
- template and registration: per-vertex distances to the true mesh of the
  same topology, after one rigid alignment of the registered take onto its
  truth over all frames' vertices (:func:`lipcap.chain.fit_transform`);
- the manifold: a model trained on the captured take (in the face frame of
  the template's base, as the demo trains it) and, in the same run, one
  trained on the true meshes of the same frames with the same phone labels.
  Both synthesise held-out sentences (generator's held-out subset, the same
  talker); the held-out meshes are moved into the captured model's frame by
  the inverse of that model's frame onto the truth. The first three task
  dimensions of both models over the same frames are compared after
  ``scipy.spatial.procrustes``, and their open/close phases frame by frame.
"""

from __future__ import annotations

import contextlib
import shutil
import time
from pathlib import Path

__all__ = ["register_bench", "run_bench"]

#: what a captured take holds, linked into each run's take folder (``take.json`` is copied; never ``truth/``)
TAKE_INPUTS = ("images", "phones")
#: the marker of a run folder the bench wrote, so that the next run may replace it
RUN_MARK = ".lipcap-bench-chain"
SEED = 5


def register_bench(bench_sub) -> None:
    p = bench_sub.add_parser(
        "chain", help="the captured chain on a long take, each stage against truth, and a truth-trained baseline",
        description="Render a board session, a take of several sentences and held-out speech (kept in --workdir and "
                    "reused); calibrate, reconstruct, wrap the template, register and build the manifold with the "
                    "take's truth moved away; then judge each stage against the truth and compare the manifold with "
                    "one trained on the true meshes of the same frames (held-out lip vertex error, task space, "
                    "phases). See docs/chain.md.")
    p.add_argument("--seconds", type=float, default=30.0, help="rendered take length (default 30)")
    p.add_argument("--heldout-seconds", type=float, default=20.0,
                   help="length of the held-out speech (generator's held-out sentences; default 20)")
    p.add_argument("--width", type=int, default=640, help="IR image width of boards and take (default 640)")
    p.add_argument("--height", type=int, default=512, help="IR image height (default 512)")
    p.add_argument("--views", type=int, default=16, help="board poses of the calibration session (default 16)")
    p.add_argument("--seed", type=int, default=SEED,
                   help=f"renders' seed: sentences, painted dots, patterns, noise (default {SEED})")
    p.add_argument("--subject", type=int, default=None, metavar="ID",
                   help="the talker's identity (default: the renderer's, 1; 0 is the base face the template is "
                        "wrapped from)")
    p.add_argument("--components", type=int, default=60, help="manifold X components (default 60)")
    p.add_argument("--states", type=int, default=60, help="manifold K-means states (default 60)")
    p.add_argument("--workdir", metavar="DIR", help="keep the renders here and reuse them (default: a temporary folder)")
    p.add_argument("--resume", action="store_true",
                   help="with --workdir: keep the last run's stages (DIR/run) instead of starting them afresh, so that "
                        "an interrupted run goes on: reconstruction and registration reuse their finished frames, the "
                        "other stages are redone; the seconds then cover only the work left ('resumed': true)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)


def _bench(args) -> int:
    from lipcap.benchutil import emit
    from lipcap.errors import UsageError

    for name in ("seconds", "heldout_seconds", "width", "height", "views", "components", "states"):
        if not getattr(args, name) > 0:
            raise UsageError(f"--{name.replace('_', '-')} {getattr(args, name)}: must be positive")
    if args.views < 4:
        raise UsageError(f"--views {args.views}: calibration needs at least 4 board poses")
    for name in ("seed", "subject"):
        if getattr(args, name) is not None and getattr(args, name) < 0:
            raise UsageError(f"--{name} {getattr(args, name)}: must be 0 or more")
    if args.resume and not args.workdir:
        raise UsageError("--resume: needs --workdir, the folder of the run to go on with")
    emit(run_bench(seconds=args.seconds, heldout_seconds=args.heldout_seconds, width=args.width, height=args.height,
                   views=args.views, components=args.components, states=args.states, workdir=args.workdir,
                   resume=args.resume, seed=args.seed, subject=args.subject), args.json)
    return 0


def _cpu_seconds() -> float:
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _lipcap(argv: list[str]) -> None:
    """Run one ``lipcap`` command in this process; its failure stops the bench with its own message."""
    import io

    from lipcap.cli import main
    from lipcap.errors import LipcapError

    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        rc = main([*argv, "-q"])
    if rc:
        tail = (err.getvalue().strip().splitlines() or ["no message"])[-1]
        raise LipcapError(f"'lipcap {' '.join(argv)}' failed (exit {rc}): {tail}")


class _Clock:
    """Wall and CPU seconds of named steps."""

    def __init__(self):
        self.wall, self.cpu = {}, {}

    @contextlib.contextmanager
    def __call__(self, name: str):
        t0, c0 = time.perf_counter(), _cpu_seconds()
        yield
        self.wall[name] = self.wall.get(name, 0.0) + time.perf_counter() - t0
        self.cpu[name] = self.cpu.get(name, 0.0) + _cpu_seconds() - c0


def _renders(root: Path, *, seconds, heldout_seconds, width, height, views, clock, seed: int = SEED,
             subject: int | None = None) -> dict:
    """Board session, take and held-out speech in ``root`` (rendered once, reused after)."""
    from lipcap.atomic import load_json

    from lipcap.chain import restore_truth

    shape = ["--width", str(width), "--height", str(height), "--seed", str(seed)]
    who = [] if subject is None else ["--subject", str(subject)]
    boards, take, heldout = root / "boards", root / "take", root / "heldout"
    restore_truth(take, boards)  # a killed run's, before the renderer looks for it
    with clock("render_boards"):
        _lipcap(["rig", "boards", "--views", str(views), "--board", "charuco", *shape, "--out", str(boards)])
    with clock("render_take"):
        _lipcap(["rig", "render", "--seconds", f"{seconds:g}", *shape, *who, "--out", str(take)])
    subject = int(load_json(take / "take.json").get("subject", 0))
    with clock("render_heldout"):  # the same talker reading sentences no training take reads
        _lipcap(["rig", "speech", "--seconds", f"{heldout_seconds:g}", "--subset", "heldout", "--subject", str(subject),
                 "--seed", str(seed + 1), "--out", str(heldout)])
    return {"boards": boards, "take": take, "heldout": heldout, "subject": subject}


def _fresh_run(root: Path, *, resume: bool = False) -> Path:
    """``root/run``: the folder of this run's stages; one the bench wrote before is replaced, or kept with ``resume``."""
    run = root / "run"
    if run.is_symlink():
        from lipcap.errors import LipcapError

        raise LipcapError(f"{run}: is a link, not a run folder the bench wrote; choose another --workdir")
    if run.exists():
        if not (run / RUN_MARK).is_file():
            from lipcap.errors import LipcapError

            raise LipcapError(f"{run}: exists and was not written by lipcap bench chain; choose another --workdir")
        if resume:
            return run
        shutil.rmtree(run)
    run.mkdir(parents=True)
    (run / RUN_MARK).write_text("written by lipcap bench chain; replaced by its next run, kept by --resume\n")
    return run


def _captured_take(rendered: Path, run: Path) -> Path:
    """A take folder holding only a capture's inputs (links to the rendered take's), no truth."""
    take = run / "take"
    take.mkdir(exist_ok=True)  # a resumed run's (in a folder the bench marked as its own)
    for name in TAKE_INPUTS:
        link = take / name
        if link.is_symlink():
            link.unlink()
        elif link.exists():
            from lipcap.errors import LipcapError

            raise LipcapError(f"{link}: is not the link to the rendered take's {name} the bench makes; "
                              "move it away or choose another --workdir")
        if (rendered / name).exists():
            link.symlink_to((rendered / name).resolve())
    shutil.copy2(rendered / "take.json", take / "take.json")
    return take


def _template_current(tpl: Path, take: Path, rig: Path) -> bool:
    """Whether a resumed run's template was wrapped from this take's frame 0, rig and base with today's options."""
    import json

    from lipcap.atomic import load_json
    from lipcap.errors import LipcapError
    from registration.options import TemplateOptions
    from registration.wrap import current_template_inputs

    try:
        rec = load_json(tpl / "template.json")
        now = current_template_inputs(take, 0, rig)
    except (LipcapError, OSError):
        return False
    if not isinstance(rec, dict) or rec.get("frame") != 0:
        return False
    options = json.loads(json.dumps(TemplateOptions().to_dict()))  # as the record holds them (lists, not tuples)
    unreadable = any(v is None for v in now.values()) or any(v is None for v in now["images"].values())
    return not unreadable and rec.get("inputs") == json.loads(json.dumps(now)) and rec.get("options") == options


def _chain(r: dict, run: Path, *, components: int, states: int, clock, resume: bool = False) -> dict:
    """The chain's stages, as a user runs them, on the captured take; the rendered truth hidden.

    With ``resume``, the run folder's template is kept while every input its
    record names holds (:func:`_template_current`): the wrap is redone
    otherwise, and a new template would make registration redo every frame.
    """
    from lipcap.chain import to_base_frame, truth_hidden
    from lipcap.meshseq import MeshSequence

    take, rig, tpl = _captured_take(r["take"], run), run / "rig.yaml", run / "template"
    with truth_hidden(r["take"], r["boards"]):
        with clock("calibrate"):
            _lipcap(["calibrate", str(r["boards"] / "images"), "--board", f"@{r['boards'] / 'board.txt'}", "-o", str(rig)])
        with clock("reconstruct"):
            _lipcap(["reconstruct", str(take), "--rig", str(rig)])
        with clock("template"):
            if not (resume and _template_current(tpl, take, rig)):
                _lipcap(["template", str(take), "--frame", "0", "--rig", str(rig), "-o", str(tpl)])
        with clock("register"):
            _lipcap(["register", str(take), "--template", str(tpl), "--rig", str(rig)])
        with clock("face_frame"):
            to_base_frame(take / "registered", tpl, run / "registered")
        n = MeshSequence(run / "registered").n_frames
        with clock("manifold"):
            _lipcap(["manifold", "build", str(run / "registered"), "-o", str(run / "model"), "--components",
                     str(min(components, n - 1)), "--states", str(min(states, n // 4))])
    return {"take": take, "rig": rig, "template": tpl, "registered": take / "registered",
            "face": run / "registered", "model": run / "model"}


def run_bench(*, seconds: float = 30.0, heldout_seconds: float = 20.0, width: int = 640, height: int = 512,
              views: int = 16, components: int = 60, states: int = 60, workdir=None, resume: bool = False,
              seed: int = SEED, subject: int | None = None) -> dict:
    """The captured chain's figures against truth, and the truth-trained baseline, in one run.

    Parameters
    ----------
    seconds : float
        Rendered take length (60 frames a second).
    heldout_seconds : float
        Length of the held-out speech the two models synthesise.
    width, height : int
        IR image size of the board session and the take.
    views : int
        Board poses of the calibration session.
    components, states : int
        Manifold X components and K-means states of both models (fewer
        when the take has too few frames for them).
    workdir : path-like, optional
        Keeps the renders between runs (default: a temporary folder).
    resume : bool
        Keep ``workdir/run`` from the last run (the bench's own) and let its
        stages resume their finished work; the seconds cover what was left.
    seed : int
        The renders' seed (the take's sentences, painted dots, projector
        patterns and noise; the held-out speech uses ``seed + 1``).
    subject : int, optional
        The talker's identity (default: the renderer's).

    Returns
    -------
    dict
        The figures (see docs/chain.md, "Benchmark").
    """
    import tempfile

    clock = _Clock()
    with contextlib.ExitStack() as stack:
        root = Path(workdir) if workdir else Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="lipcap-chain-")))
        root.mkdir(parents=True, exist_ok=True)
        r = _renders(root, seconds=seconds, heldout_seconds=heldout_seconds, width=width, height=height, views=views,
                     clock=clock, seed=seed, subject=subject)
        resumed = resume and (root / "run" / RUN_MARK).is_file()
        run = _fresh_run(root, resume=resume)
        c = _chain(r, run, components=components, states=states, clock=clock, resume=resumed)
        res = _judge(r, c, run, components=components, states=states, clock=clock)
    stages = ("calibrate", "reconstruct", "template", "register", "face_frame", "manifold")
    res["seconds_total"] = sum(clock.wall[s] for s in stages)
    res["cpu_seconds_total"] = sum(clock.cpu[s] for s in stages)
    res["seconds_calibrate"] = clock.wall["calibrate"]
    res["seconds_per_view_calibrate"] = clock.wall["calibrate"] / views
    for s in ("reconstruct", "register", "face_frame", "manifold"):
        res[f"seconds_per_frame_{s}"] = clock.wall[s] / res["frames"]
    res["seconds_per_frame_template"] = clock.wall["template"]  # one template (its neutral frames' wraps)
    res["seconds_per_frame_synth_evaluate"] = clock.wall["synth_evaluate"] / max(res["heldout_frames"], 1)
    res["render_seconds"] = {k: round(v, 2) for k, v in clock.wall.items() if k.startswith("render_")}
    res["cpu_seconds"] = {k: round(v, 2) for k, v in clock.cpu.items()}
    res.update({"take_seconds": seconds, "width": width, "height": height, "views": views, "resumed": resumed,
                "seed": seed, "subject": r["subject"]})
    return res


def _judge(r: dict, c: dict, run: Path, *, components: int, states: int, clock) -> dict:
    """Every figure against the truth (now back in place)."""
    from lipcap.chain import fit_transform, reference_frames
    from lipcap.meshseq import MeshSequence
    from lipcap.take import BoardSession, Take

    truth = Take(r["take"]).truth
    res = _calibration_errors(c["rig"], BoardSession(r["boards"]).truth.rig)
    res.update(_surface_errors(c["take"], c["rig"], truth))
    reg = MeshSequence(c["registered"])
    res["frames"] = reg.n_frames
    R, t = fit_transform(reg, truth.mesh)
    res.update(_registration_errors(reg, MeshSequence(truth.mesh), R, t))
    res.update(_template_errors(c["template"], MeshSequence(truth.mesh), R, t, frame=0))
    res.update(_template_marker_errors(c["template"], truth, R, t, frame=0))
    res.update(_manifold_comparison(r, c, run, truth, components=min(components, reg.n_frames - 1),
                                    states=min(states, reg.n_frames // 4), clock=clock,
                                    frames=reference_frames(reg)))
    return res


def _calibration_errors(rig_path: Path, true_rig_path: Path) -> dict:
    """Largest focal-length error (% of the true) and stereo-baseline error (mm) over cameras and pairs."""
    import numpy as np

    from lipcap.rigfile import read_rig

    got, true = read_rig(rig_path), read_rig(true_rig_path)
    focal = [abs(cam.K[i, i] / true[name].K[i, i] - 1) * 100 for name, cam in got.cameras.items() for i in (0, 1)]
    base = [abs(np.linalg.norm(got[a].centre - got[b].centre) - np.linalg.norm(true[a].centre - true[b].centre))
            for a, b in true.pairs]
    return {"calibration_max_focal_error_pct": float(max(focal)), "calibration_max_baseline_error_mm": float(max(base))}


def _rig_to_rig(rig_path: Path, true_rig_path: Path):
    """The rigid transform of the calibrated rig's frame onto the true one, fitted over the camera centres."""
    import numpy as np

    from lipcap.geometry import rigid_fit
    from lipcap.rigfile import read_rig

    got, true = read_rig(rig_path), read_rig(true_rig_path)
    names = [n for n in got.names if n in true.cameras]
    return rigid_fit(np.array([got[n].centre for n in names]), np.array([true[n].centre for n in names]))


def _surface_errors(take: Path, rig_path: Path, truth, max_frames: int = 12) -> dict:
    """Distances (mm) of the fused surfaces' vertices to the true mesh, on up to ``max_frames`` frames."""
    import numpy as np
    import open3d as o3d

    from lipcap.meshseq import MeshSequence
    from lipcap.ply import read_ply_mesh
    from lipcap.take import Take

    R, t = _rig_to_rig(rig_path, truth.rig)
    mesh = MeshSequence(truth.mesh)
    ws = Take(take)
    frames = sorted(int(p.stem) for p in ws.surfaces().glob("[0-9]*.ply"))
    frames = [frames[i] for i in np.unique(np.linspace(0, len(frames) - 1, min(len(frames), max_frames)).round().astype(int))]
    d = []
    for f in frames:
        P = read_ply_mesh(ws.surface(f))[0] @ R.T + t
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices[f], np.float32)),
                            o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
        d.append(scene.compute_distance(o3d.core.Tensor(P.astype(np.float32))).numpy().astype(np.float64))
    d = np.concatenate(d)
    return {"surface_median_mm": float(np.median(d)), "surface_rms_mm": float(np.sqrt(np.mean(d ** 2))),
            "surface_frames_judged": len(frames)}


def _skin_and_lips(truth_seq):
    import numpy as np

    skin = truth_seq.groups.get("skin", np.arange(truth_seq.n_vertices))
    cavity = truth_seq.groups.get("cavity", np.zeros(0, int))
    return np.setdiff1d(skin, cavity), np.setdiff1d(truth_seq.group("lips"), cavity)


def _registration_errors(reg, truth_seq, R, t) -> dict:
    """Skin RMS, lip RMS and 99th percentile (skin) of the per-vertex distances (mm) after the rigid alignment.

    Also the frames' lip vertex error in the lve's terms (the mean over frames
    of the largest distance over the whole ``lips`` group, as
    :func:`synthesis.evaluate.sentence_metrics` takes it) and the RMS over the
    lips (cavity aside, as the lip RMS) of each vertex's mean error vector
    over the take (the part every frame shares),
    and for a take of two seconds or more the drift of the first and last second.
    """
    import numpy as np

    from lipcap.chain import reference_frames

    frames = reference_frames(reg)
    skin, lips = _skin_and_lips(truth_seq)
    every_lip = truth_seq.group("lips")  # the lve's own set: the lips' inner (cavity) side included
    e_skin, e_lips, per_frame, worst = [], [], [], []
    lip_sum = np.zeros((len(lips), 3))  # the lips' error vectors summed over frames: their static part
    for a in range(0, reg.n_frames, 256):
        X = np.asarray(reg.vertices[a:a + 256], np.float64) @ R.T + t
        T = np.asarray(truth_seq.vertices[frames[a:a + 256]], np.float64)
        e = np.linalg.norm(X - T, axis=2)
        e_skin.append(e[:, skin].ravel())
        e_lips.append(e[:, lips].ravel())
        per_frame.append(np.mean(e[:, skin] ** 2, axis=1))
        worst.append(e[:, every_lip].max(axis=1))
        lip_sum += (X[:, lips] - T[:, lips]).sum(axis=0)
    e_skin, e_lips, per_frame = np.concatenate(e_skin), np.concatenate(e_lips), np.concatenate(per_frame)
    static = np.linalg.norm(lip_sum / reg.n_frames, axis=1)
    out = {"registration_skin_rms_mm": float(np.sqrt(np.mean(e_skin ** 2))),
           "registration_lip_rms_mm": float(np.sqrt(np.mean(e_lips ** 2))),
           "registration_p99_mm": float(np.percentile(e_skin, 99)),
           # the training frames in the lve's terms: a reference for the model trained on them
           "registration_lve_mm": float(np.concatenate(worst).mean()),
           "registration_lip_static_rms_mm": float(np.sqrt(np.mean(static ** 2)))}
    # drift: the skin RMS of the last second against the first (a take of two seconds or more)
    n = int(round(reg.fps))
    if n >= 1 and len(per_frame) >= 2 * n:
        first, last = float(np.sqrt(per_frame[:n].mean())), float(np.sqrt(per_frame[-n:].mean()))
        out.update(registration_first_second_rms_mm=first, registration_last_second_rms_mm=last,
                   registration_drift_ratio=last / first if first > 0 else float("nan"))
    return out


def _template_errors(template: Path, truth_seq, R, t, *, frame: int) -> dict:
    """The template against the true mesh of the frame it was wrapped from, after the take's rigid alignment (mm)."""
    import numpy as np

    from lipcap.meshseq import MeshSequence

    X = np.asarray(MeshSequence(template / "mesh").vertices[0], np.float64) @ R.T + t
    skin, lips = _skin_and_lips(truth_seq)
    e = np.linalg.norm(X - np.asarray(truth_seq.vertices[frame], np.float64), axis=1)
    return {"template_rms_mm": float(np.sqrt(np.mean(e[skin] ** 2))),
            "template_lip_rms_mm": float(np.sqrt(np.mean(e[lips] ** 2)))}


def _template_marker_errors(template: Path, truth, R, t, *, frame: int) -> dict:
    """The template's point markers against the true dots some colour camera sees at ``frame`` (mm)."""
    from lipcap.rigfile import read_rig
    from registration.bench import marker_placement, true_dots_seen
    from registration.layout import read_template

    tpl = read_template(template)
    return marker_placement(tpl.marker_positions()[tpl.points] @ R.T + t, true_dots_seen(truth, read_rig(truth.rig), frame))


def _truth_sequence(face_seq: Path, truth_mesh: Path, frames, out: Path) -> Path:
    """The true meshes of the registered frames, with the registered take's sentences and phones."""
    import numpy as np

    from lipcap.meshseq import MeshSequence, MeshSequenceWriter

    reg, tru = MeshSequence(face_seq), MeshSequence(truth_mesh)
    with MeshSequenceWriter(out, tru.faces, tru.groups, fps=reg.fps, meta={"source": str(truth_mesh)}) as w:
        for s in reg.sentences:
            w.begin_sentence(s.id, text=s.text, phones=reg.phones(s.id))
            w.append(np.asarray(tru.vertices[np.asarray(frames)[s.slice]]))
    return out


def _heldout_lve(model: Path, heldout: Path) -> float:
    """Held-out lip vertex error (mm) of ``lipcap synth evaluate MODEL HELDOUT``'s default method."""
    from lipcap.meshseq import MeshSequence
    from synthesis.evaluate import evaluate_heldout
    from synthesis.space import load_space
    from synthesis.synth import Synthesiser

    synth = Synthesiser().fit(load_space(model))
    return float(evaluate_heldout(synth, MeshSequence(heldout), methods=("default",), progress=False)["default"]["lve_mm"])


def _manifold_comparison(r: dict, c: dict, run: Path, truth, *, components: int, states: int, clock, frames) -> dict:
    """Held-out lve of the captured and the truth-trained model, their task spaces and phases compared."""
    import numpy as np
    from scipy.spatial import procrustes

    from lipcap.chain import fit_transform, write_transformed
    from lipcap.meshseq import MeshSequence
    from manifold import ManifoldModel

    base = _truth_sequence(c["face"], truth.mesh, frames, run / "truth_frames")
    _lipcap(["manifold", "build", str(base), "-o", str(run / "truth_model"), "--components", str(components),
             "--states", str(states)])
    # the held-out meshes (true face frame) moved into the captured model's frame
    R, t = fit_transform(c["face"], truth.mesh)
    held = write_transformed(r["heldout"], run / "heldout_in_chain_frame", R.T, -R.T @ t)
    with clock("synth_evaluate"):
        chain_lve = _heldout_lve(c["model"], held)
    truth_lve = _heldout_lve(run / "truth_model", r["heldout"])
    a, b = ManifoldModel.load(run / "truth_model"), ManifoldModel.load(c["model"])
    _, _, disparity = procrustes(np.asarray(a.Y_[:, :3], np.float64), np.asarray(b.Y_[:, :3], np.float64))
    pa = a.predict_phases(a.Y_, a.frame_sentence_)
    pb = b.predict_phases(b.Y_, b.frame_sentence_)
    moving = (pa >= 0) & (pb >= 0)
    return {"chain_lve_mm": chain_lve, "truth_lve_mm": truth_lve, "lve_ratio": chain_lve / truth_lve,
            "y_procrustes_error_first3": float(disparity),
            "phase_agreement_open_close": float(np.mean((pa[moving] <= 1) == (pb[moving] <= 1))) if moving.any() else None,
            "heldout_frames": MeshSequence(r["heldout"]).n_frames, "manifold_components": components,
            "manifold_states": states}
