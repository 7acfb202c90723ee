"""``lipcap bench register``: registered vertices against the rendered truth."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from lipcap.atomic import load_json, load_npy
from lipcap.meshseq import MeshSequence
from lipcap.take import Take

__all__ = ["registration_errors", "template_for_take"]


def template_for_take(take, out, *, overwrite: bool = False) -> Path:
    """The template of a rendered take: its reference face and its marker layout."""
    from registration.layout import write_template

    take = Path(take)
    truth = MeshSequence(take / "truth" / "mesh")
    ref = load_npy(take / "truth" / "reference.npy")
    layout = load_json(take / "truth" / "markers.json")["markers"]
    return write_template(out, ref, truth.faces, {k: v.tolist() for k, v in truth.groups.items()}, layout,
                          overwrite=overwrite)


def registration_errors(registered, truth, frames) -> dict:
    """Vertex errors (mm) of a registered sequence against the true mesh of the same topology.

    Returns RMS over the skin, mean over frames of the per-frame maximum over
    the lips (the lip vertex error), and the RMS over the lips.
    """
    reg = MeshSequence(registered)
    tru = MeshSequence(truth)
    V = np.asarray(reg.vertices, np.float64)
    T = np.asarray(tru.vertices, np.float64)[list(frames)]
    e = np.linalg.norm(V - T, axis=2)
    skin = tru.groups.get("skin", np.arange(V.shape[1]))
    lips = np.setdiff1d(tru.group("lips"), tru.groups.get("cavity", []))
    return {
        "rms_vertex_error_mm": float(np.sqrt(np.mean(e[:, skin] ** 2))),
        "lip_rms_error_mm": float(np.sqrt(np.mean(e[:, lips] ** 2))),
        "lip_vertex_error_mm": float(np.mean(e[:, lips].max(1))),
    }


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
    from lipcap.benchutil import PeakMemory, Timer
    from registration.take import register_take

    import contextlib
    import sys

    root = Path(args.workdir or tempfile.mkdtemp(prefix="lipcap-bench-register-"))
    take = root / "take"
    # the stages' own messages go to stderr: stdout carries the one JSON object
    with contextlib.redirect_stdout(sys.stderr):
        # always asked for: a finished take with these settings is kept, an unfinished one resumes,
        # one with other settings (another --width) is refused; reconstruct reuses its finished frames
        _stage(["rig", "render", "--seconds", str(args.seconds), "--width", str(args.width), "--height",
                str(args.height), "--seed", "5", "--out", str(take)], root)
        # judged against the truth, so reconstructed with the true calibration
        _stage(["reconstruct", str(take), "--rig", str(Take(take).truth.rig)], root)
    tpl = template_for_take(take, root / "template")
    res = {"frames": 0}
    with PeakMemory() as mem, Timer() as t:
        s = register_take(take, tpl, out=root / "registered", progress=False, rig=Take(take).truth.rig)
    res["frames"] = len(s["frames"])
    res["seconds_per_frame"] = t.seconds / len(s["frames"])
    res.update(registration_errors(root / "registered", take / "truth" / "mesh", s["frames"]))
    res["peak_rss_mb"] = mem.peak_mb
    with Timer() as t0:
        s0 = register_take(take, tpl, out=root / "registered_geometry_only", progress=False, use_markers=False, rig=Take(take).truth.rig)
    base = registration_errors(root / "registered_geometry_only", take / "truth" / "mesh", s0["frames"])
    base["seconds_per_frame"] = t0.seconds / len(s0["frames"])
    res["geometry_only"] = base
    rest = np.asarray(MeshSequence(tpl / "mesh").vertices[0], np.float64)
    tru = MeshSequence(take / "truth" / "mesh")
    e = np.linalg.norm(np.asarray(tru.vertices, np.float64)[s["frames"]] - rest, axis=2)
    res["template_unregistered"] = {"rms_vertex_error_mm": float(np.sqrt(np.mean(e[:, tru.groups.get("skin", slice(None))] ** 2)))}
    res["width"], res["height"] = args.width, args.height
    return res


def register_bench(bench_sub) -> None:
    p = bench_sub.add_parser("register", help="registration error against the rendered truth, with and without markers",
                             description="Render a take, reconstruct it, register the template to every frame, and compare "
                                         "the registered vertices with the true mesh; the geometry-only registration is "
                                         "the baseline measured in the same run.")
    p.add_argument("--seconds", type=float, default=0.25)
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=1024)
    p.add_argument("--workdir", help="keep the rendered take here (reused when present)")
    p.add_argument("--json", action="store_true")

    def run(a):
        from lipcap.benchutil import emit

        emit(run_bench(a), a.json)
        return 0

    p.set_defaults(func=run)
