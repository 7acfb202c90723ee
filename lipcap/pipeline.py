"""``lipcap demo``: the longest end-to-end path the project has, on built-in data.

Like a workspace-based reconstructor, the demo is nothing but the stages'
own commands run one after another over one output folder, each reading the
artefacts the previous one wrote under their documented names. A step whose
command is not available is skipped and said so.
"""

from __future__ import annotations

import time
from pathlib import Path

from lipcap.board import DEFAULT_CHARUCO

__all__ = ["demo_steps", "run_demo"]


def demo_steps(out: Path, *, quick: bool = False) -> list[tuple[str, list[str]]]:
    """The demo as ``(title, argv)`` steps over the folder ``out``."""
    out = Path(out)
    minutes = "0.5" if quick else "2"
    return [
        ("generate speech motion", ["rig", "speech", "--minutes", minutes, "--seed", "1", "--out", str(out / "speech")]),
        ("render a stereo take", ["rig", "render", "--seconds", "0.1" if quick else "0.25", "--width", "640", "--height", "512",
                                  "--seed", "1", "--out", str(out / "take")]),
        ("render a calibration session", ["rig", "boards", "--views", "12" if quick else "20", "--board", "charuco",
                                          "--width", "640", "--height", "512", "--out", str(out / "boards")]),
        ("calibrate the rig", ["calibrate", str(out / "boards" / "images"), "--board", DEFAULT_CHARUCO,
                               "-o", str(out / "boards" / "rig.yaml"), "--report", str(out / "boards" / "report")]),
        # the rendered take has no rig.yaml of its own; for now the demo uses its true one
        ("reconstruct surfaces", ["reconstruct", str(out / "take"), "--rig", str(out / "take" / "truth" / "rig.yaml")]),
        ("make the registration template", ["template", str(out / "take"), "-o", str(out / "template")]),
        ("register the template to every frame", ["register", str(out / "take"), "--template", str(out / "template"),
                                                  "--rig", str(out / "take" / "truth" / "rig.yaml")]),
        ("render registered vs true mesh", ["view", str(out / "take" / "truth" / "mesh"), str(out / "take" / "registered"),
                                            "--error", "--save", str(out / "registered_vs_truth.mp4")]),
        ("build the speech manifold", ["manifold", "build", str(out / "speech"), "-o", str(out / "model")]),
        ("report the manifold", ["manifold", "report", str(out / "model"), "--out", str(out / "model" / "report")]),
        ("synthesise from text", ["synth", str(out / "model"), "--text", "she had your dark suit in greasy wash water all year",
                                  "-o", str(out / "synth")]),
        ("render the synthesis to video", ["view", str(out / "synth"), "--save", str(out / "synth.mp4")]),
    ]


def _available(argv) -> bool:
    """Whether the installed stages provide the command ``argv`` (parsed, not run)."""
    import contextlib
    import io

    from lipcap.cli import build_parser

    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        try:
            args = build_parser().parse_args(argv)
        except SystemExit:
            return False
    return getattr(args, "func", None) is not None


def run_demo(out, *, quick: bool = False, json_summary: bool = False) -> int:
    """Run every available stage over ``out``; 0 when all ran, else the failing stage's exit status."""
    import contextlib
    import json
    import sys

    from lipcap.cli import main

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ran = []
    with contextlib.redirect_stdout(sys.stderr) if json_summary else contextlib.nullcontext():
        rc = _run_steps(out, quick, ran, main)
    if rc:
        return rc
    if json_summary:  # stdout holds the one JSON object; the stages' own lines went to stderr
        print(json.dumps({"out": str(out.resolve()), "stages": [{"stage": t, "seconds": round(s, 2)} for t, s in ran]}))
        return 0
    print(f"[demo] done: everything is under {out.resolve()}")
    for title, s in ran:
        print(f"[demo]   {title:32s} {s:7.1f} s")
    return 0


def _run_steps(out: Path, quick: bool, ran: list, main) -> int:
    for title, argv in demo_steps(out, quick=quick):
        if not _available(argv):
            print(f"[demo] skip  {title}: 'lipcap {' '.join(argv[:2])}' is not available yet")
            continue
        print(f"[demo] run   {title}: lipcap {' '.join(argv)}", flush=True)
        t0 = time.perf_counter()
        rc = main(argv)
        if rc:
            print(f"[demo] FAILED {title} (exit {rc})")
            return rc
        ran.append((title, time.perf_counter() - t0))
    return 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the whole chain on built-in data",
                       description="Run every available stage, one command after another, over one output folder.")
    p.add_argument("-o", "--output", "--out", dest="out", default="demo_out", help="output folder (default: demo_out)")
    p.add_argument("--quick", action="store_true", help="a smaller run (used by the tests)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end: each stage's command and seconds")
    p.set_defaults(func=lambda a: run_demo(a.out, quick=a.quick, json_summary=a.json))
