"""Speech with its sound: espeak-ng's phoneme events, the pronunciation fallback, ``synth --speak``/``--audio``
and ``view --save`` with sound, checked against espeak-ng's own output and an independent decode of the video."""

import ctypes
import json
import re
import subprocess
import wave

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from lipcap import espeak
from lipcap.audio import wav_info, write_wav
from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.lexicon import load_lexicon, text_to_phones
from lipcap.meshseq import MeshSequence, MeshSequenceWriter, write_mesh_sequence
from lipcap.phones import PHONE_SET, PHONES, Phone, write_textgrid
from viewer.backend import has_display, offscreen_backend

needs_espeak = pytest.mark.skipif(not espeak.available(), reason="espeak-ng is not installed (libespeak-ng.so.1)")
needs_renderer = pytest.mark.skipif(not has_display() and offscreen_backend() is None,
                                    reason="no OpenGL library for offscreen rendering (libEGL or libOSMesa)")
FPS = 60.0
BILABIAL_MNEMONICS = ("p", "b", "m")


# the small talker of the held-out tests: its lips close on b, p and m


@pytest.fixture(scope="module")
def model(tmp_path_factory, speech_model):
    d = tmp_path_factory.mktemp("speech")
    return d, speech_model


@pytest.fixture(scope="module")
def spoken(model):
    """``lipcap synth MODEL --text "bob met a spy" --speak -o OUT``."""
    if not espeak.available():
        pytest.skip("espeak-ng is not installed (libespeak-ng.so.1)")
    d, m = model
    assert main(["synth", str(m), "--text", "bob met a spy", "--speak", "-o", str(d / "bob")]) == 0
    return d / "bob"


def _aperture(seq):
    """Lip aperture of every frame: mean height of the upper lip's vertices above the lower lip's (mm)."""
    lips = seq.group("lips")
    v = np.asarray(seq.vertices)
    up, lo = lips[v[0, lips, 1] > 0.5], lips[v[0, lips, 1] < -0.5]
    return v[:, up, 1].mean(1) - v[:, lo, 1].mean(1)


def _ffmpeg():
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def _streams(path):
    """(kind, codec) of every stream of a media file, from ffmpeg's own description of it."""
    err = subprocess.run([_ffmpeg(), "-hide_banner", "-i", str(path)], capture_output=True, text=True).stderr
    return re.findall(r"Stream #\d+:\d+.*?: (Video|Audio): (\w+)", err)


def _decoded_audio(path, rate=48000):
    """The audio stream of a media file decoded to mono float samples at ``rate``."""
    raw = subprocess.run([_ffmpeg(), "-v", "error", "-i", str(path), "-map", "0:a:0", "-f", "s16le", "-ac", "1",
                          "-ar", str(rate), "-"], capture_output=True, check=True).stdout
    return np.frombuffer(raw, "<i2").astype(np.float64)


def _onset(samples, rate, threshold=0.05):
    """The time (s) of the first sample louder than ``threshold`` of the loudest."""
    a = np.abs(np.asarray(samples, np.float64))
    return int(np.flatnonzero(a > threshold * a.max())[0]) / rate


def _error_line(capsys):
    err = capsys.readouterr().err.strip()
    assert err.startswith("lipcap: error:") and "\n" not in err, err
    return err


# -- espeak-ng's events and phonemes -----------------------------------------------------------------------

@needs_espeak
def test_speak_reports_the_phonemes_in_order_with_plausible_times_and_sound():
    samples, rate, events = espeak.speak("bob met a spy")
    assert samples.dtype == np.int16 and rate > 8000
    speech = [e for e in events if not e.phoneme.startswith("_")]
    labels = [espeak.to_timit(e.phoneme) for e in speech]
    assert labels == [("b",), ("aa",), ("b",), ("m",), ("eh",), ("t",), ("ax",), ("s",), ("p",), ("ay",)]
    t = np.array([e.time_ms for e in events])
    assert np.all(np.diff(t) >= 0) and 0 <= t[0] < 100
    gaps = np.diff([e.time_ms for e in speech])
    assert gaps.min() >= 10 and gaps.max() <= 300  # every phone lasts 10-300 ms
    duration_ms = 1000.0 * samples.size / rate
    assert t[-1] <= duration_ms + 1 and 500 < duration_ms < 2000
    rms = np.sqrt(np.mean(samples.astype(np.float64) ** 2))
    assert rms > 300 and np.abs(samples).max() > 5000  # spoken, not silence


