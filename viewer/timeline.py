"""What is shown when: opening the sequences, one clock for all panels, phone labels.

The timeline runs at the first sequence's frame rate and covers the longest
sequence. Each panel shows its own frame nearest to the timeline's time
(``round(t * fps_k)``), so sequences at different rates stay in step; a
shorter sequence holds its last frame.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence

__all__ = ["open_sequences", "Timeline", "FrameInfo", "phone_at"]


def open_sequences(paths, *, same_topology: bool = True) -> list[MeshSequence]:
    """Open mesh sequences for side-by-side display.

    Parameters
    ----------
    paths : list of path-like
    same_topology : bool, keyword-only
        Require every sequence to have the first one's vertices and
        triangles (needed for linked comparison and error maps).

    Returns
    -------
    list of MeshSequence

    Raises
    ------
    LipcapError
        A missing or truncated sequence, an empty one, or mismatched
        topologies, in one line naming the sequence.
    """
    if not paths:
        raise LipcapError("no mesh sequence given")
    seqs = []
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise LipcapError(f"{p}: no such mesh sequence")
        s = MeshSequence(p)
        if s.n_frames == 0:
            raise LipcapError(f"{p}: the sequence has no frames")
        if s.faces.shape[0] == 0:
            raise LipcapError(f"{p / 'faces.npy'}: the sequence has no triangles to draw")
        seqs.append(s)
    if same_topology:
        ref = seqs[0]
        for s in seqs[1:]:
            if s.n_vertices != ref.n_vertices:
                raise LipcapError(
                    f"{s.path}: {s.n_vertices} vertices, {ref.path} has {ref.n_vertices}: side-by-side sequences need one topology"
                )
            if s.faces.shape != ref.faces.shape or not np.array_equal(s.faces, ref.faces):
                raise LipcapError(f"{s.path / 'faces.npy'}: triangles differ from {ref.path / 'faces.npy'}: side-by-side sequences need one topology")
    return seqs


def phone_at(phones, t: float) -> str:
    """The label of the phone spanning time ``t`` (seconds), ``""`` if none.

    ``phones`` is a time-ordered list of :class:`lipcap.phones.Phone`.
    """
    if not phones:
        return ""
    starts = [p.start for p in phones]
    i = bisect.bisect_right(starts, t) - 1
    if i >= 0 and phones[i].start <= t < phones[i].end:
        return phones[i].label
    return ""


@dataclass(frozen=True)
class FrameInfo:
    """What one panel shows at one timeline frame."""

    frame: int
    sentence: str
    time_s: float
    phone: str
    ended: bool

    def label(self) -> str:
        phone = f"/{self.phone}/" if self.phone else "-"
        tail = "  (ended)" if self.ended else ""
        return f"{self.sentence}  {self.time_s:6.3f} s  frame {self.frame}  {phone}{tail}"


class Timeline:
    """Maps timeline frames to each sequence's frame, sentence, time and phone.

    Parameters
    ----------
    sequences : list of MeshSequence
    fps : float, optional
        The timeline's rate; the first sequence's by default.

    Attributes
    ----------
    fps : float
    n_frames : int
        Frames of the timeline (covering the longest sequence).
    """

    def __init__(self, sequences, *, fps: float | None = None):
        self.sequences = list(sequences)
        self.fps = float(fps or self.sequences[0].fps)
        durations = [s.n_frames / s.fps for s in self.sequences]
        self.n_frames = max(1, int(round(max(durations) * self.fps)))
        self._phones = [dict() for _ in self.sequences]

    def frame_of(self, k: int, i: int) -> int:
        """Frame of sequence ``k`` shown at timeline frame ``i``."""
        s = self.sequences[k]
        if s.fps == self.fps:
            j = i
        else:
            j = int(round(i / self.fps * s.fps))
        return int(min(max(j, 0), s.n_frames - 1))

    def frame_map(self, k: int) -> np.ndarray:
        """Frame of sequence ``k`` at every timeline frame, int64 [n_frames] (as :meth:`frame_of`)."""
        s = self.sequences[k]
        i = np.arange(self.n_frames)
        j = i if s.fps == self.fps else np.round(i / self.fps * s.fps).astype(np.int64)
        return np.clip(j, 0, s.n_frames - 1)

    def frames(self, i: int) -> list[int]:
        return [self.frame_of(k, i) for k in range(len(self.sequences))]

    def info(self, k: int, i: int) -> FrameInfo:
        """Frame, sentence id, time in the sentence and phone of sequence ``k`` at timeline frame ``i``."""
        s = self.sequences[k]
        j = self.frame_of(k, i)
        sent = s.sentences[int(s.frame_sentence[j])]
        t = float(s.frame_time[j])
        cache = self._phones[k]
        if sent.id not in cache:
            cache[sent.id] = s.phones(sent.id)
        ended = i / self.fps > (s.n_frames - 0.5) / s.fps
        return FrameInfo(frame=j, sentence=sent.id, time_s=t, phone=phone_at(cache[sent.id], t), ended=ended)
