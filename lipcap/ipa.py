"""IPA phone labels of General American English to the project's phone set.

The Montreal Forced Aligner's ``english_mfa`` and ``english_us_mfa``
models label phones in IPA (``tʃ``, ``ɚ``, ``aj``, ``cʰ``, ...); its
``english_us_arpa`` model in ARPAbet with stress digits (``AH0``), which
:func:`lipcap.phones.normalise_phone` reads. This module maps the IPA labels
to the same lower-case ARPAbet / TIMIT symbols, so that a recording aligned
with either model gives one set of labels.

Sources of the correspondences: the ARPAbet table of Wikipedia's "ARPABET"
article (IPA of each ARPAbet symbol, including TIMIT's ``dx nx q em en el
eng``); the CMU Pronouncing Dictionary's 39 phones, whose conventions are
followed where IPA distinguishes more than ARPAbet (schwa ``ə`` is ``ah`` as
CMU's ``AH0``, not TIMIT's ``ax``; ``ɚ`` is ``er`` as CMU's ``ER0``); and the
MFA IPA phone set of the ``english_mfa`` dictionary (mfa-models
documentation, "MFA IPA phone set" and the English MFA dictionary's IPA
charts), for the allophones MFA writes: ``c`` / ``ɟ`` (``k`` / ``ɡ`` before
front vowels), ``ɲ`` / ``ʎ`` / ``ç`` (``n`` / ``l`` / ``h`` before ``j``),
``t̪`` / ``d̪`` (its stop realisations of ``θ`` / ``ð``, as in "then"
[d̪ n̩]), ``a`` (TRAP before nasals, "scams" [s k a m z]) against ``aː``
(PALM), and the diphthongs spelled with glides (``aj aw ej ow ɔj əw``).

=========  =======  ======================================================
IPA        label    as in / note
=========  =======  ======================================================
p          p        pin (``pʰ`` aspirated: aspiration is dropped)
b          b        bin
t          t        tin
d          d        din
k          k        kin
ɡ          g        go (ASCII ``g`` too)
c          k        MFA's /k/ before front vowels ("kiln" [cʰ ɪ ɫ n])
ɟ          g        MFA's /ɡ/ before front vowels
ʔ          q        glottal stop, "button" [b ʌ ʔ n̩]
ɾ          dx       flap, "butter" [b ʌ ɾ ɚ]
ɾ̃          nx       nasal flap, "winner"
tʃ         ch       church (``t͡ʃ``, ``ʧ`` too)
dʒ         jh       judge (``d͡ʒ``, ``ʤ`` too)
f          f        fin
v          v        vin
θ          th       thin
ð          dh       this
t̪          th       MFA's dental stop for /θ/
d̪          dh       MFA's dental stop for /ð/, "then" [d̪ n̩]
s          s        sin
z          z        zoo
ʃ          sh       shin
ʒ          zh       measure
h          hh       hat
ɦ          hv       breathy /h/, "ahead"
ç          hh       MFA's /h/ before /j/, "huge"
m          m        man
ɱ          m        labiodental /m/ before /f/, "comfy" (CMU: M)
n          n        nun
ɲ          n        MFA's /n/ before /j/ and front vowels, "news"
ŋ          ng       sing
m̩          em       syllabic m, "bottom"
n̩          en       syllabic n, "button"
ŋ̍          eng      syllabic ng (``ŋ̩`` too)
l̩          el       syllabic l, "bottle" (``ɫ̩`` too)
ɹ̩          er       syllabic r (``r̩``, ``ɻ̩`` too)
l          l        lip
ɫ          l        dark l, "full"
ʎ          l        MFA's /l/ before /j/
ɹ          r        red (``r``, ``ɻ`` too)
w          w        wet
ʍ          w        "which" with /hw/ (CMU: W)
j          y        yes
i          iy       happy (``iː`` fleece too)
ɪ          ih       kit (``ɨ``, ``ᵻ`` reduced too)
e          ey       MFA's monophthongal FACE (``eɪ``, ``ej`` too)
ɛ          eh       dress (``ɛː`` too)
æ          ae       trap
a          ae       MFA's TRAP before nasals, "scams" [s k a m z]
aː         aa       MFA's long PALM, "varna" [v aː n a]
ɑ          aa       palm, lot (``ɑː`` too)
ɒ          aa       lot, rounded (General American merges it with ɑ; ``ɒː`` too)
ɔ          ao       thought (``ɔː`` too)
ʌ          ah       strut
ɐ          ah       MFA's STRUT / reduced vowel, "brung" [b ɹ ɐ ŋ]
ə          ah       schwa (CMU: AH0)
ɚ          er       letter (CMU: ER0; ``ə˞`` too)
ɝ          er       nurse (``ɜ``, ``ɜː``, ``ɝː``, ``ɜ˞`` too)
o          ow       MFA's monophthongal GOAT (``oʊ``, ``ow``, ``əʊ``, ``əw`` too)
ʊ          uh       foot
u          uw       goose (``uː``, ``ʉ``, ``ʉː`` fronted too)
aɪ         ay       price (``aj`` too)
aʊ         aw       mouth (``aw`` too)
ɔɪ         oy       choice (``ɔj`` too)
=========  =======  ======================================================

Diacritics that do not change the phone of this set are dropped: tie bars
(``t͡ʃ``), stress and syllable marks (``ˈ ˌ .``), aspiration ``ʰ``,
labialisation ``ʷ``, palatalisation ``ʲ``, velarisation ``ˠ``, no audible
release ``̚``; when the marked symbol is not in the table, also the narrow
ones (dental ``̪``, voiceless ``̥``, voiced ``̬``, non-syllabic ``̯``,
raised / lowered / advanced / retracted / centralised, nasalised ``̃``,
half-long ``ˑ``), then length ``ː``, then the syllabic mark. A symbol
outside the table is an error that names it.
"""

