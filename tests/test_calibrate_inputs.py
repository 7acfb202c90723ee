"""Calibration input folders: empty cameras, a wrong board spec, and damaged detection caches."""

import io
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from fuzzing import examples  # noqa: E402

import capture.detect as detect
from capture.detect import detect_session, find_camera_images
from lipcap.board import parse_board
from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.rigfile import Rig
from sample_rigs.boards import render_board_session
from sample_rigs.rig import default_rig

ROOT = Path(__file__).resolve().parents[1]
CAM = "left_ir0"
CHARUCO = "charuco:11x8:15:11:DICT_5X5_100"


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """Ten views of the default ChArUco board, one camera, 640 x 512."""
    full = default_rig(640, 512)[0]
    out = tmp_path_factory.mktemp("boards") / "charuco1"
    return render_board_session(out, views=10, board="charuco", width=640, height=512, supersample=1, jobs=1,
                                progress=False, rig=Rig({CAM: full[CAM]}, []))


@pytest.fixture()
def images(session, tmp_path):
    d = tmp_path / "imgs"
    shutil.copytree(session / "images", d)
    return d


def _one_line_cli_error(argv, capsys) -> str:
    rc = main(argv)
    err = capsys.readouterr().err.strip().replace("\r", "\n").splitlines()
    assert rc == 1 and err and "Traceback" not in "".join(err)
    assert err[-1].startswith("lipcap: error: ")
    return err[-1]


def _tiny_images(d, n):
    d.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(d / f"{i:06d}.png"), np.full((8, 8), 128, np.uint8))


# --------------------------------------------------------------------------- empty camera folders

def test_an_empty_camera_folder_is_an_error_naming_it(tmp_path, capsys):
    d = tmp_path / "DIR"
    _tiny_images(d / "cam0", 2)
    _tiny_images(d / "cam1", 2)
    (d / "cam3").mkdir()
    out = tmp_path / "rig.yaml"
    err = _one_line_cli_error(["calibrate", str(d), "--board", CHARUCO, "-o", str(out), "--jobs", "1"], capsys)
    assert f"{d / 'cam3'}: no board images (the folder is empty); remove the folder or add images" in err
    assert not out.exists() and (d / "cam3").is_dir()  # nothing written, nothing removed


def test_a_camera_folder_of_other_files_names_one_of_them(tmp_path):
    d = tmp_path / "DIR"
    _tiny_images(d / "cam0", 2)
    (d / "cam2").mkdir()
    (d / "cam2" / "000000.raw").write_bytes(b"\0" * 64)
    (d / "cam2" / "notes.txt").write_text("focus 1.2 m")
    with pytest.raises(LipcapError, match=r"cam2: no board images \(none of its 2 entries is a .png, .*e\.g\. 000000\.raw\)"):
        find_camera_images(d)


def test_a_camera_folder_that_cannot_be_listed_is_a_one_line_error(tmp_path, monkeypatch):
    d = tmp_path / "DIR"
    _tiny_images(d / "cam0", 2)
    _tiny_images(d / "cam1", 2)
    real = Path.iterdir

    def iterdir(self):  # as for a folder of another user's (the tests may run as root, whom chmod does not stop)
        if self.name == "cam1":
            raise PermissionError(13, "Permission denied", str(self))
        return real(self)

    monkeypatch.setattr(Path, "iterdir", iterdir)
    with pytest.raises(LipcapError, match=r"cam1: cannot be listed \(Permission denied\)"):
        find_camera_images(d)


def test_a_cache_or_report_kept_in_the_image_folder_is_not_a_camera(images):
    board = parse_board(CHARUCO)
    (images / "report").mkdir()
    (images / "report" / "calibration.json").write_text("{}")
    (images / "cache").mkdir()  # as an interrupted run may leave it: no entry yet
    first = detect_session(images, board, jobs=1, progress=False, cache=images / "cache")
    assert list(first) == [CAM]
    assert len(list((images / "cache" / CAM).glob("*.npz"))) == 10
    # a later run that is not told of the cache still recognises it
    assert list(find_camera_images(images)) == [CAM]


