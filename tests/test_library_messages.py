"""The library names its parameters; the command line names its flags (lipcap.cli_errors)."""

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from lipcap import outdir
from lipcap.atomic import check_file_replaceable, check_output_folder, check_replaceable
from lipcap.board import read_board_file
from lipcap.cli import build_parser, main
from lipcap.cli_errors import as_command_line, in_flags, parser_flags
from lipcap.errors import LipcapError, UsageError, exit_status
from lipcap.export import pca_morph_basis, to_units, write_glb
from lipcap.frames import list_frames
from lipcap.meshseq import write_mesh_sequence
from lipcap.resume import parse_frames
from sample_rigs.boards import covering_poses, render_board_session
from viewer.offscreen import AudioTrack, parse_frames as view_frames, write_video

CHARUCO = "charuco:11x8:15:11:DICT_5X5_100"


def _cli_error(argv, capsys) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert err.startswith("lipcap: error: ") and "\n" not in err and "Traceback" not in err, err
    return rc, err


# -- the rewording itself ---------------------------------------------------------------------------
@pytest.mark.parametrize("message, expected", [
    ("x (choose another name, or overwrite=True to replace it)", "x (choose another name, or --overwrite to replace it)"),
    ("x; choose one with tier=NAME", "x; choose one with --tier NAME"),
    ("x (a words tier: choose the phones tier with tier=NAME)", "x (a words tier: choose the phones tier with --tier NAME)"),
    ("x; raise max_targets, or raise tol_mm, or export pc2", "x; raise --max-targets, or raise --tolerance, or export pc2"),
    ("x; number the frames from 0 or give pattern", "x; number the frames from 0 or give --pattern"),
    # a path or a word that holds a parameter's name is left as it is
    ("/data/tier=1/a.TextGrid: no phones tier", "/data/tier=1/a.TextGrid: no phones tier"),
    ("tiers: overwrite_me", "tiers: overwrite_me"),
])
def test_settings_and_advice_on_parameters_are_reworded_as_flags(message, expected):
    flags = {"overwrite": "--overwrite", "tier": "--tier", "max_targets": "--max-targets", "tol_mm": "--tolerance",
             "pattern": "--pattern"}
    assert in_flags(message, flags) == expected


def test_a_value_error_naming_a_flagged_parameter_is_a_usage_error_naming_the_flag():
    with pytest.raises(UsageError, match=r"^--frames 5:2: empty range$") as e:
        with as_command_line({"frames": "--frames"}):
            raise ValueError("frames 5:2: empty range")
    assert exit_status(e.value) == 2
    with pytest.raises(UsageError, match=r"^--rate must be"):  # a library UsageError that starts with its parameter
        with as_command_line({"rate": "--rate"}):
            raise UsageError("rate must be a number from 0.25 to 4")


def test_a_value_error_of_no_flagged_parameter_keeps_its_traceback():
    with pytest.raises(ValueError, match="^operands could not be broadcast"):
        with as_command_line({"frames": "--frames"}):
            raise ValueError("operands could not be broadcast together")
    with pytest.raises(ValueError, match="^framesets"):  # a longer word is not the parameter
        with as_command_line({"frames": "--frames"}):
            raise ValueError("framesets differ")


def test_a_lipcap_error_keeps_its_class_and_exit_status_one():
    with pytest.raises(LipcapError) as e:
        with as_command_line({"overwrite": "--overwrite"}):
            raise LipcapError("a.yaml: exists; refusing to replace it (or overwrite=True to replace it)")
    assert not isinstance(e.value, UsageError) and str(e.value).endswith("(or --overwrite to replace it)")


def test_the_flags_of_the_verb_that_runs_are_read_from_its_parser():
    parser = build_parser()
    args = parser.parse_args(["export", "seq", "-o", "x.glb"])
    flags = parser_flags(parser, args)
    assert flags["max_targets"] == "--max-targets" and flags["overwrite"] == "--overwrite"
    assert flags["tolerance"] == "--tolerance" and flags["output"] == "--output"
    assert "sequence" not in flags and "help" not in flags  # positional arguments and --help have no flag to name
    assert "min_views" not in flags  # another verb's
    assert parser_flags(parser, parser.parse_args(["calibrate", "DIR", "-o", "r.yaml"]))["min_views"] == "--min-views"


