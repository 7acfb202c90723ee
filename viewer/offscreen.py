"""Offscreen output: video (mp4/mkv/mov/webm/avi), animated GIF, one PNG frame, a PNG contact sheet, HTML.

Video frames go to ffmpeg (the binary shipped with imageio-ffmpeg) through
a pipe from a background thread while the next frame renders: each frame is
read back from OpenGL into one of a few reused buffers, in OpenGL's
bottom-up row order, and ffmpeg flips it (``-vf vflip``), so no frame is
copied in Python. Every file is written under a temporary name and renamed
when complete (:func:`lipcap.atomic.atomic_path`).

A video with sound (:class:`AudioTrack`: a sequence's ``audio.wav`` or any
recording) is made in two passes: the frames are encoded first, then a
second ffmpeg pass copies the video stream and encodes the sound beside it
(AAC in mp4, mkv and mov; Opus in webm; PCM in avi), shifted to where it
plays in the frames shown and cut or padded with silence to the video's
length (:func:`mux_audio`).
"""

from __future__ import annotations

import base64
import contextlib
import html
import os
import queue
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from lipcap.atomic import atomic_path, temp_dir
from lipcap.audio import wav_info
from lipcap.console import log
from lipcap.errors import LipcapError
from viewer.scene import BACKGROUND

__all__ = [
    "VIDEO_SUFFIXES",
    "OUTPUT_SUFFIXES",
    "check_output_path",
    "parse_frames",
    "write_video",
    "write_gif",
    "write_png",
    "write_contact_sheet",
    "write_html",
    "gif_schedule",
    "save",
    "AudioTrack",
    "mux_audio",
]

_CODECS = {
    ".mp4": ("libx264", "yuv420p"),
    ".mkv": ("libx264", "yuv420p"),
    ".mov": ("libx264", "yuv420p"),
    ".webm": ("libvpx-vp9", "yuv420p"),
    ".avi": ("mjpeg", "yuvj420p"),
}
VIDEO_SUFFIXES = tuple(_CODECS)
_AUDIO_CODECS = {".mp4": "aac", ".mkv": "aac", ".mov": "aac", ".webm": "libopus", ".avi": "pcm_s16le"}
_AUDIO_RATE = 48000  # the rate of video sound; AAC and Opus frames are shortest there


@dataclass(frozen=True)
class AudioTrack:
    """Sound for a video: a WAV file whose first sample plays at ``offset_s`` in the sequence's time."""

    path: Path
    offset_s: float = 0.0


def mux_audio(video, audio: AudioTrack, out, *, start_s: float, duration_s: float) -> Path:
    """Write ``video``'s frames with ``audio`` beside them into ``out`` (the video stream copied).

    Parameters
    ----------
    video : path-like
        A finished video file (no sound).
    audio : AudioTrack
    out : path-like
        The result; its suffix picks the sound's codec.
    start_s : float, keyword-only
        The sequence time of the video's first frame: the sound is shifted
        by ``audio.offset_s - start_s``.
    duration_s : float, keyword-only
        The video's length: the sound is cut or padded with silence to it.

    Raises
    ------
    LipcapError
        When ffmpeg cannot read the sound or write the file (one line, ffmpeg's reason).
    """
    import imageio_ffmpeg  # lazy: locates the ffmpeg binary; only writing a video needs it

    out = Path(out)
    shift = float(audio.offset_s) - float(start_s)
    # stated, not silent: a recording that does not span the frames shown is cut or padded
    sound = wav_info(audio.path).duration_s
    lead, tail = shift, duration_s - (shift + sound)
    if max(abs(lead), abs(tail)) > 1.0 / 60.0:
        log.warning(f"{audio.path}: the sound ({sound:.2f} s from {audio.offset_s:.2f} s) does not span the "
                    f"{duration_s:.2f} s of video from {start_s:.2f} s; "
                    f"{'padded with silence' if tail > 0 or lead > 0 else 'cut'} to fit")
    chain = []
    if shift > 0:
        chain.append(f"adelay=delays={shift * 1000.0:.3f}:all=1")
    elif shift < 0:
        chain.append(f"atrim=start={-shift:.6f},asetpts=PTS-STARTPTS")
    chain += [f"aresample={_AUDIO_RATE}", f"apad=whole_dur={duration_s:.6f}", f"atrim=end={duration_s:.6f}"]
    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-nostdin", "-v", "error", "-y", "-i", str(video), "-i", str(audio.path),
           "-map", "0:v:0", "-map", "1:a:0", "-c:v", "copy", "-af", ",".join(chain),
           "-c:a", _AUDIO_CODECS.get(out.suffix.lower(), "aac"), "-t", f"{duration_s:.6f}", str(out)]
    r = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, errors="replace")
    if r.returncode != 0:
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        reason = lines[-1].strip() if lines else f"ffmpeg exit status {r.returncode}"
        raise LipcapError(f"{audio.path}: could not be put in the video ({reason})")
    return out
