"""Middlebury PFM files, checked against OpenCV's own PFM reader."""

import cv2
import numpy as np
import pytest

from capture.pfm import read_pfm, write_pfm
from lipcap.errors import LipcapError


def test_pfm_round_trip_and_opencv_reads_it(tmp_path):
    rng = np.random.default_rng(0)
    d = rng.uniform(0, 300, (7, 11)).astype(np.float32)
    d[2, 3] = np.nan
    p = tmp_path / "d.pfm"
    write_pfm(p, d)
    back = read_pfm(p)
    assert np.isinf(back[2, 3])
    ok = np.isfinite(d)
    np.testing.assert_array_equal(back[ok], d[ok])
    cv = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)  # independent reader: row order and endianness
    np.testing.assert_array_equal(cv[ok], d[ok])
    assert np.isnan(read_pfm(p, nan_for_inf=True)[2, 3])


def test_truncated_pfm_is_a_one_line_error(tmp_path):
    p = tmp_path / "bad.pfm"
    write_pfm(p, np.zeros((4, 4), np.float32))
    p.write_bytes(p.read_bytes()[:-8])
    with pytest.raises(LipcapError, match="bad.pfm: truncated"):
        read_pfm(p)


def test_disparity_command_writes_middlebury_pfm(tmp_path):
    from lipcap.cli import main
    from test_stereo_synth import bump_disparity, synthetic_pair

    truth = bump_disparity(96, 160, base=30, height=6)
    L, R = synthetic_pair(truth, seed=2)
    cv2.imwrite(str(tmp_path / "l.png"), L)
    cv2.imwrite(str(tmp_path / "r.png"), R)
    out = tmp_path / "d.pfm"
    assert main(["disparity", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "-o", str(out),
                 "--min-disparity", "16", "--num-disparities", "32"]) == 0
    d = read_pfm(out)
    assert np.isinf(d[:, :10]).all()  # no right-image match left of the disparity: inf, Middlebury style
    e = np.abs(d - truth)[:, 60:]
    assert np.isfinite(e).mean() > 0.95 and np.median(e[np.isfinite(e)]) < 0.1


def test_disparity_command_names_a_missing_image(tmp_path, capsys):
    from lipcap.cli import main

    cv2.imwrite(str(tmp_path / "l.png"), np.zeros((8, 8), np.uint8))
    assert main(["disparity", str(tmp_path / "l.png"), str(tmp_path / "nope.png"), "-o", str(tmp_path / "o.pfm")]) == 2
    assert "nope.png: image missing" in capsys.readouterr().err
