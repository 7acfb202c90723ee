"""Determinism, resumption, bad input and the ``lipcap rig speech`` / ``lipcap bench generator`` commands."""

import json
import os

import numpy as np
import pytest

from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence
from sample_rigs.speech import generate, phase_labels


def _files(path):
    return {p.relative_to(path).as_posix(): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def test_same_seed_gives_the_same_bytes_and_other_seeds_other_sentences(tmp_path):
    a = generate(tmp_path / "a", seconds=4, seed=7, n_vertices=1000, progress=False)
    b = generate(tmp_path / "b", seconds=4, seed=7, n_vertices=1000, progress=False)
    c = generate(tmp_path / "c", seconds=4, seed=8, n_vertices=1000, progress=False)
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys() and all(fa[k] == fb[k] for k in fa)
    ta = [s.text for s in MeshSequence(a).sentences]
    tc = [s.text for s in MeshSequence(c).sentences]
    assert ta != tc


def test_a_finished_recording_is_kept_and_a_different_one_replaces_it(tmp_path):
    out = generate(tmp_path / "s", seconds=3, seed=1, n_vertices=1000, progress=False)
    stamp = os.stat(out / "vertices.npy").st_mtime_ns
    generate(out, seconds=3, seed=1, n_vertices=1000, progress=False)
    assert os.stat(out / "vertices.npy").st_mtime_ns == stamp
    generate(out, seconds=3, seed=2, n_vertices=1000, progress=False)
    assert MeshSequence(out).meta["generator"]["seed"] == 2
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folders left


def test_bad_lengths_and_densities_are_one_line_errors(tmp_path):
    with pytest.raises(LipcapError, match="positive"):
        generate(tmp_path / "x", seconds=0, progress=False)
    with pytest.raises(LipcapError, match="n_vertices"):
        generate(tmp_path / "x", seconds=2, n_vertices=10, progress=False)
    with pytest.raises(LipcapError, match="seed"):
        generate(tmp_path / "x", seconds=2, seed=-1, progress=False)
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(LipcapError, match="not a folder"):
        generate(tmp_path / "file", seconds=2, progress=False)
    assert not (tmp_path / "x").exists()


def test_phase_labels_on_a_known_cycle():
    fps = 60.0
    t = np.arange(0, 1, 1 / fps)
    ap = 10 - 10 * np.cos(2 * np.pi * t)  # opens for 0.5 s then closes, fastest at 0.25 s and 0.75 s
    ph = phase_labels(ap, fps)
    def at(s):
        return ph[int(round(s * fps))]
    assert (at(0.15), at(0.35), at(0.6), at(0.9)) == (0, 1, 2, 3)
    assert at(0.0) == -1 and at(0.5) == -1


def test_rig_speech_command_writes_and_reports(tmp_path, capsys):
    out = tmp_path / "speech"
    rc = main(["rig", "speech", "--seconds", "3", "--seed", "4", "--vertices", "1000", "--out", str(out), "--json",
               "--no-progress"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    seq = MeshSequence(out)
    assert summary["frames"] == seq.n_frames >= 180 and summary["vertices"] == seq.n_vertices


def test_rig_speech_plot_writes_a_png_of_the_first_sentence(tmp_path, capsys):
    png = tmp_path / "first.png"
    rc = main(["rig", "speech", "--seconds", "2", "--vertices", "1000", "--out", str(tmp_path / "s"), "--plot", str(png),
               "--no-progress"])
    assert rc == 0
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20000


def test_rig_speech_command_rejects_bad_input_with_one_line(tmp_path, capsys):
    rc = main(["rig", "speech", "--seconds", "-1", "--out", str(tmp_path / "s"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and err.startswith("lipcap: error:") and "\n" not in err


def test_bench_generator_prints_one_json_object(capsys):
    rc = main(["bench", "generator", "--minutes", "0.05", "--vertices", "1000", "--json"])
    assert rc == 0
    r = json.loads(capsys.readouterr().out)
    for key in ("frames", "vertices", "seconds", "peak_rss_mb", "frames_per_second",
                "baseline_per_frame_geometry_frames_per_second"):
        assert key in r
    assert r["vertices"] >= 1000 and r["frames"] >= 180
    assert r["geometry_max_diff_from_baseline_mm"] < 1e-3
    assert r["bilabial_max_gap_mm"] is None or r["bilabial_max_gap_mm"] <= 0.5


def test_train_and_heldout_subsets_split_the_corpus_without_overlap():
    from lipcap.errors import LipcapError
    from sample_rigs.corpus import load_corpus
    from sample_rigs.speech import corpus_subset

    corpus = load_corpus()
    train = {c.text for c in corpus_subset(corpus, "train")}
    held = {c.text for c in corpus_subset(corpus, "heldout")}
    assert train and held and not (train & held)
    assert train | held == {c.text for c in corpus}
    assert len(held) == len(corpus) // 8
    import pytest

    with pytest.raises(LipcapError, match="subset"):
        corpus_subset(corpus, "test")
