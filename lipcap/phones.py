"""One phone set for the whole project, and TIMIT ``.phn`` / Praat TextGrid I/O.

The phone set is TIMIT's 61 symbols (which include the 39 ARPAbet phones of
the CMU Pronouncing Dictionary, written in lower case), with the usual
folding to 39 classes (Lee and Hon, 1989). Every stage uses it: a symbol
outside it is an error that names the file and line where it was found.

Labels are read as TIMIT symbols, ARPAbet with stress digits (``AH0``, the
Montreal Forced Aligner's ``english_us_arpa``) or IPA (its ``english_mfa``,
through the table of :mod:`lipcap.ipa`). ``sil``, ``sp`` and empty labels
are silence (``pau``); MFA's spoken noise ``spn`` (a word it could not
align phone by phone) is the unknown segment :data:`UNKNOWN`, which carries
no target: synthesis bridges it from its neighbours.

Phone labels are held as a list of :class:`Phone` (start and end in seconds).
TIMIT ``.phn`` files count samples at 16 kHz.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

from lipcap.atomic import atomic_path, save_text
from lipcap.errors import LipcapError
from lipcap.ipa import ipa_phone, is_ipa_phone

log = logging.getLogger("lipcap")
#: An unlabelled stretch longer than this in a .phn file is reported: TIMIT files are contiguous, and
#: the stages read a gap as silence.
PHN_GAP_WARN_S = 1.0

__all__ = [
    "Phone",
    "PHONES",
    "VOWELS",
    "CONSONANTS",
    "SILENCES",
    "UNKNOWN",
    "LABEL_SET",
    "BILABIALS",
    "LABIODENTALS",
    "ROUNDED",
    "FOLD_39",
    "PHN_SAMPLE_RATE",
    "MAX_DURATION_S",
    "fold39",
    "normalise_phone",
    "check_phones",
    "read_phn",
    "write_phn",
    "read_textgrid",
    "write_textgrid",
    "read_labels",
    "unknown_phone_message",
    "format_phn",
]

PHN_SAMPLE_RATE = 16000

#: The longest utterance a label file may describe, seconds (four hours):
#: synthesis allocates per frame, so an end time of billions of samples
#: (a typo, a corrupt file) is refused instead of exhausting memory.
MAX_DURATION_S = 4 * 3600.0
_MAX_SAMPLES = int(MAX_DURATION_S * PHN_SAMPLE_RATE)
#: Label files larger than this are refused before they are read (a four-hour
#: ``.phn`` is a few megabytes; a TextGrid of it a few tens).
MAX_LABEL_FILE_BYTES = 64 * 2**20
_SAMPLE = re.compile(r"-?[0-9]{1,15}")

STOPS = ("b", "d", "g", "p", "t", "k", "dx", "q")
CLOSURES = ("bcl", "dcl", "gcl", "pcl", "tcl", "kcl")
AFFRICATES = ("jh", "ch")
FRICATIVES = ("s", "sh", "z", "zh", "f", "th", "v", "dh")
NASALS = ("m", "n", "ng", "em", "en", "eng", "nx")
SEMIVOWELS = ("l", "r", "w", "y", "hh", "hv", "el")
VOWELS = (
    "iy", "ih", "eh", "ey", "ae", "aa", "aw", "ay", "ah", "ao", "oy",
    "ow", "uh", "uw", "ux", "er", "ax", "ix", "axr", "ax-h",
)
SILENCES = ("pau", "epi", "h#")
CONSONANTS = STOPS + CLOSURES + AFFRICATES + FRICATIVES + NASALS + SEMIVOWELS

#: The 61 TIMIT symbols.
PHONES = VOWELS + CONSONANTS + SILENCES
PHONE_SET = frozenset(PHONES)

#: An unknown segment (MFA's spoken noise, ``spn``): speech of no known phone. It is kept in
#: the labels (their times stay whole) but outside the 61 symbols: no target, duration or
#: training instance is made of it.
UNKNOWN = "spn"
#: The labels an utterance may hold: the 61 symbols and :data:`UNKNOWN`.
LABEL_SET = PHONE_SET | {UNKNOWN}

#: Tier names (after an MFA speaker prefix ``spk1 - ``) that hold phones, and that hold words.
PHONE_TIER_NAMES = ("phones", "phone", "phn", "phonemes")
WORD_TIER_NAMES = ("words", "word", "wrd", "orthography")

BILABIALS = ("p", "b", "m", "em", "pcl", "bcl")
LABIODENTALS = ("f", "v")
ROUNDED = ("uw", "ux", "uh", "ow", "oy", "ao", "w", "er", "axr", "r", "sh", "zh", "ch", "jh")

#: Folding of the 61 symbols to 39 classes (Lee and Hon 1989). ``q`` (the
#: glottal stop) folds to ``None``: the convention is to drop it.
FOLD_39: dict[str, str | None] = {p: p for p in PHONES}
FOLD_39.update({
    "ao": "aa", "ax": "ah", "ax-h": "ah", "axr": "er", "hv": "hh", "ix": "ih",
    "el": "l", "em": "m", "en": "n", "nx": "n", "eng": "ng", "zh": "sh", "ux": "uw",
    "pcl": "sil", "tcl": "sil", "kcl": "sil", "bcl": "sil", "dcl": "sil", "gcl": "sil",
    "h#": "sil", "pau": "sil", "epi": "sil", "q": None,
})

_ARPABET_STRESS = re.compile(r"^([A-Za-z]+)[012]?$")


@dataclass(frozen=True)
class Phone:
    """One labelled phone: ``start`` and ``end`` in seconds, ``label`` a TIMIT symbol."""

    start: float
    end: float
    label: str

    @property
    def mid(self) -> float:
        """The mid-point time in seconds."""
        return 0.5 * (self.start + self.end)


def normalise_phone(symbol: str) -> str | None:
    """Map a label (TIMIT, ARPAbet with stress digits, or IPA) to the phone set.

    ``sil``, ``sp`` and an empty label are silence (``pau``); ``spn`` is
    :data:`UNKNOWN`; IPA goes through :func:`lipcap.ipa.ipa_phone`.

    Returns ``None`` when the symbol is none of these.
    """
    s = symbol.strip()
    if s.lower() in PHONE_SET:
        return s.lower()
    m = _ARPABET_STRESS.match(s)
    if m and m.group(1).lower() in PHONE_SET:
        return m.group(1).lower()
    if s.lower() in ("sil", "sp", ""):
        return "pau"
    if s.lower() == UNKNOWN:
        return UNKNOWN
    if is_ipa_phone(s):
        return ipa_phone(s)
    return None


def unknown_phone_message(symbol: str) -> str:
    """What is wrong with a label :func:`normalise_phone` does not read, one line.

    An ASCII label is an unknown phone; one with other characters is taken
    for IPA, and the message names the symbol the IPA table lacks.
    """
    if symbol.isascii():
        return f"unknown phone {symbol[:20]!r}"
    try:
        ipa_phone(symbol)
    except LipcapError as e:
        return str(e)
    return f"unknown phone {symbol[:20]!r}"  # not reached: normalise_phone reads what ipa_phone does


def fold39(label: str) -> str | None:
    """Fold a TIMIT symbol to its 39-class label (``None`` for ``q``)."""
    try:
        return FOLD_39[label]
    except KeyError:
        raise LipcapError(f"unknown phone {label!r}: not in the TIMIT phone set") from None


def check_phones(phones, source: str = "labels") -> list[Phone]:
    """Check that labels are known, non-empty, ordered and do not overlap.

    Parameters
    ----------
    phones : sequence of Phone
    source : str
        Names the file in error messages.

    Returns
    -------
    list of Phone

    Raises
    ------
    LipcapError
        With a message naming ``source`` and the offending phone.
    """
    phones = list(phones)
    if not phones:
        raise LipcapError(f"{source}: empty utterance (no phones)")
    prev_end = None
    for i, p in enumerate(phones):
        if p.label not in LABEL_SET:
            raise LipcapError(f"{source}: phone {i + 1}: unknown phone {p.label!r}")
        if not (math.isfinite(p.start) and math.isfinite(p.end)):
            raise LipcapError(f"{source}: phone {i + 1} ({p.label}): times {p.start!r}-{p.end!r} s are not finite numbers")
        if p.start < 0:
            raise LipcapError(f"{source}: phone {i + 1} ({p.label}) starts at {p.start:g} s, before the utterance (negative time)")
        if p.end > MAX_DURATION_S:
            raise LipcapError(f"{source}: phone {i + 1} ({p.label}) ends at {p.end:g} s, past the longest utterance "
                              f"accepted ({MAX_DURATION_S:g} s); split the labels into shorter utterances")
        if not p.end > p.start:
            raise LipcapError(f"{source}: phone {i + 1} ({p.label}) ends at {p.end:g} s, not after its start {p.start:g} s")
        if prev_end is not None and p.start < prev_end - 1e-9:
            raise LipcapError(
                f"{source}: phone {i + 1} ({p.label}) starts at {p.start:g} s, before the previous phone ends at {prev_end:g} s (overlapping or unordered)"
            )
        prev_end = p.end
    return phones


def _check_label_file(path: Path) -> None:
    """One-line errors for a label path that is missing, not a file, or too large to be labels."""
    if not path.exists():
        raise LipcapError(f"{path}: file not found")
    if not path.is_file():
        raise LipcapError(f"{path}: not a file")
    size = path.stat().st_size
    if size > MAX_LABEL_FILE_BYTES:
        raise LipcapError(f"{path}: {size} bytes, larger than any label file of an utterance up to "
                          f"{MAX_DURATION_S / 3600:g} hours ({MAX_LABEL_FILE_BYTES} bytes); not phone labels?")


def _shown(line: str, limit: int = 60) -> str:
    """``repr`` of a line, shortened: a message stays one readable line even for binary junk."""
    line = line.strip()
    return repr(line if len(line) <= limit else line[:limit] + "...")


def read_phn(path) -> list[Phone]:
    """Read a TIMIT ``.phn`` file (``start end phone`` per line, samples at 16 kHz).

    Sample numbers are non-negative decimal integers; each phone ends after
    it starts and starts no earlier than the previous one ends (gaps are
    allowed); no phone ends past :data:`MAX_DURATION_S`. An unlabelled gap
    of more than :data:`PHN_GAP_WARN_S` (or a first phone that starts that
    late) is logged as a warning on the ``lipcap`` logger, once per file.

    Raises
    ------
    LipcapError
        Naming the file and line for a malformed line, a negative, unordered
        or overlapping time, an unknown symbol or an utterance past the
        length limit; naming the file for a missing, empty, binary or
        oversized one.
    """
    path = Path(path)
    _check_label_file(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise LipcapError(f"{path}: cannot read ({e.strerror})") from None
    if b"\0" in data:
        raise LipcapError(f"{path}: not a text file (binary data)")
    try:
        lines = data.decode("utf-8").splitlines()
    except UnicodeDecodeError:
        raise LipcapError(f"{path}: not a text file (not UTF-8)") from None
    phones = []
    prev_end = None
    gaps = []  # (seconds, line) of each unlabelled stretch over PHN_GAP_WARN_S
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 3:
            raise LipcapError(f"{path}:{n}: expected 'start end phone', got {_shown(line)}")
        if not (_SAMPLE.fullmatch(parts[0]) and _SAMPLE.fullmatch(parts[1])):
            raise LipcapError(f"{path}:{n}: start and end must be integer sample numbers (at most 15 digits), got {_shown(line)}")
        a, b = int(parts[0]), int(parts[1])
        if a < 0 or b < 0:
            raise LipcapError(f"{path}:{n}: negative sample number in {_shown(line)}; times count samples from 0")
        label = normalise_phone(parts[2])
        if label is None:
            raise LipcapError(f"{path}:{n}: {unknown_phone_message(parts[2])}")
        if b <= a:
            raise LipcapError(f"{path}:{n}: end sample {b} is not after start sample {a}")
        if prev_end is not None and a < prev_end:
            raise LipcapError(f"{path}:{n}: starts at sample {a}, before the previous phone ends at {prev_end} (overlapping or unordered)")
        if b > _MAX_SAMPLES:
            raise LipcapError(f"{path}:{n}: ends at sample {b} ({b / PHN_SAMPLE_RATE:g} s at 16 kHz), past the longest "
                              f"utterance accepted ({MAX_DURATION_S:g} s); split the labels into shorter utterances")
        if (a - (prev_end or 0)) / PHN_SAMPLE_RATE > PHN_GAP_WARN_S:
            gaps.append(((a - (prev_end or 0)) / PHN_SAMPLE_RATE, n))
        prev_end = b
        phones.append(Phone(a / PHN_SAMPLE_RATE, b / PHN_SAMPLE_RATE, label))
    if not phones:
        raise LipcapError(f"{path}: empty utterance (no phones)")
    if gaps:
        more = f" (and {len(gaps) - 1} more over {PHN_GAP_WARN_S:g} s)" if len(gaps) > 1 else ""
        log.warning("%s: unlabelled gap of %.1f s before line %d, read as silence%s", path, gaps[0][0], gaps[0][1], more)
    return phones


def format_phn(phones) -> str:
    """Format phones as the text of a TIMIT ``.phn`` file."""
    out = []
    for p in phones:
        a = int(round(p.start * PHN_SAMPLE_RATE))
        b = int(round(p.end * PHN_SAMPLE_RATE))
        out.append(f"{a} {b} {p.label}\n")
    return "".join(out)


def write_phn(path, phones) -> None:
    """Write phones as a TIMIT ``.phn`` file (atomically)."""
    phones = check_phones(phones, str(path))
    save_text(path, format_phn(phones))


def read_textgrid(path, tier: str | None = None) -> list[Phone]:
    """Read phones from an interval tier of a Praat TextGrid (via praatio).

    Parameters
    ----------
    path : path-like
    tier : str, optional
        Tier name. By default the tier named ``phones`` (or ``phone``,
        ``phn``, ``phonemes``), with or without a Montreal Forced Aligner
        speaker prefix (``spk1 - phones``); without one, the first interval
        tier that is not a words tier (``words``, ``spk1 - words``, ...).

    Returns
    -------
    list of Phone

    Raises
    ------
    LipcapError
        Naming the file for a missing, oversized or malformed (truncated,
        unparsable) TextGrid, a missing tier, a file with only words tiers,
        several speakers' phone tiers and no ``tier`` (the message lists
        them), and naming the file and the interval for a negative time, an
        unknown phone or IPA symbol, or overlapping, unordered or over-long
        intervals.

    Notes
    -----
    Labels are read by :func:`normalise_phone`: empty intervals, ``sil`` and
    ``sp`` are silence (``pau``), ``spn`` the unknown segment
    :data:`UNKNOWN`. praatio reads the file; its reports (to standard
    output) are silenced and its exceptions become the one-line error.
    """
    from praatio import textgrid as ptg  # lazy: praatio takes ~0.5 s to load; only TextGrids need it

    path = Path(path)
    _check_label_file(path)
    _check_textgrid_times(path)
    try:
        # silence: praatio would print a warning when the header's time range is narrower than a
        # tier's and widen it; the phones themselves are checked below
        tg = ptg.openTextgrid(str(path), includeEmptyIntervals=True, reportingMode="silence")
    except Exception as e:  # noqa: BLE001 - praatio raises many types for malformed files
        raise LipcapError(f"{path}: malformed TextGrid ({_praatio_reason(e)})") from None
    names = list(tg.tierNames)
    interval_tiers = [n for n in names if tg.getTier(n).entryType.__name__ == "Interval"]
    listed = ", ".join(_shown(n, 40) for n in names) or "none"
    if tier is None:
        tier = _phone_tier(path, interval_tiers, listed)
    elif tier not in interval_tiers:
        raise LipcapError(f"{path}: no interval tier named {_shown(tier, 40)} (tiers: {listed})")
    phones = []
    for k, (a, b, label) in enumerate(tg.getTier(tier).entries, 1):
        a, b = float(a), float(b)
        where = f"{path}: tier {tier!r}, interval {k} ({a:g}-{b:g} s)"
        if not (math.isfinite(a) and math.isfinite(b)):
            raise LipcapError(f"{where}: times are not finite numbers")
        if a < 0:
            raise LipcapError(f"{where}: negative start time")
        sym = normalise_phone(label)
        if sym is None:
            hint = ""
            if _tier_kind(tier) in WORD_TIER_NAMES:
                hint = " (a words tier: choose the phones tier with tier=NAME)"
            raise LipcapError(f"{where}: {unknown_phone_message(label)}{hint}")
        phones.append(Phone(a, b, sym))
    return check_phones(phones, f"{path}: tier {tier!r}")


def _tier_kind(name: str) -> str:
    """A tier's name without an MFA speaker prefix (``spk1 - phones`` -> ``phones``), lower case."""
    return name.rsplit(" - ", 1)[-1].strip().lower()


