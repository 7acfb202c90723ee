import pytest
from hypothesis import given, settings, strategies as st
from fuzzing import examples  # noqa: E402

from lipcap import LipcapError
from lipcap.phones import (FOLD_39, PHONES, Phone, fold39, normalise_phone, read_labels, read_phn,
                           read_textgrid, write_phn, write_textgrid)


def test_phone_set_and_folding():
    assert len(PHONES) == 61 and len(set(PHONES)) == 61
    assert len({v for v in FOLD_39.values() if v}) == 39
    assert fold39("ax-h") == "ah" and fold39("bcl") == "sil" and fold39("q") is None
    assert normalise_phone("AH0") == "ah" and normalise_phone("zz") is None
    with pytest.raises(LipcapError, match="unknown phone"):
        fold39("xx")


labels = st.lists(st.tuples(st.integers(80, 4000), st.sampled_from(PHONES)), min_size=1, max_size=30)


@settings(max_examples=examples(30), deadline=None)
@given(labels)
def test_phn_and_textgrid_round_trip(tmp_path_factory, items):
    d = tmp_path_factory.mktemp("ph")
    t, phones = 0, []
    for dur, lab in items:
        phones.append(Phone(t / 16000, (t + dur) / 16000, lab))
        t += dur
    write_phn(d / "a.phn", phones)
    assert read_phn(d / "a.phn") == phones
    write_textgrid(d / "a.TextGrid", phones)
    back = read_labels(d / "a.TextGrid")
    assert [p.label for p in back] == [p.label for p in phones]
    assert all(abs(a.start - b.start) < 1e-9 and abs(a.end - b.end) < 1e-9 for a, b in zip(back, phones))


@pytest.mark.parametrize("text, match", [
    ("0 100 h#\n100 200 xyz\n", r"a.phn:2: unknown phone 'xyz'"),
    ("0 100 h#\n100 x m\n", r"a.phn:2: start and end must be integer"),
    ("0 100 h#\n100 200\n", r"a.phn:2: expected 'start end phone'"),
    ("0 100 h#\n50 200 m\n", r"a.phn:2: starts at sample 50, before the previous"),
    ("100 100 h#\n", r"a.phn:1: end sample 100 is not after"),
    ("\n\n", r"a.phn: empty utterance"),
])
def test_malformed_phn_gives_one_line_error(tmp_path, text, match):
    (tmp_path / "a.phn").write_text(text)
    with pytest.raises(LipcapError, match=match) as e:
        read_phn(tmp_path / "a.phn")
    assert "\n" not in str(e.value)


def test_malformed_textgrid(tmp_path):
    p = tmp_path / "bad.TextGrid"
    p.write_text('File type = "ooTextFile"\nObject class = "TextGrid"\nxmin = 0\nxmax = oops\n')
    with pytest.raises(LipcapError, match="malformed TextGrid"):
        read_textgrid(p)
    write_textgrid(tmp_path / "ok.TextGrid", [Phone(0, 0.1, "h#"), Phone(0.1, 0.2, "m")])
    txt = (tmp_path / "ok.TextGrid").read_text().replace('"m"', '"zzz"')
    p.write_text(txt)
    with pytest.raises(LipcapError, match=r"interval 2 .*unknown phone 'zzz'"):
        read_textgrid(p)
    with pytest.raises(LipcapError, match="file not found"):
        read_textgrid(tmp_path / "none.TextGrid")