def test_too_few_usable_views_name_the_camera_and_the_remedy(images, monkeypatch):
    real = detect.detect_file

    def two_found(task):
        r = real(task)
        if not task[0].endswith(("000000.png", "000001.png")):
            r = {**r, "ids": np.zeros(0, np.int32), "corners": np.zeros((0, 2))}
        return r

    monkeypatch.setattr(detect, "detect_file", two_found)
    with pytest.raises(LipcapError, match=f"camera {CAM}: the board was found in only 2 of 10 images; .* lower min_views"):
        detect_session(images, parse_board(CHARUCO), jobs=1, progress=False)


def test_too_few_usable_views_name_the_flag_on_the_command_line(images, tmp_path, monkeypatch, capsys):
    def two_found(task):  # no detector run: the first two images show ten corners, the others none
        found = task[0].endswith(("000000.png", "000001.png"))
        return {"size": (640, 512), "ids": np.arange(10 if found else 0, dtype=np.int32),
                "corners": np.full((10 if found else 0, 2), 100.0), "note": ""}

    monkeypatch.setattr(detect, "detect_file", two_found)
    err = _one_line_cli_error(["calibrate", str(images), "--board", CHARUCO, "-o", str(tmp_path / "rig.yaml"),
                               "--jobs", "1", "--min-views", "3"], capsys)
    assert err.endswith("found in only 2 of 10 images; at least 3 views are needed (add views of the board from "
                        "this camera or lower --min-views)")


def test_a_malformed_or_binary_board_txt_is_a_one_line_error_naming_it(tmp_path, capsys):
    d = tmp_path / "DIR"
    _tiny_images(d / "cam0", 2)
    (d / "board.txt").write_text("chessboard:5x5:.\n")
    err = _one_line_cli_error(["calibrate", str(d), "-o", str(tmp_path / "rig.yaml")], capsys)
    assert f"{d / 'board.txt'}: board 'chessboard:5x5:.': the square side '.'" in err
    (d / "board.txt").write_bytes(b"\xff\xfe\x00chess")
    err = _one_line_cli_error(["calibrate", str(d), "-o", str(tmp_path / "rig.yaml")], capsys)
    assert f"{d / 'board.txt'}: cannot be read as a board spec" in err and "give --board" in err


def _detect_with_stderr(images, stderr):
    code = ("import sys; from capture.detect import detect_session; from lipcap.board import parse_board; "
            f"detect_session(sys.argv[1], parse_board({CHARUCO!r}), jobs=1, progress=True)")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen([sys.executable, "-c", code, str(images)], stderr=stderr, stdout=subprocess.DEVNULL, env=env)


def test_detection_shows_a_progress_bar_on_a_terminal_only(images):
    import fcntl
    import pty
    import struct
    import termios
    import threading

    master, slave = pty.openpty()
    # a terminal 80 columns wide (a new one has 0, into which tqdm fits nothing)
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    seen = []

    def read():  # drained as it comes: a full terminal buffer would block the writer
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the other end closed
                return
            if not chunk:
                return
            seen.append(chunk)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    proc = _detect_with_stderr(images, slave)
    try:
        assert proc.wait(120) == 0
    finally:
        os.close(slave)
        reader.join(10)
        os.close(master)
    out = b"".join(seen)
    assert b"detect board" in out and b"/10 " in out
    proc = _detect_with_stderr(images, subprocess.PIPE)  # a log file or a pipe: no bar
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and b"detect board" not in err


# --------------------------------------------------------------------------- a wrong board spec stops early

def _counting_miss(monkeypatch, found_in=()):
    """Replace detection by a counter: nothing found, except in the images named in ``found_in``."""
    calls = []

    def fake(task):
        calls.append(os.path.basename(task[0]))
        hit = os.path.basename(task[0]) in found_in
        return {"size": (640, 512), "ids": np.arange(54 if hit else 0, dtype=np.int32),
                "corners": np.zeros((54 if hit else 0, 2)), "note": "" if hit else "no complete 9x6 chessboard found"}

    monkeypatch.setattr(detect, "detect_file", fake)
    return calls


def _cheap_look(monkeypatch, says_markers_only=lambda name: False):
    """Replace the cheap look of the first images by ``says_markers_only(file name)``."""
    current = [""]  # the image being probed (jobs=1: in this process)
    real = detect.probe_file

    def probe(task):
        current[0] = os.path.basename(task[0])
        return real(task)

    monkeypatch.setattr(detect, "probe_file", probe)
    monkeypatch.setattr(detect, "_looks_like_markers_only", lambda gray, board: says_markers_only(current[0]))


