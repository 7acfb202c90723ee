"""Keys of resumable units of work, and the ``frames`` range of a stage.

A resumable stage records with each finished unit (a frame) the key of what
made it: its inputs (files by size and modification time, or by content where
that is cheap) and its settings (every option that changes the output). On a
rerun a unit is reused only when both match; otherwise it is redone and its
files are overwritten. :func:`stale_reason` says which part changed, and
:class:`ResumeTally` counts reused and redone units for the stage's report.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections import Counter
from pathlib import Path

import numpy as np


__all__ = ["file_key", "content_key", "digest", "array_digest", "stale_reason", "ResumeTally", "parse_frames"]


def file_key(path) -> list:
    """``[size, mtime_ns]`` of a file, or ``None`` if it is missing."""
    try:
        st = Path(path).stat()
    except OSError:
        return None
    return [st.st_size, st.st_mtime_ns]


def content_key(path) -> str | None:
    """A hash of a file's bytes (for small files: touching without a change keeps the key)."""
    try:
        return hashlib.blake2b(Path(path).read_bytes(), digest_size=16).hexdigest()
    except OSError:
        return None


def digest(obj) -> str:
    """A short stable hash of a JSON-serialisable object."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_plain)
    return hashlib.blake2b(text.encode(), digest_size=16).hexdigest()


def array_digest(*arrays) -> str:
    """A short hash of arrays' shapes, types and bytes."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _plain(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (np.ndarray, tuple)):
        return list(np.asarray(o).tolist())
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not part of a key")


#: The order in which the parts of a key are blamed: a changed setting is reported as such
#: even when the inputs changed too.
_ORDER = ("settings", "inputs", "previous")


def stale_reason(recorded, wanted: dict) -> str | None:
    """Why a unit recorded with key ``recorded`` must be redone for key ``wanted``.

    Keys are dicts whose values are grouped under ``settings``, ``inputs`` and
    (for units that start from the previous unit's result) ``previous``.

    Returns
    -------
    str or None
        ``None`` when the unit can be reused; else ``"no_key"`` (a unit
        written without a key) or the first part that differs.
    """
    if not isinstance(recorded, dict):
        return "no_key"
    for part in _ORDER:
        if recorded.get(part) != wanted.get(part):
            return part
    return None


class ResumeTally:
    """Counts of reused and redone units, by reason, for a stage's report."""

    def __init__(self):
        self.reused = 0
        self.redone = Counter()

    def add(self, reason: str | None) -> None:
        """Count one unit: reused (``reason`` None) or redone for ``reason``."""
        if reason is None:
            self.reused += 1
        else:
            self.redone[reason] += 1

    def as_dict(self) -> dict:
        """``{"reused": n, "redone": {reason: n}}``."""
        return {"reused": self.reused, "redone": dict(sorted(self.redone.items()))}

    def line(self) -> str:
        """The same as words: ``"10 reused, 4 redone (settings 3, inputs 1)"``."""
        n = sum(self.redone.values())
        why = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in sorted(self.redone.items()))
        return f"{self.reused} reused, {n} redone" + (f" ({why})" if why else "")


_RANGE_RE = re.compile(r"\s*(-?\d*)\s*:\s*(-?\d*)\s*")


def parse_frames(spec, frames, *, what: str = "the take") -> list[int]:
    """The frames of ``frames`` chosen by the range ``spec`` ``"A:B"`` (``A <= f < B``; either end may be left out).

    Parameters
    ----------
    spec : str or None
        The range (a stage's ``frames`` parameter); ``None`` chooses every frame.
    frames : list of int
        The frames available (sorted).
    what : str
        How the available frames are named in messages.

    Raises
    ------
    ValueError
        When ``spec`` is malformed, the range is empty, or it reaches beyond
        the first or last frame available; the message starts with
        ``frames SPEC:``, the stage's parameter, which the command line names
        by its flag (:mod:`lipcap.cli_errors`).
    """
    if spec is None:
        return list(frames)
    m = _RANGE_RE.fullmatch(str(spec))
    spec = " ".join(str(spec).split())  # one line, as messages are
    if not m:
        raise ValueError(f"frames {spec}: expected A:B (frame numbers A <= f < B, e.g. 0:60; either may be left out)")
    a = int(m.group(1)) if m.group(1) not in ("", "-") else None
    b = int(m.group(2)) if m.group(2) not in ("", "-") else None
    if m.group(1) == "-" or m.group(2) == "-":
        raise ValueError(f"frames {spec}: expected A:B (frame numbers A <= f < B, e.g. 0:60; either may be left out)")
    if a is not None and b is not None and b <= a:
        raise ValueError(f"frames {spec}: empty range (frames A <= f < B need B > A, e.g. {a}:{a + 1})")
    if not frames:
        raise ValueError(f"frames {spec}: {what} has no frames")
    lo, hi = frames[0], frames[-1]
    have = f"{what} has frames {lo}..{hi}"
    if (a is not None and (a < lo or a > hi)) or (b is not None and (b <= lo or b > hi + 1)):
        raise ValueError(f"frames {spec}: outside the frames available ({have}; use e.g. {lo}:{hi + 1})")
    chosen = [f for f in frames if (a is None or f >= a) and (b is None or f < b)]
    if not chosen:  # only in a gap between frames
        raise ValueError(f"frames {spec}: no frame in that range ({have})")
    return chosen
