"""The calibration library speaks of its parameters, ``lipcap calibrate`` of its flags."""

import cv2
import numpy as np
import pytest

from capture.calibrate import calibrate_folder
from capture.cli_calibrate import _as_command_line, _in_flags
from capture.detect import find_camera_images
from lipcap.board import parse_board
from lipcap.cli import main
from lipcap.errors import LipcapError, UsageError

CHARUCO = "charuco:11x8:15:11:DICT_5X5_100"


def _cli_error(argv, capsys, status=1) -> str:
    rc = main(argv)
    err = capsys.readouterr().err.strip().replace("\r", "\n").splitlines()
    assert rc == status and err and "Traceback" not in "".join(err)
    return err[-1]


def test_two_images_of_one_view_name_pattern(tmp_path, capsys):
    d = tmp_path / "DIR" / "cam0"
    d.mkdir(parents=True)
    for name in ("a_000001.png", "b_000001.png"):
        cv2.imwrite(str(d / name), np.full((8, 8), 128, np.uint8))
    with pytest.raises(LipcapError, match=r"both view 1 of camera cam0; keep one \(or give pattern to say"):
        find_camera_images(tmp_path / "DIR")
    err = _cli_error(["calibrate", str(tmp_path / "DIR"), "--board", CHARUCO, "-o", str(tmp_path / "rig.yaml")], capsys)
    assert "(or give --pattern to say which files are views)" in err


def test_a_wrong_k3_is_a_value_error_before_any_image_is_read(tmp_path):
    # the folder does not exist: reading it would be a LipcapError
    with pytest.raises(ValueError, match="^k3 must be 'auto', 'free' or 'fixed', not 'sometimes'"):
        calibrate_folder(tmp_path / "missing", parse_board(CHARUCO), k3="sometimes")


def test_a_parameter_check_becomes_a_usage_error_naming_the_flag(tmp_path):
    with pytest.raises(UsageError, match="^--k3 must be 'auto', 'free' or 'fixed', not 'sometimes'$"):
        with _as_command_line():
            calibrate_folder(tmp_path / "missing", parse_board(CHARUCO), k3="sometimes")


def test_a_value_error_that_is_no_parameter_check_keeps_its_traceback():
    with pytest.raises(ValueError, match="^operands could not be broadcast"):
        with _as_command_line():
            raise ValueError("operands could not be broadcast together")


@pytest.mark.parametrize("message, expected", [
    ("x (add views or lower min_views)", "x (add views or lower --min-views)"),
    ("x (to look at every image, give give_up_after=0)", "x (to look at every image, give --give-up-after 0)"),
    ("x; keep one (or give pattern to say which)", "x; keep one (or give --pattern to say which)"),
    # names that are not advice stay as they are
    ("/data/min_views/cam0: no such folder", "/data/min_views/cam0: no such folder"),
    ("give patterns a try", "give patterns a try"),
])
def test_advice_on_parameters_is_reworded_for_flags_only(message, expected):
    assert _in_flags(message) == expected