def test_a_chessboard_in_none_of_the_first_images_stops_after_them(images, monkeypatch):
    calls = _counting_miss(monkeypatch)
    _cheap_look(monkeypatch)  # the cheap look passes every image: each is searched in full
    with pytest.raises(LipcapError) as e:
        detect_session(images, parse_board("chessboard:9x6:25"), jobs=1, progress=False, give_up_after=3)
    assert calls == ["000000.png", "000001.png", "000002.png"]  # of 10
    msg = str(e.value)
    assert msg.startswith(f"no chessboard:9x6:25 found in the first 3 images of camera {CAM} ({images / CAM}); "
                          "is the board spec right?")
    # the hint comes from the images themselves: the session's board is printed with DICT_5X5 markers
    assert "the images look like a ChArUco board" in msg
    assert "markers of DICT_5X5_50 or a larger 5X5 dictionary in left_ir0/000000.png" in msg
    assert msg.endswith("(to look at every image, give give_up_after=0)")  # the parameter, not the flag


def test_on_charuco_images_a_chessboard_is_given_up_without_a_full_search(images, monkeypatch):
    calls = _counting_miss(monkeypatch)  # the real cheap look, a counter for the full search
    with pytest.raises(LipcapError) as e:
        detect_session(images, parse_board("chessboard:9x6:25"), jobs=1, progress=False, give_up_after=3)
    assert calls == []
    assert str(e.value).startswith(f"no chessboard:9x6:25 found in the first 3 images of camera {CAM}")


def test_the_cheap_look_on_charuco_images_is_quick_and_on_a_chessboard_defers_to_the_full_search(images, tmp_path):
    board = parse_board("chessboard:9x6:25")
    gray = detect.read_gray(images / CAM / "000000.png")
    t0 = time.perf_counter()
    assert detect._looks_like_markers_only(gray, board)
    assert time.perf_counter() - t0 < 1.0  # a full search of this image takes a second or more
    chess = render_board_session(tmp_path / "chess", views=3, board="chessboard", width=640, height=512,
                                 supersample=1, jobs=1, progress=False, rig=Rig({CAM: default_rig(640, 512)[0][CAM]}, []))
    aruco = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    for p in sorted((chess / "images" / CAM).glob("*.png")):
        gray = detect.read_gray(p)
        assert not detect._looks_like_markers_only(gray, board), p
        # with ArUco markers beside the chessboard (a poster on the wall), the quick chessboard check still passes
        for k in range(4):  # 56 px each, quiet zone included
            gray[5:61, 5 + 61 * k:61 + 61 * k] = cv2.copyMakeBorder(cv2.aruco.generateImageMarker(aruco, k, 36),
                                                                   10, 10, 10, 10, cv2.BORDER_CONSTANT, value=255)
        ids = cv2.aruco.ArucoDetector(aruco, cv2.aruco.DetectorParameters()).detectMarkers(gray)[1]
        assert ids is not None and len(ids) == 4
        assert not detect._looks_like_markers_only(gray, board), p


def test_images_the_cheap_look_counted_out_are_searched_in_full_when_the_board_is_found(images, monkeypatch):
    # the cheap look calls the first two images markers only; the third passes it and shows the board
    calls = _counting_miss(monkeypatch, found_in={"000002.png", "000005.png", "000006.png", "000009.png"})
    _cheap_look(monkeypatch, lambda name: name in ("000000.png", "000001.png"))
    dets = detect_session(images, parse_board("chessboard:9x6:25"), jobs=1, progress=False, give_up_after=3)
    assert sorted(calls) == [f"{i:06d}.png" for i in range(10)]  # every image searched in full, once
    assert sum(d.found for d in dets[CAM]) == 4 and len(dets[CAM]) == 10
    assert not any("ArUco markers" in d.note for d in dets[CAM])  # no provisional result left