def _phone_tier(path: Path, interval_tiers: list[str], listed: str) -> str:
    """The phones tier of a TextGrid read without a tier name (see :func:`read_textgrid`)."""
    named = [n for n in interval_tiers if _tier_kind(n) in PHONE_TIER_NAMES]
    if len(named) == 1:
        return named[0]
    if len(named) > 1:
        shown = ", ".join(_shown(n, 40) for n in named[:8]) + (f" and {len(named) - 8} more" if len(named) > 8 else "")
        raise LipcapError(f"{path}: {len(named)} phone tiers ({shown}), one per speaker; choose one with tier=NAME")
    others = [n for n in interval_tiers if _tier_kind(n) not in WORD_TIER_NAMES]
    if others:
        return others[0]
    if interval_tiers:
        raise LipcapError(f"{path}: no phones tier, only words (tiers: {listed}); align with phones "
                          "(MFA writes a 'phones' tier) or choose a tier of phones with tier=NAME")
    raise LipcapError(f"{path}: no interval tier with phones (tiers: {listed})")


# A numeric line of either TextGrid format (``xmin = -0.1`` long, ``-0.1`` short) with a minus sign.
_NEGATIVE_TIME = re.compile(r"^[ \t]*(?:(?:xmin|xmax|number|time)[ \t]*=[ \t]*)?-[0-9.]", re.MULTILINE)