from __future__ import annotations

import unicodedata

from lipcap.errors import LipcapError

__all__ = ["IPA_TABLE", "ipa_phone", "ipa_to_phones", "is_ipa_phone"]

_SYL = "\u0329"  # combining vertical line below: syllabic

#: IPA (NFD) -> the project's phone label; the docstring's table, with the spellings it names.
IPA_TABLE: dict[str, str] = {
    # stops, flaps, glottal stop
    "p": "p", "b": "b", "t": "t", "d": "d", "k": "k", "ɡ": "g", "c": "k", "ɟ": "g",
    "ʔ": "q", "ɾ": "dx", "ɾ\u0303": "nx",
    # affricates
    "tʃ": "ch", "dʒ": "jh",
    # fricatives
    "f": "f", "v": "v", "θ": "th", "ð": "dh", "t\u032a": "th", "d\u032a": "dh",
    "s": "s", "z": "z", "ʃ": "sh", "ʒ": "zh", "h": "hh", "ɦ": "hv", "ç": "hh",
    # nasals, syllabic consonants
    "m": "m", "ɱ": "m", "n": "n", "ɲ": "n", "ŋ": "ng",
    "m" + _SYL: "em", "n" + _SYL: "en", "ŋ" + _SYL: "eng", "l" + _SYL: "el", "ɫ" + _SYL: "el",
    "ɹ" + _SYL: "er", "ɻ" + _SYL: "er", "r" + _SYL: "er",
    # approximants
    "l": "l", "ɫ": "l", "ʎ": "l", "ɹ": "r", "r": "r", "ɻ": "r", "w": "w", "ʍ": "w", "j": "y",
    # vowels
    "i": "iy", "iː": "iy", "ɪ": "ih", "ɨ": "ih", "ᵻ": "ih",
    "e": "ey", "eɪ": "ey", "ej": "ey", "ɛ": "eh", "ɛː": "eh",
    "æ": "ae", "a": "ae", "aː": "aa", "ɑ": "aa", "ɑː": "aa", "ɒ": "aa", "ɒː": "aa",
    "ɔ": "ao", "ɔː": "ao", "ʌ": "ah", "ɐ": "ah", "ə": "ah",
    "ɚ": "er", "ə˞": "er", "ɝ": "er", "ɝː": "er", "ɜ": "er", "ɜː": "er", "ɜ˞": "er",
    "o": "ow", "oʊ": "ow", "ow": "ow", "əʊ": "ow", "əw": "ow",
    "ʊ": "uh", "u": "uw", "uː": "uw", "ʉ": "uw", "ʉː": "uw",
    "aɪ": "ay", "aj": "ay", "aʊ": "aw", "aw": "aw", "ɔɪ": "oy", "ɔj": "oy",
}

# keyed in NFD, as labels are looked up: "ç" is c + combining cedilla there
IPA_TABLE = {unicodedata.normalize("NFD", k): v for k, v in IPA_TABLE.items()}

