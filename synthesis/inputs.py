"""Utterance inputs: TIMIT ``.phn``, Praat TextGrid, or plain text.

Plain text goes through a pronouncing lexicon (words -> phones,
``lipcap.lexicon.text_to_phones``, which names an unknown word) and a
duration model (``lipcap.durations.phone_durations``) that times the phones.
A leading and a trailing silence (``h#``) are added when the labels have
none, so that the lips start and end at rest.

TextGrids from the Montreal Forced Aligner are read as
:func:`lipcap.phones.read_textgrid` describes: the phones tier found by
name (``tier`` chooses one of several speakers'), ARPAbet or IPA labels,
``spn`` kept as an unknown segment that synthesis bridges.
"""

from __future__ import annotations

import numpy as np

from lipcap.errors import LipcapError
from lipcap.phones import SILENCES, Phone, check_phones, read_phn, read_textgrid

__all__ = ["read_utterance", "phones_from_text", "pad_silence", "MAX_TEXT_CHARS"]

#: The longest text read, characters: about 170,000 words, more than the
#: four hours of speech an utterance may last (``lipcap.phones.MAX_DURATION_S``).
MAX_TEXT_CHARS = 1_000_000


def pad_silence(phones, *, lead: float = 0.1, tail: float = 0.1):
    """Add ``h#`` before and after an utterance that does not start / end in silence."""
    phones = list(phones)
    if phones and phones[0].label not in SILENCES:
        shift = lead
        phones = [Phone(0.0, lead, "h#")] + [Phone(p.start + shift, p.end + shift, p.label) for p in phones]
    if phones and phones[-1].label not in SILENCES:
        e = phones[-1].end
        phones.append(Phone(e, e + tail, "h#"))
    return phones


def phones_from_text(text: str, *, rate: float = 1.0, seed: int | None = 0):
    """Timed phones of a plain-text utterance (lexicon + duration model).

    Numbers and the symbols ``& % + = @ $`` are read as words
    (``lipcap.lexicon.normalise_text``).

    Raises
    ------
    LipcapError
        Empty or over-long text, an unknown word (from the lexicon), a
        character that cannot be read, an utterance longer than
        ``lipcap.phones.MAX_DURATION_S``, or no lexicon installed.
    SpeakingRateError
        (a ``ValueError`` and a ``LipcapError``) for ``rate`` outside 0.25..4.
    """
    if not text or not text.strip():
        raise LipcapError("text: empty utterance (no words)")
    if len(text) > MAX_TEXT_CHARS:
        raise LipcapError(f"text: {len(text)} characters, more than the {MAX_TEXT_CHARS} read at once; "
                          "split the text into shorter utterances")
    try:  # lazy: the lexicon (and its tables) only for text input, which may lack it
        from lipcap.durations import phone_durations
        from lipcap.lexicon import text_to_phones
    except ImportError as e:
        raise LipcapError(f"text input needs the lexicon and duration model (lipcap.lexicon, lipcap.durations): {e}") from None
    try:
        symbols = text_to_phones(text)
    except LipcapError as e:
        msg = str(e)
        raise LipcapError(msg if msg.startswith("text:") else f"text: {msg}") from None
    if not symbols:
        raise LipcapError(f"text: {text!r} has no phones")
    rng = np.random.default_rng(seed) if seed is not None else None
    phones = phone_durations(symbols, rate=rate, rng=rng)
    return check_phones(pad_silence(phones), "text")


def read_utterance(*, phn=None, textgrid=None, text=None, rate: float = 1.0, tier: str | None = None):
    """Phones of one utterance from exactly one of the three inputs.

    Parameters
    ----------
    phn, textgrid, text
        Exactly one: a TIMIT ``.phn`` path, a Praat TextGrid path, or text.
    rate : float
        Speaking rate of ``text``.
    tier : str, optional
        The TextGrid tier to read; only with ``textgrid``.

    Returns
    -------
    phones : list of Phone
    source : str
        What they were read from (for the output's metadata).
    sentence_text : str
    """
    given = [x is not None for x in (phn, textgrid, text)]
    if sum(given) != 1:
        raise ValueError("read_utterance: give exactly one of phn, textgrid or text")
    if tier is not None and textgrid is None:
        raise ValueError(f"tier {tier!r}: chooses a tier of a textgrid; phn and text have none")
    if phn is not None:
        return check_phones(read_phn(phn), str(phn)), str(phn), ""
    if textgrid is not None:
        return read_textgrid(textgrid, tier), str(textgrid), ""
    return phones_from_text(text, rate=rate), "text", text

