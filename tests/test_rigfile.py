import cv2
import numpy as np
import pytest

from lipcap import LipcapError
from lipcap.rigfile import Camera, Rig, read_rig, write_rig


def _rig():
    rng = np.random.default_rng(0)
    rig = Rig()
    for i, kind in enumerate(["ir", "ir", "colour"]):
        R, _ = cv2.Rodrigues(rng.normal(size=3) * 0.2)
        rig.cameras[f"cam{i}"] = Camera(f"cam{i}", [[1500, 0, 640.3], [0, 1501, 500.7], [0, 0, 1]],
                                        rng.normal(size=5) * 0.01, R, rng.normal(size=3) * 100, (1280, 1024), kind)
    rig.pairs = [("cam0", "cam1")]
    return rig


def test_rig_round_trip_and_opencv_reads_it(tmp_path):
    rig = _rig()
    write_rig(tmp_path / "rig.yaml", rig)
    back = read_rig(tmp_path / "rig.yaml")
    assert back.names == rig.names and back.pairs == rig.pairs
    for n, c in rig.cameras.items():
        b = back[n]
        for k in ("K", "dist", "R", "t"):
            np.testing.assert_allclose(getattr(b, k), getattr(c, k), rtol=1e-12)
        assert b.size == c.size and b.kind == c.kind
    fs = cv2.FileStorage(str(tmp_path / "rig.yaml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("cam1").getNode("K").mat().shape == (3, 3)


def test_projection_matches_matrix_model():
    c = _rig()["cam0"]
    X = np.array([[10.0, 20, 500], [-30, 5, 480]])
    uv = c.project(X, distort=False)
    h = (c.P @ np.c_[X, np.ones(2)].T).T
    np.testing.assert_allclose(uv, h[:, :2] / h[:, 2:], atol=1e-9)


def test_bad_rig_files(tmp_path):
    with pytest.raises(LipcapError, match="file not found"):
        read_rig(tmp_path / "none.yaml")
    p = tmp_path / "rig.yaml"
    write_rig(p, _rig())
    p.write_text(p.read_text().replace("cam2:", "camX:"))
    with pytest.raises(LipcapError, match="'cam2' is listed but has no node"):
        read_rig(p)
