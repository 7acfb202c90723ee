"""The sample corpus: TIMIT-like read sentences written for lipcap.

``sample_rigs/corpus.txt`` holds one sentence a line (``id<TAB>text``);
together they contain every phone of the TIMIT set once realised by
:func:`lipcap.lexicon.text_to_phones` (``h#`` comes from the sentence edges),
so any few minutes of the synthetic talker exercise the whole phone set.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipcap.errors import LipcapError

__all__ = ["CORPUS_PATH", "CorpusSentence", "load_corpus", "sentence_order"]

CORPUS_PATH = Path(__file__).with_name("corpus.txt")


@dataclass(frozen=True)
class CorpusSentence:
    id: str
    text: str


@functools.lru_cache(maxsize=None)
def load_corpus(path: str | None = None) -> tuple[CorpusSentence, ...]:
    """The corpus sentences, in file order.

    Raises
    ------
    LipcapError
        Naming the file and line of a malformed or duplicated entry.
    """
    p = Path(path) if path else CORPUS_PATH
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except OSError as e:
        raise LipcapError(f"{p}: cannot read the corpus ({e.strerror})") from None
    out, seen = [], set()
    for i, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split("\t", 1)
        if len(parts) != 2 or not parts[0].strip() or not parts[1].strip():
            raise LipcapError(f"{p}: line {i}: expected 'id<TAB>text'")
        sid = parts[0].strip()
        if sid in seen:
            raise LipcapError(f"{p}: line {i}: duplicate sentence id {sid!r}")
        seen.add(sid)
        out.append(CorpusSentence(sid, parts[1].strip()))
    if not out:
        raise LipcapError(f"{p}: the corpus holds no sentences")
    return tuple(out)


def sentence_order(n: int, *, seed: int = 0, corpus=None) -> list[CorpusSentence]:
    """``n`` sentences for a recording: seeded shuffles of the corpus, one pass after another.

    Every sentence is read once before any is read again, as in a
    recording session; the seed decides the order.
    """
    corpus = load_corpus() if corpus is None else corpus
    rng = np.random.default_rng([int(seed), 7919])
    out: list[CorpusSentence] = []
    while len(out) < n:
        out.extend(corpus[i] for i in rng.permutation(len(corpus)))
    return out[:n]
