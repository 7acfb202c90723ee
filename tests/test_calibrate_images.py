"""Calibration from rendered board images (sample_rigs sessions with exact truth).

One stereo pair at 640 x 512 keeps the renders short; the 6-camera rig at
full size is ``lipcap bench calibrate``.
"""

import json
import shutil

import cv2
import numpy as np
import pytest

from capture.detect import detect_board, read_gray
from capture.extrinsics import relative_pose
from lipcap.board import parse_board
from lipcap.cli import main
from lipcap.rigfile import Rig, read_rig
from sample_rigs.boards import render_board_session
from sample_rigs.rig import default_rig
from scenes import pair_rig as _pair_rig

PAIR = ("left_ir0", "left_ir1")


@pytest.fixture(scope="module")
def charuco_session(tmp_path_factory):
    out = tmp_path_factory.mktemp("boards") / "charuco"
    return render_board_session(out, views=10, board="charuco", width=640, height=512, supersample=1, jobs=1,
                                progress=False, rig=_pair_rig())


@pytest.fixture(scope="module")
def chessboard_session(tmp_path_factory):
    out = tmp_path_factory.mktemp("boards") / "chess"
    # a plain chessboard must be seen whole: the random walk's views, most of them whole
    return render_board_session(out, views=8, board="chessboard", width=640, height=512, supersample=1, jobs=1,
                                progress=False, rig=_pair_rig(), poses="random")


def _detection_errors(session, camera):
    board = parse_board((session / "board.txt").read_text().strip())
    truth = np.load(session / "truth" / "corners" / f"{camera}.npy")
    errs, found = [], 0
    for v in range(truth.shape[0]):
        ids, xy, _ = detect_board(read_gray(session / "images" / camera / f"{v:06d}.png"), board)
        if ids is None:
            continue
        found += 1
        t = truth[v][ids]
        assert np.isfinite(t).all(), "a corner was reported where the truth says none is visible"
        errs.append(xy - t)
    return np.concatenate(errs), found


@pytest.mark.parametrize("which", ["charuco", "chessboard"])
def test_detected_corners_match_true_projections(which, charuco_session, chessboard_session):
    session = charuco_session if which == "charuco" else chessboard_session
    e, found = _detection_errors(session, "left_ir0")
    n = np.linalg.norm(e, axis=1)
    assert found >= 2
    assert np.median(np.abs(e)) < 0.08  # per axis, pixels
    assert np.percentile(n, 95) < 0.5
    # every corner carries its own id: for the chessboard, the 180 degree ambiguity
    # is settled from the printed colours (a wrong order would be off by whole
    # squares, 30 px and more here; single corners at the image border may be off by a few px)
    assert n.max() < 5.0


def test_calibrate_command_writes_rig_and_report_at_the_noise_floor(charuco_session, tmp_path, capsys):
    out = tmp_path / "rig.yaml"
    rc = main(["calibrate", str(charuco_session / "images"), "--board", "charuco:11x8:15:11:DICT_5X5_100",
               "-o", str(out), "--report", str(tmp_path / "report"), "--json", "--jobs", "1",
               "--align-to", str(charuco_session / "truth" / "rig.yaml")])
    assert rc == 0
    cap = capsys.readouterr()
    s = json.loads(cap.out)
    # OpenCV reads the file; our reader gives the same cameras
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    assert fs.getNode("left_ir1").getNode("K").mat().shape == (3, 3)
    fs.release()
    rig, truth = read_rig(out), read_rig(charuco_session / "truth" / "rig.yaml")
    assert rig.pairs == [PAIR]
    assert "aligned" in s["rig_frame"]
    for n in PAIR:  # --align-to: expressed in the true rig's frame
        assert np.linalg.norm(rig[n].centre - truth[n].centre) < 2.0
    # the rendered session reaches every image corner of both cameras: no coverage warning
    assert s["warnings"] == [] and "warning" not in cap.err
    for n in PAIR:
        c = s["cameras"][n]
        assert set(c) >= {"rms_px", "K", "dist", "views_rejected", "coverage", "k3"}
        assert c["coverage"]["image_corners_covered"] == 4
        # ten views of one pair at 640 x 512 pin the intrinsics down less than the
        # floors (those hold at full size: test_calibrate_points, the benchmark), but
        # the truth must lie within the uncertainty the report states
        fe = np.abs(np.diag(rig[n].K)[:2] - np.diag(truth[n].K)[:2])
        pe = np.abs(rig[n].K[:2, 2] - truth[n].K[:2, 2])
        assert (fe < 4 * np.array(c["focal_std_px"]) + 0.1).all(), (n, fe, c["focal_std_px"])
        assert (pe < 4 * np.array(c["principal_point_std_px"]) + 0.1).all(), (n, pe, c["principal_point_std_px"])
    p = s["pairs"]["left_ir0/left_ir1"]
    Rt, Tt = relative_pose(truth[PAIR[0]], truth[PAIR[1]])
    assert abs(p["baseline_mm"] - np.linalg.norm(Tt)) < 0.3
    # reprojection and epipolar RMS at the detector's noise floor on these renders
    e, _ = _detection_errors(charuco_session, "left_ir0")
    floor = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    assert s["rms_px"] < 1.2 * floor
    assert p["epipolar_rms_px"] < 2.0 * floor
    for n in PAIR:
        assert (tmp_path / "report" / f"{n}.png").stat().st_size > 10_000
    assert (tmp_path / "report" / "rectified_left_ir0_left_ir1.png").exists()
    assert json.loads((tmp_path / "report" / "calibration.json").read_text())["rms_px"] == s["rms_px"]


