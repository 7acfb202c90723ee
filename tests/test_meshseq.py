import numpy as np
import pytest

from lipcap import LipcapError
from lipcap.meshseq import MeshSequence, MeshSequenceWriter, Sentence, write_mesh_sequence
from lipcap.phones import Phone

FACES = np.array([[0, 1, 2], [1, 2, 3]], np.int32)
GROUPS = {"lips": [0, 1], "inner_lips": [1], "upper_face": [2, 3]}


def _frames(n, rng):
    return rng.normal(size=(n, 4, 3)).astype(np.float32)


def test_stream_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    a, b = _frames(5, rng), _frames(3, rng)
    ph = [Phone(0.0, 0.05, "h#"), Phone(0.05, 0.0833125, "m")]
    with MeshSequenceWriter(tmp_path / "seq", FACES, GROUPS, fps=60) as w:
        w.begin_sentence("s1", text="mum", phones=ph)
        for f in a:
            w.append(f, jaw=np.float32(1.0))
        w.begin_sentence("s2")
        w.append(b, jaw=np.zeros(3, np.float32))
    seq = MeshSequence(tmp_path / "seq")
    assert seq.n_frames == 8 and seq.n_vertices == 4
    np.testing.assert_array_equal(np.asarray(seq.vertices), np.concatenate([a, b]))
    assert isinstance(np.load(tmp_path / "seq" / "vertices.npy", mmap_mode="r"), np.memmap)
    assert [s.id for s in seq.sentences] == ["s1", "s2"]
    assert seq.sentence("s2").slice == slice(5, 8)
    np.testing.assert_array_equal(seq.frame_sentence, [0] * 5 + [1] * 3)
    np.testing.assert_allclose(seq.frame_time[5:], np.arange(3) / 60)
    got = seq.phones("s1")
    assert [p.label for p in got] == ["h#", "m"]
    assert got[1].end == pytest.approx(ph[1].end, abs=1 / 16000)
    np.testing.assert_array_equal(seq.extra("jaw"), [1, 1, 1, 1, 1, 0, 0, 0])
    blocks = list(seq.chunks(3))
    assert [s for s, _ in blocks] == [0, 3, 6]
    np.testing.assert_array_equal(np.concatenate([blk for _, blk in blocks]), seq.vertices)


def test_interrupted_write_leaves_old_artefact(tmp_path):
    rng = np.random.default_rng(1)
    good = _frames(4, rng)
    write_mesh_sequence(tmp_path / "seq", good, FACES, GROUPS)
    with pytest.raises(RuntimeError):
        with MeshSequenceWriter(tmp_path / "seq", FACES, GROUPS) as w:
            w.begin_sentence("x")
            w.append(_frames(2, rng))
            raise RuntimeError("killed")
    np.testing.assert_array_equal(MeshSequence(tmp_path / "seq").vertices, good)
    assert [p.name for p in tmp_path.iterdir()] == ["seq"]


def test_truncated_vertices_is_one_line_error(tmp_path):
    write_mesh_sequence(tmp_path / "seq", _frames(6, np.random.default_rng(2)), FACES, GROUPS)
    p = tmp_path / "seq" / "vertices.npy"
    p.write_bytes(p.read_bytes()[:-10])
    with pytest.raises(LipcapError, match=r"vertices.npy: truncated") as e:
        MeshSequence(tmp_path / "seq")
    assert "\n" not in str(e.value)


def test_inconsistent_meta_and_missing_files(tmp_path):
    write_mesh_sequence(tmp_path / "seq", _frames(3, np.random.default_rng(3)), FACES, GROUPS,
                        sentences=[Sentence("a", 0, 2), Sentence("b", 2, 1)])
    (tmp_path / "seq" / "frame_time.npy").unlink()
    with pytest.raises(LipcapError, match="frame_time.npy: file not found"):
        MeshSequence(tmp_path / "seq")
    with pytest.raises(LipcapError, match="not a folder"):
        MeshSequence(tmp_path / "nothing")


def test_pickled_arrays_are_refused(tmp_path):
    write_mesh_sequence(tmp_path / "seq", _frames(2, np.random.default_rng(4)), FACES, GROUPS)
    np.save(tmp_path / "seq" / "faces.npy", np.array([object()], dtype=object), allow_pickle=True)
    with pytest.raises(LipcapError, match="faces.npy"):
        MeshSequence(tmp_path / "seq")


def test_nan_frames_are_refused(tmp_path):
    w = MeshSequenceWriter(tmp_path / "seq", FACES, GROUPS)
    w.begin_sentence("a")
    bad = np.zeros((4, 3), np.float32)
    bad[1, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        w.append(bad)
    w.abort()
    assert not any(tmp_path.iterdir())


def test_an_output_path_holding_other_files_is_refused_and_left_as_it_was(tmp_path):
    import numpy as np

    from lipcap.errors import LipcapError
    from lipcap.meshseq import write_mesh_sequence

    faces = np.array([[0, 1, 2]])
    v = np.zeros((2, 3, 3), np.float32)
    user = tmp_path / "thesis"
    user.mkdir()
    (user / "chapter1.txt").write_text("years of work")
    with pytest.raises(LipcapError, match="chapter1.txt"):
        write_mesh_sequence(user, v, faces, {})
    assert (user / "chapter1.txt").read_text() == "years of work"
    assert [p.name for p in tmp_path.iterdir()] == ["thesis"]  # no temporary folder left behind
    # an earlier mesh sequence is replaced, as a rerun expects
    seq = tmp_path / "seq"
    write_mesh_sequence(seq, v, faces, {})
    write_mesh_sequence(seq, v + 1, faces, {})
    assert (seq / "meta.json").is_file()
