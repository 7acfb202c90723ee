"""Board sessions: exact lens inversion, corners found by OpenCV at their true positions."""

import json

import cv2
import numpy as np
import pytest

from lipcap.board import DEFAULT_CHARUCO, DEFAULT_CHESSBOARD, parse_board
from lipcap.errors import LipcapError
from lipcap.rigfile import read_rig
from sample_rigs.boards import board_poses, render_board_session, render_board_view, true_corners
from sample_rigs.render import undistort_normalised
from sample_rigs.rig import CAMERA_NAMES, default_rig
from sample_rigs.sensor import Sensor


def test_newton_undistortion_inverts_opencv_projection():
    rig, _ = default_rig(640, 512)
    cam = rig["left_ir1"]
    rng = np.random.default_rng(0)
    uv = np.c_[rng.uniform(-0.5, 639.5, 2000), rng.uniform(-0.5, 511.5, 2000)]
    xy = undistort_normalised(uv, cam)
    back, _ = cv2.projectPoints(np.c_[xy, np.ones(len(xy))], np.zeros(3), np.zeros(3), cam.K, cam.dist)
    err = np.abs(back.reshape(-1, 2) - uv).max()
    assert err < 1e-8
    # OpenCV's own default (5 fixed-point steps) is far less exact at the corners
    cv_xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist).reshape(-1, 2)
    cv_back, _ = cv2.projectPoints(np.c_[cv_xy, np.ones(len(xy))], np.zeros(3), np.zeros(3), cam.K, cam.dist)
    assert np.abs(cv_back.reshape(-1, 2) - uv).max() > 100 * err


def test_chessboard_corners_found_at_true_projections_with_distortion():
    rig, _ = default_rig(640, 512)
    spec = parse_board(DEFAULT_CHESSBOARD)
    poses = board_poses(30, spec, seed=4, out_of_frame=0.0)
    sensor = Sensor(noise=False, vignetting=0.0, blur_sigma_px=0.7)  # slight defocus, no noise
    cams = [rig[n] for n in ("left_ir0", "right_colour", "right_ir1")]
    def facing(c, p):  # the whole board well inside the image, its normal within 45 degrees of the line of sight
        uv = true_corners(c, spec, p)
        if not (np.isfinite(uv).all() and (uv > 40).all() and (uv < np.array(c.size) - 40).all()):
            return False
        centre = p[:3, :3] @ spec.object_points().mean(0) + p[:3, 3]
        los = (centre - c.centre) / np.linalg.norm(centre - c.centre)
        return los @ p[:3, 2] > np.cos(np.deg2rad(45))

    # for each camera, the first view where the whole board is in frame and not too oblique
    views = [(c, next(p for p in poses if facing(c, p))) for c in cams]
    errs, checked = [], 0
    for cam, pose in views:
        truth = true_corners(cam, spec, pose)
        img = render_board_view(cam, spec, pose, supersample=3, sensor=sensor)
        gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
        ok, c = cv2.findChessboardCorners(gray, spec.corners_shape)
        assert ok
        c = cv2.cornerSubPix(gray, c, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)).reshape(-1, 2)
        if np.linalg.norm(c[0] - truth[0]) > np.linalg.norm(c[-1] - truth[0]):
            c = c[::-1]  # OpenCV may start from the opposite corner of a symmetric board
        errs.append(np.linalg.norm(c - truth, axis=1))
        checked += 1
    e = np.concatenate(errs)
    assert checked == 3
    assert np.median(e) < 0.05
    assert e.max() < 0.1