# -- lipcap.atomic ----------------------------------------------------------------------------------
def test_replacing_a_users_file_or_folder_is_refused_naming_the_overwrite_parameter(tmp_path):
    user = tmp_path / "rig.yaml"
    user.write_text("mine")
    with pytest.raises(LipcapError, match=r"rig\.yaml: exists .*or overwrite=True to replace it\)$"):
        check_file_replaceable(user)
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(LipcapError, match=r"notes\.txt.*or overwrite=True to replace only lipcap's own files there\)$"):
        check_replaceable(folder, "calibration report")
    assert user.read_text() == "mine" and (folder / "notes.txt").read_text() == "mine"


def test_an_output_folder_in_place_of_or_under_a_file_is_refused_by_the_check_in_atomic(tmp_path):
    f = tmp_path / "f.txt"
    f.write_text("mine")
    with pytest.raises(LipcapError, match=r"f\.txt: is a file, not a folder for the report"):
        check_output_folder(f, "the report")
    with pytest.raises(LipcapError, match=r"sub: .*f\.txt is a file, so no folder for the report can be made"):
        check_output_folder(f / "sub", "the report")
    assert check_output_folder(tmp_path / "new" / "r", "the report") == tmp_path / "new" / "r"
    assert outdir.check_output_folder is check_output_folder  # the old name, for its callers
    assert f.read_text() == "mine"


def test_calibrate_over_a_users_rig_file_names_the_overwrite_flag(tmp_path, capsys):
    (tmp_path / "DIR" / "cam0").mkdir(parents=True)
    user = tmp_path / "rig.yaml"
    user.write_text("mine")
    rc, err = _cli_error(["calibrate", str(tmp_path / "DIR"), "--board", CHARUCO, "-o", str(user)], capsys)
    assert rc == 1 and "rig.yaml: exists" in err and "--overwrite" in err and "overwrite=True" not in err
    assert user.read_text() == "mine"


# -- lipcap.resume.parse_frames ---------------------------------------------------------------------
@pytest.mark.parametrize("spec, words", [("5:2", "empty range"), ("a:b", "expected A:B"), ("7:9", "outside the frames"),
                                         (3.5, "expected A:B")])
def test_a_bad_frames_range_is_a_value_error_naming_the_parameter(spec, words):
    with pytest.raises(ValueError, match=rf"^frames {spec}: {words}"):
        parse_frames(spec, [0, 1, 2])


# -- lipcap.frames ----------------------------------------------------------------------------------
def test_a_pattern_is_checked_as_a_parameter_and_calibrate_names_its_flag(tmp_path, capsys):
    cam = tmp_path / "DIR" / "cam0"
    cam.mkdir(parents=True)
    cv2.imwrite(str(cam / "000000.png"), np.zeros((8, 8), np.uint8))
    with pytest.raises(ValueError, match=r"^pattern '\{frame\.png': "):
        list_frames(cam, pattern="{frame.png")
    with pytest.raises(TypeError, match="^pattern must be a str, not int"):
        list_frames(cam, pattern=3)
    rc, err = _cli_error(["calibrate", str(tmp_path / "DIR"), "--board", CHARUCO, "-o", str(tmp_path / "rig.yaml"),
                          "--pattern", "{frame.png"], capsys)
    assert rc == 2 and err.startswith("lipcap: error: --pattern '{frame.png': ")
    assert not (tmp_path / "rig.yaml").exists()


# -- lipcap.board -----------------------------------------------------------------------------------
def test_an_unreadable_board_file_advises_the_board_parameter_and_calibrate_its_flag(tmp_path, capsys):
    bad = tmp_path / "board.txt"
    bad.write_bytes(b"\xff\xfe not utf-8")
    with pytest.raises(LipcapError, match=r"board\.txt: cannot be read as a board spec .*; give board=SPEC$"):
        read_board_file(bad)
    (tmp_path / "DIR").mkdir()
    rc, err = _cli_error(["calibrate", str(tmp_path / "DIR"), "--board", f"@{bad}", "-o", str(tmp_path / "r.yaml")], capsys)
    assert rc == 1 and err.endswith("give --board SPEC")


