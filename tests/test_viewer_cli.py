"""``lipcap view`` from the command line: outputs, and bad input as one-line errors that lose nothing."""

import json
import os
import stat

import numpy as np
import pytest

from lipcap.cli import main
from lipcap.meshseq import write_mesh_sequence
from viewer.bench import talking_cap
from viewer.backend import has_display, offscreen_backend

needs_gl = pytest.mark.skipif(
    not has_display() and offscreen_backend() is None, reason="no OpenGL library for offscreen rendering (libEGL or libOSMesa)"
)

N = 12


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    v, f, g, ap = talking_cap(N)
    return write_mesh_sequence(tmp_path_factory.mktemp("cli") / "cap", v, f, g, extras={"aperture_mm": ap})


def _error(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc in (1, 2), err  # 1 for bad data, 2 for an option out of range
    assert err.startswith("lipcap: error: ") and "\n" not in err, err
    return err


@needs_gl
def test_save_mp4_prints_what_was_written_as_json(seq, tmp_path, capsys):
    out = tmp_path / "v.mp4"
    assert main(["view", str(seq), "--save", str(out), "--size", "128x96", "--quiet", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res == {"path": str(out), "frames": N, "fps": 60.0, "width": 128, "height": 96}
    import imageio_ffmpeg

    n, secs = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert n == N and secs == pytest.approx(N / 60.0, abs=0.02)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".") and p.name != ".lipcap-files.json"]  # no temporary left


def test_missing_sequence_is_a_one_line_error(tmp_path, capsys):
    err = _error(capsys, ["view", str(tmp_path / "nope"), "--save", str(tmp_path / "o.png")])
    assert "nope" in err


def test_truncated_sequence_is_a_one_line_error_naming_the_file(seq, tmp_path, capsys):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(seq, bad)
    vp = bad / "vertices.npy"
    with open(vp, "r+b") as fh:
        fh.truncate(os.path.getsize(vp) - 1000)
    err = _error(capsys, ["view", str(bad), "--save", str(tmp_path / "o.png")])
    assert "vertices.npy" in err and "truncated" in err
    assert not (tmp_path / "o.png").exists()


def test_mismatched_topologies_side_by_side_are_refused(seq, tmp_path, capsys):
    v, f, g, _ = talking_cap(N, n_vertices=4100)
    other = write_mesh_sequence(tmp_path / "other", v, f, {k: x[x < 4100] for k, x in g.items()})
    err = _error(capsys, ["view", str(seq), str(other), "--save", str(tmp_path / "o.mp4")])
    assert "4100 vertices" in err and "topology" in err
    # same vertex count, different triangles
    v0, f0, g0, _ = talking_cap(N)
    flipped = write_mesh_sequence(tmp_path / "flipped", v0, f0[:, ::-1], g0)
    err = _error(capsys, ["view", str(seq), str(flipped), "--save", str(tmp_path / "o.mp4")])
    assert "faces.npy" in err and "triangles differ" in err


@pytest.mark.skipif(not os.path.isdir("/sys"), reason="needs a Linux /sys")
def test_unwritable_output_is_refused_before_rendering_and_keeps_the_old_file(seq, tmp_path, capsys):
    # /sys refuses new files even to root; a read-only folder refuses other users
    err = _error(capsys, ["view", str(seq), "--save", "/sys/lipcap-view-test.mp4"])
    assert "not writable" in err
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        (ro / "old.mp4").write_bytes(b"old")
        os.chmod(ro, stat.S_IRUSR | stat.S_IXUSR)
        try:
            err = _error(capsys, ["view", str(seq), "--save", str(ro / "old.mp4")])
            assert "not writable" in err
        finally:
            os.chmod(ro, stat.S_IRWXU)
        assert (ro / "old.mp4").read_bytes() == b"old"


def test_output_under_a_file_or_with_an_unknown_suffix_is_refused(seq, tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    err = _error(capsys, ["view", str(seq), "--save", str(f / "o.mp4")])
    assert "not a folder" in err
    err = _error(capsys, ["view", str(seq), "--save", str(tmp_path / "o.xyz")])
    assert "unknown output type .xyz" in err


def test_out_of_range_frames_and_error_map_of_one_sequence_are_refused(seq, tmp_path, capsys):
    err = _error(capsys, ["view", str(seq), "--save", str(tmp_path / "o.png"), "--frame", str(N)])
    assert f"frames 0 to {N - 1}" in err
    err = _error(capsys, ["view", str(seq), "--save", str(tmp_path / "o.png"), "--frames", "0:100:200,3"])
    assert "expected" in err
    err = _error(capsys, ["view", str(seq), "--error", "--save", str(tmp_path / "o.png")])
    assert "two sequences" in err


def test_interactive_without_a_display_says_so_and_suggests_save(seq, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    err = _error(capsys, ["view", str(seq)])
    assert "no display" in err and "--save" in err


@needs_gl
def test_an_interrupted_save_leaves_no_partial_file(seq, tmp_path, monkeypatch):
    from viewer import offscreen
    from viewer.scene import Scene
    from viewer.timeline import open_sequences

    out = tmp_path / "v.mp4"
    out.write_bytes(b"finished earlier")
    sc = Scene(open_sequences([seq]), window_size=(64, 48))
    calls = {"n": 0}
    real = sc.set_frame

    def failing(i):
        calls["n"] += 1
        if calls["n"] > 5:
            raise KeyboardInterrupt
        real(i)

    monkeypatch.setattr(sc, "set_frame", failing)
    with pytest.raises(KeyboardInterrupt):
        offscreen.write_video(sc, out, progress=False)
    sc.close()
    assert out.read_bytes() == b"finished earlier"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]
    np.testing.assert_equal(calls["n"], 6)