@needs_espeak
def test_speech_after_many_word_lookups_keeps_its_first_word():
    rng = np.random.default_rng(0)
    for _ in range(60):  # espeak-ng 1.51 then drops the next synthesis's first word unless it is flushed
        espeak.phonemes("".join(rng.choice(list("abcdefghijklmnopqrstuvwxyz"), int(rng.integers(3, 20)))))
    _, _, events = espeak.speak("bob met a spy")
    assert [(e.phoneme, e.time_ms < 50) for e in events[:2]] == [("b", True), ("0", True)]


@needs_espeak
def test_phonemes_of_a_word_keep_espeaks_stress_marks():
    assert espeak.phonemes("spy") == ["s", "p", "'aI"]
    assert espeak.stressed_timit(espeak.phonemes("spy")) == [("s", -1), ("p", -1), ("ay", 1)]


@needs_espeak
def test_every_phoneme_espeak_uses_for_the_lexicon_words_has_a_label():
    table = {lab for labs in espeak.ESPEAK_TO_TIMIT.values() for lab in labs}
    assert table <= PHONE_SET
    seen = {m.lstrip("',%=") for m in espeak.phonemes(" ".join(load_lexicon()))}
    # ';' is espeak's mark between two vowels, not a phoneme
    assert {m for m in seen if not espeak.to_timit(m)} <= {";"}
    assert len(seen) > 50


# -- the pronunciation fallback -----------------------------------------------------------------------------

@pytest.fixture
def no_espeak(monkeypatch):
    """The library lookup fails, as on a machine without espeak-ng."""
    def refuse(name, *a, **k):
        raise OSError(f"{name}: cannot open shared object file")

    espeak._library.cache_clear()
    monkeypatch.setattr(ctypes, "CDLL", refuse)
    yield
    monkeypatch.undo()
    espeak._library.cache_clear()


@needs_espeak
def test_a_word_outside_the_lexicon_is_pronounced_by_espeak_and_named(model, capsys):
    d, m = model
    assert "phonetician" not in load_lexicon()
    assert main(["synth", str(m), "--text", "the phonetician", "-o", str(d / "phon")]) == 0
    err = capsys.readouterr().err
    assert ("lipcap: warning: --text: 'phonetician' is not in the lexicon; pronounced by espeak-ng as "
            "f ah n ih t ih sh ah n") in err
    assert "'the'" not in err  # words of the lexicon are not named
    seq = MeshSequence(d / "phon")
    labels = [p.label for p in seq.phones(seq.sentences[0].id)]
    assert labels[:3] == ["h#", "dh", "ax"] and "sh" in labels and labels[-1] == "h#"


def test_without_espeak_an_unknown_word_says_what_to_install(model, capsys, no_espeak):
    d, m = model
    assert not espeak.available()
    assert main(["synth", str(m), "--text", "the phonetician", "-o", str(d / "never")]) == 1
    err = _error_line(capsys)
    assert "unknown word 'phonetician'" in err and "apt-get install espeak-ng" in err and "brew install espeak-ng" in err
    assert not (d / "never").exists()
    assert main(["synth", str(m), "--text", "a bit", "--speak", "-o", str(d / "never")]) == 1
    assert "espeak-ng is not installed" in _error_line(capsys)
    assert not (d / "never").exists()


_letters = st.text(alphabet=st.sampled_from(list("abcdefghijklmnopqrstuvwxyz' ")), min_size=1, max_size=30)


@needs_espeak
@settings(max_examples=60, deadline=None)
@given(_letters)
def test_any_letters_give_phones_of_the_set_or_a_lipcap_error(text):
    try:
        phones = text_to_phones(text)
    except LipcapError as e:
        assert "\n" not in str(e)
    else:
        assert phones and all(p in PHONES for p in phones)


# -- synth --speak ------------------------------------------------------------------------------------------

