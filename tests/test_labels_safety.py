"""Phone labels, text and speaking rate from the user: one-line errors or a stated reading, never a crash.

Covers the ``.phn`` and TextGrid readers, the text front end (numbers and
symbols read as words), ``--rate``, and the streamed output of ``lipcap synth``.
"""

import functools
import math
import os
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from fuzzing import examples  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))

from lipcap.cli import main  # noqa: E402
from lipcap.durations import MAX_RATE, MIN_RATE, phone_durations  # noqa: E402
from lipcap.errors import LipcapError  # noqa: E402
from lipcap.lexicon import normalise_text, text_to_phones  # noqa: E402
from lipcap.phones import (MAX_DURATION_S, PHONES, Phone, check_phones, read_labels, read_phn,  # noqa: E402
                           read_textgrid, write_textgrid)
from synthesis.inputs import MAX_TEXT_CHARS, phones_from_text  # noqa: E402


def _one_line_error(fn, *args, **kw) -> str:
    with pytest.raises(LipcapError) as e:
        fn(*args, **kw)
    msg = str(e.value)
    assert "\n" not in msg and len(msg) < 400
    return msg


# -- .phn ----------------------------------------------------------------------------------

@pytest.mark.parametrize("text, where, says", [
    ("-100 200 h#\n", ":1:", "negative sample number"),
    ("0 100 h#\n100 -5 aa\n", ":2:", "negative sample number"),
    ("0 100 h#\n300 200 aa\n", ":2:", "end sample 200 is not after start sample 300"),
    ("0 100 h#\n100 300 aa\n250 400 m\n", ":3:", "starts at sample 250, before the previous phone ends at 300"),
    ("0 100 h#\n400 500 aa\n200 300 m\n", ":3:", "overlapping or unordered"),
    ("0 1.5 h#\n", ":1:", "integer sample numbers"),
    ("0 1e3 h#\n", ":1:", "integer sample numbers"),
    ("0 1_000 h#\n", ":1:", "integer sample numbers"),  # Python's int() would take it
    ("0 \u0661\u0660\u0660 h#\n", ":1:", "integer sample numbers"),  # Arabic-Indic digits: int() would take them
    ("0 " + "9" * 5000 + " h#\n", ":1:", "integer sample numbers"),  # int() of 5,000 digits raises ValueError
    ("0 100 h#\n100 16000000000 aa\n", ":2:", "past the longest utterance"),
])
def test_malformed_phn_is_a_one_line_error_naming_file_and_line(tmp_path, text, where, says):
    p = tmp_path / "u.phn"
    p.write_text(text, encoding="utf-8")
    msg = _one_line_error(read_phn, p)
    assert f"{p}{where}" in msg and says in msg


