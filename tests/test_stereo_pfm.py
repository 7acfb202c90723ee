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
