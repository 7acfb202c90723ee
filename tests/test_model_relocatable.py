"""A manifold model folder is self-contained: copied elsewhere, its training sequences deleted, it still synthesises and shows."""

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from talkers import make_talker  # noqa: E402

from lipcap.cli import main  # noqa: E402
from lipcap.meshseq import MeshSequence  # noqa: E402


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("reloc")
    make_talker(d / "train" / "SP", seed=13, n_sentences=8)
    assert main(["manifold", "build", str(d / "train" / "SP"), "-o", str(d / "model"), "--components", "6",
                 "--states", "20", "-q"]) == 0
    return d


def test_a_copied_model_without_its_training_sequences_synthesises_the_same_from_anywhere(built, tmp_path, monkeypatch):
    from viewer.manifold_panel import ManifoldView, load_manifold

    d = built
    assert main(["synth", str(d / "model"), "--text", "a bit of bob", "-o", str(tmp_path / "ref")]) == 0
    ref = MeshSequence(tmp_path / "ref")
    copy = shutil.copytree(d / "model", tmp_path / "machine2" / "copied_model")
    train = shutil.copytree(d / "train", tmp_path / "train_kept")  # the original folder is the fixture's
    shutil.rmtree(d / "train")
    try:
        other = tmp_path / "somewhere_else"
        other.mkdir()
        monkeypatch.chdir(other)
        assert main(["synth", str(copy.resolve()), "--text", "a bit of bob", "-o", "OUT"]) == 0
        out = MeshSequence(other / "OUT")
        assert out.n_frames == ref.n_frames > 0
        np.testing.assert_allclose(out.vertices, ref.vertices, rtol=0, atol=1e-5)
        np.testing.assert_allclose(out.extra("y"), ref.extra("y"), rtol=0, atol=1e-6)
        np.testing.assert_array_equal(out.extra("state_path"), ref.extra("state_path"))
        # the viewer's manifold panel loads the copy and follows the synthesised trajectory
        panel = load_manifold(copy)
        np.testing.assert_array_equal(panel["Y"], np.load(d / "model" / "Y.npy"))
        view = ManifoldView.from_model(copy, out)
        assert view.has_point
        np.testing.assert_allclose(view.point(3), ref.extra("y")[3, :3], atol=1e-6)
    finally:
        shutil.copytree(train, d / "train")


def test_a_model_of_the_earlier_format_is_one_line_asking_for_a_rebuild(built, tmp_path, capsys):
    old = shutil.copytree(built / "model", tmp_path / "old")
    meta = json.loads((old / "model.json").read_text())
    meta["version"] = 1
    (old / "model.json").write_text(json.dumps(meta))
    capsys.readouterr()
    assert main(["synth", str(old), "--text", "a bit", "-o", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"lipcap: error: {old}: written by an older lipcap (format 1); rebuild it with lipcap manifold build"]
    assert not (tmp_path / "o").exists()


def test_the_model_records_its_training_sentences_phones_as_in_the_sequence(built):
    from manifold import ManifoldModel

    m = ManifoldModel.load(built / "model")
    seq = MeshSequence(built / "train" / "SP")
    got = m.training_phones()
    assert [start for start, _ in got] == [s.start for s in seq.sentences]
    assert [ph for _, ph in got] == [seq.phones(s.id) for s in seq.sentences]
    meta = json.loads((built / "model" / "model.json").read_text())
    assert meta["sources"] == [{"path": str((built / "train" / "SP").resolve()), "start": 0, "stop": seq.n_frames}]
