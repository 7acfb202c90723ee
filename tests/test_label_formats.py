"""Label input from Praat and the Montreal Forced Aligner: phones tiers, speakers, ``spn``, ARPAbet and IPA."""

import re
import sys
import unicodedata
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from fuzzing import examples  # noqa: E402
from praatio import textgrid as ptg

sys.path.insert(0, str(Path(__file__).parent))
from talkers import make_talker  # noqa: E402

import lipcap.ipa  # noqa: E402
from lipcap.cli import main  # noqa: E402
from lipcap.errors import LipcapError  # noqa: E402
from lipcap.ipa import IPA_TABLE, ipa_phone, ipa_to_phones  # noqa: E402
from lipcap.meshseq import MeshSequence  # noqa: E402
from lipcap.phones import LABEL_SET, PHONE_SET, UNKNOWN, normalise_phone, read_labels, read_phn, read_textgrid  # noqa: E402

# One utterance "hello <unk> world" as MFA's english_us_arpa aligns it: silence as empty
# intervals (the gaps), MFA 1's sil/sp, the unknown word as spn, ARPAbet with stress.
WORDS = [(0.1, 0.5, "hello"), (0.55, 0.9, "<unk>"), (0.9, 1.3, "world")]
PHONES_ARPA = [(0.1, 0.18, "HH"), (0.18, 0.25, "AH0"), (0.25, 0.33, "L"), (0.33, 0.5, "OW1"), (0.5, 0.55, "sp"),
               (0.55, 0.9, "spn"), (0.9, 1.0, "W"), (1.0, 1.1, "ER1"), (1.1, 1.2, "L"), (1.2, 1.3, "D"),
               (1.3, 1.4, "sil")]
EXPECTED_ARPA = ["pau", "hh", "ah", "l", "ow", "pau", UNKNOWN, "w", "er", "l", "d", "pau", "pau"]
XMAX = 1.5
# "butter church" as english_mfa aligns it, in IPA.
PHONES_IPA = [(0.1, 0.16, "b"), (0.16, 0.25, "ʌ"), (0.25, 0.29, "ɾ"), (0.29, 0.4, "ɚ"), (0.45, 0.55, "tʃ"),
              (0.55, 0.7, "ɝ"), (0.7, 0.8, "tʃ"), (0.8, 0.9, "cʰ"), (0.9, 1.0, "aj")]
EXPECTED_IPA = ["pau", "b", "ah", "dx", "er", "pau", "ch", "er", "ch", "k", "ay", "pau"]


def _mfa_textgrid(path, tiers, xmax=XMAX):
    """A TextGrid written as MFA writes them (praatio, long format, gaps as empty intervals)."""
    tg = ptg.Textgrid()
    for name, entries in tiers.items():
        tg.addTier(ptg.IntervalTier(name, entries, 0.0, xmax))
    tg.save(str(path), format="long_textgrid", includeBlankSpaces=True)
    return path


def _one_line_error(fn, *args, **kw):
    with pytest.raises(LipcapError) as e:
        fn(*args, **kw)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_mfa_arpabet_textgrid_reads_the_phones_tier_with_silence_spn_and_stress(tmp_path):
    p = _mfa_textgrid(tmp_path / "u.TextGrid", {"words": WORDS, "phones": PHONES_ARPA})
    phones = read_labels(p)
    assert [x.label for x in phones] == EXPECTED_ARPA
    spn = phones[EXPECTED_ARPA.index(UNKNOWN)]
    assert (spn.start, spn.end) == pytest.approx((0.55, 0.9))
    assert phones[0].start == 0.0 and phones[-1].end == pytest.approx(XMAX)  # the empty edges kept as silence


def test_words_tier_is_never_read_as_phones_with_or_without_a_speaker_prefix(tmp_path):
    # before: with a speaker prefix the first tier, the words, was read: "unknown phone 'hello'"
    p = _mfa_textgrid(tmp_path / "one.TextGrid", {"spk1 - words": WORDS, "spk1 - phones": PHONES_ARPA})
    assert [x.label for x in read_textgrid(p)] == EXPECTED_ARPA
    q = _mfa_textgrid(tmp_path / "words.TextGrid", {"words": WORDS, "spk1 - words": WORDS})
    msg = _one_line_error(read_textgrid, q)
    assert str(q) in msg and "no phones tier, only words" in msg and "tier=NAME" in msg and "hello" not in msg
    # chosen by hand, a words tier is refused with the hint, not read
    msg = _one_line_error(read_textgrid, p, tier="spk1 - words")
    assert "unknown phone 'hello'" in msg and "a words tier" in msg and "interval 2" in msg


