"""The take folder: layout, truth consistency, resumption and the command line."""

import json

import cv2
import numpy as np
import pytest

from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence
from lipcap.phones import read_phn
from lipcap.rigfile import read_rig
from sample_rigs import take as take_mod
from sample_rigs.markers import MarkerSet, marker_positions
from sample_rigs.rig import CAMERA_NAMES, read_projectors
from sample_rigs.sensor import Sensor


@pytest.fixture(scope="module")
def small_take(tmp_path_factory):
    out = tmp_path_factory.mktemp("take") / "t"
    take_mod.render_take(out, seconds=2 / 60, width=96, height=80, seed=1, supersample=1, n_markers=12, jobs=1,
                         progress=False, ir_sensor=Sensor.ideal(bits=16), colour_sensor=Sensor.ideal())
    return out


def test_take_layout_shapes_and_dtypes(small_take):
    t = small_take
    info = json.loads((t / "take.json").read_text())
    assert info["complete"] and info["frames"] == 2 and info["fps"] == 60
    assert info["cameras"] == list(CAMERA_NAMES)
    assert not (t / "rig.yaml").exists()  # the true calibration is truth: no stage finds it by default
    rig = read_rig(t / "truth" / "rig.yaml")
    assert rig.pairs == [("left_ir0", "left_ir1"), ("right_ir0", "right_ir1")]
    assert set(read_projectors(t / "truth" / "projectors.yaml")) == {"left_projector", "right_projector"}
    seq = MeshSequence(t / "truth" / "mesh")
    assert seq.n_frames == 2
    ms = MarkerSet.from_json(json.loads((t / "truth" / "markers.json").read_text()))
    M = len(ms)
    assert ms.kinds.count("point") == 12 and ms.kinds.count("contour") > 10
    X = np.load(t / "truth" / "markers_3d.npy")
    assert X.shape == (2, M, 3)
    # markers_3d is the attachment evaluated on the truth mesh (independent einsum here)
    assert np.allclose(X, marker_positions(ms, np.asarray(seq.vertices), seq.faces), atol=1e-5)
    for name in CAMERA_NAMES:
        cam = rig[name]
        w, h = cam.size
        img = cv2.imread(str(t / "images" / name / "000001.png"), cv2.IMREAD_UNCHANGED)
        if cam.kind == "ir":
            assert img.shape == (h, w) and img.dtype == np.uint16
        else:
            assert img.shape == (h, w, 3) and img.dtype == np.uint8
        d = np.load(t / "truth" / "depth" / name / "000001.npy")
        assert d.shape == (h, w) and d.dtype == np.float32 and 0.05 < np.isfinite(d).mean() < 0.95
        assert (np.nanmin(d) > 300) and (np.nanmax(d) < 700)
        uv = np.load(t / "truth" / "markers_uv" / f"{name}.npy")
        assert uv.shape == (2, M, 2)
        rvec, _ = cv2.Rodrigues(cam.R)
        ref, _ = cv2.projectPoints(X[1], rvec, cam.t, cam.K, cam.dist)
        assert np.allclose(uv[1], ref.reshape(-1, 2), atol=1e-9)
        vis = np.load(t / "truth" / "markers_visible" / f"{name}.npy")
        assert vis.shape == (2, M) and vis.dtype == bool
        assert vis.mean() > 0.3
    # right-side markers are seen better by the right pod (and vice versa)
    right = X[0, :, 0] > 30
    vl = np.load(t / "truth" / "markers_visible" / "left_colour.npy")[0]
    vr = np.load(t / "truth" / "markers_visible" / "right_colour.npy")[0]
    assert vr[right].mean() >= vl[right].mean()
    phn = sorted((t / "phones").glob("*.phn"))
    assert phn and all(p.end <= 2 / 60 + 1e-9 for f in phn for p in read_phn(f))


def test_take_is_refused_with_other_settings_and_kept_when_finished(small_take):
    mtime = (small_take / "images" / "left_ir0" / "000000.png").stat().st_mtime_ns
    take_mod.render_take(small_take, seconds=2 / 60, width=96, height=80, seed=1, supersample=1, n_markers=12, jobs=1,
                         progress=False, ir_sensor=Sensor.ideal(bits=16), colour_sensor=Sensor.ideal())
    assert (small_take / "images" / "left_ir0" / "000000.png").stat().st_mtime_ns == mtime
    with pytest.raises(LipcapError, match="other settings.*seed"):
        take_mod.render_take(small_take, seconds=2 / 60, width=96, height=80, seed=2, supersample=1, n_markers=12,
                             jobs=1, progress=False, ir_sensor=Sensor.ideal(bits=16), colour_sensor=Sensor.ideal())


def test_interrupted_take_resumes_without_redoing_finished_frames(tmp_path, monkeypatch):
    out = tmp_path / "t"
    real = take_mod.render_frame_task

    def flaky(task):
        if task["frame"] == 1:
            raise RuntimeError("power cut")
        return real(task)

    monkeypatch.setattr(take_mod, "render_frame_task", flaky)
    kw = dict(seconds=2 / 60, width=64, height=48, seed=0, supersample=1, n_markers=6, jobs=1, progress=False)
    with pytest.raises(LipcapError, match="frame 1 failed"):
        take_mod.render_take(out, **kw)
    assert not json.loads((out / "take.json").read_text())["complete"]
    first = (out / "images" / "left_colour" / "000000.png").stat().st_mtime_ns
    assert not (out / "images" / "left_colour" / "000001.png").exists()
    monkeypatch.setattr(take_mod, "render_frame_task", real)
    take_mod.render_take(out, **kw)
    assert json.loads((out / "take.json").read_text())["complete"]
    assert (out / "images" / "left_colour" / "000000.png").stat().st_mtime_ns == first
    assert (out / "images" / "left_colour" / "000001.png").exists()


def test_cli_render_help_and_bad_input(capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        main(["rig", "render", "--help"])
    assert e.value.code == 0
    assert "--seconds" in capsys.readouterr().out
    assert main(["rig", "render", "--seconds", "-1", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lipcap: error:") and "--seconds" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    assert main(["rig", "render", "--seconds", "0.02", "--out", str(tmp_path / "busy"), "--width", "64", "--height", "48"]) == 1
    assert "not a take" in capsys.readouterr().err
    assert (tmp_path / "busy" / "notes.txt").read_text() == "mine"


def test_rendering_again_from_a_regenerated_mesh_is_refused_not_reused(tmp_path, capsys):
    ms, out = tmp_path / "ms", tmp_path / "take"
    speech = ["rig", "speech", "--seconds", "0.5", "--vertices", "1000", "--no-progress", "--out", str(ms)]
    render = ["rig", "render", "--seconds", str(2 / 60), "--width", "64", "--height", "48", "--markers", "6",
              "--jobs", "1", "--mesh", str(ms), "--out", str(out)]
    assert main(speech + ["--seed", "2"]) == 0
    assert main(render) == 0
    image = out / "images" / "left_ir0" / "000000.png"
    before = image.read_bytes()
    # an identical copy of the sequence is the same mesh: the finished take is kept
    assert main(render) == 0
    capsys.readouterr()
    assert main(speech + ["--seed", "3", "--overwrite"]) == 0
    rc = main(render)
    err = capsys.readouterr().err.strip()
    assert rc == 1 and err.startswith("lipcap: error:") and len(err.splitlines()) == 1
    assert str(out) in err and "other settings (mesh_key)" in err
    assert image.read_bytes() == before
