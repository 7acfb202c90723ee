"""``lipcap demo``: the longest end-to-end path the project has, on built-in data.

Like a workspace-based reconstructor, the demo is nothing but the stages'
own commands run one after another over one output folder, each reading the
artefacts the previous one wrote under their documented names. A step whose
command is not available is skipped and said so.

Two routes (``--route``):

- ``capture`` (the default): the captured chain, as with a real rig. A board
  session and a take (2.5 s; its sentences and phone labels) are rendered with one rig (same
  ``--width/--height/--seed``); the rig is calibrated from the boards; the
  take is reconstructed and registered with the calibrated rig, from a
  template wrapped onto its own first frame; the manifold is trained on the
  registered take and speaks the demo sentence. No stage reads ``truth/``:
  the true meshes appear only in the last, judging, steps (the registered
  take against its truth, with the error colour map).
- ``generator``: the manifold trained on the generator's own meshes
  (``lipcap rig speech``), without capture.
"""

from __future__ import annotations

import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["demo_steps", "run_demo", "ROUTES", "DEMO_SENTENCE", "DemoSize"]

ROUTES = ("capture", "generator")
DEMO_SENTENCE = "she had your dark suit in greasy wash water all year"


@dataclass(frozen=True)
class DemoSize:
    """How big the captured chain's data are (see docs/chain.md for the times they give)."""

    #: IR image size of the boards and the take (colour scales with it)
    width: int
    height: int
    #: board poses of the calibration session
    views: int
    #: length of the rendered take (60 frames a second)
    seconds: float
    #: manifold options for a take this short: the defaults (100 components, 200 states)
    #: need more frames than a few seconds of capture give
    components: int
    states: int
    dims: int


#: the full demo: 2.5 s (150 frames), sized from the quick demo's CPU seconds per frame to about 15 min
#: on an idle 2-core machine (registration, about 2.4 s a frame in one process, dominates: docs/chain.md)
FULL = DemoSize(width=640, height=512, views=16, seconds=2.5, components=60, states=30, dims=8)
#: ``--quick`` (tests/test_demo.py, tests/test_chain.py): 0.25 s, 15 frames, every stage at the full demo's
#: image size; the manifold of so few frames is a smoke test of the chain, not a model to speak with
QUICK = DemoSize(width=640, height=512, views=12, seconds=0.25, components=10, states=4, dims=5)
#: the neutral frame ``lipcap template`` wraps onto: the take's first, in the silence (``h#``) before
#: the first sentence. Silence is not always closed lips: with render seed 5 they are 3.5 mm apart
#: there (at rest); with seed 1 they stand 8 mm apart and ``lipcap template`` refuses the frame.
TEMPLATE_FRAME = 0
#: render seed of the boards and the take (one rig) and of the generator route
SEED = 5


