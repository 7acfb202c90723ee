"""Registered takes feed the manifold: their sentences and phone labels come along, kept apart."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from talkers import make_talker  # noqa: E402

from lipcap.cli import main  # noqa: E402
from lipcap.errors import LipcapError  # noqa: E402
from lipcap.meshseq import MeshSequence, MeshSequenceWriter, attach_label_folder, read_sentence_labels  # noqa: E402
from lipcap.phones import Phone, write_phn  # noqa: E402

SILENT_TAIL = 12  # frames registered after the last labelled sentence of the second take


def _registered_take(take, spoken, *, tail=0):
    """A take as registration leaves it: ``phones/`` from the take, ``registered/`` one sentence of all its frames.

    ``spoken`` is a talker's sequence (the take's truth, used here only to
    make the take); each sentence's labels end with its last frame, as a
    take's do; ``tail`` rest frames follow its last sentence.
    """
    seq = MeshSequence(spoken)
    (take / "phones").mkdir(parents=True)
    for s in seq.sentences:
        ph = seq.phones(s.id)
        write_phn(take / "phones" / f"{s.id}.phn", ph[:-1] + [Phone(ph[-1].start, s.frames / seq.fps, ph[-1].label)])
    (take / "take.json").write_text(json.dumps({"fps": seq.fps, "sentences": [s.id for s in seq.sentences]}))
    V = np.asarray(seq.vertices)
    V = np.concatenate([V, np.repeat(V[-1:], tail, axis=0)])
    with MeshSequenceWriter(take / "registered", seq.faces, seq.groups, fps=seq.fps) as w:
        w.begin_sentence(take.name)
        w.append(V, take_frame=np.arange(V.shape[0], dtype=np.int32))
    meta = json.loads((take / "take.json").read_text())
    assert attach_label_folder(take / "registered", take / "phones", fps=seq.fps, order=meta["sentences"],
                               frame_numbers=np.arange(V.shape[0]))
    return take / "registered", seq


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    d = tmp_path_factory.mktemp("regtakes")
    out = []
    for i, (n_sentences, tail) in enumerate(((5, 0), (4, SILENT_TAIL))):
        spoken = make_talker(d / f"spoken{i}", seed=30 + i, n_sentences=n_sentences)
        out.append(_registered_take(d / f"TAKE{i + 1}", spoken, tail=tail))
    return d, out


def test_registered_takes_carry_their_sentences_and_phones(takes):
    _, ((reg1, spoken1), (reg2, spoken2)) = takes
    for reg, spoken, tail in ((reg1, spoken1, 0), (reg2, spoken2, SILENT_TAIL)):
        r = MeshSequence(reg)
        want = [(s.id, s.start, s.frames) for s in spoken.sentences]
        got = [(s.id, s.start, s.frames) for s in r.sentences]
        if tail:
            want.append((f"silence-{spoken.n_frames}", spoken.n_frames, tail))
        assert got == want
        for s in spoken.sentences:
            assert [(p.label, round(p.start, 4)) for p in r.phones(s.id)] == [(p.label, round(p.start, 4)) for p in spoken.phones(s.id)]
        np.testing.assert_array_equal(r.vertices[: spoken.n_frames], spoken.vertices)  # frames untouched
        np.testing.assert_array_equal(r.extra("take_frame"), np.arange(r.n_frames))
    assert [p.label for p in MeshSequence(reg2).phones(f"silence-{spoken2.n_frames}")] == ["h#"]


def test_two_registered_takes_build_one_model_with_their_sentences_apart(takes, capsys):
    from manifold import ManifoldModel

    d, ((reg1, spoken1), (reg2, spoken2)) = takes
    assert main(["manifold", "build", str(reg1), str(reg2), "-o", str(d / "MODEL"), "--components", "8",
                 "--states", "20", "-q"]) == 0
    m = ManifoldModel.load(d / "MODEL")
    r1, r2 = MeshSequence(reg1), MeshSequence(reg2)
    sentences = [(s.start, s.frames) for s in r1.sentences] + [(r1.n_frames + s.start, s.frames) for s in r2.sentences]
    assert len(m.sentence_ids_) == len(sentences) == len(spoken1.sentences) + len(spoken2.sentences) + 1
    fs = m.frame_sentence_
    for k, (start, frames) in enumerate(sentences):
        np.testing.assert_array_equal(np.flatnonzero(fs == k), np.arange(start, start + frames))
    # transitions: only between consecutive frames of one sentence, counted independently
    same = fs[1:] == fs[:-1]
    C = np.zeros_like(m.transition_counts_)
    np.add.at(C, (m.labels_[:-1][same], m.labels_[1:][same]), 1)
    np.testing.assert_array_equal(m.transition_counts_, C)
    assert m.transition_counts_.sum() == m.n_frames_ - len(sentences)
    np.testing.assert_array_equal(m.adjacency_, (C > 0).astype(np.int8))
    # the phones of every sentence are in the model, from its first frame
    starts = [st for st, _ in m.training_phones()]
    assert starts == [st for st, _ in sentences]


def test_a_registered_take_without_phone_labels_is_one_line_naming_it(takes, tmp_path, capsys):
    _, ((reg1, _), _) = takes
    bare = MeshSequence(reg1)
    with MeshSequenceWriter(tmp_path / "TAKE" / "registered", bare.faces, bare.groups) as w:
        w.begin_sentence("take")
        w.append(np.asarray(bare.vertices))
    (tmp_path / "TAKE" / "phones").mkdir()  # a take whose labels were never made
    before = (tmp_path / "TAKE" / "registered" / "sentences.json").read_text()
    assert not attach_label_folder(tmp_path / "TAKE" / "registered", tmp_path / "TAKE" / "phones", fps=60.0)
    assert (tmp_path / "TAKE" / "registered" / "sentences.json").read_text() == before
    capsys.readouterr()
    assert main(["manifold", "build", str(tmp_path / "TAKE" / "registered"), "-o", str(tmp_path / "m")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(tmp_path / "TAKE" / "registered") in err[0] and "no phone labels" in err[0]
    assert not (tmp_path / "m").exists()


def test_a_phones_folder_without_labels_is_one_line(tmp_path):
    (tmp_path / "phones").mkdir()
    (tmp_path / "phones" / "notes.txt").write_text("mine")
    with pytest.raises(LipcapError, match="no phone labels") as e:
        read_sentence_labels(tmp_path / "phones", fps=60.0)
    assert "\n" not in str(e.value) and str(tmp_path / "phones") in str(e.value)


def test_any_phones_folder_gives_sentences_or_a_lipcap_error(tmp_path):
    from hypothesis import HealthCheck, given, settings, strategies as st

    names = st.sampled_from(["s1.phn", "s2.PHN", "s1.TextGrid", "a.textgrid", "notes.txt", ".hidden.phn"])
    lines = st.one_of(st.text(max_size=60), st.builds(lambda a, b, p: f"{a} {b} {p}\n", st.integers(-5, 40000),
                                                    st.integers(-5, 40000), st.sampled_from(["h#", "aa", "b", "xx", ""])))
    folder = tmp_path / "phones"

    @settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(st.lists(st.tuples(names, st.lists(lines, max_size=4)), max_size=4), st.sampled_from([None, ["s2", "s1"]]))
    def check(files, order):
        import shutil

        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir()
        for name, body in files:
            (folder / name).write_text("".join(body))
        try:
            got = read_sentence_labels(folder, fps=60.0, order=order)
        except LipcapError as e:
            assert "\n" not in str(e)
        else:
            starts = [st for _, st, _ in got]
            assert starts == sorted(starts) and all(isinstance(p, Phone) for _, _, ph in got for p in ph)

    check()
