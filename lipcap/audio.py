"""WAV files: the recordings a sequence carries (``audio.wav``) and the checks on a user's own.

A sequence's sound is written as 16-bit PCM with the standard :mod:`wave`
module. A user's recording is checked before any work: PCM read by
:mod:`wave`, or IEEE float and other WAV forms read by
:func:`scipy.io.wavfile.read` (memory-mapped, so only the header is read).
"""

from __future__ import annotations

import math
import wave
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipcap.atomic import atomic_path
from lipcap.errors import LipcapError

__all__ = ["WavInfo", "wav_info", "write_wav"]


@dataclass(frozen=True)
class WavInfo:
    """What a WAV file holds: sample rate (Hz), channels and frames (samples per channel)."""

    sample_rate: int
    channels: int
    frames: int

    @property
    def duration_s(self) -> float:
        return self.frames / self.sample_rate


def write_wav(path, samples, sample_rate: int) -> Path:
    """Write mono 16-bit PCM samples as a WAV file, atomically.

    Parameters
    ----------
    path : path-like
    samples : array [n] int16
    sample_rate : int
        Hz.
    """
    samples = np.ascontiguousarray(samples, dtype="<i2").ravel()
    path = Path(path)
    with atomic_path(path) as tmp:
        with wave.open(str(tmp), "wb") as w:
            w.setnchannels(1)
            w.setsampwidth(2)
            w.setframerate(int(sample_rate))
            w.writeframes(samples.tobytes())
    return path


def _checked(path: Path, rate, channels, frames) -> WavInfo:
    if not (isinstance(rate, int) and 1 <= rate <= 1_000_000):
        raise LipcapError(f"{path}: WAV sample rate {rate} Hz is not a usable rate")
    if channels < 1:
        raise LipcapError(f"{path}: WAV file has no audio channel")
    if frames < 1:
        raise LipcapError(f"{path}: WAV file holds no samples")
    info = WavInfo(int(rate), int(channels), int(frames))
    if not math.isfinite(info.duration_s):  # pragma: no cover - rate >= 1
        raise LipcapError(f"{path}: WAV file has no finite duration")
    return info


def wav_info(path, *, option: str = "audio") -> WavInfo:
    """Check that ``path`` is a readable WAV file and say what it holds.

    Parameters
    ----------
    path : path-like
    option : str, keyword-only
        What named the file, for the message: the parameter (``"audio"``),
        or on the command line its flag (``"--audio"``).

    Returns
    -------
    WavInfo

    Raises
    ------
    LipcapError
        One line naming the file and what is wrong (missing, not a WAV
        file, truncated, empty, an unreadable encoding).
    """
    path = Path(path)
    if not path.is_file():
        raise LipcapError(f"{option} {path}: no such file" if not path.exists() else f"{option} {path}: not a file")
    try:
        with open(path, "rb") as f:
            head = f.read(12)
    except OSError as e:
        raise LipcapError(f"{option} {path}: cannot be read ({e.strerror})") from None
    if len(head) < 12 or head[:4] not in (b"RIFF", b"RIFX") or head[8:12] != b"WAVE":
        raise LipcapError(f"{option} {path}: not a WAV file (no RIFF/WAVE header); convert it, e.g. "
                          "ffmpeg -i IN -c:a pcm_s16le OUT.wav")
    try:
        with wave.open(str(path), "rb") as w:
            info = (w.getframerate(), w.getnchannels(), w.getnframes(), w.getsampwidth())
        size = path.stat().st_size
        if info[2] * info[1] * info[3] > size:
            raise LipcapError(f"{option} {path}: truncated WAV file (its header promises more samples than it holds)")
        return _checked(path, info[0], info[1], info[2])
    except LipcapError:
        raise
    except Exception:  # noqa: BLE001 - not PCM: the general reader decides
        pass
    from scipy.io import wavfile  # lazy: scipy.io loads scipy.sparse; only a WAV that is not plain PCM needs it

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # chunks scipy skips are no error of the recording
            rate, data = wavfile.read(str(path), mmap=True)
    except Exception as e:  # noqa: BLE001 - every parse failure of a user's file is one line
        reason = " ".join(str(e).split()) or type(e).__name__
        raise LipcapError(f"{option} {path}: not a readable WAV file ({reason})") from None
    channels = 1 if data.ndim == 1 else int(data.shape[1])
    return _checked(path, int(rate), channels, int(data.shape[0]))