OUTPUT_SUFFIXES = VIDEO_SUFFIXES + (".gif", ".png", ".html")


def check_output_path(path) -> Path:
    """One-line error when ``path`` has an unknown suffix or cannot be written."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in OUTPUT_SUFFIXES:
        raise LipcapError(f"{path}: unknown output type {suffix or '(none)'}; use one of {', '.join(OUTPUT_SUFFIXES)}")
    if path.is_dir():
        raise LipcapError(f"{path}: is a folder, not a file name")
    parent = path.parent if str(path.parent) else Path(".")
    probe = parent
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise LipcapError(f"{path}: cannot write here ({probe} is not a folder)")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise LipcapError(f"{path}: cannot write here ({probe} is not writable)")
    try:  # the permission bits can say yes where the file system says no (read-only mounts, /sys)
        fd, name = tempfile.mkstemp(prefix=".lipcap-probe-", dir=probe)
        os.close(fd)
        os.unlink(name)
    except OSError as e:
        raise LipcapError(f"{path}: cannot write here ({probe} is not writable: {e.strerror})") from None
    return path


def parse_frames(spec: str | None, n_frames: int) -> np.ndarray:
    """Timeline frames from ``"i"``, ``"a:b"``, ``"a:b:step"`` or ``"i,j,k"`` (Python-style, stop excluded).

    ``None`` gives all frames.

    Raises
    ------
    ValueError
        For a spec of another form, or one that selects no frame or a frame
        out of range; the message starts with the parameter, ``frames``.
    """
    if spec is None or spec == "":
        return np.arange(n_frames)
    spec = spec.strip()
    try:
        if ":" in spec:
            parts = [int(p) if p.strip() else None for p in spec.split(":")]
            if len(parts) > 3:
                raise ValueError
            frames = np.arange(n_frames)[slice(*parts)]
        else:
            frames = np.array([int(p) for p in spec.split(",")])
            frames = np.where(frames < 0, frames + n_frames, frames)
    except ValueError:
        raise ValueError(f"frames {spec!r}: expected i, a:b, a:b:step or i,j,k") from None
    if frames.size == 0:
        raise ValueError(f"frames {spec!r}: selects no frame of the {n_frames}")
    bad = frames[(frames < 0) | (frames >= n_frames)]
    if bad.size:
        raise ValueError(f"frames {spec!r}: frame {int(bad[0])} is out of range: the sequence has frames 0 to {n_frames - 1}")
    return frames.astype(int)


def _progress(total, desc, enabled):
    return tqdm(total=total, desc=desc, unit="frame", disable=None if enabled else True, leave=False)


class _PipeEncoder:
    """ffmpeg fed from a background thread; buffers come back to a free list once sent."""

    def __init__(self, path, size, fps, *, codec, pix_fmt, quality_args, n_buffers=4):
        # lazy: ffmpeg's locator and VTK (slow to load; VTK after viewer.backend configured it)
        import imageio_ffmpeg
        from vtkmodules.vtkCommonCore import vtkUnsignedCharArray

        w, h = size
        self._gen = imageio_ffmpeg.write_frames(
            str(path),
            (w, h),
            fps=fps,
            codec=codec,
            pix_fmt_in="rgb24",
            pix_fmt_out=pix_fmt,
            quality=None,
            macro_block_size=1,
            output_params=["-vf", "vflip", *quality_args],
            ffmpeg_log_level="error",
        )
        self._gen.send(None)
        self.free = queue.Queue()
        self._work = queue.Queue()
        self._error = None
        for _ in range(n_buffers):
            self.free.put(vtkUnsignedCharArray())
        self._thread = threading.Thread(target=self._run, name="lipcap-video-encoder", daemon=True)
        self._thread.start()

    def _run(self):
        while True:
            item = self._work.get()
            if item is None:
                return
            buf, arr = item
            try:
                if self._error is None:
                    self._gen.send(arr)
            except Exception as e:  # noqa: BLE001 - reported by put()/close() in the caller's thread
                self._error = e
            finally:
                self.free.put(buf)

    def put(self, buf, arr):
        if self._error is not None:
            raise LipcapError(f"video encoder failed: {self._error}")
        self._work.put((buf, arr))

    def close(self):
        self._work.put(None)
        self._thread.join()
        try:
            self._gen.close()
        except Exception as e:  # noqa: BLE001
            self._error = self._error or e
        if self._error is not None:
            raise LipcapError(f"video encoder failed: {self._error}")


def write_video(scene, path, *, frames=None, fps=None, crf: int = 18, preset: str = "ultrafast", progress: bool = True,
                audio: AudioTrack | None = None) -> Path:
    """Render timeline frames offscreen and encode them to a video file.

    Parameters
    ----------
    scene : viewer.scene.Scene
    path : path-like
        ``.mp4``, ``.mkv``, ``.mov`` (H.264), ``.webm`` (VP9) or ``.avi`` (MJPEG).
    frames : int array, optional, keyword-only
        Timeline frames (all by default).
    fps : float, optional, keyword-only
        The video's rate; the sequence's own (60 Hz) by default.
    crf : int, keyword-only
        H.264/VP9 constant-rate factor (lower is better; 18 is visually lossless).
    preset : str, keyword-only
        x264 speed preset (``ultrafast`` ... ``veryslow``).
    audio : AudioTrack, optional, keyword-only
        Sound to put beside the frames (:func:`mux_audio`); the frames must
        then be consecutive, so that the sound plays in step with them.

    Returns
    -------
    Path

    Notes
    -----
    One render per frame into a reused window; the pixels are read into one
    of four reused buffers and handed to a thread that pipes them to ffmpeg,
    so encoding overlaps the next render.
    """
    path = check_output_path(path)
    suffix = path.suffix.lower()
    codec, pix_fmt = _CODECS[suffix]
    frames = np.arange(scene.n_frames) if frames is None else np.asarray(frames, dtype=int)
    fps = float(fps or scene.fps)
    if codec == "libx264":
        quality_args = ["-preset", preset, "-crf", str(int(crf))]
    elif codec == "libvpx-vp9":
        quality_args = ["-crf", str(int(crf) + 13), "-b:v", "0", "-deadline", "realtime", "-cpu-used", "8"]
    else:
        quality_args = ["-q:v", "3"]
    if audio is not None and len(frames) > 1 and not np.all(np.diff(frames) == 1):
        raise ValueError("frames: a video with sound needs consecutive frames (a:b), so that the sound plays in step")
    scene.render()
    size = tuple(scene.plotter.ren_win.GetSize())
    work = contextlib.nullcontext() if audio is None else temp_dir(path)
    with atomic_path(path) as tmp, work as d:
        # without sound the frames go straight to the temporary name; with it, to a silent file first
        silent = tmp if audio is None else Path(d) / f"video{suffix}"
        enc = _PipeEncoder(silent, size, fps, codec=codec, pix_fmt=pix_fmt, quality_args=quality_args)
        try:
            with _progress(len(frames), f"render {path.name}", progress) as bar:
                for i in frames:
                    scene.set_frame(int(i))
                    scene.render()
                    buf = enc.free.get()
                    arr, buf = scene.read_pixels(buf)
                    enc.put(buf, arr)
                    bar.update()
        finally:
            enc.close()
        if audio is not None:
            mux_audio(silent, audio, tmp, start_s=int(frames[0]) / scene.fps, duration_s=len(frames) / fps)
    return path


def gif_schedule(n_frames: int, fps: float):
    """Which frames an animated GIF keeps and how long each is shown (ms).

    GIF delays are whole centiseconds and browsers slow down delays under
    20 ms, so frames are kept every ``k``-th with ``fps / k <= 50`` and each
    delay is the difference of the rounded display times, which keeps the
    total duration exact to 10 ms (20 ms when the last kept frame is padded
    to the 20 ms minimum).

    Returns
    -------
    keep : int array
        Indices into the frames.
    durations_ms : int array
    """
    k = max(1, int(np.ceil(fps / 50.0 - 1e-9)))
    keep = np.arange(0, n_frames, k)
    t_end = np.append(keep[1:], n_frames) / fps
    cs = np.round(np.concatenate([[0.0], t_end]) * 100).astype(int)
    durations = np.maximum(np.diff(cs), 2) * 10
    return keep, durations


def _rendered(scene, frames, progress, desc):
    with _progress(len(frames), desc, progress) as bar:
        for i in frames:
            yield scene.image(int(i))
            bar.update()


def write_gif(scene, path, *, frames=None, fps=None, progress: bool = True) -> Path:
    """Render frames to a looping animated GIF at the sequence's rate (see :func:`gif_schedule`)."""
    path = check_output_path(path)
    frames = np.arange(scene.n_frames) if frames is None else np.asarray(frames, dtype=int)
    fps = float(fps or scene.fps)
    keep, durations = gif_schedule(len(frames), fps)
    images = [Image.fromarray(img).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
              for img in _rendered(scene, frames[keep], progress, f"render {path.name}")]
    with atomic_path(path) as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=[int(d) for d in durations],
                       loop=0, disposal=1, optimize=False)
    return path