def test_phn_ending_at_sample_16e9_is_refused_by_the_cli_without_memory_error(tmp_path, capsys):
    p = tmp_path / "long.phn"
    p.write_text("0 1600 h#\n1600 16000000000 aa\n")
    rc = main(["synth", str(tmp_path / "model"), "--phn", str(p), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and err.startswith("lipcap: error:") and "\n" not in err
    assert f"{p}:2:" in err and "longest utterance" in err
    assert not (tmp_path / "out").exists()


def test_phn_of_just_under_the_cap_is_read(tmp_path):
    end = int(MAX_DURATION_S * 16000)
    (tmp_path / "u.phn").write_text(f"0 {end} h#\n")
    assert read_phn(tmp_path / "u.phn") == [Phone(0.0, MAX_DURATION_S, "h#")]


@pytest.mark.parametrize("content, says", [
    (b"", "empty utterance"),
    (b"\n \n\t\n", "empty utterance"),
    (bytes(range(256)) * 4, "not a text file"),
    (b"0 100 h#\n\x00\x01\x02\n", "binary data"),
    (b"\xff\xfe\x00\x00garbage", "not a text file"),
])
def test_empty_or_binary_phn_is_a_one_line_error_naming_the_file(tmp_path, content, says):
    p = tmp_path / "u.phn"
    p.write_bytes(content)
    msg = _one_line_error(read_phn, p)
    assert str(p) in msg and says in msg


def test_missing_phn_and_a_folder_are_one_line_errors(tmp_path):
    assert "file not found" in _one_line_error(read_phn, tmp_path / "none.phn")
    (tmp_path / "d.phn").mkdir()
    msg = _one_line_error(read_phn, tmp_path / "d.phn")
    assert "not a file" in msg and str(tmp_path / "d.phn") in msg


def test_oversized_label_file_is_refused_before_it_is_read(tmp_path):
    p = tmp_path / "huge.phn"
    with open(p, "wb") as f:  # sparse: no 100 MB written
        f.truncate(100 * 2**20)
    msg = _one_line_error(read_phn, p)
    assert str(p) in msg and "larger than any label file" in msg
    q = tmp_path / "huge.TextGrid"
    os.rename(p, q)
    assert "larger than any label file" in _one_line_error(read_textgrid, q)


def test_long_junk_line_is_shortened_in_the_message(tmp_path):
    p = tmp_path / "u.phn"
    p.write_text("x" * 10000 + " 1 2 3\n")
    msg = _one_line_error(read_phn, p)
    assert f"{p}:1:" in msg and len(msg) < 200 + len(str(p))


def test_check_phones_refuses_negative_non_finite_and_over_long_times():
    assert "negative time" in _one_line_error(check_phones, [Phone(-0.1, 0.2, "aa")], "src")
    assert "not finite" in _one_line_error(check_phones, [Phone(0.0, math.inf, "aa")], "src")
    assert "not finite" in _one_line_error(check_phones, [Phone(math.nan, 1.0, "aa")], "src")
    assert "longest utterance" in _one_line_error(check_phones, [Phone(0.0, MAX_DURATION_S + 1, "aa")], "src")


_tokens = st.one_of(
    st.integers(-10**12, 10**12).map(str),
    st.integers(0, 10**20).map(str),
    st.floats(allow_nan=True).map(str),
    st.sampled_from(PHONES + ("sil", "sp", "AH0", "xx", "", "#", "1_0", "+5")),
    st.text(max_size=8),
)
_phn_lines = st.lists(st.lists(_tokens, min_size=0, max_size=5).map(" ".join), max_size=12).map("\n".join)


@st.composite
def _phn_near_valid(draw):
    """Consecutive phones with small gaps; a gap or duration below zero makes them overlap or reverse."""
    t, out = draw(st.integers(-2, 3)), []
    for gap, dur, lab in draw(st.lists(st.tuples(st.integers(-2, 50), st.integers(-2, 3000),
                                                 st.sampled_from(PHONES + ("sil", "AH1", "xx"))), max_size=10)):
        out.append(f"{t + gap} {t + gap + dur} {lab}")
        t += gap + dur
    return "\n".join(out)


_phn_files = st.one_of(_phn_lines, _phn_near_valid())


def test_a_phn_gap_over_a_second_is_warned_naming_file_and_line(tmp_path, caplog):
    p = tmp_path / "gap.phn"
    p.write_text("0 3200 h#\n3200 4800 m\n4800 6400 ah\n" f"{6400 + 540 * 16000} {6400 + 540 * 16000 + 1600} m\n")
    with caplog.at_level("WARNING", logger="lipcap"):
        phones = read_phn(p)
    assert len(phones) == 4 and phones[3].start == pytest.approx(540.4)
    warned = [r for r in caplog.records if r.name == "lipcap" and r.levelname == "WARNING"]
    assert len(warned) == 1, warned
    msg = warned[0].getMessage()
    assert "\n" not in msg and msg.startswith(f"{p}:") and "unlabelled gap of 540.0 s before line 4" in msg, msg
    assert "read as silence" in msg


def test_phn_gaps_of_a_second_or_less_are_not_warned(tmp_path, caplog):
    p = tmp_path / "short.phn"
    p.write_text("0 3200 h#\n19200 20800 m\n20800 22400 h#\n")  # a gap of exactly 1.0 s
    with caplog.at_level("WARNING", logger="lipcap"):
        assert len(read_phn(p)) == 3
    assert not [r for r in caplog.records if r.name == "lipcap"]


def test_several_phn_gaps_give_one_warning_that_counts_them(tmp_path, caplog):
    p = tmp_path / "gaps.phn"
    p.write_text("32000 33600 h#\n64000 65600 m\n96000 97600 h#\n")  # 2 s from the start, then 1.9 s twice
    with caplog.at_level("WARNING", logger="lipcap"):
        read_phn(p)
    msgs = [r.getMessage() for r in caplog.records if r.name == "lipcap"]
    assert len(msgs) == 1 and "gap of 2.0 s before line 1" in msgs[0] and "and 2 more" in msgs[0], msgs


@settings(max_examples=examples(150), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(_phn_files.map(lambda s: s.encode("utf-8", "surrogatepass")), st.binary(max_size=200)))
def test_phn_reader_gives_phones_or_a_lipcap_error(tmp_path, data):
    p = tmp_path / "f.phn"
    p.write_bytes(data)
    try:
        phones = read_phn(p)
    except LipcapError as e:
        assert "\n" not in str(e) and str(p) in str(e)
        return
    assert check_phones(phones, "read") == phones


# -- TextGrid -----------------------------------------------------------------------------

def _valid_textgrid(path):
    write_textgrid(path, [Phone(0.0, 0.1, "h#"), Phone(0.1, 0.2, "m"), Phone(0.2, 0.35, "aa"), Phone(0.35, 0.5, "h#")])
    return path.read_text()


@pytest.mark.parametrize("edit, says", [
    (lambda t: t[: len(t) // 2], None),  # truncated mid-file
    (lambda t: t[: t.index("intervals [3]") + 30], None),  # truncated inside an interval
    (lambda t: t.replace("xmin = 0.1 ", "xmin = -0.1 ", 1), "negative time"),
    (lambda t: t.replace("xmin = 0.2 ", "xmin = 0.15 ", 1), "overlap"),
    (lambda t: t.replace("xmax = 0.2 ", "xmax = 0.05 ", 1), "cannot occur after its end"),
    (lambda t: t.replace('IntervalTier', 'TextTier'), "no interval tier"),
    (lambda t: "", "malformed TextGrid"),
    (lambda t: t.replace("xmax = 0.35 ", "xmax = nan ", 1), "malformed TextGrid"),
])
def test_malformed_textgrid_is_a_one_line_error_naming_the_file(tmp_path, edit, says):
    p = tmp_path / "u.TextGrid"
    p.write_text(edit(_valid_textgrid(p)))
    msg = _one_line_error(read_textgrid, p)
    assert str(p) in msg and "Traceback" not in msg
    if says:
        assert says in msg


def test_textgrid_negative_time_names_the_line(tmp_path):
    p = tmp_path / "u.TextGrid"
    t = _valid_textgrid(p)
    p.write_text(t.replace("xmin = 0.1 ", "xmin = -0.1 ", 1))
    line = t.splitlines().index(next(ln for ln in t.splitlines() if ln.strip() == "xmin = 0.1")) + 1
    assert f"{p}:{line}: negative time" in _one_line_error(read_labels, p)


def test_textgrid_with_a_narrow_header_range_is_read_without_praatio_output(tmp_path, capsys):
    p = tmp_path / "u.TextGrid"
    t = _valid_textgrid(p)
    p.write_text(t.replace("xmax = 0.5 ", "xmax = 0.4 ", 1))  # the file's range, narrower than its tier's
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_textgrid(p)[-1].end == pytest.approx(0.5)
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""  # praatio prints to stdout, which would corrupt --json output


def test_textgrid_missing_tier_is_a_one_line_error_listing_the_tiers(tmp_path):
    p = tmp_path / "u.TextGrid"
    _valid_textgrid(p)
    msg = _one_line_error(read_textgrid, p, tier="words")
    assert str(p) in msg and "no interval tier named 'words'" in msg and "'phones'" in msg
    assert "file not found" in _one_line_error(read_textgrid, tmp_path / "none.TextGrid")


@functools.lru_cache(maxsize=1)
def _template() -> str:
    with tempfile.TemporaryDirectory() as d:
        return _valid_textgrid(Path(d) / "t.TextGrid")


@st.composite
def _mutated_textgrid(draw):
    lines = _template().splitlines()
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(("delete", "duplicate", "swap", "number", "text", "truncate", "junk")))
        i = draw(st.integers(0, len(lines) - 1))
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "number":
            num = draw(st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                                 st.integers(-10**6, 10**6).map(str), st.sampled_from(["", "-", "1e999", "0x10"])))
            key = lines[i].split("=")[0] if "=" in lines[i] else lines[i]
            lines[i] = f"{key}= {num} "
        elif op == "text":
            lines[i] = lines[i] + draw(st.text(max_size=10))
        elif op == "truncate":
            lines = lines[:i]
        else:
            lines.insert(i, draw(st.text(max_size=30)))
        if not lines:
            break
    return "\n".join(lines)


@settings(max_examples=examples(150), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(_mutated_textgrid())
def test_textgrid_reader_gives_phones_or_a_lipcap_error(tmp_path, text):
    p = tmp_path / "f.TextGrid"
    p.write_bytes(text.encode("utf-8", "surrogatepass"))
    try:
        phones = read_textgrid(p)
    except LipcapError as e:
        assert "\n" not in str(e) and str(p) in str(e)
        return
    assert check_phones(phones, "read") == phones and all(x.start >= 0 for x in phones)


# -- text ----------------------------------------------------------------------------------

@pytest.mark.parametrize("text, words", [
    ("call 911 now", "call nine one one now"),
    ("7 apples", "seven apples"),
    ("25 apples", "twenty five apples"),
    ("40 apples", "forty apples"),
    ("14 apples", "fourteen apples"),
    ("07 apples", "zero seven apples"),
    ("2024", "two zero two four"),
    ("1,000 apples", "one zero zero zero apples"),
    ("3.25 apples", "three point two five apples"),
    ("$5 now", "five dollars now"),
    ("salt & pepper", "salt and pepper"),
    ("ten % off", "ten percent off"),
    ("one + one = two", "one plus one equals two"),
    ("\u201cdon\u2019t\u201d \u2014 stop", "\"don't\" - stop"),
    ("-5", "minus five"),
    ("it was -12 today", "it was minus twelve today"),
    ("(-3.5) now", "(minus three point five) now"),
    ("call -$5 now", "call minus five dollars now"),
    ("call 1-2 now", "call one two now"),
    ("call now-52", "call now fifty two"),
])
def test_numbers_and_symbols_are_read_as_words(text, words):
    assert text_to_phones(text) == text_to_phones(words)
    _, readings = normalise_text(text)
    assert readings or text.startswith("\u201c")  # every number or symbol read is stated


@pytest.mark.parametrize("text", ["-5", "it is -40 now"])
def test_a_minus_sign_is_read_not_dropped(text):
    said, readings = normalise_text(text)
    assert "minus" in said.split() and any("minus" in r for r in readings), (said, readings)
    assert len(text_to_phones(text)) > len(text_to_phones(text.replace("-", "")))


@pytest.mark.parametrize("text", ["salt-and-pepper", "call now-52", "call 1-2", "call --5"])
def test_a_hyphen_after_a_word_or_digit_is_not_a_minus(text):
    said, readings = normalise_text(text)
    assert "minus" not in said and not any("minus" in r for r in readings), (said, readings)


def test_synth_text_reads_a_minus_sign(tmp_path):
    from synthesis.inputs import phones_from_text

    assert phones_from_text("-5") != phones_from_text("5")


def test_digits_are_not_dropped():
    assert len(text_to_phones("call 911 now")) > len(text_to_phones("call now"))


@pytest.mark.parametrize("text, char", [("a/b", "/"), ("cost \u20ac5", "\u20ac"), ("hi \U0001F600", "\U0001F600"),
                                        ("tab\x00", "\x00"), ("\u0663 apples", "\u0663"), ("a # b", "#")])
def test_unreadable_character_is_a_one_line_error_naming_it(text, char):
    msg = _one_line_error(text_to_phones, text)
    assert repr(char) in msg and f"position {text.index(char) + 1}" in msg


def test_unknown_word_keeps_its_error_and_text_errors_name_the_option(monkeypatch):
    monkeypatch.setattr("lipcap.espeak._library", lambda: None)  # no pronunciation fallback
    assert "unknown word 'zzqxw'" in _one_line_error(text_to_phones, "a zzqxw")
    assert _one_line_error(phones_from_text, "a/b").startswith("text: cannot read the character '/'")
    assert _one_line_error(phones_from_text, "a zzqxw").startswith("text: unknown word")
    assert "split the text" in _one_line_error(phones_from_text, "a " * (MAX_TEXT_CHARS // 2 + 1))


_chars = st.text(alphabet=st.one_of(st.sampled_from(list("abcdefghijklmnopqrstuvwxyz ,.;:!?'-&%$+=@0123456789")),
                                    st.characters()), max_size=40)
# words of the lexicon among numbers, symbols and punctuation: texts that mostly can be read
_pieces = st.one_of(st.sampled_from(["a", "bit", "boat", "the", "map", "call", "now", "don't", "apples", "big"]),
                    st.integers(0, 10**7).map(str), st.floats(0, 1000, allow_nan=False).map(lambda f: f"{f:.2f}"),
                    st.sampled_from(list("&%$+=@,.;:!?-'\"") + ["$5", "1,000", "\u2019", "\u2014", "caf\u00e9"]))
_text = st.one_of(_chars, st.lists(_pieces, max_size=12).map(" ".join), st.lists(_pieces, max_size=12).map("".join))


@settings(max_examples=examples(200), deadline=None)
@given(_text)
def test_text_front_end_gives_phones_or_a_lipcap_error(text):
    try:
        phones = text_to_phones(text)
    except LipcapError as e:
        assert "\n" not in str(e)
    else:
        assert phones and all(p in PHONES for p in phones)
    try:
        timed = phones_from_text(text)
    except LipcapError as e:
        assert "\n" not in str(e)
    else:
        assert check_phones(timed, "text") == timed


# -- speaking rate -------------------------------------------------------------------------

@pytest.mark.parametrize("rate", [1e-6, 0.0, -1.0, 4.5, math.inf, math.nan])
def test_rate_out_of_range_is_a_value_error_naming_the_parameter(rate):
    with pytest.raises(ValueError, match=r"^rate must be a number from 0.25 to 4"):
        phone_durations(["aa"], rate=rate)
    with pytest.raises(ValueError, match="rate"):
        phones_from_text("a bit", rate=rate)


def test_rate_limits_are_accepted_and_scale_durations():
    slow = phone_durations(["aa"], rate=MIN_RATE)[0]
    fast = phone_durations(["aa"], rate=MAX_RATE)[0]
    assert slow.end == pytest.approx(0.125 * 1.3 / MIN_RATE) and fast.end == pytest.approx(0.125 * 1.3 / MAX_RATE)


@pytest.mark.parametrize("rate", ["1e-6", "0", "-2", "inf", "nan", "100"])
def test_cli_rate_out_of_range_is_a_one_line_error(tmp_path, capsys, rate):
    rc = main(["synth", str(tmp_path / "model"), "--text", "a bit", "--rate", rate, "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("lipcap: error: --rate must be a number from 0.25 to 4") and "\n" not in err
    assert not (tmp_path / "out").exists()


# -- synthesis: stated readings and streamed output ------------------------------------------

@pytest.fixture(scope="module")
def model(tmp_path_factory, speech_model):
    d = tmp_path_factory.mktemp("labelsynth")
    return d, speech_model


@pytest.fixture(scope="module")
def fitted(model):
    from synthesis.space import load_space
    from synthesis.synth import Synthesiser
    from synthesis.targets import PhoneTargetModel

    _, m = model
    space = load_space(m)
    synth = Synthesiser().fit(space)
    return synth, PhoneTargetModel().fit(space, synth.markov_)


def test_cli_states_how_numbers_were_read(model, capsys):
    d, m = model
    assert main(["synth", str(m), "--text", "call 911 now", "-o", str(d / "num")]) == 0
    err = capsys.readouterr().err
    assert "lipcap: warning: --text: read '911' as 'nine one one'" in err


@pytest.mark.parametrize("method", ["default", "paper", "posterior", "linear_y", "spline_x", "linear_x_context"])
@pytest.mark.parametrize("paper_meshes", ["x", "frames"])
def test_streamed_meshes_equal_the_unstreamed_ones(fitted, method, paper_meshes, monkeypatch):
    import synthesis.synth as ss

    synth, tm = fitted
    default_options = synth.options
    synth.options = default_options.with_values({"inverse.paper_meshes": paper_meshes,
                                                 "inverse.posterior_meshes": paper_meshes})
    monkeypatch.setattr(ss, "MESH_CHUNK_FRAMES", 7)  # also the blocks Y of the X-methods is computed from
    try:
        targets = tm.targets(phones_from_text("a bit of the big boat, and a map"))
        whole = synth.synthesise(targets, method)
        lean = synth.synthesise(targets, method, meshes=False)
        assert lean.vertices is None
        blocks = list(synth.iter_meshes(lean))
    finally:
        synth.options = default_options
    assert max(b.shape[0] for b in blocks) == 7 and len(blocks) > 3
    np.testing.assert_array_equal(np.concatenate(blocks), whole.vertices)
    np.testing.assert_array_equal(lean.fx, whole.fx)
    np.testing.assert_array_equal(lean.y, whole.y)


def test_cli_writes_meshes_in_blocks_equal_to_the_unstreamed_synthesis(model, fitted, monkeypatch):
    import synthesis.synth as ss
    from lipcap.meshseq import MeshSequence, MeshSequenceWriter
    from synthesis.space import SynthesisSpace

    d, m = model
    synth, tm = fitted
    text = "a bit of the big boat, and a map"
    sizes = []
    append = MeshSequenceWriter.append

    def spy(self, frames, **extras):
        sizes.append(np.asarray(frames).shape[0])
        return append(self, frames, **extras)

    built = []
    meshes_from_x = SynthesisSpace.meshes_from_x

    def spy_meshes(self, Fx):
        built.append(np.atleast_2d(Fx).shape[0])
        return meshes_from_x(self, Fx)

    monkeypatch.setattr(ss, "MESH_CHUNK_FRAMES", 16)
    monkeypatch.setattr(MeshSequenceWriter, "append", spy)
    monkeypatch.setattr(SynthesisSpace, "meshes_from_x", spy_meshes)
    assert main(["synth", str(m), "--text", text, "-o", str(d / "streamed")]) == 0
    assert built and max(built) <= 16  # never the meshes of the whole utterance at once
    whole = synth.synthesise(tm.targets(phones_from_text(text)), "default")
    seq = MeshSequence(d / "streamed")
    assert len(sizes) > 3 and max(sizes) == 16 and sum(sizes) == whole.vertices.shape[0]
    np.testing.assert_array_equal(np.asarray(seq.vertices), whole.vertices)
    np.testing.assert_array_equal(seq.extra("state_path"), whole.states)
    np.testing.assert_array_equal(seq.extra("y"), whole.y)


def test_write_result_refuses_blocks_that_do_not_cover_the_frames(model, fitted):
    from synthesis.output import write_result

    d, _ = model
    synth, tm = fitted
    phones = phones_from_text("a bit")
    targets = tm.targets(phones)
    res = synth.synthesise(targets, "default", meshes=False)
    blocks = list(synth.iter_meshes(res, chunk_frames=5))
    with pytest.raises(ValueError, match="cover"):
        write_result(d / "short", res, synth.space_, phones=phones, targets=targets, blocks=blocks[:-1])
    with pytest.raises(ValueError, match="past"):
        write_result(d / "long", res, synth.space_, phones=phones, targets=targets, blocks=blocks + blocks[:1])
    with pytest.raises(ValueError, match="needs blocks"):
        write_result(d / "none", res, synth.space_, phones=phones, targets=targets)
    assert not any((d / n).exists() for n in ("short", "long", "none"))