# Spellings read as the table's: ASCII g, the affricate ligatures, the syllabic mark above.
_SPELLINGS = {"g": "ɡ", "ʧ": "tʃ", "ʤ": "dʒ", "\u030d": _SYL}
# Always dropped: tie bars, stress, syllable break, aspiration, labialisation, palatalisation,
# velarisation, no audible release.
_DROP = frozenset("\u0361\u035c\u02c8\u02cc.\u02b0\u02b7\u02b2\u02e0\u031a")
# Dropped when the symbol with them is not in the table: dental, voiceless, voiced, non-syllabic,
# raised, lowered, advanced, retracted, centralised, nasalised, half-long, breathy, creaky.
_NARROW = frozenset("\u032a\u0325\u030a\u032c\u032f\u031d\u031e\u031f\u0320\u0308\u0303\u02d1\u0324\u0330")
_LONG = "\u02d0"
# Two symbols read as one phone inside a transcription (whole interval labels are read whole,
# so MFA's glide spellings aj, ow, ... count there only: in a string "əw" may be schwa + w).
_PAIRS = frozenset({"tʃ", "dʒ", "aɪ", "aʊ", "eɪ", "oʊ", "ɔɪ", "əʊ"})
_KNOWN = frozenset("".join(IPA_TABLE) + "".join(_SPELLINGS) + "".join(_DROP) + "".join(_NARROW) + _LONG)


def _spelled(label: str) -> str:
    s = unicodedata.normalize("NFD", label.strip())
    for a, b in _SPELLINGS.items():
        s = s.replace(a, b)
    return "".join(ch for ch in s if ch not in _DROP)


def _lookup(label: str) -> str | None:
    s = _spelled(label)
    for strip in (frozenset(), _NARROW, _NARROW | {_LONG}, _NARROW | {_LONG, _SYL}):
        t = "".join(ch for ch in s if ch not in strip)
        if t in IPA_TABLE:
            return IPA_TABLE[t]
    return None


def is_ipa_phone(label: str) -> bool:
    """Whether ``label`` is one phone of the table (after its diacritics are read)."""
    return _lookup(label) is not None


def _unknown(label: str) -> LipcapError:
    shown = label if len(label) <= 20 else label[:20] + "..."
    s = unicodedata.normalize("NFD", label.strip())
    bad = next((ch for ch in s if ch not in _KNOWN and not ch.isspace()), None)
    if bad is not None:
        name = unicodedata.name(bad, "unnamed")
        return LipcapError(f"unknown IPA symbol {bad!r} (U+{ord(bad):04X} {name}) in phone {shown!r}; "
                           "the General American IPA table is in lipcap.ipa (docs/synthesis.md, 'Label input')")
    return LipcapError(f"unknown IPA phone {shown!r}: its symbols are known, not as one phone of the General "
                       "American IPA table (lipcap.ipa; docs/synthesis.md, 'Label input')")


def ipa_phone(label: str) -> str:
    """The project's phone label of one IPA phone (an MFA interval label).

    Parameters
    ----------
    label : str
        One phone, e.g. ``"tʃ"``, ``"cʰ"``, ``"ɑː"``, ``"n̩"``, ``"aj"``.

    Returns
    -------
    str
        A TIMIT / lower-case ARPAbet symbol of :data:`lipcap.phones.PHONES`.

    Raises
    ------
    LipcapError
        One line naming the symbol the table does not know.
    """
    out = _lookup(label)
    if out is None:
        raise _unknown(label)
    return out


def _segments(word: str) -> list[str]:
    """A transcription's symbols, each a base letter with its diacritics (a tie bar joins two)."""
    s = unicodedata.normalize("NFD", word)
    for a, b in _SPELLINGS.items():
        s = s.replace(a, b)
    segs: list[str] = []
    tie = False
    for ch in s:
        if ch in "\u02c8\u02cc.":  # stress and syllable marks: boundaries
            segs.append("")
            tie = False
        elif ch in "\u0361\u035c":
            tie = True
        elif segs and segs[-1] and (tie or unicodedata.category(ch) in ("Mn", "Lm", "Sk")):
            segs[-1] += ch
            tie = False
        else:
            segs.append(ch)
    return segs


def ipa_to_phones(text: str) -> list[str]:
    """The phone labels of an IPA transcription (e.g. ``"tʃɝtʃ"`` -> ``['ch', 'er', 'ch']``).

    Spaces separate phones where given; otherwise each symbol with its
    diacritics is a phone, and the affricates ``tʃ dʒ`` and diphthongs
    ``aɪ aʊ eɪ oʊ ɔɪ əʊ`` are read as one. Stress marks are dropped.

    Raises
    ------
    LipcapError
        One line naming the first symbol the table does not know.
    """
    out: list[str] = []
    for word in text.split():
        segs = _segments(word)
        i = 0
        while i < len(segs):
            if not segs[i]:
                i += 1
                continue
            if i + 1 < len(segs) and segs[i + 1] and _spelled(segs[i][0] + segs[i + 1][0]) in _PAIRS:
                merged = segs[i] + segs[i + 1]
                if _lookup(merged) is not None:
                    out.append(_lookup(merged))
                    i += 2
                    continue
            out.append(ipa_phone(segs[i]))
            i += 1
    return out
