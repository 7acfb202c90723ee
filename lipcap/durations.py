"""Phone durations by phone class, with speaking-rate and per-instance variation.

Mean durations are rounded figures of the kind reported for read American
English (TIMIT-style labels: a stop is a closure ``pcl``/``bcl``/... then a
short release ``p``/``b``/...). They are used by the synthetic talker
(:mod:`sample_rigs.speech`) and by synthesis from text, so both time phones
the same way.

References
----------
Klatt, D. H. (1976). Linguistic uses of segmental duration in English:
acoustic and perceptual evidence. JASA 59(5), 1208-1221.
Crystal, T. H., & House, A. S. (1988). Segmental durations in
connected-speech signals: current results. JASA 83(4), 1553-1573.
"""

from __future__ import annotations

import numpy as np

from lipcap.errors import LipcapError, UsageError
from lipcap.phones import PHONE_SET, Phone

__all__ = ["MEAN_DURATION_S", "MIN_DURATION_S", "MIN_RATE", "MAX_RATE", "SpeakingRateError", "check_rate",
           "mean_duration", "phone_durations"]

#: Speaking rates accepted, relative to normal: from four times slower to four times faster
#: (a rate of 1e-6 would time a sentence over days and allocate a frame for every 60th of them).
MIN_RATE, MAX_RATE = 0.25, 4.0

#: Shortest duration given to any phone, seconds (one 60 Hz frame).
MIN_DURATION_S = 1.0 / 60.0

# Mean durations in milliseconds at the normal speaking rate (rate=1).
_MEAN_MS = {
    # vowels
    "iy": 95, "ih": 75, "eh": 90, "ey": 125, "ae": 135, "aa": 125, "aw": 155, "ay": 150,
    "ah": 85, "ao": 125, "oy": 165, "ow": 125, "uh": 75, "uw": 100, "ux": 95, "er": 110,
    "ax": 50, "ix": 50, "axr": 70, "ax-h": 30,
    # stop releases and closures
    "b": 20, "d": 25, "g": 30, "p": 45, "t": 45, "k": 50, "dx": 30, "q": 40,
    "bcl": 65, "dcl": 50, "gcl": 55, "pcl": 75, "tcl": 60, "kcl": 65,
    # affricates, fricatives
    "jh": 70, "ch": 90, "s": 110, "sh": 115, "z": 80, "zh": 75, "f": 100, "th": 90, "v": 60, "dh": 40,
    # nasals
    "m": 65, "n": 55, "ng": 60, "em": 80, "en": 80, "eng": 85, "nx": 40,
    # semivowels and glides
    "l": 60, "r": 55, "w": 60, "y": 55, "hh": 60, "hv": 55, "el": 85,
    # silences
    "pau": 150, "epi": 30, "h#": 300,
}

#: Mean duration of every phone of the set at rate 1, seconds.
MEAN_DURATION_S: dict[str, float] = {p: ms / 1000.0 for p, ms in _MEAN_MS.items()}
assert set(MEAN_DURATION_S) == PHONE_SET

# Relative spread (standard deviation of log-duration) by class: vowels and
# pauses vary more than stop releases.
_LOG_SD_VOWEL, _LOG_SD_CONS, _LOG_SD_SIL = 0.25, 0.2, 0.35
_SILENCE = frozenset(("pau", "h#", "epi"))
_VOWELS = frozenset(("iy", "ih", "eh", "ey", "ae", "aa", "aw", "ay", "ah", "ao", "oy", "ow", "uh", "uw", "ux",
                     "er", "ax", "ix", "axr", "ax-h"))


class SpeakingRateError(UsageError, ValueError):
    """A speaking rate that is not a finite number in ``MIN_RATE..MAX_RATE``.

    A :class:`ValueError` of the ``rate`` parameter for library callers, and a
    :class:`LipcapError` (one line, no traceback) on the command line.
    """


def check_rate(rate, name: str = "rate") -> float:
    """``rate`` as a float, checked to be a finite number in ``MIN_RATE..MAX_RATE``.

    Parameters
    ----------
    rate : float
    name : str
        The parameter or option named in the message (``rate``, ``--rate``).

    Raises
    ------
    SpeakingRateError
        Naming ``name`` and the value.
    """
    try:
        r = float(rate)
    except (TypeError, ValueError):
        raise SpeakingRateError(f"{name} must be a number from {MIN_RATE:g} to {MAX_RATE:g} (1 is normal speed), got {rate!r}") from None
    if not (np.isfinite(r) and MIN_RATE <= r <= MAX_RATE):
        raise SpeakingRateError(f"{name} must be a number from {MIN_RATE:g} to {MAX_RATE:g} (1 is normal speed), got {rate!r}")
    return r


def mean_duration(label: str, *, rate: float = 1.0) -> float:
    """Mean duration of one phone in seconds at speaking rate ``rate``.

    Raises
    ------
    SpeakingRateError
        For a rate outside ``MIN_RATE..MAX_RATE``.
    LipcapError
        For an unknown phone.
    """
    rate = check_rate(rate)
    try:
        return max(MEAN_DURATION_S[label] / rate, MIN_DURATION_S)
    except KeyError:
        raise LipcapError(f"unknown phone {label!r}: not in the TIMIT phone set") from None


def phone_durations(phones, *, rate: float = 1.0, rng=None, start: float = 0.0) -> list[Phone]:
    """Time a phone sequence: durations by phone class and speaking rate.

    Parameters
    ----------
    phones : sequence of str
        TIMIT symbols (see :mod:`lipcap.phones`).
    rate : float, keyword-only
        Speaking rate relative to normal: 1.25 is 25 % faster (every phone
        shorter by that factor, pauses included); from ``MIN_RATE`` (0.25)
        to ``MAX_RATE`` (4).
    rng : numpy.random.Generator or int, optional
        When given, each phone instance varies around its class mean
        (log-normal, spread 20-35 % by class); when ``None`` the result is
        the deterministic mean duration of every phone.
    start : float, keyword-only
        Time of the first phone's start, seconds.

    Returns
    -------
    list of Phone
        Contiguous phones (each starts where the previous ends), seconds.

    Raises
    ------
    SpeakingRateError
        (a ``ValueError`` and a ``LipcapError``) for a rate that is not a
        finite number in ``MIN_RATE..MAX_RATE``.
    LipcapError
        For an unknown symbol.

    Notes
    -----
    Final lengthening: the last non-silent phone before a pause or the end is
    lengthened by 30 % (Klatt 1976). Durations are at least one 60 Hz frame.
    """
    phones = list(phones)
    rate = check_rate(rate)
    for i, p in enumerate(phones):
        if p not in PHONE_SET:
            raise LipcapError(f"phone {i + 1}: unknown phone {p!r}: not in the TIMIT phone set")
    if rng is not None and not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    out: list[Phone] = []
    t = float(start)
    for i, p in enumerate(phones):
        d = MEAN_DURATION_S[p] / rate
        nxt = phones[i + 1] if i + 1 < len(phones) else "h#"
        if p not in _SILENCE and nxt in _SILENCE:
            d *= 1.3
        if rng is not None:
            sd = _LOG_SD_SIL if p in _SILENCE else _LOG_SD_VOWEL if p in _VOWELS else _LOG_SD_CONS
            d *= float(np.exp(rng.normal(0.0, sd) - 0.5 * sd * sd))
        d = max(d, MIN_DURATION_S)
        out.append(Phone(t, t + d, p))
        t += d
    return out