def test_board_session_layout_and_truth(tmp_path):
    out = tmp_path / "boards"
    render_board_session(out, views=5, board="charuco", width=160, height=128, seed=2, supersample=1, jobs=1, progress=False,
                         poses="random")
    spec = parse_board((out / "board.txt").read_text().strip())
    assert str(spec) == DEFAULT_CHARUCO
    rig = read_rig(out / "truth" / "rig.yaml")
    assert rig.names == list(CAMERA_NAMES)
    assert rig.pairs == [("left_ir0", "left_ir1"), ("right_ir0", "right_ir1")]
    poses = np.load(out / "truth" / "board_poses.npy")
    assert poses.shape == (5, 4, 4) and poses.dtype == np.float64
    assert np.allclose(poses[:, :3, :3] @ poses[:, :3, :3].transpose(0, 2, 1), np.eye(3), atol=1e-12)
    C = len(spec.object_points())
    for name in CAMERA_NAMES:
        corners = np.load(out / "truth" / "corners" / f"{name}.npy")
        assert corners.shape == (5, C, 2)
        w, h = rig[name].size
        fin = np.isfinite(corners[..., 0])
        assert fin.sum() > 0.5 * fin.size  # every camera sees most corners
        assert (corners[fin] >= -0.5).all() and (corners[fin][:, 0] <= w - 0.5).all() and (corners[fin][:, 1] <= h - 0.5).all()
        # independent check: the pose projected by OpenCV itself
        X = spec.object_points() @ poses[0, :3, :3].T + poses[0, :3, 3]
        uv = rig[name].project(X)
        assert np.allclose(corners[0][fin[0]], uv[fin[0]], atol=1e-9)
        for i in range(5):
            img = cv2.imread(str(out / "images" / name / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
            assert img.shape[:2] == (h, w)
    # a finished session with the same settings is left alone; other settings are refused
    render_board_session(out, views=5, board="charuco", width=160, height=128, seed=2, supersample=1, jobs=1, progress=False,
                         poses="random")
    with pytest.raises(LipcapError, match="other settings"):
        render_board_session(out, views=6, board="charuco", width=160, height=128, seed=2, supersample=1, jobs=1, progress=False,
                             poses="random")
    with pytest.raises(LipcapError, match=r"other settings \(poses\)"):
        render_board_session(out, views=5, board="charuco", width=160, height=128, seed=2, supersample=1, jobs=1, progress=False)
    # a session written before the pose plan was recorded is the random walk's
    info = json.loads((out / "truth" / "session.json").read_text())
    assert info.pop("poses") == "random"
    (out / "truth" / "session.json").write_text(json.dumps(info))
    render_board_session(out, views=5, board="charuco", width=160, height=128, seed=2, supersample=1, jobs=1, progress=False,
                         poses="random")


def test_board_poses_include_partly_out_of_frame_views():
    rig, _ = default_rig(320, 256)
    spec = parse_board(DEFAULT_CHARUCO)
    poses = board_poses(40, spec, seed=0)
    frac = np.array([[np.isfinite(true_corners(c, spec, p)[:, 0]).mean() for p in poses] for c in rig.cameras.values()])
    assert ((frac > 0) & (frac < 1)).any()  # some views partly out of frame
    assert ((frac == 1).sum(axis=1) >= 15).all()  # every camera sees many whole views


def test_unknown_board_spec_is_a_one_line_error(tmp_path):
    with pytest.raises(LipcapError, match="expected 'charuco"):
        render_board_session(tmp_path / "x", views=1, board="checkers:3", width=64, height=64, jobs=1, progress=False)


def test_charuco_corners_are_identified_and_located_by_opencv():
    rig, _ = default_rig(640, 512)
    spec = parse_board(DEFAULT_CHARUCO)
    cam = rig["left_ir0"]
    poses = board_poses(8, spec, seed=5, out_of_frame=0.0)
    truth = true_corners(cam, spec, poses[2])
    assert np.isfinite(truth).all()
    img = render_board_view(cam, spec, poses[2], supersample=3, sensor=Sensor(noise=False, vignetting=0.0))
    corners, ids, _, _ = cv2.aruco.CharucoDetector(spec.cv2_board()).detectBoard(img)
    assert ids is not None and len(ids) >= 0.9 * len(truth)
    e = np.linalg.norm(corners.reshape(-1, 2) - truth[ids.ravel()], axis=1)
    # the printed pattern, its origin and handedness are right: every id at its own corner
    assert e.max() < 0.25
    assert np.median(e) < 0.06


def test_interrupted_board_session_renders_only_missing_images_identically(tmp_path):
    out = tmp_path / "b"
    kw = dict(views=3, board="chessboard", width=160, height=128, seed=4, supersample=1, jobs=1, progress=False, poses="random")
    render_board_session(out, **kw)
    lost = out / "images" / "right_ir1" / "000002.png"
    before = cv2.imread(str(lost), cv2.IMREAD_UNCHANGED)
    kept = out / "images" / "left_ir0" / "000000.png"
    mtime = kept.stat().st_mtime_ns
    lost.unlink()
    render_board_session(out, **kw)
    assert kept.stat().st_mtime_ns == mtime
    assert np.array_equal(cv2.imread(str(lost), cv2.IMREAD_UNCHANGED), before)  # noise is seeded per view and camera


def test_covering_session_reaches_every_image_corner_of_every_camera():
    from sample_rigs.boards import covering_poses, view_obliquity_deg

    rig, _ = default_rig(320, 256)
    spec = parse_board(DEFAULT_CHARUCO)

    def corner_cells(poses):
        # per camera: how many of the four corner cells (outer 1/8 x 1/6) hold a true corner projection
        out = {}
        for n, c in rig.cameras.items():
            uv = np.concatenate([true_corners(c, spec, p) for p in poses])
            uv = uv[np.isfinite(uv).all(1)]
            w, h = c.size
            left, top = uv[:, 0] < w / 8, uv[:, 1] < h / 6
            right, bottom = uv[:, 0] >= w - w / 8, uv[:, 1] >= h - h / 6
            out[n] = sum(bool(m.any()) for m in (left & top, right & top, left & bottom, right & bottom))
        return out

    poses = covering_poses(24, spec, rig, seed=1, pool=300)
    assert poses.shape == (24, 4, 4)
    assert np.allclose(poses[:, :3, :3] @ poses[:, :3, :3].transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert all(k == 4 for k in corner_cells(poses).values())
    # no camera that sees a board sees it more obliquely than the calibration accepts (60 degrees)
    for c in rig.cameras.values():
        for p in poses:
            if np.isfinite(true_corners(c, spec, p)).any():
                assert view_obliquity_deg(c, spec, p) <= 58.0 + 1e-9
    # the random walk through the working volume pushes boards out along one axis at a time
    # and leaves image corners without a single corner: the cause of extrapolated distortion
    assert min(corner_cells(board_poses(24, spec, seed=1)).values()) < 4
