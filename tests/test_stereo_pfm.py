"""Middlebury PFM files through OpenCV's codec, against PFM bytes written by hand."""

import struct

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from capture.pfm import read_pfm, write_pfm
from lipcap.errors import LipcapError


def middlebury_bytes(a, *, tag=b"Pf", scale="-1.0", order="<"):
    """PFM bytes as the Middlebury description lays them out: rows bottom first, sign of scale = byte order."""
    a = np.asarray(a, np.float32)
    h, w = a.shape[:2]
    samples = a[::-1].reshape(-1)
    return tag + b"\n" + f"{w} {h}\n{scale}\n".encode() + struct.pack(f"{order}{samples.size}f", *samples)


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
    assert np.isnan(read_pfm(p, nan_for_inf=True)[2, 3])


def test_written_pfm_is_little_endian_with_rows_bottom_first(tmp_path):
    d = np.arange(12, dtype=np.float32).reshape(3, 4) + 0.5
    p = tmp_path / "d.pfm"
    write_pfm(p, d)
    raw = p.read_bytes()
    head = raw.split(b"\n", 3)
    assert head[0] == b"Pf" and head[1].split() == [b"4", b"3"] and float(head[2]) == -1.0
    samples = struct.unpack("<12f", head[3])
    assert samples[:4] == (8.5, 9.5, 10.5, 11.5)  # the bottom row first
    assert samples[-4:] == (0.5, 1.5, 2.5, 3.5)


@pytest.mark.parametrize("order, scale", [("<", "-1.0"), (">", "1"), ("<", "-1")])
def test_hand_written_pfm_reads_top_row_first_in_either_byte_order(tmp_path, order, scale):
    d = np.array([[1.0, 2.0, np.inf], [4.0, 5.0, 6.0]], np.float32)
    p = tmp_path / "m.pfm"
    p.write_bytes(middlebury_bytes(d, scale=scale, order=order))
    back = read_pfm(p)
    assert back.dtype == np.float32 and back.shape == (2, 3)
    np.testing.assert_array_equal(back, d)


def test_scale_magnitude_divides_the_samples_as_opencv_does(tmp_path):
    p = tmp_path / "s.pfm"
    p.write_bytes(middlebury_bytes(np.array([[5.0, 10.0]]), scale="-2.5"))
    np.testing.assert_allclose(read_pfm(p), [[2.0, 4.0]], rtol=1e-6)


def test_three_channel_pfm_keeps_the_files_rgb_order(tmp_path):
    rgb = np.stack([np.full((2, 3), 1.0), np.full((2, 3), 2.0), np.full((2, 3), 3.0)], axis=-1)
    rgb[0, 0] = (7.0, 8.0, 9.0)
    p = tmp_path / "c.pfm"
    p.write_bytes(middlebury_bytes(rgb, tag=b"PF"))
    back = read_pfm(p)
    np.testing.assert_array_equal(back, rgb)
    q = tmp_path / "w.pfm"
    write_pfm(q, rgb)
    assert q.read_bytes() == middlebury_bytes(rgb, tag=b"PF", scale="-1")


def test_truncated_pfm_is_a_one_line_error(tmp_path):
    p = tmp_path / "bad.pfm"
    write_pfm(p, np.zeros((4, 4), np.float32))
    p.write_bytes(p.read_bytes()[:-8])
    with pytest.raises(LipcapError, match=r"bad.pfm: truncated PFM \(14 of 16 samples"):
        read_pfm(p)


def test_missing_pfm_is_named(tmp_path):
    with pytest.raises(LipcapError, match="nope.pfm: file not found"):
        read_pfm(tmp_path / "nope.pfm")


def test_png_named_pfm_is_refused_though_opencv_would_decode_it(tmp_path):
    p = tmp_path / "disguised.pfm"
    ok, buf = cv2.imencode(".png", np.zeros((4, 4), np.uint8))
    p.write_bytes(buf.tobytes())
    assert cv2.imread(str(p), cv2.IMREAD_UNCHANGED) is not None  # OpenCV sniffs the content
    with pytest.raises(LipcapError, match="disguised.pfm: not a PFM file"):
        read_pfm(p)


@pytest.mark.parametrize("scale", ["0", "inf", "nan"])
def test_zero_or_non_finite_scale_is_refused(tmp_path, scale):
    p = tmp_path / "s.pfm"
    p.write_bytes(middlebury_bytes(np.ones((2, 2)), scale=scale))
    with pytest.raises(LipcapError, match="s.pfm: not a PFM file .*scale finite and non-zero"):
        read_pfm(p)


def test_channel_count_other_than_expected_is_named(tmp_path):
    p = tmp_path / "c.pfm"
    p.write_bytes(middlebury_bytes(np.ones((2, 2, 3)), tag=b"PF"))
    with pytest.raises(LipcapError, match="c.pfm: PFM has 3 channels, expected 1"):
        read_pfm(p, channels=1)
    assert read_pfm(p, channels=3).shape == (2, 2, 3)


@pytest.mark.parametrize("width", [b"1_0", b"+4", b"4.0"])
def test_width_opencv_would_read_differently_is_refused(tmp_path, width, capfd):
    p = tmp_path / "w.pfm"
    p.write_bytes(b"Pf\n" + width + b" 3\n-1\n" + b"\0" * 480)
    with pytest.raises(LipcapError, match="w.pfm: not a PFM file .bad header"):
        read_pfm(p)
    assert capfd.readouterr().err == ""  # refused before OpenCV logs anything


