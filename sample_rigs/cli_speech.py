"""``lipcap rig speech`` (the synthetic talker) and ``lipcap bench generator``."""

from __future__ import annotations

import argparse
import json
import time

from lipcap.atomic import check_file_replaceable, record_file
from lipcap.console import progress_enabled

__all__ = ["register", "register_bench"]


def register(rig_sub) -> None:
    p = rig_sub.add_parser(
        "speech", help="generate synthetic speech lip motion (a mesh sequence with ground truth)",
        description="Read corpus sentences with a synthetic talker and stream the face mesh sequence to disk, "
                    "with phone labels and per-frame ground truth (articulatory parameters, aperture, "
                    "protrusion, phase, head pose).")
    p.add_argument("--minutes", type=float, default=None, help="recording length in minutes (default 8 unless --seconds)")
    p.add_argument("--seconds", type=float, default=None, help="recording length in seconds (added to --minutes)")
    p.add_argument("--seed", type=int, default=0, help="sentence order and every random variation (default 0)")
    p.add_argument("--subject", type=int, default=0, metavar="SEED",
                   help="the talker's identity: 0 (default) is the base face, others differ from it by a few mm")
    p.add_argument("-o", "--output", "--out", dest="out", required=True, help="output mesh-sequence folder")
    p.add_argument("--vertices", type=int, default=4261, help="mesh vertex count (default 4261, the paper's)")
    p.add_argument("--overwrite", action="store_true", help="regenerate even if OUT already holds this recording, and write into a folder lipcap "
                        "did not make (only lipcap's own files there are replaced)")
    p.add_argument("--subset", choices=("all", "train", "heldout"), default="all",
                   help="corpus sentences read: all (default), or one side of a fixed split (every 8th sentence held out), "
                        "so that a held-out recording shares no sentence with a training one")
    p.add_argument("--plot", default=None, metavar="PNG",
                   help="also draw the first sentence (trajectories, phone labels, phase portrait) to this PNG")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.add_argument("--no-progress", dest="quiet", action="store_true", help=argparse.SUPPRESS)  # the older spelling of -q
    p.set_defaults(func=_speech)


def _speech(args) -> int:
    # lazy: the generator (SciPy, numba) and the sequence reader, kept off `lipcap --help`
    from lipcap.meshseq import MeshSequence
    from sample_rigs.speech import generate

    if args.plot:
        check_file_replaceable(args.plot, overwrite=args.overwrite)
    t0 = time.perf_counter()
    out = generate(args.out, minutes=args.minutes, seconds=args.seconds, seed=args.seed, n_vertices=args.vertices, subset=args.subset,
                   subject=args.subject, progress=progress_enabled(args), overwrite=args.overwrite)
    seq = MeshSequence(out)
    summary = {"out": str(out), "frames": seq.n_frames, "vertices": seq.n_vertices, "sentences": len(seq.sentences),
               "seconds_of_speech": seq.n_frames / seq.fps, "wall_seconds": round(time.perf_counter() - t0, 2)}
    if args.plot:
        from sample_rigs.speech_plot import plot_sentence  # lazy: matplotlib

        summary["plot"] = str(plot_sentence(seq, args.plot))
        record_file(args.plot)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {summary['frames']} frames ({summary['seconds_of_speech']:.1f} s, {summary['sentences']} sentences) "
              f"of a {summary['vertices']}-vertex face to {out}")
        if args.plot:
            print(f"plotted the first sentence to {summary['plot']}")
    return 0


def register_bench(bench_sub) -> None:
    p = bench_sub.add_parser(
        "generator", help="speed and memory of the synthetic talker",
        description="Generate a recording (8 minutes, 4,261 vertices by default) and report frames per second and "
                    "peak memory, with the ground-truth floors checked on the result; the baseline is a "
                    "per-frame evaluation of the same model measured in the same run.")
    p.add_argument("--minutes", type=float, default=8.0, help="recording length (default 8, the paper's)")
    p.add_argument("--vertices", type=int, default=4261)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-o", "--output", "--out", dest="out", default=None,
                   help="folder for the recording (default: a temporary folder, removed)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)


def _bench(args) -> int:
    # lazy: the benchmark and what it runs, kept off `lipcap --help`
    from lipcap.benchutil import emit
    from sample_rigs.bench_generator import run_bench

    emit(run_bench(minutes=args.minutes, n_vertices=args.vertices, seed=args.seed, out=args.out), args.json)
    return 0
