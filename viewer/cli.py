"""``lipcap view``: replay mesh sequences, interactively or to a file; ``lipcap bench view``."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from lipcap.atomic import check_file_replaceable, record_file
from lipcap.audio import wav_info
from lipcap.console import log, progress_enabled
from lipcap.errors import LipcapError, UsageError
from viewer.backend import has_display

__all__ = ["register", "register_bench"]

EPILOG = """\
keys (interactive): space play/pause, left/right step one frame, up/down
playback speed x2 / /2, home/end first/last frame, l toggle loop, r reset
camera, q quit; drag the timeline slider to scrub.

examples:
  lipcap view talker/                          play a sequence (needs a display)
  lipcap view truth/ synth/ --error            side by side, synth coloured by its error (mm)
  lipcap view synth/ --manifold model/         with the manifold and the moving point
  lipcap view talker/ --save talker.mp4        offscreen video at the sequence's frame rate
                                               (with the sequence's audio.wav, if it has one)
  lipcap view synth/ --audio rec.wav --save out.mp4   a video with a recording's sound
  lipcap view talker/ --save f.png --frame 40  one frame
  lipcap view talker/ --save sheet.png --frames 0:120:10   a contact sheet
"""


def _size(text: str):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size {text!r}: expected WIDTHxHEIGHT, e.g. 1280x720") from None
    if w < 16 or h < 16 or w > 8192 or h > 8192:
        raise argparse.ArgumentTypeError(f"size {text!r}: each side must be 16 to 8192 pixels")
    return w, h


def register(sub) -> None:
    p = sub.add_parser(
        "view",
        help="replay mesh sequences on the face mesh (interactive, or --save a video/gif/png/html)",
        description="Replay one or more mesh sequences side by side with linked cameras, at their own frame rate, "
        "with the current phone and time; optionally coloured by their error against the first, and with the "
        "manifold panel. Without a display, use --save.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("sequences", nargs="+", metavar="SEQ", help="mesh-sequence folders (one panel each, left to right)")
    p.add_argument("-o", "--output", "--save", dest="save", metavar="OUT",
                   help="write OUT offscreen instead of opening a window: .mp4 .mkv .mov .webm .avi .gif .png .html")
    p.add_argument("--overwrite", action="store_true", help="replace OUT even if lipcap did not write it")
    p.add_argument("--frames", metavar="SPEC", help="timeline frames to show/save: i, a:b, a:b:step or i,j,k (all by default)")
    p.add_argument("--frame", type=int, metavar="I", help="the frame of a single-frame PNG (0 by default), or the first frame shown")
    p.add_argument("--columns", type=int, metavar="N", help="tiles per row of a contact sheet")
    p.add_argument("--error", action="store_true", help="colour panels 2.. by their per-vertex distance to the first sequence (mm)")
    p.add_argument("--error-max", type=float, metavar="MM", help="upper limit of the error colour scale (default: the largest error)")
    p.add_argument("--manifold", metavar="MODEL", help="a manifold model folder: add a panel with Y's first three dimensions and the current point")
    p.add_argument("--focus", choices=("face", "lips"), default="face", help="frame the whole mesh or the lips (default: face)")
    p.add_argument("--size", type=_size, default=(1280, 720), metavar="WxH", help="window/video size in pixels (default 1280x720)")
    p.add_argument("--speed", type=float, default=1.0, help="interactive playback speed (default 1.0)")
    p.add_argument("--no-loop", action="store_true", help="interactive: stop at the end instead of looping")
    p.add_argument("--no-text", action="store_true", help="hide the titles and phone/time labels")
    p.add_argument("--audio", metavar="WAV", help="--save a video with this recording's sound (its first sample at the "
                   "sequence's first frame); by default the first sequence's own audio.wav, when it has one")
    p.add_argument("--crf", type=int, default=18, help="video quality: H.264 constant-rate factor (default 18)")
    p.add_argument("--preset", default="ultrafast", help="x264 speed preset: ultrafast (default, least CPU) ... veryslow (smallest files)")
    p.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only; no progress bar")
    p.add_argument("--json", action="store_true", help="print what was saved as one JSON object")
    p.set_defaults(func=_view)


def _view(args) -> int:
    # lazy: the viewer's readers and writers (PIL, tqdm, the mesh-sequence reader), kept off `lipcap --help`
    from viewer.offscreen import check_output_path, gif_schedule, parse_frames, save
    from viewer.timeline import open_sequences

    if args.speed <= 0:
        raise UsageError(f"--speed {args.speed}: must be positive")
    if args.error_max is not None and args.error_max <= 0:
        raise UsageError(f"--error-max {args.error_max}: must be positive")
    seqs = open_sequences(args.sequences)  # a missing sequence is named before anything about the display
    if args.save:
        check_output_path(args.save)
        check_file_replaceable(args.save, overwrite=args.overwrite)
    elif not has_display():
        raise LipcapError("no display to open a window on (DISPLAY is not set): use --save out.mp4 (or .gif, .png, .html)")
    if args.audio is not None:
        _check_audio_option(args)
    manifold = None
    if args.manifold:
        from viewer.manifold_panel import ManifoldView  # lazy: as above

        manifold = ManifoldView.from_model(args.manifold, seqs[0])
    from viewer.scene import Scene  # lazy: as above

    scene = Scene(
        seqs,
        error=args.error,
        error_max_mm=args.error_max,
        manifold=manifold,
        window_size=args.size,
        off_screen=bool(args.save),
        text=not args.no_text,
        focus=args.focus,
    )
    try:
        frames = parse_frames(args.frames, scene.n_frames) if args.frames else None
        if args.frame is not None and not 0 <= args.frame < scene.n_frames:
            raise UsageError(f"--frame {args.frame} is out of range: the sequence has frames 0 to {scene.n_frames - 1}")
        if args.save:
            audio = _audio_track(args, seqs[0], frames)
            out = save(scene, args.save, frames=frames, frame=args.frame, columns=args.columns, crf=args.crf,
                       preset=args.preset, progress=progress_enabled(args), audio=audio)
            record_file(out)
            n = len(frames) if frames is not None else scene.n_frames
            rate = scene.fps
            if out.suffix.lower() == ".png" and (frames is None or len(frames) == 1):
                n = 1
            elif out.suffix.lower() == ".gif":
                keep, durations = gif_schedule(n, scene.fps)
                n, rate = len(keep), round(1000.0 * len(keep) / float(durations.sum()), 3)
            result = {"path": str(out), "frames": int(n), "fps": rate, "width": scene.window_size[0], "height": scene.window_size[1]}
            if audio is not None:
                result["audio"] = str(audio.path)
            if manifold is not None:
                result["manifold_point"] = manifold.status
            if args.json:
                print(json.dumps(result))
            else:
                print(f"wrote {out} ({n} frame{'s' if n != 1 else ''} at {rate:g} Hz, {scene.window_size[0]}x{scene.window_size[1]})")
                if manifold is not None and not manifold.has_point:
                    print(f"manifold: {manifold.status}")
            return 0
        from viewer.player import Player  # lazy: as above

        Player(scene, frames=frames, speed=args.speed, loop=not args.no_loop, start=args.frame or 0).run()
        return 0
    finally:
        scene.close()


def _check_audio_option(args) -> None:
    """``--audio`` checked before any work: a video output and a readable WAV file."""
    from viewer.offscreen import VIDEO_SUFFIXES  # lazy: the writers' module (PIL, tqdm), kept off `lipcap --help`

    if not args.save or Path(args.save).suffix.lower() not in VIDEO_SUFFIXES + (".html",):
        raise UsageError(f"--audio needs --save with a video ({', '.join(VIDEO_SUFFIXES)}) or .html")
    wav_info(args.audio, option="--audio")


def _audio_track(args, seq, frames):
    """The sound of the saved video: ``--audio``, else the sequence's own ``audio.wav`` (meta.json ``audio``), else none."""
    from viewer.offscreen import VIDEO_SUFFIXES, AudioTrack  # lazy: as in _check_audio_option

    if Path(args.save).suffix.lower() not in VIDEO_SUFFIXES + (".html",):
        return None
    if args.audio is not None:
        track = AudioTrack(Path(args.audio), 0.0)
    else:
        entry = seq.meta.get("audio")
        if entry is None:
            return None
        mp = seq.path / "meta.json"
        name = entry.get("file") if isinstance(entry, dict) else None
        offset = entry.get("offset_s", 0.0) if isinstance(entry, dict) else None
        if not isinstance(name, str) or not name or "/" in name or "\\" in name or name.startswith("."):
            raise LipcapError(f"{mp}: 'audio' must name a file in the sequence folder, got {entry!r}")
        if isinstance(offset, bool) or not isinstance(offset, (int, float)) or not math.isfinite(offset):
            raise LipcapError(f"{mp}: 'audio' offset_s must be a number of seconds, got {offset!r}")
        track = AudioTrack(seq.path / name, float(offset))
        wav_info(track.path, option=f"{mp}: audio")
    if frames is not None and len(frames) > 1 and not np.all(np.diff(frames) == 1):
        if args.audio is not None:
            raise UsageError("--audio needs consecutive frames (--frames a:b), so that the sound plays in step")
        log.warning(f"{track.path} is left out: the frames shown are not consecutive")
        return None
    return track


def register_bench(bench_sub) -> None:
    p = bench_sub.add_parser(
        "view",
        help="offscreen rendering rate to a video file against a bare pyvista loop",
        description="Render a 4,261-vertex sequence at 1280x720 to an H.264 file with the viewer, and run a bare "
        "pyvista loop (update points, render, read the image back) on the same mesh in the same run.",
    )
    p.add_argument("--frames", type=int, default=120, help="frames rendered by each loop (default 120)")
    p.add_argument("--size", type=_size, default=(1280, 720), metavar="WxH")
    p.add_argument("--repeats", type=int, default=4, help="alternating repeats of the two loops; the best of each is kept (default 4)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)


def _bench(args) -> int:
    from viewer.bench import run_bench  # lazy: the benchmark renders (pyvista), kept off `lipcap --help`

    return run_bench(frames=args.frames, size=args.size, repeats=args.repeats, as_json=args.json)