def demo_steps(out: Path, *, quick: bool = False, route: str = "capture") -> list[tuple[str, object]]:
    """The demo as ``(title, step)`` pairs over the folder ``out``.

    A step is a ``lipcap`` command line (a list of strings), or, for the
    steps no command does (moving the renders' ``truth/`` away and back,
    moving a sequence rigidly), a callable of no arguments.

    Parameters
    ----------
    out : path-like
        The demo's folder.
    quick : bool
        The small sizes of :data:`QUICK` (the tests' run) instead of :data:`FULL`.
    route : str
        One of :data:`ROUTES`.
    """
    if route not in ROUTES:
        raise ValueError(f"route must be one of {', '.join(ROUTES)}, got {route!r}")
    out = Path(out)
    if route == "generator":
        return _generator_steps(out, quick)
    size = QUICK if quick else FULL
    take, boards, rig, tpl = out / "take", out / "boards", out / "rig.yaml", out / "template"
    shape = ["--width", str(size.width), "--height", str(size.height), "--seed", str(SEED)]
    speak = ["--speak"] if shutil.which("espeak-ng") else []  # the video has the sentence's sound where espeak-ng is
    return [
        ("render a calibration session", ["rig", "boards", "--views", str(size.views), "--board", "charuco", *shape,
                                          "--out", str(boards)]),
        ("render a take", ["rig", "render", "--seconds", f"{size.seconds:g}", *shape, "--out", str(take)]),
        # from here to the judging steps no stage can read the renderer's truth: it is renamed away
        ("move truth/ away while the stages run", lambda: _hide_truth(take, boards)),
        ("calibrate the rig from the boards", ["calibrate", str(boards / "images"), "--board", f"@{boards / 'board.txt'}",
                                               "-o", str(rig), "--report", str(boards / "report")]),
        ("reconstruct surfaces", ["reconstruct", str(take), "--rig", str(rig)]),
        (f"wrap the template onto frame {TEMPLATE_FRAME}", ["template", str(take), "--frame", str(TEMPLATE_FRAME),
                                                             "--rig", str(rig), "-o", str(tpl)]),
        ("register the template to every frame", ["register", str(take), "--template", str(tpl), "--rig", str(rig)]),
        ("put the registered take in the face frame", lambda: _to_face_frame(take / "registered", tpl, out / "registered")),
        ("build the speech manifold", ["manifold", "build", str(out / "registered"), "-o", str(out / "model"),
                                       "--components", str(size.components), "--states", str(size.states),
                                       "--dims", str(size.dims)]),
        ("report the manifold", ["manifold", "report", str(out / "model"), "--out", str(out / "model" / "report")]),
        ("synthesise from text", ["synth", str(out / "model"), "--text", DEMO_SENTENCE, *speak, "-o", str(out / "synth")]),
        ("render the synthesis to video", ["view", str(out / "synth"), "--save", str(out / "synth.mp4")]),
        ("put truth/ back for judging", lambda: _restore_truth(take, boards)),
        # judging only: the true meshes are in the renderer's frame, the registered ones in the calibrated
        # rig's; one rigid fit over all frames puts them together before the per-vertex error
        ("judge: align the registered take to its truth", lambda: _align_to(take / "registered", take / "truth" / "mesh",
                                                                             out / "registered_in_truth_frame")),
        ("judge: render registered vs true mesh", ["view", str(take / "truth" / "mesh"), str(out / "registered_in_truth_frame"),
                                                   "--error", "--save", str(out / "registered_vs_truth.mp4")]),
    ]


def _generator_steps(out: Path, quick: bool) -> list[tuple[str, list[str]]]:
    """The manifold trained on the generator's meshes: speech, model, synthesis, video."""
    return [
        ("generate speech motion", ["rig", "speech", "--minutes", "0.5" if quick else "2", "--seed", str(SEED),
                                    "--out", str(out / "speech")]),
        ("build the speech manifold", ["manifold", "build", str(out / "speech"), "-o", str(out / "model")]),
        ("report the manifold", ["manifold", "report", str(out / "model"), "--out", str(out / "model" / "report")]),
        ("synthesise from text", ["synth", str(out / "model"), "--text", DEMO_SENTENCE, "-o", str(out / "synth")]),
        ("render the synthesis to video", ["view", str(out / "synth"), "--save", str(out / "synth.mp4")]),
    ]


def _hide_truth(*folders: Path) -> None:
    from lipcap.chain import hide_truth

    hide_truth(*folders)


def _restore_truth(*folders: Path) -> None:
    from lipcap.chain import restore_truth

    restore_truth(*folders)


def _to_face_frame(registered: Path, template: Path, out: Path) -> None:
    from lipcap.chain import to_base_frame

    to_base_frame(registered, template, out)  # a folder of an earlier run is replaced, as lipcap's own


def _align_to(seq: Path, reference: Path, out: Path) -> None:
    from lipcap.chain import fit_transform, write_transformed

    R, t = fit_transform(seq, reference)
    write_transformed(seq, out, R, t, meta={"frame": f"rigidly fitted to {reference} (judging only)"})


