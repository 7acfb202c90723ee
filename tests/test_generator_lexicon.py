"""Lexicon, TIMIT-style phone realisation, durations and the corpus's phone coverage."""

import numpy as np
import pytest

import lipcap.lexicon as lexicon
from lipcap.durations import MEAN_DURATION_S, phone_durations
from lipcap.errors import LipcapError
from lipcap.lexicon import load_lexicon, pronounce, text_to_phones
from lipcap.phones import PHONE_SET, PHONES, check_phones
from sample_rigs.corpus import load_corpus, sentence_order


def test_pronounce_gives_timit_symbols_with_reduced_vowels():
    assert pronounce("about") == ["ax", "b", "aw", "t"]
    assert pronounce("Measure") == ["m", "eh", "zh", "axr"]
    assert pronounce("boy") == ["b", "oy"]


def test_unknown_word_is_a_one_line_error_naming_it(monkeypatch):
    monkeypatch.setattr(lexicon, "_cmudict", lambda: None)
    monkeypatch.setattr("lipcap.espeak._library", lambda: None)  # no pronunciation fallback
    with pytest.raises(LipcapError, match="'zyxqu'") as e:
        text_to_phones("the zyxqu sat")
    assert "\n" not in str(e.value)


def test_cmudict_is_used_as_a_fallback_when_present(monkeypatch):
    monkeypatch.setattr(lexicon, "_cmudict", lambda: {"zyxqu": [["Z", "IH1", "K", "S", "K", "UW0"]]})
    assert pronounce("zyxqu") == ["z", "ih", "k", "s", "k", "uw"]


def test_stops_split_into_closure_and_release_and_flap_between_vowels():
    assert text_to_phones("a bit") == ["ax", "bcl", "b", "ih", "tcl", "t"]
    assert text_to_phones("butter")[:4] == ["bcl", "b", "ah", "dx"]
    assert "pau" in text_to_phones("after the storm, the fishermen")
    assert text_to_phones("judge") == ["dcl", "jh", "ah", "dcl", "jh"]


def test_every_lexicon_phone_is_in_the_phone_set():
    lex = load_lexicon()
    assert len(lex) >= 600
    for word, pron in lex.items():
        assert pron and all(p in PHONE_SET for p, _ in pron), word


def test_malformed_lexicon_lines_name_the_file_and_line(tmp_path):
    p = tmp_path / "lex.txt"
    p.write_text("hello  HH AH0 L OW1\nworld  W ER1 L DD\n")
    with pytest.raises(LipcapError, match=r"lex.txt: line 2: unknown phone 'DD'"):
        load_lexicon(str(p))
    p.write_text("lonely\n")
    with pytest.raises(LipcapError, match="line 1"):
        load_lexicon(str(p))


def test_corpus_realises_every_timit_phone():
    seen = {"h#"}  # sentence edges
    for s in load_corpus():
        seen.update(text_to_phones(s.text))
    assert seen == set(PHONES), set(PHONES) - seen


def test_sentence_order_reads_each_sentence_before_repeating_and_depends_on_seed():
    corpus = load_corpus()
    a = sentence_order(len(corpus), seed=1)
    assert sorted(s.id for s in a) == sorted(s.id for s in corpus)
    b = sentence_order(len(corpus), seed=2)
    assert [s.id for s in a] != [s.id for s in b]
    assert [s.id for s in a] == [s.id for s in sentence_order(len(corpus), seed=1)]


def test_mean_durations_are_deterministic_contiguous_and_scale_with_rate():
    labels = text_to_phones("the young boy pushed his bright blue wagon")
    d1 = phone_durations(labels)
    check_phones(d1)
    assert d1 == phone_durations(labels)
    assert all(a.end == pytest.approx(b.start) for a, b in zip(d1, d1[1:]))
    d2 = phone_durations(labels, rate=2.0)
    assert d2[-1].end == pytest.approx(d1[-1].end / 2.0, rel=0.02)
    assert d1[0].end - d1[0].start == pytest.approx(MEAN_DURATION_S[labels[0]])


def test_random_durations_vary_around_the_class_means():
    labels = ["aa", "s", "t"] * 400
    rng = np.random.default_rng(0)
    d = phone_durations(labels, rng=rng)
    for lab in ("aa", "s", "t"):
        durs = np.array([p.end - p.start for p in d if p.label == lab])
        assert durs.std() > 0.1 * durs.mean()
        # final lengthening touches only the last phone; the mean is preserved within 6 %
        assert durs.mean() == pytest.approx(MEAN_DURATION_S[lab], rel=0.06)


def test_durations_reject_unknown_phones_and_bad_rates():
    with pytest.raises(LipcapError, match="phone 2"):
        phone_durations(["aa", "xx"])
    with pytest.raises(LipcapError, match="rate"):
        phone_durations(["aa"], rate=0)