@needs_espeak
def test_speak_writes_espeaks_sound_into_the_sequence(spoken):
    seq = MeshSequence(spoken)
    audio = seq.meta["audio"]
    assert audio["file"] == "audio.wav" and audio["offset_s"] > 0
    samples, rate, events = espeak.speak("bob met a spy")
    with wave.open(str(spoken / "audio.wav"), "rb") as w:
        assert (w.getnchannels(), w.getsampwidth(), w.getframerate()) == (1, 2, rate)
        got = np.frombuffer(w.readframes(w.getnframes()), "<i2")
    # espeak-ng is not sample-exact from one call to the next (events move by a millisecond): the same
    # speech is the same length within 10 ms and has the same loudness contour
    assert abs(got.size - samples.size) <= rate // 100
    n, win = min(got.size, samples.size) // 220 * 220, 220

    def envelope(x):
        return np.sqrt((x[:n].astype(np.float64) ** 2).reshape(-1, win).mean(1))

    assert np.corrcoef(envelope(got), envelope(samples))[0, 1] > 0.95
    manifest = json.loads((spoken / ".lipcap-manifest.json").read_text())
    assert manifest["files"]["audio.wav"][0] == (spoken / "audio.wav").stat().st_size
    # the events recorded are espeak's for this text (its timing varies by some ms from call to call)
    recorded = audio["phonemes"]
    assert [m for m, _ in recorded] == [e.phoneme for e in events]
    np.testing.assert_allclose([ms for _, ms in recorded], [e.time_ms for e in events], atol=25)
    # the labels are those timings shifted by the offset: every b, p, m starts where its event does
    starts = sorted(p.start for p in seq.phones(seq.sentences[0].id) if p.label in ("bcl", "pcl", "m"))
    want = [audio["offset_s"] + ms / 1000 for m, ms in recorded if m in BILABIAL_MNEMONICS]
    np.testing.assert_allclose(starts, want, atol=1e-6)
    assert seq.n_frames / seq.fps >= audio["offset_s"] + samples.size / rate - 1 / FPS


def _bilabial_runs(events, offset):
    """Sequence-time intervals (s) of espeak's b, p, m events ``[mnemonic, ms]``, neighbours joined,
    and the span of the speech."""
    runs = []
    for (m, ms), (_, nxt) in zip(events, events[1:]):
        if m in BILABIAL_MNEMONICS:
            a, b = offset + ms / 1000, offset + nxt / 1000
            if runs and abs(runs[-1][1] - a) < 1e-9:
                runs[-1] = (runs[-1][0], b)
            else:
                runs.append((a, b))
    speech = [ms for m, ms in events if not m.startswith("_")]
    return runs, (offset + speech[0] / 1000, offset + events[-1][1] / 1000)


@needs_espeak
@pytest.mark.parametrize("text", ["bob met a spy", "mama buys a map"])
def test_mouth_closures_fall_on_the_spoken_bilabials(model, spoken, text):
    d, m = model
    out = spoken
    if text != "bob met a spy":
        out = d / "mama"
        assert main(["synth", str(m), "--text", text, "--speak", "-o", str(out)]) == 0
    seq = MeshSequence(out)
    audio = seq.meta["audio"]
    assert [m for m, _ in audio["phonemes"]] == [e.phoneme for e in espeak.speak(text)[2]]  # this text's events
    runs, (t0, t1) = _bilabial_runs(audio["phonemes"], audio["offset_s"])
    assert len(runs) == {"bob met a spy": 3, "mama buys a map": 5}[text]
    gap = _aperture(seq)
    t = np.arange(gap.size) / FPS
    speech = np.flatnonzero((t >= t0) & (t <= t1))
    # closures: the aperture's local minima while espeak speaks; the first spoken frame counts when the
    # lips open from it (a bilabial straight after the silence, from lips at rest)
    closures = [i for i in speech[1:-1] if gap[i] < gap[i - 1] and gap[i] <= gap[i + 1]]
    if gap[speech[0] + 1] > gap[speech[0]]:
        closures.insert(0, int(speech[0]))
    closures = np.array(closures)
    tol = 1 / FPS  # one frame
    for a, b in runs:  # the closure nearest each bilabial lies within it, to a frame
        c = closures[np.argmin(np.abs(t[closures] - (a + b) / 2))]
        assert a - tol <= t[c] <= b + tol, (t[c], (a, b), t[closures])
    deepest = speech[np.argmin(gap[speech])]  # and the mouth is most closed on a bilabial
    assert any(a - tol <= t[deepest] <= b + tol for a, b in runs), (t[deepest], runs)


