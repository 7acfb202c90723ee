"""census-sgm, the photograph matcher, as a method of ``lipcap disparity`` (options photo.*)."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from capture.options import DisparityOptions, ReconstructOptions
from capture.pfm import read_pfm
from capture.photo import PhotoOptions, match_photograph
from lipcap.cli import main

skimage_data = pytest.importorskip("skimage.data")

#: a 240 x 160 crop of the Motorcycle pair (the engine and the wheel: occlusions, texture and flat paint)
ROWS, COLS, N = slice(150, 310), slice(200, 440), 64


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """The crop written as PNGs, and the BGR arrays those files hold (read back independently)."""
    root = tmp_path_factory.mktemp("photo_cli")
    L, R, _ = skimage_data.stereo_motorcycle()
    for name, img in (("l.png", L), ("r.png", R)):
        assert cv2.imwrite(str(root / name), np.ascontiguousarray(img[ROWS, COLS, ::-1]))
    arrays = [cv2.imread(str(root / n), cv2.IMREAD_COLOR) for n in ("l.png", "r.png")]
    assert np.array_equal(arrays[0], L[ROWS, COLS, ::-1])
    return root, arrays


def _cli(root, *extra, capsys=None):
    out = root / "d.pfm"
    assert main(["disparity", str(root / "l.png"), str(root / "r.png"), "-o", str(out), "--overwrite",
                 "--method", "census-sgm", "--num-disparities", str(N), "-q", *extra]) == 0
    return read_pfm(out, nan_for_inf=True, channels=1)


def test_census_sgm_on_the_command_line_equals_match_photograph_and_a_set_value_changes_it(pair, capsys):
    root, (L, R) = pair
    ref = match_photograph(L, R, min_disparity=0, num_disparities=N)
    d = _cli(root, "--json", "--confidence", str(root / "c.pfm"))
    summary = json.loads(capsys.readouterr().out)
    np.testing.assert_array_equal(d, ref.disparity)
    np.testing.assert_array_equal(read_pfm(root / "c.pfm", channels=1), ref.confidence)
    assert summary["method"] == "census-sgm"
    assert DisparityOptions.from_dict(summary["options"]) == DisparityOptions(method="census-sgm")
    # a photo option set on the command line reaches the matcher and is recorded
    ref12 = match_photograph(L, R, min_disparity=0, num_disparities=N, options=PhotoOptions(p2=12.0))
    d12 = _cli(root, "--set", "photo.p2=12", "--json")
    summary = json.loads(capsys.readouterr().out)
    np.testing.assert_array_equal(d12, ref12.disparity)
    assert not np.array_equal(d12, d)
    assert summary["options"]["photo"]["p2"] == 12.0


def test_census_sgm_leaves_pixels_outside_the_mask_unmatched(pair):
    root, (L, R) = pair
    mask = np.zeros(L.shape[:2], np.uint8)
    mask[:, 40:] = 255
    assert cv2.imwrite(str(root / "m.png"), mask)
    d = _cli(root, "--mask", str(root / "m.png"), "--set", "photo.median_radius=0")
    ref = match_photograph(L, R, min_disparity=0, num_disparities=N, options=PhotoOptions(median_radius=0))
    assert np.isnan(d[:, :40]).all()
    np.testing.assert_array_equal(d[:, 40:], ref.disparity[:, 40:])


@pytest.mark.parametrize("item, words", [("photo.x=1", ["unknown option photo.x"]),
                                         ("photo.p2=-1", ["photo.p2", ">= 0.0"]),
                                         ("photo.median_radius=2.5", ["photo.median_radius", "whole number"]),
                                         ("photo.p1=9", ["photo.p2", "at least p1"])])
def test_a_bad_photo_set_is_a_one_line_usage_error(tmp_path, capsys, item, words):
    code = main(["disparity", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "-o", str(tmp_path / "d.pfm"),
                 "--method", "census-sgm", "--set", item])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and all(w in err for w in words), err
    assert not (tmp_path / "d.pfm").exists()


def test_method_help_and_show_options_list_every_photo_option(capsys):
    names = [f"photo.{f.name}" for f in dataclasses.fields(PhotoOptions)]
    with pytest.raises(SystemExit) as ex:
        main(["disparity", "--method", "census-sgm", "--help"])
    assert ex.value.code == 0
    text = capsys.readouterr().out
    listed = {ln.split()[0] for ln in text.split("options of --method census-sgm")[1].splitlines()[1:] if ln.strip()}
    assert listed == set(names)
    for f in dataclasses.fields(PhotoOptions):  # with its help
        assert f.metadata["help"] in " ".join(text.split())
    with pytest.raises(SystemExit):
        main(["disparity", "--help"])  # without a method: no method's list
    assert "photo.p2" not in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["disparity", "--method", "census-sgm", "--show-options", "--json"])
    fields = json.loads(capsys.readouterr().out)["fields"]
    assert [r["name"] for r in fields if r["name"].startswith("photo.")] == names


def test_census_sgm_is_a_method_of_disparity_only():
    assert DisparityOptions(method="census-sgm").method == "census-sgm"
    with pytest.raises(ValueError, match="option method"):
        ReconstructOptions(method="census-sgm")
    assert "photo" not in {f.name for f in dataclasses.fields(ReconstructOptions)}
    with pytest.raises(SystemExit) as ex:
        main(["reconstruct", "TAKE", "--method", "census-sgm"])
    assert ex.value.code == 2


def test_match_photograph_is_exported_from_capture():
    import capture

    assert capture.match_photograph is match_photograph and "match_photograph" in capture.__all__


def test_census_sgm_refuses_a_pair_below_8x8_in_one_line_and_matches_colour_with_grey_in_grey(tmp_path, capsys):
    rng = np.random.default_rng(0)
    small = rng.integers(0, 256, (6, 30, 3)).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "l.png"), small)
    cv2.imwrite(str(tmp_path / "r.png"), small)
    code = main(["disparity", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "-o", str(tmp_path / "d.pfm"),
                 "--method", "census-sgm"])
    err = capsys.readouterr().err.strip()
    assert code == 1 and "\n" not in err and "l.png" in err and "8x8" in err
    # a colour left and a grey right image: both matched in grey (OpenCV's BGR-to-grey weights)
    colour = rng.integers(0, 256, (24, 40, 3)).astype(np.uint8)
    grey = cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY)
    cv2.imwrite(str(tmp_path / "l.png"), colour)
    cv2.imwrite(str(tmp_path / "r.png"), grey)
    assert main(["disparity", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "-o", str(tmp_path / "d.pfm"),
                 "--method", "census-sgm", "--num-disparities", "8", "-q"]) == 0
    ref = match_photograph(grey, grey, min_disparity=0, num_disparities=8).disparity
    np.testing.assert_array_equal(read_pfm(tmp_path / "d.pfm", nan_for_inf=True, channels=1), ref)