def _run_error(argv, capsys):
    rc = main(argv)
    err = capsys.readouterr().err.strip().replace("\r", "\n").splitlines()[-1]
    assert rc == 1 and err.startswith("lipcap: error: ") and "\n" not in err and "Traceback" not in err
    return err


def test_folder_without_images_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "imgs" / "left_ir0").mkdir(parents=True)
    err = _run_error(["calibrate", str(tmp_path / "imgs"), "--board", "chessboard:9x6:25", "-o", str(tmp_path / "r.yaml")],
                     capsys)
    assert "no images found" in err
    assert not (tmp_path / "r.yaml").exists()


def test_wrong_board_spec_names_spec_images_and_camera(charuco_session, tmp_path, capsys):
    err = _run_error(["calibrate", str(charuco_session / "images"), "--board", "charuco:11x8:15:11:DICT_4X4_50",
                      "-o", str(tmp_path / "r.yaml"), "--jobs", "1"], capsys)
    assert "no board of spec charuco:11x8:15:11:DICT_4X4_50 found in any of 10 images of camera left_ir0" in err
    err = _run_error(["calibrate", str(charuco_session / "images"), "--board", "chessboard:9x6",
                      "-o", str(tmp_path / "r.yaml")], capsys)
    assert "expected" in err
    assert not (tmp_path / "r.yaml").exists()


def test_too_few_views_and_mixed_sizes_are_errors(charuco_session, tmp_path, capsys):
    d = tmp_path / "few"
    for cam in PAIR:
        (d / cam).mkdir(parents=True)
        for p in sorted((charuco_session / "images" / cam).glob("*.png"))[:3]:
            shutil.copy(p, d / cam / p.name)
    err = _run_error(["calibrate", str(d), "-o", str(tmp_path / "r.yaml"), "--board", "charuco:11x8:15:11:DICT_5X5_100",
                      "--jobs", "1"], capsys)
    assert "found in only 3 of 3 images; at least 4 views are needed" in err
    small = cv2.resize(read_gray(d / PAIR[0] / "000000.png"), (320, 256))
    cv2.imwrite(str(d / PAIR[0] / "000001.png"), small)
    err = _run_error(["calibrate", str(d), "-o", str(tmp_path / "r.yaml"), "--board", "charuco:11x8:15:11:DICT_5X5_100",
                      "--jobs", "1"], capsys)
    assert "000001.png is 320x256 but 000000.png is 640x512" in err
    assert not (tmp_path / "r.yaml").exists()


def test_blurred_dim_16_bit_board_is_still_found_accurately(tmp_path):
    # harder than the default render: more defocus, a strong fall-off towards the corners,
    # a third of the light (more shot noise), 16-bit files
    from sample_rigs.sensor import Sensor

    full = default_rig(640, 512)[0]
    rig = Rig({"left_ir0": full["left_ir0"]}, [])
    sensor = Sensor(blur_sigma_px=1.1, vignetting=0.6, full_well_e=3000.0, bits=16)
    s = render_board_session(tmp_path / "hard", views=4, board="charuco", width=640, height=512, supersample=1,
                             jobs=1, progress=False, rig=rig, sensor=sensor)
    assert read_gray(s / "images" / "left_ir0" / "000000.png").dtype == np.uint8
    e, found = _detection_errors(s, "left_ir0")
    truth = np.load(s / "truth" / "corners" / "left_ir0.npy")
    visible = int(sum(np.isfinite(t).all(1).sum() >= 12 for t in truth))
    assert found >= visible - 1
    assert np.median(np.abs(e)) < 0.15


