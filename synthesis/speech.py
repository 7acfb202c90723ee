"""Speech with its sound: espeak-ng speaks the text and its phoneme timings become the labels.

:func:`speak_utterance` runs espeak-ng (:func:`lipcap.espeak.speak`) and
turns its phoneme events into timed TIMIT-style labels
(:func:`events_to_phones`): each event lasts until the next one starts, the
last until the end of the audio; stops are split into closure and release
as TIMIT writes them (``bcl b``), an r-coloured vowel into its two labels,
in proportion to their mean durations; pauses are ``pau``. A leading
silence (``h#``) of ``lead`` seconds precedes the sound, which therefore
starts at ``offset_s = lead`` in the sequence's time, and a trailing one
lets the lips come to rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lipcap.durations import MEAN_DURATION_S
from lipcap.errors import LipcapError
from synthesis.inputs import MAX_TEXT_CHARS
from lipcap.phones import Phone, check_phones

__all__ = ["SpokenUtterance", "events_to_phones", "speak_utterance", "LEAD_S", "TAIL_S"]

#: Silence before the sound and the shortest silence after it, seconds.
LEAD_S, TAIL_S = 0.1, 0.1

_CLOSURES = {"p": "pcl", "b": "bcl", "t": "tcl", "d": "dcl", "k": "kcl", "g": "gcl", "ch": "tcl", "jh": "dcl"}


@dataclass
class SpokenUtterance:
    """An utterance as espeak-ng spoke it."""

    phones: list[Phone]
    samples: np.ndarray  # int16 [n]
    sample_rate: int
    offset_s: float  # where the sound starts in the sequence's time
    events: list  # lipcap.espeak.PhonemeEvent

    @property
    def duration_s(self) -> float:
        return self.samples.size / self.sample_rate


def _split(a: float, b: float, labels) -> list[Phone]:
    """Labels sharing [a, b) in proportion to their mean durations."""
    w = np.array([MEAN_DURATION_S[lab] for lab in labels], float)
    edges = a + (b - a) * np.concatenate([[0.0], np.cumsum(w) / w.sum()])
    return [Phone(float(edges[i]), float(edges[i + 1]), lab) for i, lab in enumerate(labels)]


def events_to_phones(events, duration_s: float, *, lead: float = LEAD_S, tail: float = TAIL_S) -> list[Phone]:
    """Timed labels from espeak-ng's phoneme events.

    Parameters
    ----------
    events : list of PhonemeEvent
        Mnemonic and start (ms) of each phoneme, in order.
    duration_s : float
        Length of the audio, seconds: the end of the last phoneme.
    lead, tail : float, keyword-only
        Silence (``h#``) before the audio, and at least this much after the
        last sound (seconds).

    Returns
    -------
    list of Phone
        Contiguous, from 0; the audio's sample 0 is at time ``lead``.
    """
    from lipcap.espeak import to_timit

    spans = []  # (start s, end s, labels) in the audio's time
    ev = sorted(events, key=lambda e: e.time_ms)
    for i, e in enumerate(ev):
        a = e.time_ms / 1000.0
        b = ev[i + 1].time_ms / 1000.0 if i + 1 < len(ev) else duration_s
        b = min(b, duration_s)
        if b <= a:
            continue
        labels = to_timit(e.phoneme)
        if not labels:  # a boundary mark: the previous phone goes on
            if spans:
                spans[-1] = (spans[-1][0], b, spans[-1][2])
            continue
        if len(labels) == 1 and labels[0] in _CLOSURES:
            labels = (_CLOSURES[labels[0]], labels[0])
        if labels == ("pau",) and spans and spans[-1][2] == ("pau",):
            spans[-1] = (spans[-1][0], b, ("pau",))
            continue
        spans.append((a, b, labels))
    if not any(s[2] != ("pau",) for s in spans):
        raise LipcapError("espeak-ng spoke no phoneme of the text")
    # silences at the edges belong to h#: the lead before the first sound, the tail after the last
    while spans and spans[0][2] == ("pau",):
        spans.pop(0)
    while spans and spans[-1][2] == ("pau",):
        spans.pop()
    first = spans[0][0]
    phones = [Phone(0.0, lead + first, "h#")]
    for a, b, labels in spans:
        phones.extend(_split(lead + a, lead + b, labels))
    end = phones[-1].end
    phones.append(Phone(end, max(end + tail, lead + duration_s), "h#"))
    return check_phones(phones, "espeak-ng")


def speak_utterance(text: str, *, rate: float = 1.0, voice: str = "en-us") -> SpokenUtterance:
    """espeak-ng speaks ``text``; its timings become the labels.

    Numbers and symbols are read as words first, as for text input
    (:func:`lipcap.lexicon.normalise_text`), so that the sound and the
    warnings agree.

    Raises
    ------
    LipcapError
        espeak-ng is not installed, the text has no words, or a character
        cannot be read.
    """
    # lazy: espeak-ng and the lexicon only for spoken text (lipcap.espeak names a missing espeak-ng)
    from lipcap import espeak
    from lipcap.lexicon import normalise_text, words

    if len(text) > MAX_TEXT_CHARS:
        raise LipcapError(f"text: {len(text)} characters, more than the {MAX_TEXT_CHARS} read at once; "
                          "split the text into shorter utterances")
    said, _ = normalise_text(text)
    if not words(said):
        raise LipcapError("text: empty utterance (no words)")
    samples, sr, events = espeak.speak(said, voice=voice, rate=rate)
    if samples.size == 0:
        raise LipcapError("espeak-ng produced no sound for the text")
    phones = events_to_phones(events, samples.size / sr)
    return SpokenUtterance(phones=phones, samples=samples, sample_rate=sr, offset_s=LEAD_S, events=events)