@needs_espeak
@needs_renderer
def test_speak_video_has_h264_and_aac_of_the_utterance_length_in_step(spoken, tmp_path, capsys):
    mp4 = tmp_path / "bob.mp4"
    assert main(["view", str(spoken), "--save", str(mp4), "--size", "96x64", "--quiet", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["audio"] == str(spoken / "audio.wav")
    assert sorted(_streams(mp4)) == [("Audio", "aac"), ("Video", "h264")]
    seq = MeshSequence(spoken)
    sound = _decoded_audio(mp4)
    assert abs(sound.size / 48000 - seq.n_frames / seq.fps) <= 1 / FPS
    with wave.open(str(spoken / "audio.wav"), "rb") as w:  # the sound as espeak-ng made it
        rate, samples = w.getframerate(), np.frombuffer(w.readframes(w.getnframes()), "<i2")
    # the sound starts in the video where the sequence says it plays, to a frame
    assert abs(_onset(sound, 48000) - (seq.meta["audio"]["offset_s"] + _onset(samples, rate))) <= 1 / FPS
    # --audio puts any recording beside the frames, padded with silence to the video's length
    rec = write_wav(tmp_path / "tone.wav", (8000 * np.sin(np.arange(11025) * 0.2)).astype(np.int16), 22050)
    out = tmp_path / "tone.mkv"
    assert main(["view", str(spoken), "--audio", str(rec), "--save", str(out), "--size", "96x64", "--quiet"]) == 0
    assert sorted(_streams(out)) == [("Audio", "aac"), ("Video", "h264")]
    tone = _decoded_audio(out)
    assert abs(tone.size / 48000 - seq.n_frames / seq.fps) <= 1 / FPS
    assert np.abs(tone[: 48000 * 4 // 10]).max() > 4000 and np.abs(tone[48000 * 6 // 10:]).max() < 50
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".") and p.name != ".lipcap-files.json"]  # no temporary left


def test_view_audio_needs_a_video_and_a_readable_wav(tmp_path, capsys):
    seq = write_mesh_sequence(tmp_path / "s", np.zeros((3, 3, 3), np.float32) + np.eye(3, dtype=np.float32),
                              np.array([[0, 1, 2]]), {"lips": [0, 1, 2], "inner_lips": [0], "upper_face": [2]})
    bad = tmp_path / "bad.wav"
    bad.write_bytes(b"RIFF\x10\x00\x00\x00WAVEjunk")
    assert main(["view", str(seq), "--audio", str(bad), "--save", str(tmp_path / "o.mp4")]) == 1
    assert str(bad) in _error_line(capsys)
    good = write_wav(tmp_path / "g.wav", np.zeros(100, np.int16), 8000)
    assert main(["view", str(seq), "--audio", str(good), "--save", str(tmp_path / "o.png")]) == 2
    assert "--audio needs --save with a video" in _error_line(capsys)
    assert not (tmp_path / "o.mp4").exists() and not (tmp_path / "o.png").exists()


# -- synth --audio ------------------------------------------------------------------------------------------

def _aligned(d):
    tg = d / "aligned.TextGrid"
    write_textgrid(tg, [Phone(0.0, 0.1, "h#"), Phone(0.1, 0.18, "b"), Phone(0.18, 0.3, "aa"), Phone(0.3, 0.37, "m"),
                        Phone(0.37, 0.5, "uw"), Phone(0.5, 0.62, "h#")])
    return tg


def test_synth_audio_copies_the_recording_into_the_sequence(model, tmp_path):
    d, m = model
    rec = write_wav(tmp_path / "rec.wav", (3000 * np.sin(np.arange(13000) * 0.05)).astype(np.int16), 16000)
    out = tmp_path / "out"
    assert main(["synth", str(m), "--textgrid", str(_aligned(tmp_path)), "--audio", str(rec), "-o", str(out)]) == 0
    assert (out / "audio.wav").read_bytes() == rec.read_bytes()
    audio = MeshSequence(out).meta["audio"]
    assert audio["file"] == "audio.wav" and audio["offset_s"] == 0.0 and audio["source"] == str(rec)
    assert audio["sample_rate"] == 16000 and audio["duration_s"] == pytest.approx(13000 / 16000)


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    (b"ID3\x03\x00 an mp3 file", "not a WAV file"),
    (b"RIFF\x24\x00\x00\x00WAVEfmt \x10\x00\x00\x00\x01\x00", "not a readable WAV file"),
    (b"", "not a WAV file"),
])
def test_synth_audio_that_is_not_a_readable_wav_is_a_one_line_error(model, tmp_path, capsys, content, message):
    d, m = model
    rec = tmp_path / "rec.wav"
    if content is not None:
        rec.write_bytes(content)
    assert main(["synth", str(m), "--textgrid", str(_aligned(tmp_path)), "--audio", str(rec), "-o",
                 str(tmp_path / "never")]) == 1
    err = _error_line(capsys)
    assert message in err and str(rec) in err
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("argv, message", [
    (["--text", "a bit", "--audio", "x.wav"], "--audio needs --textgrid or --phn"),
    (["--phn", "x.phn", "--speak"], "--speak needs --text"),
    (["--text", "a bit", "--speak", "--audio", "x.wav"], "exclude each other"),
])
def test_sound_options_out_of_place_are_one_line_errors(tmp_path, capsys, argv, message):
    assert main(["synth", str(tmp_path / "model"), *argv, "-o", str(tmp_path / "never")]) == 2
    assert message in _error_line(capsys)