def _check_textgrid_times(path: Path) -> None:
    """Refuse negative times before praatio reads the file: its parser drops their minus sign."""
    data = path.read_bytes()
    for enc in ("utf-8", "utf-16"):
        try:
            text = data.decode(enc)
            break
        except UnicodeDecodeError:
            continue
    else:
        return  # praatio names the encoding problem
    m = _NEGATIVE_TIME.search(text)
    if m:
        line = text.count("\n", 0, m.start()) + 1
        raise LipcapError(f"{path}:{line}: negative time {_shown(text.splitlines()[line - 1])}; TextGrid times count seconds from 0")


def _praatio_reason(e: BaseException) -> str:
    """The first line of a praatio exception, shortened, or its type when it has no message."""
    lines = str(e).strip().splitlines()
    msg = lines[0].strip() if lines else type(e).__name__
    return msg if len(msg) <= 120 else msg[:120] + "..."


def write_textgrid(path, phones, tier: str = "phones") -> None:
    """Write phones as a one-tier Praat TextGrid (via praatio), atomically."""
    from praatio import textgrid as ptg  # lazy: praatio takes ~0.5 s to load; only TextGrids need it

    phones = check_phones(phones, str(path))
    tg = ptg.Textgrid()
    entries = [(p.start, p.end, p.label) for p in phones]
    tg.addTier(ptg.IntervalTier(tier, entries, 0.0, phones[-1].end))
    with atomic_path(path) as tmp:
        tg.save(str(tmp), format="long_textgrid", includeBlankSpaces=True)


def read_labels(path, tier: str | None = None) -> list[Phone]:
    """Read phone labels by extension: ``.phn`` (TIMIT) or ``.TextGrid`` (Praat).

    ``tier`` names the TextGrid tier (:func:`read_textgrid`); a ``.phn`` has none.
    """
    path = Path(path)
    if path.suffix.lower() == ".textgrid":
        return read_textgrid(path, tier)
    if tier is not None:
        raise LipcapError(f"{path}: a tier ({tier!r}) is chosen only in a TextGrid; a .phn file has one list of phones")
    return read_phn(path)