def _imwrite_png(path, img) -> Path:
    import cv2  # lazy: OpenCV takes ~0.1 s to load

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(img[:, :, ::-1])):
            raise LipcapError(f"{path}: could not be written")
    return path


def write_png(scene, path, *, frame: int = 0) -> Path:
    """Render one timeline frame to a PNG."""
    path = check_output_path(path)
    return _imwrite_png(path, scene.image(int(frame)))


def write_contact_sheet(scene, path, *, frames, columns: int | None = None, progress: bool = True) -> Path:
    """Render several frames and tile them in a grid, each labelled with its frame and time, in one PNG.

    Parameters
    ----------
    frames : int array
        Timeline frames, in reading order.
    columns : int, optional
        Tiles per row (about square by default).
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load

    path = check_output_path(path)
    frames = np.asarray(frames, dtype=int)
    n = len(frames)
    columns = int(columns or int(np.ceil(np.sqrt(n))))
    rows = int(np.ceil(n / columns))
    tiles = list(_rendered(scene, frames, progress, f"render {path.name}"))
    h, w = tiles[0].shape[:2]
    sheet = np.empty((rows * h, columns * w, 3), np.uint8)
    sheet[:] = np.round(np.array(BACKGROUND) * 255).astype(np.uint8)
    scale = max(0.4, h / 600)
    thick = max(1, int(2 * scale))
    for t, (i, img) in enumerate(zip(frames, tiles)):
        r, c = divmod(t, columns)
        tile = np.ascontiguousarray(img)
        label = f"#{int(i)}  {int(i) / scene.fps:.3f} s"
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
        cv2.putText(tile, label, (w - tw - 8, th + 8), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 0), thick, cv2.LINE_AA)
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = tile
    return _imwrite_png(path, sheet)


def _vtt_time(t: float) -> str:
    h, rem = divmod(max(t, 0.0), 3600)
    m, s = divmod(rem, 60)
    return f"{int(h):02d}:{int(m):02d}:{s:06.3f}"


def phone_cues(scene, frames) -> list[tuple[float, float, str]]:
    """(start s, end s, text) cues of the first panel's phone and sentence over ``frames``."""
    cues = []
    fps = scene.fps
    for t, i in enumerate(frames):
        info = scene.timeline.info(0, int(i))
        text = f"{info.sentence}  /{info.phone}/" if info.phone else info.sentence
        if cues and cues[-1][2] == text:
            cues[-1] = (cues[-1][0], (t + 1) / fps, text)
        else:
            cues.append((t / fps, (t + 1) / fps, text))
    return cues


