"""``lipcap synth``: synthesise lip motion from phones or text; ``lipcap synth evaluate``; ``lipcap bench synth``."""

from __future__ import annotations

import argparse

from lipcap.console import log
from lipcap.errors import LipcapError, UsageError
from lipcap.options import add_options, options_from_args
from synthesis.options import SYNTH_METHODS, SynthOptions

#: Shorthand flags: argparse dest -> (option path, flag); giving one and ``--set`` of its option is refused.
SHORTHANDS = {"method": ("method", "--method"), "backend": ("viterbi.backend", "--backend"),
              "rate": ("durations.rate", "--rate")}

USAGE = """lipcap synth MODEL (--phn F | --textgrid F | --text "...") -o OUT [--method M]
       lipcap synth MODEL --text "..." --speak -o OUT
       lipcap synth MODEL --textgrid ALIGNED.TextGrid --audio REC.wav -o OUT
       lipcap synth evaluate MODEL HELDOUT_SEQ [--json] [--plots DIR]"""

DESCRIPTION = """Synthesise lip motion on a manifold model.

lipcap synth MODEL --phn F -o OUT
    Targets are chosen from the phone labels alone (each phone's training
    instances in the same context), joined by the most probable fixed-length
    paths on the model's state graph and mapped back to meshes. OUT is a mesh
    sequence with the phones, extras/state_path.npy, extras/y.npy and the
    path's log_probability in meta.json.

lipcap synth MODEL --text "..." --speak -o OUT
    espeak-ng speaks the text: its own phoneme timings replace the duration
    model, and its sound is written into OUT as audio.wav (meta.json
    "audio" gives the time its first sample plays). With --textgrid or
    --phn, --audio REC.wav copies the recording the labels were aligned to.
    lipcap view OUT --save out.mp4 then carries the sound.

lipcap synth evaluate MODEL HELDOUT_SEQ --json
    Synthesises every held-out sentence from the states at its phone
    mid-points with every method (default, paper, linear_y, spline_y,
    linear_x, spline_x, posterior, linear_x_context (the default's target
    shapes joined by straight lines), and phones: the default method with
    targets chosen from the labels alone) and prints
    one object per method with lve_mm, mean_vertex_error_mm,
    velocity_error_mm_per_frame, y_trajectory_error and per-sentence figures.
    --plots DIR writes the paper's Fig. 3 for a few sentences.
"""


def register(sub) -> None:
    p = sub.add_parser("synth", help="synthesise lip motion from phones or text; 'synth evaluate' on held-out sentences",
                       usage=USAGE, description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("words", nargs="+", metavar="MODEL | evaluate MODEL HELDOUT_SEQ",
                   help="a manifold model folder, or 'evaluate' followed by a model and a held-out mesh sequence")
    g = p.add_argument_group("synthesis (lipcap synth MODEL ...)")
    g.add_argument("--phn", help="TIMIT .phn phone labels")
    g.add_argument("--textgrid", help="Praat TextGrid with a phone tier")
    g.add_argument("--tier", metavar="NAME", help="the --textgrid tier to read, e.g. 'spk2 - phones' (default: the phones tier; see docs/synthesis.md)")
    g.add_argument("--text", help="plain text (lexicon + duration model)")
    g.add_argument("--rate", type=float, default=None,
                   help="speaking rate for --text, 0.25 to 4, the option durations.rate (default 1)")
    g.add_argument("--speak", action="store_true",
                   help="with --text: espeak-ng speaks the text; its phoneme timings are the targets' and its sound "
                        "is written into OUT as audio.wav (lipcap view OUT --save out.mp4 carries it)")
    g.add_argument("--audio", metavar="WAV",
                   help="with --textgrid or --phn: the recording the labels are aligned to, copied into OUT as audio.wav")
    g.add_argument("-o", "--output", "--out", dest="out", help="output mesh-sequence folder")
    g.add_argument("--overwrite", action="store_true", help="write into a folder lipcap cannot prove it wrote; only lipcap's own files there are replaced, none other is deleted")
    g.add_argument("--method", default=None, choices=SYNTH_METHODS,
                   help="synthesis method, the option method (default: the project's best; 'paper' is the paper's "
                        "3-D method)")
    e = p.add_argument_group("evaluation (lipcap synth evaluate MODEL HELDOUT_SEQ)")
    e.add_argument("--plots", metavar="DIR", help="write Fig. 3-style PNG plots here")
    e.add_argument("--max-sentences", type=int, default=None, help="evaluate only the first N held-out sentences")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--backend", default=None, choices=["numba", "numpy"],
                   help="Viterbi: compiled segments (numba, default) or the NumPy forward pass, the option "
                        "viterbi.backend")
    add_options(p, SynthOptions)
    p.set_defaults(func=_dispatch)