def test_a_chessboard_found_among_the_first_images_lets_every_image_be_looked_at(images, monkeypatch):
    calls = _counting_miss(monkeypatch, found_in={"000002.png", "000005.png", "000006.png", "000009.png"})
    _cheap_look(monkeypatch)
    dets = detect_session(images, parse_board("chessboard:9x6:25"), jobs=1, progress=False, give_up_after=3)
    assert len(calls) == 10 and sum(d.found for d in dets[CAM]) == 4
    calls.clear()
    with pytest.raises(LipcapError, match="in the first 2 images"):  # the image that shows it is the third
        detect_session(images, parse_board("chessboard:9x6:25"), jobs=1, progress=False, give_up_after=2)
    assert len(calls) == 2


def test_give_up_after_0_looks_at_every_image(images, monkeypatch):
    calls = _counting_miss(monkeypatch)
    _cheap_look(monkeypatch, lambda name: True)  # not asked: with 0 there are no first images
    with pytest.raises(LipcapError, match=f"no board of spec chessboard:9x6:25 found in any of 10 images of camera {CAM}"):
        detect_session(images, parse_board("chessboard:9x6:25"), jobs=1, progress=False, give_up_after=0)
    assert len(calls) == 10


def test_a_wrong_charuco_dictionary_is_named_with_the_one_seen(images):
    with pytest.raises(LipcapError, match="found in any of 10 images of camera left_ir0 .*markers of DICT_5X5_50 "
                                          "or a larger 5X5 dictionary"):
        detect_session(images, parse_board("charuco:11x8:15:11:DICT_4X4_50"), jobs=1, progress=False)


def test_the_command_stops_on_a_wrong_chessboard_with_one_line(images, tmp_path, capsys):
    # the real detector, one image: a 9x6 chessboard is not found on these ChArUco renders
    out = tmp_path / "rig.yaml"
    err = _one_line_cli_error(["calibrate", str(images), "--board", "chessboard:9x6:25", "-o", str(out),
                               "--jobs", "1", "--give-up-after", "1", "--cache", str(tmp_path / "cache")], capsys)
    assert f"no chessboard:9x6:25 found in the first 1 images of camera {CAM}" in err
    assert err.endswith("(to look at every image, give --give-up-after 0)")  # the flag, not the parameter
    assert not out.exists()
    # the one image looked at was counted out by the cheap look: a provisional result, not cached
    assert list((tmp_path / "cache" / CAM).glob("*.npz")) == []


# --------------------------------------------------------------------------- the detection cache

def test_damaged_cache_entries_are_detected_again(images, tmp_path, monkeypatch):
    board = parse_board(CHARUCO)
    cache = tmp_path / "cache"
    plain = detect_session(images, board, jobs=1, progress=False, cache=cache)
    entries = sorted((cache / CAM).glob("*.npz"))
    entries[0].write_bytes(os.urandom(300))
    entries[1].write_bytes(entries[1].read_bytes()[:200])  # truncated
    with np.load(entries[2]) as z:
        fields = dict(z)
    np.savez(entries[2], **{**fields, "corners": np.zeros(3)})  # the wrong shape
    np.savez(entries[3], **{**fields, "ids": np.full_like(fields["ids"], 10**6)})  # ids off the board
    buf = io.BytesIO()
    np.save(buf, np.zeros(3))
    entries[4].write_bytes(buf.getvalue())  # a .npy behind the .npz name
    damaged = sorted(e.name[:-4] for e in entries[:5])
    calls = []
    real = detect.detect_file
    monkeypatch.setattr(detect, "detect_file", lambda t: calls.append(os.path.basename(t[0])) or real(t))
    again = detect_session(images, board, jobs=1, progress=False, cache=cache)
    assert sorted(calls) == damaged
    for a, b in zip(plain[CAM], again[CAM]):
        np.testing.assert_array_equal(a.ids, b.ids)
        np.testing.assert_array_equal(a.corners, b.corners)
    calls.clear()
    detect_session(images, board, jobs=1, progress=False, cache=cache)  # repaired by the rerun
    assert calls == []