def write_html(scene, path, *, frames=None, crf: int = 20, preset: str = "ultrafast", progress: bool = True,
               audio: AudioTrack | None = None) -> Path:
    """A single self-contained HTML page: the rendered video (H.264, embedded) with the phone labels as captions.

    It opens in any browser, offline; frame-by-frame stepping is the browser's
    (``,`` and ``.`` in most players), phones are a WebVTT caption track.
    """
    path = check_output_path(path)
    frames = np.arange(scene.n_frames) if frames is None else np.asarray(frames, dtype=int)
    with temp_dir(path) as d:
        mp4 = write_video(scene, Path(d) / "v.mp4", frames=frames, crf=crf, preset=preset, progress=progress,
                          audio=audio)
        video = base64.b64encode(mp4.read_bytes()).decode("ascii")
    cues = phone_cues(scene, frames)
    vtt = "WEBVTT\n\n" + "".join(f"{_vtt_time(a)} --> {_vtt_time(b)}\n{c}\n\n" for a, b, c in cues)
    track = base64.b64encode(vtt.encode("utf-8")).decode("ascii")
    title = html.escape(" | ".join(s.path.name for s in scene.sequences))
    w, h = scene.window_size
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>body{{background:#1f1f24;color:#ddd;font-family:sans-serif;margin:1em}} video{{max-width:100%}}</style></head>
<body><h3>{title}</h3>
<video controls loop width="{w}" height="{h}" src="data:video/mp4;base64,{video}">
<track default kind="captions" srclang="en" label="phones" src="data:text/vtt;base64,{track}">
</video>
<p>{len(frames)} frames at {scene.fps:g} Hz; captions: sentence and current phone.</p>
</body></html>
"""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(page, encoding="utf-8")
    return path


def save(scene, path, *, frames=None, frame=None, columns=None, crf=18, preset="ultrafast", progress=True,
         audio: AudioTrack | None = None) -> Path:
    """Write ``scene`` to ``path`` by its suffix: a video, a GIF, a PNG (one frame, or a contact sheet when several frames are given) or HTML.

    ``audio`` goes into a video or the HTML page's video; a GIF or PNG has no sound and ignores it.
    """
    path = check_output_path(path)
    suffix = path.suffix.lower()
    if suffix in VIDEO_SUFFIXES:
        return write_video(scene, path, frames=frames, crf=crf, preset=preset, progress=progress, audio=audio)
    if suffix == ".gif":
        return write_gif(scene, path, frames=frames, progress=progress)
    if suffix == ".html":
        return write_html(scene, path, frames=frames, preset=preset, progress=progress, audio=audio)
    if frames is not None and len(frames) > 1:
        return write_contact_sheet(scene, path, frames=frames, columns=columns, progress=progress)
    f = frame if frame is not None else (int(frames[0]) if frames is not None else 0)
    return write_png(scene, path, frame=f)