def _two_speakers(path):
    spk2 = [(0.1, 0.2, "B"), (0.2, 0.4, "AA1"), (0.4, 0.5, "M"), (0.5, 0.7, "UW1")]
    return _mfa_textgrid(path, {"spk1 - words": WORDS, "spk1 - phones": PHONES_ARPA,
                                "spk2 - words": [(0.1, 0.7, "bamboo")], "spk2 - phones": spk2}), spk2


def test_two_speakers_phone_tiers_need_a_tier_and_the_error_lists_them(tmp_path):
    p, spk2 = _two_speakers(tmp_path / "two.TextGrid")
    msg = _one_line_error(read_textgrid, p)
    assert str(p) in msg and "'spk1 - phones'" in msg and "'spk2 - phones'" in msg and "tier=NAME" in msg
    assert "words" not in msg
    got = read_textgrid(p, tier="spk2 - phones")
    assert [x.label for x in got] == ["pau", "b", "aa", "m", "uw", "pau"]
    np.testing.assert_allclose([(x.start, x.end) for x in got[1:-1]], [(a, b) for a, b, _ in spk2])
    assert got[1].start == pytest.approx(0.1) and got[-1].end == pytest.approx(XMAX)
    assert "no interval tier named 'spk3 - phones'" in _one_line_error(read_textgrid, p, tier="spk3 - phones")


def test_tier_on_a_phn_file_is_an_error(tmp_path):
    p = tmp_path / "u.phn"
    p.write_text("0 1600 h#\n1600 3200 aa\n")
    assert [x.label for x in read_labels(p)] == ["h#", "aa"]
    assert "only in a TextGrid" in _one_line_error(read_labels, p, tier="phones")


def test_mfa_ipa_textgrid_reads_as_arpabet(tmp_path):
    p = _mfa_textgrid(tmp_path / "ipa.TextGrid", {"words": [(0.1, 0.4, "butter"), (0.45, 0.8, "church")],
                                                 "phones": PHONES_IPA})
    assert [x.label for x in read_textgrid(p)] == EXPECTED_IPA


def test_unknown_ipa_symbol_is_a_one_line_error_naming_it(tmp_path):
    bad = list(PHONES_IPA)
    bad[3] = (0.29, 0.4, "ʘ")  # a click: no English phone
    p = _mfa_textgrid(tmp_path / "bad.TextGrid", {"phones": bad})
    msg = _one_line_error(read_textgrid, p)
    assert str(p) in msg and "interval 5" in msg and "unknown IPA symbol 'ʘ'" in msg and "U+0298" in msg
    q = tmp_path / "bad.phn"
    q.write_text("0 1600 h#\n1600 3200 ɑ˞\n", encoding="utf-8")  # each symbol known, not the pair
    msg = _one_line_error(read_phn, q)
    assert f"{q}:2:" in msg and "unknown IPA phone 'ɑ˞'" in msg


@pytest.mark.parametrize("ipa, expected", [
    ("tʃɝtʃ", "ch er ch"),          # church
    ("dʒʌdʒ", "jh ah jh"),          # judge
    ("θɪŋ", "th ih ng"),            # thing
    ("bʌɾɚ", "b ah dx er"),         # butter
    ("ˈbʌʔn̩", "b ah q en"),         # button, with a glottal stop and syllabic n
    ("pʰɹaɪs", "p r ay s"),          # price
    ("ˈbɑɾɫ̩", "b aa dx el"),        # bottle
    ("ˈmɛʒɚ", "m eh zh er"),        # measure
    ("əˈbaʊt", "ah b aw t"),         # about
    ("ɡoʊt", "g ow t"),             # goat
    ("t͡ʃɔɪs", "ch oy s"),           # choice, with a tie bar
    ("jɛs", "y eh s"),              # yes
    ("ð ə", "dh ah"),               # the, phones spaced
    ("spɑː", "s p aa"),             # spa, with a length mark
])
def test_ipa_transcriptions_of_real_words(ipa, expected):
    assert ipa_to_phones(ipa) == expected.split()


