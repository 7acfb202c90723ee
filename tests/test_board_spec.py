"""Board spec strings: every malformed spec is a one-line error naming it and the expected form."""

import pytest
from hypothesis import given, settings, strategies as st
from fuzzing import examples  # noqa: E402

from lipcap.board import CHARUCO_FORM, CHESSBOARD_FORM, BoardSpec, parse_board
from lipcap.errors import LipcapError

VALID = ["charuco:11x8:15:11:DICT_5X5_100", "chessboard:9x6:25", "charuco:5x7:30.5:22.25:DICT_APRILTAG_36h11",
         "chessboard:3x3:0.5"]


def _error(spec) -> str:
    with pytest.raises(LipcapError) as e:
        parse_board(spec)
    msg = str(e.value)
    assert "\n" not in msg and len(msg) < 700
    return msg


@pytest.mark.parametrize("spec, what, form", [
    ("charuco:11x8:1.2.3:11:DICT_5X5_100", "square side '1.2.3'", CHARUCO_FORM),
    ("chessboard:5x5:.", "square side '.'", CHESSBOARD_FORM),
    ("chessboard:9x6", "2 ':'-separated fields, not 3", CHESSBOARD_FORM),
    ("charuco:11x8:15:11", "4 ':'-separated fields, not 5", CHARUCO_FORM),
    ("chessboard:9x6:inf", "square side 'inf'", CHESSBOARD_FORM),
    ("chessboard:9x6:nan", "square side 'nan'", CHESSBOARD_FORM),
    ("chessboard:9x6:-25", "square side '-25'", CHESSBOARD_FORM),
    ("chessboard:9x6:0", "square side '0'", CHESSBOARD_FORM),
    ("chessboard:9x6:1e400", "square side '1e400'", CHESSBOARD_FORM),
    ("chessboard:9x6:1_0", "square side '1_0'", CHESSBOARD_FORM),
    ("charuco:11x8:15:nan:DICT_5X5_100", "marker side 'nan'", CHARUCO_FORM),
    ("charuco:11x8:15:15:DICT_5X5_100", "marker side (15 mm) must be smaller than the square (15 mm)", CHARUCO_FORM),
    ("charuco:11x8:15:20:DICT_5X5_100", "marker side (20 mm) must be smaller", CHARUCO_FORM),
    ("charuco:11x8:15:11:DICT_9X9_100", "unknown ArUco dictionary 'DICT_9X9_100'", CHARUCO_FORM),
    ("charuco:11x8:15:11:5X5_100", "unknown ArUco dictionary '5X5_100'", CHARUCO_FORM),
    ("charuco:30x30:15:11:DICT_4X4_50", "needs 450 markers but DICT_4X4_50 has only 50", CHARUCO_FORM),
    ("chessboard:2x6:25", "a 2x6 board; it needs 3 to 100 inner corners", CHESSBOARD_FORM),
    ("charuco:101x8:5:4:DICT_4X4_1000", "a 101x8 board; it needs 3 to 100 squares", CHARUCO_FORM),
    ("chessboard:" + "9" * 5000 + "x6:25", "needs 3 to 100 inner corners", CHESSBOARD_FORM),
    ("chessboard:99x6:1000", "larger than 10000 mm", CHESSBOARD_FORM),
    ("chessboard:3x3:5000", "square side '5000' is not a number of mm from 0.01 to 1000", CHESSBOARD_FORM),
    ("chessboard:9x6:0.001", "square side '0.001'", CHESSBOARD_FORM),
    ("chessboard:9by6:25", "the grid '9by6' is not COLSxROWS", CHESSBOARD_FORM),
    ("chessboard:９x６:25", "is not COLSxROWS", CHESSBOARD_FORM),  # full-width digits, which int() would take
])
def test_malformed_spec_is_one_line_naming_spec_problem_and_form(spec, what, form):
    msg = _error(spec)
    assert msg.startswith(f"board {spec[:70]!r}"[:-1])
    assert what in msg
    assert f"expected '{form}'" in msg


def test_unknown_kind_names_both_forms():
    msg = _error("charucco:11x8:15:11:DICT_5X5_100")
    assert "unknown board kind 'charucco'" in msg and CHARUCO_FORM in msg and CHESSBOARD_FORM in msg
    assert CHARUCO_FORM in _error("") and CHESSBOARD_FORM in _error(None)


def test_a_huge_spec_is_shown_shortened():
    msg = _error("chessboard:9x6:" + "1" * 100_000)
    assert len(msg) < 400 and "..." in msg


@pytest.mark.parametrize("spec", VALID)
def test_valid_specs_parse_and_print_back_exactly(spec):
    b = parse_board(spec)
    assert isinstance(b, BoardSpec) and str(b) == spec and parse_board(str(b)) == b


def test_kind_and_dictionary_case_and_spaces_are_forgiven():
    b = parse_board("  ChArUco : 11x8 : 15 : 11 : dict_5x5_100 ")
    assert b == parse_board("charuco:11x8:15:11:DICT_5X5_100")


def test_printed_spec_keeps_every_digit_of_the_sizes():
    # workers and the detection cache get str(board): a rounded square size would be another board
    b = parse_board("charuco:11x8:15.123456789:11.0625:DICT_5X5_100")
    assert parse_board(str(b)) == b and b.square_mm == 15.123456789


_FIELD = st.one_of(
    st.text(max_size=12),
    st.sampled_from(["", ".", "1.2.3", "inf", "-inf", "nan", "0", "-1", "1e400", "1e-400", "1e308", "0x10", "1_5",
                     "15", "11", "9x6", "0x0", "3x3", "100x100", "101x3", "99999999999x2", "DICT_5X5_100",
                     "DICT_4X4_50", "DICT_FOO", "dict_apriltag_36h11", "٣x٣", " 7 "]),
    st.integers(-10**6, 10**30).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)


@st.composite
def _mutated(draw):
    fields = draw(st.sampled_from(VALID)).split(":")
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["replace", "drop", "add"]))
        i = draw(st.integers(0, len(fields) - 1))
        if op == "replace":
            fields[i] = draw(_FIELD)
        elif op == "drop" and len(fields) > 1:
            del fields[i]
        else:
            fields.insert(i, draw(_FIELD))
    return ":".join(fields)


_TRIED = {"specs": 0, "parsed": 0, "errors": 0}  # counts of the property test, read by whoever runs it by hand


@settings(max_examples=examples(1500), deadline=None)
@given(st.one_of(st.text(max_size=60), _mutated()))
def test_any_string_gives_a_board_or_a_one_line_lipcap_error(spec):
    _TRIED["specs"] += 1
    try:
        b = parse_board(spec)
    except LipcapError as e:
        _TRIED["errors"] += 1
        assert "\n" not in str(e) and str(e).startswith("board ")
        return
    _TRIED["parsed"] += 1
    assert isinstance(b, BoardSpec) and parse_board(str(b)) == b
    assert b.marker_mm < b.square_mm if b.kind == "charuco" else b.marker_mm == 0
    assert len(b.object_points()) == b.corners_shape[0] * b.corners_shape[1]
    if b.kind == "charuco":
        b.cv2_board()  # OpenCV accepts it (enough markers in the dictionary)