def test_an_image_changed_in_size_or_time_is_detected_again(images, tmp_path, monkeypatch):
    board = parse_board(CHARUCO)
    cache = tmp_path / "cache"
    detect_session(images, board, jobs=1, progress=False, cache=cache)
    a, b = images / CAM / "000003.png", images / CAM / "000007.png"
    st_a = a.stat()
    os.utime(a, ns=(st_a.st_atime_ns, st_a.st_mtime_ns + 10**9))  # touched: same bytes, new time
    st_b = b.stat()
    cv2.imwrite(str(b), cv2.imread(str(b), cv2.IMREAD_UNCHANGED), [cv2.IMWRITE_PNG_COMPRESSION, 0])
    assert b.stat().st_size != st_b.st_size
    os.utime(b, ns=(st_b.st_atime_ns, st_b.st_mtime_ns))  # rewritten: other size, the old time
    calls = []
    real = detect.detect_file
    monkeypatch.setattr(detect, "detect_file", lambda t: calls.append(os.path.basename(t[0])) or real(t))
    detect_session(images, board, jobs=1, progress=False, cache=cache)
    assert sorted(calls) == ["000003.png", "000007.png"]


_FIELDS = ["spec", "detector", "mtime_ns", "bytes", "size", "ids", "corners", "note"]
_ARRAYS = st.one_of(
    st.integers(-2**63, 2**63 - 1).map(np.int64),
    st.floats().map(np.float64),
    st.text(max_size=10).map(np.array),
    st.lists(st.integers(-5, 10**6), max_size=6).map(lambda v: np.array(v, np.int64)),
    st.lists(st.floats(), max_size=8).map(lambda v: np.array(v, np.float64).reshape(-1, 2) if len(v) % 2 == 0 else np.array(v)),
    st.just(np.zeros((2, 3, 4))),
    st.just(np.array([], dtype=bool)),
)


@st.composite
def _damaged(draw, fields):
    kind = draw(st.sampled_from(["bytes", "truncated", "mutated", "dropped"]))
    if kind == "bytes":
        return ("raw", draw(st.binary(max_size=400)))
    if kind == "dropped":
        return ("npz", {k: v for k, v in fields.items() if k != draw(st.sampled_from(_FIELDS))})
    if kind == "truncated":
        return ("cut", draw(st.integers(0, 2000)))
    new = dict(fields)
    for k in draw(st.lists(st.sampled_from(_FIELDS), min_size=1, max_size=3, unique=True)):
        new[k] = draw(_ARRAYS)
    return ("npz", new)


_CACHE_TRIED = {"entries": 0, "hit": 0, "miss": 0}  # counts of the property test, read by whoever runs it by hand


def test_any_damaged_cache_entry_is_a_miss_or_a_valid_detection(session, tmp_path_factory):
    board = parse_board(CHARUCO)
    root = tmp_path_factory.mktemp("cachefuzz")
    img = root / "imgs" / CAM / "000000.png"
    img.parent.mkdir(parents=True)
    shutil.copy(session / "images" / CAM / "000000.png", img)
    cache = root / "cache"
    detect._cache_save(cache, img, CAM, CHARUCO, detect.detect_file((str(img), CHARUCO)))
    entry = detect._cache_file(cache, img, CAM)
    good = entry.read_bytes()
    with np.load(entry) as z:
        fields = dict(z)
    assert detect._cache_load(cache, img, CAM, CHARUCO, board) is not None

    @settings(max_examples=examples(150), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(_damaged(fields))
    def check(damage):
        how, what = damage
        if how == "raw":
            entry.write_bytes(what)
        elif how == "cut":
            entry.write_bytes(good[:what])
        else:
            with zipfile.ZipFile(entry, "w") as zf:  # np.savez's own layout, any arrays
                for k, v in what.items():
                    with zf.open(f"{k}.npy", "w") as f:
                        np.lib.format.write_array(f, np.asanyarray(v), allow_pickle=False)
        _CACHE_TRIED["entries"] += 1
        r = detect._cache_load(cache, img, CAM, CHARUCO, board)
        if r is None:
            _CACHE_TRIED["miss"] += 1
            return
        _CACHE_TRIED["hit"] += 1
        assert len(r["size"]) == 2 and all(v > 0 for v in r["size"])
        assert r["ids"].dtype == np.int32 and r["corners"].shape == (len(r["ids"]), 2)
        assert ((r["ids"] >= 0) & (r["ids"] < len(board.object_points()))).all()
        assert np.isfinite(r["corners"]).all() and isinstance(r["note"], str)

    check()