@pytest.mark.parametrize("label, expected", [
    ("aj", "ay"), ("aw", "aw"), ("ej", "ey"), ("ow", "ow"), ("ɔj", "oy"), ("əw", "ow"),  # MFA's glide spellings
    ("cʰ", "k"), ("c", "k"), ("ɟ", "g"), ("kʰ", "k"), ("tʰ", "t"), ("pʷ", "p"), ("mʲ", "m"),
    ("ɫ", "l"), ("ɫ̩", "el"), ("ʔ", "q"), ("ɾ", "dx"), ("ɾ̃", "nx"), ("n̩", "en"), ("m̩", "em"),
    ("ɐ", "ah"), ("ɒ", "aa"), ("ɑː", "aa"), ("a", "ae"), ("aː", "aa"), ("iː", "iy"), ("ʉː", "uw"),
    ("d̪", "dh"), ("t̪", "th"), ("ɲ", "n"), ("ʎ", "l"), ("ç", "hh"), ("ɹ", "r"), ("j", "y"),
    ("ə", "ah"), ("ɚ", "er"), ("ɜː", "er"), ("tʃ", "ch"), ("dʒ", "jh"), ("ʧ", "ch"),
    # tie bars; length and nasality read past, the syllabic mark kept longest
    ("t͡ʃ", "ch"), ("d͜ʒ", "jh"), ("oː", "ow"), ("eː", "ey"), ("ãː", "aa"), ("n̩ː", "en"),
])
def test_mfa_ipa_interval_labels(label, expected):
    assert ipa_phone(label) == expected
    assert normalise_phone(label) == expected


def test_ipa_docstring_table_is_the_table_read():
    rows = re.findall(r"^(\S+)\s+([a-z]+)\s{2,}\S", lipcap.ipa.__doc__, flags=re.MULTILINE)
    rows = [(a, b) for a, b in rows if not a.startswith("=") and a != "IPA"]
    assert len(rows) >= 60
    for ipa, label in rows:
        assert ipa_phone(ipa) == label, ipa
    doc = unicodedata.normalize("NFD", lipcap.ipa.__doc__)
    assert [k for k in IPA_TABLE if k not in doc] == []  # every spelling read is documented
    assert set(IPA_TABLE.values()) <= PHONE_SET


def test_docs_ipa_table_is_the_table_read():
    doc = (Path(__file__).parent.parent / "docs" / "synthesis.md").read_text(encoding="utf-8")
    section = doc.split("| label | IPA read as it |", 1)[1].split("\n\n", 1)[0]
    rows = [r.strip().strip("|").split("|") for r in section.splitlines()[2:]]
    assert len(rows) >= 15
    seen = set()
    for labels, ipa in rows:
        tokens = re.sub(r"\([^)]*\)", " ", ipa).replace(",", " ").split()
        for t in tokens:
            assert ipa_phone(t) in labels.split(), (t, labels)
            seen.add(unicodedata.normalize("NFD", t).replace("\u030d", "\u0329"))  # ŋ̍ is ŋ̩
    assert set(IPA_TABLE) <= seen  # every spelling read is documented


# -- spn bridged in synthesis, --tier through the CLI (a small model: 12 sentences, 40 states) --


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    mm = pytest.importorskip("manifold.model")
    d = tmp_path_factory.mktemp("labelformats")
    train = make_talker(d / "train", seed=11, n_sentences=12)
    mm.ManifoldModel(mm.ManifoldOptions().with_values({"pca.n_components": 12, "states.n_states": 40})).fit(train).save(d / "model")
    return d, d / "model"


def test_spn_is_bridged_no_target_inside_and_frames_across_it(model, capsys):
    d, m = model
    p = _mfa_textgrid(d / "spn.TextGrid", {"words": WORDS, "phones": PHONES_ARPA})
    out = d / "spn_out"
    assert main(["synth", str(m), "--textgrid", str(p), "-o", str(out), "--json"]) == 0
    capsys.readouterr()
    seq = MeshSequence(out)
    assert seq.n_frames == int(round(XMAX * 60))
    tf = np.asarray(seq.meta["synthesis"]["target_frames"])
    a, b = 0.55 * 60, 0.9 * 60
    assert tf.size > 0 and not np.any((tf >= a) & (tf <= b))  # no target inside the spn interval
    assert np.any(tf < a) and np.any(tf > b)  # targets on both sides: the path bridges it
    assert UNKNOWN not in seq.meta["synthesis"]["target_phones"]
    v = np.asarray(seq.vertices[int(a):int(b) + 1])
    assert v.shape[0] == int(b) - int(a) + 1 and np.isfinite(v).all()
    assert [x.label for x in seq.phones(seq.sentences[0].id)] == EXPECTED_ARPA  # the segment kept in the labels


def test_only_unknown_segments_is_a_one_line_error(model, capsys):
    d, m = model
    p = _mfa_textgrid(d / "allspn.TextGrid", {"phones": [(0.0, 0.5, "spn")]}, xmax=0.5)
    assert main(["synth", str(m), "--textgrid", str(p), "-o", str(d / "never_spn")]) != 0
    err = capsys.readouterr().err.strip()
    assert "no phone to aim at" in err and "spn" in err and "\n" not in err
    assert not (d / "never_spn").exists()