def test_leading_whitespace_before_the_tag_is_refused(tmp_path):
    p = tmp_path / "lead.pfm"
    p.write_bytes(b" " + middlebury_bytes(np.ones((2, 2))))
    with pytest.raises(LipcapError, match="lead.pfm: not a PFM file"):
        read_pfm(p)


@pytest.mark.parametrize("head", [b"Pf\n4 3 \n-1\n", b"Pf\n4 3\n\t-1\n", b"Pf \n4 3\n-1\n", b"Pf\n\n4 3\n-1\n",
                                  b"Pf\x0b4 3\n-1\n"])
def test_extra_whitespace_opencv_would_refuse_is_named_without_its_log(tmp_path, head, capfd):
    p = tmp_path / "ws.pfm"
    p.write_bytes(head + b"\0" * 48)
    with pytest.raises(LipcapError, match="ws.pfm: not a PFM file"):
        read_pfm(p)
    assert capfd.readouterr().err == ""


def test_a_file_opencv_then_refuses_is_a_one_line_error(tmp_path, monkeypatch):
    p = tmp_path / "d.pfm"
    p.write_bytes(middlebury_bytes(np.ones((2, 2))))
    monkeypatch.setattr(cv2, "imread", lambda *a: None)  # OpenCV's decoder giving up after the header check
    with pytest.raises(LipcapError, match="d.pfm: OpenCV cannot read this PFM"):
        read_pfm(p)


def test_write_pfm_refuses_another_suffix_and_writes_nothing(tmp_path):
    with pytest.raises(LipcapError, match="d.png: a PFM file must end in .pfm"):
        write_pfm(tmp_path / "d.png", np.ones((2, 2)))
    assert list(tmp_path.iterdir()) == []


pfm_edits = st.one_of(
    st.tuples(st.just("truncate"), st.integers(0, 80)),
    st.tuples(st.just("flip"), st.integers(0, 80), st.integers(1, 255)),
    st.tuples(st.just("insert"), st.integers(0, 20), st.binary(min_size=1, max_size=6)),
    st.tuples(st.just("header"), st.sampled_from([b"Pf", b"PF", b"P6", b"pf", b""]),
              st.sampled_from([b"4", b"0", b"-4", b"99999999", b"4.5", b"x", b"1e3"]),
              st.sampled_from([b"3", b"0", b"-3", b"70000", b""]),
              st.sampled_from([b"-1", b"1", b"0", b"-0", b"nan", b"inf", b"-1e-45", b"1e38", b"x", b"-2.5"])),
    st.tuples(st.just("garbage"), st.binary(max_size=64)),
)


@settings(max_examples=150, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edit=pfm_edits)
def test_any_damaged_pfm_gives_an_array_or_a_one_line_error(tmp_path, capfd, edit):
    raw = bytearray(middlebury_bytes(np.arange(12, dtype=np.float32).reshape(3, 4)))
    kind = edit[0]
    if kind == "truncate":
        raw = raw[: edit[1]]
    elif kind == "flip":
        raw[edit[1] % len(raw)] ^= edit[2]
    elif kind == "insert":
        raw[edit[1]:edit[1]] = edit[2]
    elif kind == "header":
        raw = edit[1] + b"\n" + edit[2] + b" " + edit[3] + b"\n" + edit[4] + b"\n" + raw[raw.index(b"-1.0\n") + 5:]
    else:
        raw = bytearray(edit[1])
    p = tmp_path / "fuzz.pfm"
    p.write_bytes(bytes(raw))
    try:
        a = read_pfm(p)
    except LipcapError as e:
        assert "fuzz.pfm" in str(e) and "\n" not in str(e)
    else:
        assert a.dtype == np.float32 and a.ndim in (2, 3) and a.size > 0
    assert "imread" not in capfd.readouterr().err  # refused before OpenCV's decoder logs


def test_disparity_command_writes_middlebury_pfm(tmp_path):
    from lipcap.cli import main
    from scenes import bump_disparity, synthetic_pair

    truth = bump_disparity(96, 160, base=30, height=6)
    L, R = synthetic_pair(truth, seed=2)
    cv2.imwrite(str(tmp_path / "l.png"), L)
    cv2.imwrite(str(tmp_path / "r.png"), R)
    out = tmp_path / "d.pfm"
    assert main(["disparity", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "-o", str(out),
                 "--min-disparity", "16", "--num-disparities", "32"]) == 0
    d = read_pfm(out, channels=1)
    assert np.isinf(d[:, :10]).all()  # no right-image match left of the disparity: inf, Middlebury style
    e = np.abs(d - truth)[:, 60:]
    assert np.isfinite(e).mean() > 0.95 and np.median(e[np.isfinite(e)]) < 0.1


def test_disparity_command_names_a_missing_image(tmp_path, capsys):
    from lipcap.cli import main

    cv2.imwrite(str(tmp_path / "l.png"), np.zeros((8, 8), np.uint8))
    assert main(["disparity", str(tmp_path / "l.png"), str(tmp_path / "nope.png"), "-o", str(tmp_path / "o.pfm")]) == 1
    assert "nope.png: image missing" in capsys.readouterr().err


def test_disparity_command_refuses_an_output_not_named_pfm_before_matching(tmp_path, capsys):
    from lipcap.cli import main

    # no input images at all: the output name is checked first
    assert main(["disparity", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "-o", str(tmp_path / "d.png")]) == 1
    err = capsys.readouterr().err
    assert "d.png: the disparity and confidence files are PFM" in err and "image missing" not in err
    assert not (tmp_path / "d.png").exists()