# -- the reader of recordings and the writer's attached files ----------------------------------------------

def _valid_wav(tmp_path):
    return write_wav(tmp_path / "v.wav", np.arange(64, dtype=np.int16), 8000).read_bytes()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_wav_reader_gives_its_contents_or_a_one_line_error(tmp_path, data):
    good = _valid_wav(tmp_path)
    raw = data.draw(st.one_of(
        st.binary(max_size=80),
        st.tuples(st.integers(0, len(good)), st.binary(max_size=8), st.integers(0, len(good)))
        .map(lambda t: good[: t[0]] + t[1] + good[t[0] + len(t[1]):][: t[2]]),
    ))
    p = tmp_path / "f.wav"
    p.write_bytes(raw)
    try:
        info = wav_info(p)
    except LipcapError as e:
        assert "\n" not in str(e) and str(p) in str(e)
    else:
        assert info.sample_rate >= 1 and info.channels >= 1 and info.frames >= 1


def test_truncated_wav_is_named_truncated(tmp_path):
    whole = write_wav(tmp_path / "w.wav", np.arange(4000, dtype=np.int16), 8000).read_bytes()
    cut = tmp_path / "cut.wav"
    cut.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(LipcapError, match="truncated WAV file") as e:
        wav_info(cut)
    assert str(cut) in str(e.value)
    assert wav_info(tmp_path / "w.wav").frames == 4000


def test_wav_reader_reads_float_wavs(tmp_path):
    from scipy.io import wavfile

    wavfile.write(tmp_path / "f.wav", 44100, np.zeros((441, 2), np.float32))
    info = wav_info(tmp_path / "f.wav")
    assert (info.sample_rate, info.channels, info.frames) == (44100, 2, 441)


def test_attached_file_is_published_with_the_sequence_and_listed(tmp_path):
    src = tmp_path / "sound.wav"
    src.write_bytes(b"RIFF-bytes")
    faces = np.array([[0, 1, 2]])
    with MeshSequenceWriter(tmp_path / "seq", faces, {"lips": [0]}) as w:
        for bad in ("meta.json", "../x.wav", ".hidden", "phones", ""):
            with pytest.raises(ValueError):
                w.attach(bad, src)
        w.attach("audio.wav", src)
        w.begin_sentence("s")
        w.append(np.zeros((2, 3, 3)))
    assert (tmp_path / "seq" / "audio.wav").read_bytes() == b"RIFF-bytes" and src.exists()
    manifest = json.loads((tmp_path / "seq" / ".lipcap-manifest.json").read_text())
    assert manifest["files"]["audio.wav"][0] == len(b"RIFF-bytes")
    w2 = MeshSequenceWriter(tmp_path / "seq2", faces, {"lips": [0]})
    with pytest.raises(LipcapError, match="missing.wav"):
        w2.attach("audio.wav", tmp_path / "missing.wav")
    w2.abort()
    assert not (tmp_path / "seq2").exists()


@pytest.mark.parametrize("entry, message", [
    ({"file": "../etc/passwd", "offset_s": 0}, "must name a file"),
    ({"file": "audio.wav", "offset_s": "soon"}, "offset_s must be a number"),
    ({"file": "audio.wav", "offset_s": float("nan")}, "offset_s must be a number"),
    ({"file": "audio.wav", "offset_s": 0}, "no such file"),
    ("audio.wav", "must name a file"),
])
def test_a_sequences_damaged_audio_entry_is_a_one_line_error(tmp_path, capsys, entry, message):
    pytest.importorskip("viewer.scene")
    seq = write_mesh_sequence(tmp_path / "s", np.zeros((3, 3, 3), np.float32) + np.eye(3, dtype=np.float32),
                              np.array([[0, 1, 2]]), {"lips": [0, 1, 2], "inner_lips": [0], "upper_face": [2]},
                              meta={"audio": entry})
    from viewer.cli import _audio_track

    class Args:
        save, audio = str(tmp_path / "o.mp4"), None

    with pytest.raises(LipcapError, match=re.escape(message)) as e:
        _audio_track(Args, MeshSequence(seq), None)
    assert "\n" not in str(e.value) and "meta.json" in str(e.value)