def _options(args) -> SynthOptions:
    """The synthesis options of the command line (shorthand flags and ``--set``), or a one-line usage error."""
    from lipcap.durations import check_rate  # lazy: the duration model's tables, for the flag only

    given = {path: getattr(args, dest) for dest, (path, _) in SHORTHANDS.items() if getattr(args, dest) is not None}
    if "durations.rate" in given:  # the flag's own one-line message, as before the options
        given["durations.rate"] = check_rate(given["durations.rate"], "--rate")
    try:
        return options_from_args(args, SynthOptions, values=given)
    except UsageError as e:
        msg = str(e)
        for path, flag in SHORTHANDS.values():
            if path in given:
                msg = msg.replace(f"--set {path}=... and the verb's own flag for it", f"--set {path}=... and {flag}")
                msg = msg.replace(f"option {path} ", f"{flag}, option {path} ")
        raise UsageError(msg) from None


def _with_flags(error: LipcapError) -> LipcapError:
    """A library message about the utterance's inputs (``text: ...``) with the flag that gave them."""
    msg = str(error)
    for name in ("text", "tier"):
        if msg.startswith(name + ":") or msg.startswith(name + " "):
            return type(error)("--" + msg)
    return error


def _dispatch(args) -> int:
    options = _options(args)  # --show-options prints them and exits here
    w = args.words
    if w[0] == "evaluate":
        if len(w) != 3:
            raise UsageError("usage: lipcap synth evaluate MODEL HELDOUT_SEQ [--json] [--plots DIR]")
        if args.out or args.phn or args.textgrid or args.text or args.speak or args.audio:
            raise LipcapError("synth evaluate takes no --phn/--textgrid/--text/--speak/--audio/-o")
        return _evaluate(args, options, w[1], w[2])
    if len(w) != 1:
        raise UsageError(f"lipcap synth takes one MODEL, got {len(w)} words ({' '.join(w)}); did you mean 'lipcap synth evaluate'?")
    return _synth(args, options, w[0])


def _synth(args, options, model_path) -> int:
    # lazy: NumPy-heavy, kept out of ``lipcap --help``
    import json
    import tempfile
    from pathlib import Path

    import numpy as np

    from lipcap.atomic import check_replaceable
    from lipcap.meshseq import ARTEFACT
    from lipcap.lexicon import normalise_text
    from synthesis.inputs import read_utterance
    from synthesis.output import write_result
    from synthesis.space import load_space
    from synthesis.synth import Synthesiser

    if not args.out:
        raise UsageError("lipcap synth needs -o OUT (the output mesh-sequence folder)")
    check_replaceable(args.out, ARTEFACT, overwrite=args.overwrite)  # before the work, not after it
    rate = options.durations.rate
    recording, audio = _check_sound_options(args), None
    if sum(x is not None for x in (args.phn, args.textgrid, args.text)) != 1:
        raise UsageError("give exactly one of --phn, --textgrid or --text")
    if args.tier is not None and args.textgrid is None:
        raise UsageError(f"--tier {args.tier!r} chooses a tier of a --textgrid; --phn and --text have none")
    try:
        if args.speak:
            from synthesis.speech import speak_utterance

            spoken = speak_utterance(args.text, rate=rate)
            phones, source, text = spoken.phones, "text spoken by espeak-ng", args.text
        else:
            phones, source, text = read_utterance(phn=args.phn, textgrid=args.textgrid, text=args.text, rate=rate,
                                                  tier=args.tier)
    except LipcapError as e:
        raise _with_flags(e) from None
    if args.text is not None:
        _, readings = normalise_text(args.text)
        if readings:  # stated, so that a reading the user did not mean is seen
            shown = "; ".join(readings[:5]) + (f"; and {len(readings) - 5} more" if len(readings) > 5 else "")
            log.warning(f"--text: read {shown}")
        if not args.speak:
            _warn_fallback_words(args.text)
    space = load_space(model_path)
    synth = Synthesiser(options).fit(space)
    targets = synth.phone_targets().targets(phones)
    # the trajectory is a few numbers a frame; the meshes are built and written a block at a time
    res = synth.synthesise(targets, meshes=False)
    with tempfile.TemporaryDirectory(prefix=".lipcap-speech-") as tmpd:
        if args.speak:
            from lipcap.audio import write_wav

            wav = write_wav(Path(tmpd) / "speech.wav", spoken.samples, spoken.sample_rate)
            audio = {"path": wav, "offset_s": spoken.offset_s, "sample_rate": spoken.sample_rate,
                     "duration_s": spoken.duration_s, "source": "espeak-ng",
                     "phonemes": [[e.phoneme, e.time_ms] for e in spoken.events]}
        elif recording is not None:
            audio = {"path": Path(args.audio), "offset_s": 0.0, "sample_rate": recording.sample_rate,
                     "duration_s": recording.duration_s, "source": str(args.audio)}
        write_result(args.out, res, space, phones=phones, targets=targets, text=text, source=source,
                     model_path=model_path, blocks=synth.iter_meshes(res), overwrite=args.overwrite, audio=audio,
                     options=options)
    lp = res.log_probability if np.isfinite(res.log_probability) else None  # JSON has no NaN
    summary = {"out": str(args.out), "method": options.method, "frames": int(res.fx.shape[0]),
               "targets": int(targets.frames.size), "log_probability": lp,
               "fallbacks": len(res.fallbacks), "options": options.to_dict()}
    if audio is not None:
        summary["audio"] = {k: str(v) if isinstance(v, Path) else v for k, v in audio.items() if k != "path"}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {args.out}: {summary['frames']} frames, {summary['targets']} targets, "
              f"log-probability {res.log_probability:.2f} ({options.method})")
        if res.fallbacks:
            log.warning(f"{len(res.fallbacks)} of {summary['targets']} targets were out of reach of the "
                        "state path in their time; the path heads for the reachable state nearest each and jumps to "
                        "the target at its frame (see meta.json 'fallbacks')")
    return 0