def test_tier_option_chooses_a_speaker_through_the_cli(model, capsys):
    d, m = model
    p, _ = _two_speakers(d / "two.TextGrid")
    out = d / "spk2_out"
    assert main(["synth", str(m), "--textgrid", str(p), "--tier", "spk2 - phones", "-o", str(out), "--json"]) == 0
    capsys.readouterr()
    seq = MeshSequence(out)
    assert [x.label for x in seq.phones(seq.sentences[0].id)] == ["pau", "b", "aa", "m", "uw", "pau"]
    assert seq.n_frames == int(round(XMAX * 60))
    # without --tier: the one-line error listing the speakers' tiers, nothing written
    assert main(["synth", str(m), "--textgrid", str(p), "-o", str(d / "never_tier")]) != 0
    err = capsys.readouterr().err.strip()
    assert "'spk1 - phones'" in err and "'spk2 - phones'" in err and "\n" not in err
    assert not (d / "never_tier").exists()
    # --tier with another input
    q = d / "u.phn"
    q.write_text("0 1600 h#\n1600 3200 aa\n3200 4800 h#\n")
    assert main(["synth", str(m), "--phn", str(q), "--tier", "phones", "-o", str(d / "never_tier2")]) != 0
    assert "--tier" in capsys.readouterr().err


# -- property tests: a result or the project's own error --

_IPA_CHARS = sorted(set("".join(IPA_TABLE)) | set("ʰʷʲːˑˈˌ.\u0361\u0303\u0329\u030d\u032a\u0325ʘxq g0AH"))


@settings(max_examples=examples(300), deadline=None)
@given(st.text(alphabet=st.sampled_from(_IPA_CHARS), max_size=12) | st.text(max_size=8))
def test_ipa_strings_give_phones_or_a_lipcap_error(text):
    try:
        out = ipa_to_phones(text)
    except LipcapError as e:
        assert "\n" not in str(e)
    else:
        assert all(x in PHONE_SET for x in out)
    got = normalise_phone(text)  # never raises
    assert got is None or got in LABEL_SET


_KNOWN_LABELS = st.sampled_from(["", "sil", "sp", "spn", "AH0", "IY1", "ER2", "tʃ", "aj", "cʰ", "ɑː", "b", "h#", "n̩"])
_LABELS = st.one_of(_KNOWN_LABELS, _KNOWN_LABELS, _KNOWN_LABELS, st.sampled_from(["HELLO", "ʘ", "ɑ˞", "xx", "<unk>"]),
                    st.text(max_size=4))
_NAMES = st.one_of(
    st.sampled_from(["phones", "words", "phone", "spk1 - phones", "spk2 - phones", "spk1 - words", "Phones", " - "]),
    st.tuples(st.text(max_size=6), st.sampled_from(["phones", "words", "x"])).map(" - ".join),
    st.text(max_size=10),
)


@st.composite
def _textgrids(draw):
    tiers = {}
    for _ in range(draw(st.integers(1, 4))):
        t, entries = 0.0, []
        for dur, lab in draw(st.lists(st.tuples(st.integers(1, 30), _LABELS), max_size=6)):
            if lab.strip():
                entries.append((round(t, 3), round(t + dur / 100, 3), lab))
            t += dur / 100
        tiers[draw(_NAMES)] = entries
    return tiers, draw(st.none() | st.sampled_from(sorted(tiers)) | _NAMES)


@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(_textgrids())
def test_textgrids_with_random_tiers_and_labels_give_phones_or_a_lipcap_error(tmp_path, case):
    tiers, tier = case
    p = tmp_path / "r.TextGrid"
    try:
        _mfa_textgrid(p, tiers, xmax=2.0)
    except Exception:  # noqa: BLE001 - praatio refuses to write some of them; then there is no file to read
        return
    try:
        phones = read_textgrid(p, tier)
    except LipcapError as e:
        assert "\n" not in str(e) and str(p) in str(e)
        return
    assert phones and all(x.label in LABEL_SET for x in phones)
    kinds = [n.rsplit(" - ", 1)[-1].strip().lower() for n in tiers]
    if tier is None:  # read without a name: never a words tier, never one of several speakers' phones
        assert any(k not in ("words", "word", "wrd", "orthography") for k in kinds)
        assert sum(k in ("phones", "phone", "phn", "phonemes") for k in kinds) <= 1