def test_detection_cache_resumes_and_notices_changed_images(charuco_session, tmp_path, monkeypatch):
    import capture.detect as detect
    from capture.detect import detect_session

    board = parse_board("charuco:11x8:15:11:DICT_5X5_100")
    d = tmp_path / "imgs"
    shutil.copytree(charuco_session / "images", d)
    plain = detect_session(d, board, jobs=1, progress=False)
    cache = tmp_path / "cache"
    calls = []
    real = detect.detect_file
    monkeypatch.setattr(detect, "detect_file", lambda t: calls.append(t[0]) or real(t))
    # an interrupted first run: only some images were detected and cached
    for p in sorted((d / PAIR[0]).glob("*.png"))[:4]:
        detect._cache_save(cache, p, PAIR[0], str(board), real((str(p), str(board))))
    again = detect_session(d, board, jobs=1, progress=False, cache=cache)
    assert len(calls) == 20 - 4
    for cam in PAIR:
        for a, b in zip(plain[cam], again[cam]):
            np.testing.assert_array_equal(a.ids, b.ids)
            np.testing.assert_array_equal(a.corners, b.corners)
    calls.clear()
    detect_session(d, board, jobs=1, progress=False, cache=cache)
    assert calls == []
    # a replaced image is detected again; so is everything under another board spec
    p = d / PAIR[1] / "000003.png"
    shutil.copy(d / PAIR[1] / "000004.png", p)
    calls.clear()
    detect_session(d, board, jobs=1, progress=False, cache=cache)
    assert calls == [str(p)]
    calls.clear()
    from lipcap import LipcapError

    with pytest.raises(LipcapError, match="no board of spec"):
        detect_session(d, parse_board("charuco:11x8:15:11:DICT_4X4_50"), jobs=1, progress=False, cache=cache)
    assert len(calls) == 20


def test_a_run_that_fails_part_way_keeps_the_images_already_detected(charuco_session, tmp_path, monkeypatch):
    import capture.detect as detect
    from capture.detect import detect_session
    from lipcap import LipcapError

    board = parse_board("charuco:11x8:15:11:DICT_5X5_100")
    d = tmp_path / "imgs"
    shutil.copytree(charuco_session / "images", d)
    cache = tmp_path / "cache"
    real = detect.detect_file
    calls = []

    def dies_on_the_seventh(t):
        calls.append(t[0])
        if len(calls) == 7:
            raise OSError("the disk went away")
        return real(t)

    monkeypatch.setattr(detect, "detect_file", dies_on_the_seventh)
    with pytest.raises(LipcapError, match="disk went away"):
        detect_session(d, board, jobs=1, progress=False, cache=cache)
    first = list(calls)
    calls.clear()
    monkeypatch.setattr(detect, "detect_file", lambda t: calls.append(t[0]) or real(t))
    detect_session(d, board, jobs=1, progress=False, cache=cache)
    assert calls == [first[6]]  # only the image that failed is detected again


def test_a_report_folder_holding_other_files_is_refused_before_any_work(charuco_session, tmp_path, capsys):
    notes = tmp_path / "session"
    notes.mkdir()
    (notes / "notes.txt").write_text("lens 3 was refocused")
    out = tmp_path / "rig.yaml"
    for report in (notes, charuco_session / "images"):
        rc = main(["calibrate", str(charuco_session / "images"), "--board", "charuco:11x8:15:11:DICT_5X5_100",
                   "-o", str(out), "--report", str(report)])
        err = capsys.readouterr().err
        assert rc == 1 and ("refusing" in err or "separate --report" in err), err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert (notes / "notes.txt").read_text() == "lens 3 was refocused"
    assert not out.exists()