def _check_sound_options(args):
    """``--speak`` and ``--audio`` checked before the work; the recording's WavInfo, or ``None``."""
    if args.speak and args.audio:
        raise UsageError("--speak and --audio exclude each other: --speak makes the sound, --audio brings a recording")
    if args.speak and (args.text is None or args.phn or args.textgrid):
        raise UsageError("--speak needs --text (the words espeak-ng speaks), and no --phn or --textgrid")
    if args.audio is None:
        return None
    if args.text is not None:
        raise UsageError("--audio needs --textgrid or --phn: labels aligned to the recording (e.g. by the Montreal "
                          "Forced Aligner); for text, --speak makes the sound")
    from lipcap.audio import wav_info

    return wav_info(args.audio, option="--audio")


def _warn_fallback_words(text) -> None:
    """Name the words that espeak-ng pronounced, so that a reading the user did not mean is seen."""
    from lipcap.lexicon import fallback_words

    read = fallback_words(text)
    for word, phones in read[:5]:
        log.warning(f"--text: {word!r} is not in the lexicon; pronounced by espeak-ng as "
              f"{' '.join(phones)}")
    if len(read) > 5:
        log.warning(f"--text: and {len(read) - 5} more words pronounced by espeak-ng")


def _evaluate(args, options, model_path, heldout) -> int:
    # lazy: NumPy-heavy, kept out of ``lipcap --help``
    import json
    from pathlib import Path

    from synthesis.evaluate import evaluate_model

    if args.plots:  # a bad plot folder is an error before the evaluation, not after it
        plots = Path(args.plots)
        if plots.exists() and not plots.is_dir():
            raise LipcapError(f"{plots}: exists and is not a folder; --plots needs a folder")
        try:
            plots.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise LipcapError(f"{plots}: cannot create the plot folder ({e.strerror})") from None
    if args.max_sentences is not None and args.max_sentences < 1:
        raise UsageError(f"--max-sentences must be at least 1, got {args.max_sentences}")
    # one sentence per task on the command's executor (--executor, LIPCAP_EXECUTOR, else the local pool)
    report, traj = evaluate_model(model_path, heldout, options, max_sentences=args.max_sentences,
                                  keep_trajectories=True)
    if args.plots:
        from synthesis.plots import plot_fig3, plot_methods

        plot_fig3(traj, args.plots, method="paper", n=4)
        plot_fig3(traj, args.plots, method="default", n=4)
        plot_methods(report, args.plots)
    if args.json:
        print(json.dumps({**report, "options": options.to_dict()}))
    else:
        print(f"{'method':>10s} {'lve_mm':>8s} {'mean_mm':>8s} {'vel_mm/f':>9s} {'y_err':>7s}")
        for m, r in report.items():
            ye = r["y_trajectory_error"]
            print(f"{m:>10s} {r['lve_mm']:8.3f} {r['mean_vertex_error_mm']:8.3f} {r['velocity_error_mm_per_frame']:9.4f} "
                  f"{ye if ye is None else round(ye, 4)!s:>7s}")
    return 0


def register_bench(bench_sub) -> None:
    p = bench_sub.add_parser("synth", help="synthesis speed (x real time) and held-out evaluation figures",
                             description="Synthesis speed as a multiple of real time for 3-second sentences, "
                                         "inverse map included, and the held-out evaluation of every method.")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--minutes", type=float, default=8.0, help="training speech generated (default 8, the paper's)")
    p.add_argument("--heldout-seconds", type=float, default=60.0, help="held-out speech generated (default 60)")
    p.add_argument("--model", help="use this manifold model instead of building one")
    p.add_argument("--heldout", help="use this held-out mesh sequence instead of generating one")
    p.add_argument("--work", help="folder for generated data (a temporary one by default; reused when given)")
    p.add_argument("--repeats", type=int, default=10, help="timing repeats (the best is kept; default 10)")
    p.add_argument("--dense-segments", type=int, default=100, help="segments timed with the dense K x K Viterbi baseline (default 100)")
    add_options(p, SynthOptions)

    def run(args):
        from synthesis.bench import run_bench  # lazy: the benchmark and the synthetic talker

        return run_bench(args)

    p.set_defaults(func=run)
