"""espeak-ng through its C library: speech with phoneme timings, and pronunciations of any word.

This is the only module that talks to espeak-ng. It binds
``libespeak-ng.so.1`` with :mod:`ctypes` itself: no maintained Python
binding exposes the phoneme events with their audio positions (the
``espeakEVENT_PHONEME`` events that the library reports from its synthesis
callback when it is initialised with ``espeakINITIALIZE_PHONEME_EVENTS``),
and those positions are what keeps the lips in time with the sound.

:func:`speak` synthesises text to 16-bit samples and returns the phoneme
events (mnemonic and start in ms); :func:`phonemes` gives espeak's
phoneme mnemonics of a word, with stress marks, from
``espeak_TextToPhonemes``; :data:`ESPEAK_TO_TIMIT` maps the en-us
mnemonics to the project's phone labels (:mod:`lipcap.phones`).

espeak-ng keeps global state, so every call holds one lock, and the
library is initialised once per process.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import threading
from dataclasses import dataclass

import numpy as np

from lipcap.errors import LipcapError

__all__ = ["PhonemeEvent", "ESPEAK_TO_TIMIT", "MISSING", "available", "speak", "phonemes", "to_timit",
           "stressed_timit"]

#: The message when the library cannot be loaded.
MISSING = ("espeak-ng is not installed: apt-get install espeak-ng (Debian/Ubuntu) or brew install espeak-ng; "
           "needed to speak a sentence (speak=True) and for words outside the lexicon")

_LIBRARY_NAMES = ("libespeak-ng.so.1", "libespeak-ng.so", "libespeak-ng.1.dylib", "libespeak-ng.dylib")

# speak_lib.h (espeak-ng 1.51)
_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INITIALIZE_PHONEME_EVENTS = 0x0001
_INITIALIZE_DONT_EXIT = 0x8000
_EVENT_LIST_TERMINATED = 0
_EVENT_PHONEME = 7
_POS_CHARACTER = 1
_CHARS_UTF8 = 1
_SSML = 0x10
_PARAMETER_RATE = 1
_EE_OK = 0
#: espeak-ng's own limits of the speaking rate, words per minute (175 is its normal rate).
NORMAL_WPM, MIN_WPM, MAX_WPM = 175, 80, 450


class _EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p), ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint), ("text_position", ctypes.c_int),
                ("length", ctypes.c_int), ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", _EventId)]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event))


@dataclass(frozen=True)
class PhonemeEvent:
    """One phoneme as espeak-ng spoke it: its mnemonic and where it starts in the audio (ms)."""

    phoneme: str
    time_ms: int


#: espeak-ng's en-us phoneme mnemonics -> the project's labels (TIMIT symbols, ARPAbet in lower case).
#: Stress marks (``'`` primary, ``,`` secondary) are read apart; a pause (``_``, ``_:``, ``_!``...)
#: is ``pau``. r-coloured diphthongs are two labels. Mnemonics are looked up whole, then by ever
#: shorter prefixes (``I2`` -> ``I``), so that a variant of a known phoneme is still read.
ESPEAK_TO_TIMIT: dict[str, tuple[str, ...]] = {
    # consonants
    "p": ("p",), "b": ("b",), "t": ("t",), "d": ("d",), "k": ("k",), "g": ("g",), "?": ("q",),
    "t#": ("dx",), "*": ("dx",), "d#": ("dx",),
    "tS": ("ch",), "dZ": ("jh",),
    "f": ("f",), "v": ("v",), "T": ("th",), "D": ("dh",), "s": ("s",), "z": ("z",), "S": ("sh",),
    "Z": ("zh",), "h": ("hh",), "x": ("hh",), "C": ("hh",),
    "m": ("m",), "n": ("n",), "N": ("ng",), "m-": ("em",), "n-": ("en",), "N-": ("eng",),
    "l": ("l",), "l/": ("l",), "L": ("l",), "@L": ("el",), "l-": ("el",),
    "r": ("r",), "r-": ("r",), "w": ("w",), "W": ("w",), "j": ("y",),
    # vowels (General American)
    "a": ("ae",), "aa": ("ae",), "a#": ("ax",), "A:": ("aa",), "A": ("aa",), "0": ("aa",), "0#": ("aa",),
    "V": ("ah",), "@": ("ax",), "@2": ("ax",), "@5": ("ax",), "@-": ("ax",),
    "3": ("axr",), "3:": ("er",), "E": ("eh",), "E2": ("eh",), "e": ("ey",), "eI": ("ey",),
    "I": ("ih",), "I2": ("ix",), "I#": ("ix",), "i": ("iy",), "i:": ("iy",),
    "O": ("ao",), "O:": ("ao",), "O2": ("ao",), "o": ("ow",), "oU": ("ow",), "OI": ("oy",),
    "U": ("uh",), "u": ("uw",), "u:": ("uw",), "aI": ("ay",), "aU": ("aw",), "aI3": ("ay", "er"),
    # r-coloured vowels
    "A@": ("aa", "r"), "A@r": ("aa", "r"), "e@": ("eh", "r"), "i@": ("ih", "r"), "i@3": ("ih", "r"),
    "O@": ("ao", "r"), "o@": ("ao", "r"), "U@": ("uh", "r"), "aI@": ("ay", "er"), "aU@": ("aw", "er"),
    # silence
    "_": ("pau",),
}

_VOWEL_LABELS = frozenset("iy ih eh ey ae aa aw ay ah ao oy ow uh uw ux er ax ix axr ax-h".split())
_lock = threading.RLock()
_state = {"phonemes_since_synth": 0}


@functools.lru_cache(maxsize=1)
def _library():
    """The loaded library, initialised (sample rate), or ``None`` when it cannot be had."""
    lib = None
    names = list(_LIBRARY_NAMES)
    found = ctypes.util.find_library("espeak-ng")
    if found:
        names.append(found)
    for name in names:
        try:
            lib = ctypes.CDLL(name)
            break
        except OSError:
            continue
    if lib is None:
        return None
    try:
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        lib.espeak_Initialize.restype = ctypes.c_int
        lib.espeak_SetSynthCallback.argtypes = [_CALLBACK]
        lib.espeak_SetSynthCallback.restype = None
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetVoiceByName.restype = ctypes.c_int
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.espeak_SetParameter.restype = ctypes.c_int
        lib.espeak_Synth.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int, ctypes.c_uint,
                                     ctypes.c_uint, ctypes.POINTER(ctypes.c_uint), ctypes.c_void_p]
        lib.espeak_Synth.restype = ctypes.c_int
        lib.espeak_Synchronize.argtypes = []
        lib.espeak_Synchronize.restype = ctypes.c_int
        lib.espeak_TextToPhonemes.argtypes = [ctypes.POINTER(ctypes.c_void_p), ctypes.c_int, ctypes.c_int]
        lib.espeak_TextToPhonemes.restype = ctypes.c_char_p
    except AttributeError:  # a library of that name without espeak's API
        return None
    # DONT_EXIT: a missing data folder is a return code, not the library ending the process
    rate = lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, None,
                                 _INITIALIZE_PHONEME_EVENTS | _INITIALIZE_DONT_EXIT)
    if rate <= 0:
        return None
    return lib, int(rate)


def available() -> bool:
    """Whether libespeak-ng can be loaded and initialised here."""
    return _library() is not None


def _lib():
    got = _library()
    if got is None:
        raise LipcapError(MISSING)
    return got


def _set_voice(lib, voice: str) -> None:
    if lib.espeak_SetVoiceByName(voice.encode("utf-8")) != _EE_OK:
        raise LipcapError(f"espeak-ng has no voice {voice!r} (espeak-ng --voices lists them)")


def _utf8(text: str) -> bytes:
    # espeak reads its input as C text: a NUL would end it early, so it is refused here
    if "\0" in text:
        raise LipcapError("text for espeak-ng holds a NUL character")
    return text.encode("utf-8", "replace")


def speak(text: str, *, voice: str = "en-us", rate: float | None = None):
    """Speak ``text`` with espeak-ng and return the samples and the phoneme events.

    Parameters
    ----------
    text : str
        Plain text (SSML is not interpreted).
    voice : str, keyword-only
        An espeak-ng voice name (default ``en-us``).
    rate : float, optional, keyword-only
        Speaking rate relative to espeak-ng's normal 175 words per minute;
        espeak-ng keeps it within its own 80 to 450 words per minute.

    Returns
    -------
    samples : ndarray [n] int16
        Mono audio.
    sample_rate : int
        Hz (22050 for espeak-ng's voices).
    events : list of PhonemeEvent
        In order of time, pauses (``_``...) included.

    Raises
    ------
    LipcapError
        When espeak-ng is not installed, or has no such voice.
    """
    lib, sample_rate = _lib()
    data = _utf8(text)
    chunks: list[np.ndarray] = []
    events: list[PhonemeEvent] = []

    def collect(wav, n, ev):
        if n > 0 and wav:
            chunks.append(np.ctypeslib.as_array(wav, shape=(n,)).copy())
        i = 0
        while ev[i].type != _EVENT_LIST_TERMINATED:
            e = ev[i]
            if e.type == _EVENT_PHONEME:
                name = bytes(e.id.string).split(b"\0", 1)[0].decode("utf-8", "replace")
                events.append(PhonemeEvent(name, int(e.audio_position)))
            i += 1
        return 0  # 0: go on synthesising

    cb = _CALLBACK(collect)
    with _lock:
        _set_voice(lib, voice)
        if _state["phonemes_since_synth"]:
            _flush(lib)
        wpm = NORMAL_WPM if rate is None else int(round(NORMAL_WPM * float(rate)))
        lib.espeak_SetParameter(_PARAMETER_RATE, min(max(wpm, MIN_WPM), MAX_WPM), 0)
        lib.espeak_SetSynthCallback(cb)
        buf = ctypes.create_string_buffer(data)
        err = lib.espeak_Synth(buf, len(data) + 1, 0, _POS_CHARACTER, 0, _CHARS_UTF8, None, None)
        lib.espeak_Synchronize()
        lib.espeak_SetParameter(_PARAMETER_RATE, NORMAL_WPM, 0)
    if err != _EE_OK:
        raise LipcapError(f"espeak-ng could not speak the text (error {err})")
    samples = np.concatenate(chunks).astype(np.int16) if chunks else np.zeros(0, np.int16)
    return samples, sample_rate, events


def _flush(lib) -> None:
    """Synthesise a silent clause and drop it.

    After some tens of ``espeak_TextToPhonemes`` calls, espeak-ng 1.51
    swallows the first word of the next synthesis (sound and events); one
    throw-away clause in between restores it.
    """
    keep = _CALLBACK(lambda wav, n, ev: 0)
    lib.espeak_SetSynthCallback(keep)
    dot = ctypes.create_string_buffer(b".")
    lib.espeak_Synth(dot, 2, 0, _POS_CHARACTER, 0, _CHARS_UTF8, None, None)
    lib.espeak_Synchronize()
    _state["phonemes_since_synth"] = 0


def phonemes(word: str, *, voice: str = "en-us") -> list[str]:
    """espeak-ng's phoneme mnemonics of a word (or text), stress marks kept (``'aI``, ``,I``).

    Examples
    --------
    >>> phonemes("spy")                          # doctest: +SKIP
    ['s', 'p', "'aI"]
    """
    lib, _ = _lib()
    data = _utf8(word)
    out: list[str] = []
    with _lock:
        _set_voice(lib, voice)
        buf = ctypes.create_string_buffer(data)
        ptr = ctypes.c_void_p(ctypes.addressof(buf))
        # separator ' ' between phonemes (bits 8-23 of phonememode); ASCII mnemonics (bit 1 clear)
        mode = ord(" ") << 8
        _state["phonemes_since_synth"] += 1
        for _ in range(len(data) + 1):  # each call reads one clause and moves the pointer on
            if not ptr.value:
                break
            got = lib.espeak_TextToPhonemes(ctypes.byref(ptr), _CHARS_UTF8, mode)
            if got:
                out.extend(got.decode("utf-8", "replace").split())
    return out


def _lookup(mnemonic: str) -> tuple[str, ...] | None:
    if mnemonic.startswith("_"):
        return ("pau",)
    for k in range(len(mnemonic), 0, -1):
        hit = ESPEAK_TO_TIMIT.get(mnemonic[:k])
        if hit is not None:
            return hit
    return None


def to_timit(mnemonic: str) -> tuple[str, ...]:
    """The project's labels of one espeak-ng mnemonic (stress marks ignored); ``()`` for none.

    A mnemonic that neither the table nor any prefix of it knows gives
    ``()`` (it is dropped) rather than an error: espeak-ng's phoneme
    inventory is not fixed across versions.
    """
    return _lookup(mnemonic.lstrip("',%=")) or ()


def stressed_timit(mnemonics) -> list[tuple[str, int]]:
    """``(label, stress)`` pairs of espeak-ng mnemonics, as :func:`lipcap.lexicon.pronounce_stressed` gives them.

    A vowel marked ``'`` has stress 1, ``,`` stress 2, others 0;
    consonants -1. Pauses are dropped.
    """
    out: list[tuple[str, int]] = []
    for m in mnemonics:
        stress = 1 if m.startswith("'") else 2 if m.startswith(",") else 0
        for lab in to_timit(m):
            if lab == "pau":
                continue
            if lab in _VOWEL_LABELS:
                # the lexicon's notation: full vowels with stress, reduced ones as unstressed ah/ih/er
                base = {"ax": "ah", "ix": "ih", "axr": "er"}.get(lab, lab)
                out.append((base, stress))
                stress = 0  # the second half of an r-coloured diphthong is unstressed
            else:
                out.append((lab, -1))
    return out