# -- lipcap.export ----------------------------------------------------------------------------------
def _noisy(n=30, v=40, seed=0):
    rng = np.random.default_rng(seed)
    faces = np.array([[i, i + 1, i + 2] for i in range(v - 2)])
    return rng.normal(scale=5.0, size=(n, v, 3)).astype(np.float32), faces


def test_a_basis_that_cannot_reach_the_tolerance_advises_parameters_and_export_its_flags(tmp_path, capsys):
    frames, faces = _noisy()
    with pytest.raises(LipcapError, match=r"raise max_targets, or raise tol_mm, or export pc2 or usd$"):
        pca_morph_basis(frames, "m", "y", max_targets=2, tol_mm=0.001)
    seq = write_mesh_sequence(tmp_path / "s", frames, faces, {"lips": [0, 1]}, fps=60)
    rc, err = _cli_error(["export", str(seq), "-o", str(tmp_path / "x.glb"), "--max-targets", "2",
                          "--tolerance", "0.001"], capsys)
    assert rc == 1 and err.endswith("raise --max-targets, or raise --tolerance, or export pc2 or usd")
    assert not (tmp_path / "x.glb").exists()


def test_units_axis_and_frame_rate_of_the_writers_are_value_errors_naming_the_parameter(tmp_path):
    frames, faces = _noisy(n=3)
    with pytest.raises(ValueError, match="^units 'km': expected one of"):
        to_units(frames, "km", "y")
    with pytest.raises(ValueError, match="^up 'x': expected y or z$"):
        to_units(frames, "m", "x")
    with pytest.raises(ValueError, match="^fps 0: must be positive$"):
        write_glb(tmp_path / "x.glb", pca_morph_basis(frames, max_targets=3), faces, fps=0)
    assert not (tmp_path / "x.glb").exists()


# -- sample_rigs.boards -----------------------------------------------------------------------------
def test_board_session_parameters_are_value_errors_and_rig_boards_names_the_flag(tmp_path, capsys):
    with pytest.raises(ValueError, match="^views must be at least 1, not 0$"):
        render_board_session(tmp_path / "a", views=0, progress=False)
    with pytest.raises(ValueError, match="^poses must be 'cover' or 'random', not 'grid'$"):
        render_board_session(tmp_path / "a", views=1, poses="grid", progress=False)
    with pytest.raises(ValueError, match="^n must be at least 1, not 0$"):
        covering_poses(0, None, None)
    rc, err = _cli_error(["rig", "boards", "-o", str(tmp_path / "b"), "--views", "0"], capsys)
    assert rc == 2 and err == "lipcap: error: --views must be at least 1, not 0"
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


# -- viewer.offscreen -------------------------------------------------------------------------------
def test_viewer_frames_are_checked_as_a_parameter():
    with pytest.raises(ValueError, match=r"^frames 'x:y': expected i, a:b"):
        view_frames("x:y", 10)
    with pytest.raises(ValueError, match=r"^frames '12': frame 12 is out of range"):
        view_frames("12", 10)
    with pytest.raises(UsageError, match=r"^--frames '12': frame 12 is out of range"):
        with as_command_line({"frames": "--frames"}):
            view_frames("12", 10)


def test_a_video_with_sound_of_frames_out_of_order_is_a_value_error_naming_frames(tmp_path):
    scene = SimpleNamespace(n_frames=10, fps=60.0)  # refused before anything is rendered
    with pytest.raises(ValueError, match="^frames: a video with sound needs consecutive frames"):
        write_video(scene, tmp_path / "v.mp4", frames=[0, 2, 4], audio=AudioTrack(tmp_path / "a.wav"))
    assert not list(tmp_path.iterdir())