def _available(argv) -> bool:
    """Whether the installed stages provide the command ``argv`` (parsed, not run)."""
    import contextlib
    import io

    from lipcap.cli import build_parser

    if callable(argv):
        return True
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        try:
            args = build_parser().parse_args(argv)
        except SystemExit:
            return False
    return getattr(args, "func", None) is not None


def _cpu_seconds() -> float:
    """CPU time of this process and its finished children (the stages' worker pools), user + system."""
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def run_demo(out, *, quick: bool = False, json_summary: bool = False, route: str = "capture") -> int:
    """Run every available stage over ``out``; 0 when all ran, else the failing stage's exit status.

    Each stage's wall time and CPU time (this process and its worker
    processes, all cores) are printed at the end, or given in the JSON
    summary (``seconds``, ``cpu_seconds``).
    """
    import contextlib
    import json

    from lipcap.cli import main

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ran = []
    _restore_truth(out / "take", out / "boards")  # a killed run's truth, before the renders look at it
    try:
        with contextlib.redirect_stdout(sys.stderr) if json_summary else contextlib.nullcontext():
            rc = _run_steps(demo_steps(out, quick=quick, route=route), ran, main)
    finally:  # a failed or interrupted stage leaves the renders' truth where it belongs
        _restore_truth(out / "take", out / "boards")
    if rc:
        return rc
    if json_summary:  # stdout holds the one JSON object; the stages' own lines went to stderr
        print(json.dumps({"out": str(out.resolve()), "route": route,
                          "stages": [{"stage": t, "seconds": round(s, 2), "cpu_seconds": round(c, 2)} for t, s, c in ran]}))
        return 0
    print(f"[demo] done: everything is under {out.resolve()}")
    print(f"[demo]   {'stage':46s} {'wall s':>8s} {'CPU s':>8s}")
    for title, s, c in ran:
        print(f"[demo]   {title:46s} {s:8.1f} {c:8.1f}")
    print(f"[demo]   {'total':46s} {sum(r[1] for r in ran):8.1f} {sum(r[2] for r in ran):8.1f}")
    return 0


def _run_steps(steps, ran: list, main) -> int:
    from lipcap.errors import LipcapError

    for title, step in steps:
        if not _available(step):
            print(f"[demo] skip  {title}: 'lipcap {' '.join(step[:2])}' is not available yet")
            continue
        what = f"lipcap {' '.join(step)}" if not callable(step) else "(in the demo)"
        print(f"[demo] run   {title}: {what}", flush=True)
        t0, c0 = time.perf_counter(), _cpu_seconds()
        if callable(step):
            try:
                step()
                rc = 0
            except LipcapError as e:
                print(f"lipcap: error: {e}", file=sys.stderr)
                rc = 1
        else:
            rc = main(step)
        if rc:
            print(f"[demo] FAILED {title} (exit {rc})")
            return rc
        ran.append((title, time.perf_counter() - t0, _cpu_seconds() - c0))
    return 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the whole chain on built-in data",
                       description="Run every available stage, one command after another, over one output folder: by "
                                   "default the captured chain (boards, calibration, take, surfaces, template, "
                                   "registration, manifold, synthesis, videos; docs/chain.md).")
    p.add_argument("-o", "--output", "--out", dest="out", default="demo_out", help="output folder (default: demo_out)")
    p.add_argument("--quick", action="store_true", help="a smaller run (used by the tests)")
    p.add_argument("--route", choices=ROUTES, default="capture",
                   help="capture (default): train the manifold on the registered take; generator: on the "
                        "generator's own meshes, without capture")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object at the end: each stage's command, seconds and CPU seconds")
    p.set_defaults(func=lambda a: run_demo(a.out, quick=a.quick, json_summary=a.json, route=a.route))