def test_corner_refinement_is_no_worse_than_opencvs_on_strongly_blurred_boards(charuco_session, monkeypatch):
    import capture.detect as detect

    board = parse_board((charuco_session / "board.txt").read_text().strip())
    truth = np.load(charuco_session / "truth" / "corners" / f"{PAIR[0]}.npy")
    images = [cv2.GaussianBlur(read_gray(charuco_session / "images" / PAIR[0] / f"{v:06d}.png"), (0, 0), 2.0)
              for v in range(truth.shape[0])]

    def rms():
        e = []
        for v, g in enumerate(images):
            ids, xy, _ = detect_board(g, board)
            if ids is not None and len(ids):
                e.append(np.linalg.norm(xy - truth[v][ids], axis=1))
        e = np.concatenate(e)
        return float(np.sqrt(np.mean(e ** 2))), e.size

    ours, n = rms()
    monkeypatch.setattr(detect, "_refine_charuco", lambda g, i, c, b, **k: c)  # OpenCV's own refinement
    theirs, m = rms()
    # measured: 0.052 px against OpenCV's 0.132 px on 54 corners (full size, one camera's 10 views:
    # 0.096 against 0.129 px; without the 0.5 px shift limit 0.245 px)
    assert n == m and n > 40
    assert ours <= 1.05 * theirs


@pytest.mark.slow
def test_full_size_rendered_session_meets_every_calibration_floor(tmp_path):
    # the calibration floors, through the detector, on rendered images with noise at full size
    from capture.calib_report import distortion_error_px
    from capture.calibrate import calibrate_folder

    full = default_rig(1280, 1024)[0]
    out = render_board_session(tmp_path / "s", views=20, board="charuco", width=1280, height=1024, jobs=2,
                               progress=False, rig=Rig({n: full[n] for n in PAIR}, [PAIR]))
    board = parse_board((out / "board.txt").read_text().strip())
    dets, intr, res = calibrate_folder(out / "images", board, jobs=2, progress=False)
    truth = read_rig(out / "truth" / "rig.yaml")
    # measured: focal 0.011 %, principal point 0.30 px, whole-image distortion 0.071 px,
    # baseline 0.013 mm, rotation 0.003 degrees
    for c in PAIR:
        K, Kt = res.rig[c].K, truth[c].K
        assert np.abs(np.diag(K)[:2] / np.diag(Kt)[:2] - 1).max() < 1e-3
        assert np.abs(K[:2, 2] - Kt[:2, 2]).max() < 0.5
        assert distortion_error_px(K, res.rig[c].dist, Kt, truth[c].dist, truth[c].size) < 0.1
    R, T = relative_pose(res.rig[PAIR[0]], res.rig[PAIR[1]])
    Rt, Tt = relative_pose(truth[PAIR[0]], truth[PAIR[1]])
    assert abs(np.linalg.norm(T) - np.linalg.norm(Tt)) < 0.1
    assert np.degrees(np.arccos(np.clip((np.trace(R @ Rt.T) - 1) / 2, -1, 1))) < 0.02
    # reprojection RMS at the noise floor: the detector's own error against the true corners
    errs = []
    for c in PAIR:
        tc = np.load(out / "truth" / "corners" / f"{c}.npy")
        for d in dets[c]:
            if d.found:
                errs.append(d.corners - tc[int(d.view)][d.ids])
    floor = float(np.sqrt(np.mean(np.sum(np.concatenate(errs) ** 2, axis=1))))  # per corner, as rms_px
    # measured: 0.042 px against a detection error of 0.042 px
    assert intr[PAIR[0]].rms_px < 1.2 * floor and intr[PAIR[1]].rms_px < 1.2 * floor


def test_a_photos_exif_rotation_is_ignored(tmp_path):
    PIL = pytest.importorskip("PIL.Image")
    img = PIL.new("L", (40, 30), 128)
    exif = PIL.Exif()
    exif[0x0112] = 6  # "rotate 90 degrees for display"
    img.save(tmp_path / "p.jpg", exif=exif)
    assert read_gray(tmp_path / "p.jpg").shape == (30, 40)  # the sensor's grid, not the display's


def test_a_malformed_rig_file_is_a_one_line_error(tmp_path):
    from lipcap import LipcapError

    bad = tmp_path / "rig.yaml"
    bad.write_text("%YAML:1.0\n---\ncameras: [1, 2\n")
    with pytest.raises(LipcapError, match="rig.yaml"):
        read_rig(bad)
