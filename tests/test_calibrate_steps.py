"""One camera's calibration against OpenCV's own calibrateCameraExtended on the same views; rig parameters checked."""

import cv2
import numpy as np
import pytest

from capture.cli_calibrate import _as_command_line
from capture.detect import Detection
from capture.extrinsics import calibrate_rig
from capture.intrinsics import calibrate_intrinsics
from lipcap.board import parse_board
from lipcap.errors import UsageError
from sample_rigs.boards import covering_poses, true_corners
from sample_rigs.rig import default_rig

CRIT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@pytest.fixture(scope="module")
def views():
    """Twelve views of exact projections plus 0.03 px noise, one camera at 640 x 512."""
    board = parse_board("charuco:11x8:15:11:DICT_5X5_100")
    rig = default_rig(640, 512)[0]
    cam = rig["left_ir0"]
    rng = np.random.default_rng(0)
    dets = []
    for i, T in enumerate(covering_poses(12, board, rig, seed=3, pool=20)):
        uv = true_corners(cam, board, T)
        ids = np.nonzero(np.isfinite(uv).all(1))[0].astype(np.int32)
        dets.append(Detection(cam.name, f"{i:06d}", "", cam.size, ids, uv[ids] + rng.normal(0, 0.03, (len(ids), 2))))
    return board, cam, [d for d in dets if len(d.ids) >= 8]


def _opencv(board, dets, flags, K0=None, d0=None):
    objp = board.object_points()
    obj = [objp[d.ids].astype(np.float32).reshape(-1, 1, 3) for d in dets]
    img = [d.corners.astype(np.float32).reshape(-1, 1, 2) for d in dets]
    return cv2.calibrateCameraExtended(obj, img, dets[0].size, K0, d0, flags=flags, criteria=CRIT)


def _rms(board, dets, K, dist, rvecs, tvecs):
    objp = board.object_points()
    r = np.concatenate([cv2.projectPoints(objp[d.ids], rv, tv, K, dist)[0].reshape(-1, 2) - d.corners
                        for d, rv, tv in zip(dets, rvecs, tvecs)])
    return float(np.sqrt(np.mean(np.sum(r**2, 1))))


def test_a_clean_session_gives_opencvs_calibration_exactly(views):
    board, cam, dets = views
    intr = calibrate_intrinsics(dets, board, k3="free", max_obliquity_deg=None)
    assert not intr.rejected and not intr.dropped_corners and len(intr.observations) == len(dets)
    _, K, dist, rvecs, tvecs, std, _, _ = _opencv(board, dets, 0)
    np.testing.assert_array_equal(intr.K, K)
    np.testing.assert_array_equal(intr.dist, dist.ravel()[:5])
    np.testing.assert_array_equal(np.r_[intr.std_K_px, intr.std_dist], std.ravel()[:9])
    np.testing.assert_array_equal(intr.poses[dets[3].view][0], rvecs[3].ravel())
    assert intr.rms_px == pytest.approx(_rms(board, dets, K, dist, rvecs, tvecs), rel=1e-12)
    # and near the truth: 0.03 px of noise
    assert np.abs(intr.K - cam.K).max() < 2.0


def test_k3_auto_is_opencvs_refit_with_k3_held_at_zero(views):
    board, cam, dets = views
    intr = calibrate_intrinsics(dets, board, k3="auto", max_obliquity_deg=None)
    _, K, dist, _, _, std, _, _ = _opencv(board, dets, 0)
    assert not abs(dist.ravel()[4]) > 3 * std.ravel()[8]  # these views do not determine k3 (the rig has none)
    d0 = np.zeros(5)
    d0[:4] = dist.ravel()[:4]
    _, K2, dist2, _, _, _, _, _ = _opencv(board, dets, cv2.CALIB_FIX_K3 | cv2.CALIB_USE_INTRINSIC_GUESS, K.copy(), d0)
    assert intr.fixed_k3 and intr.k3_note.startswith("held at 0: fitted free it was")
    np.testing.assert_array_equal(intr.K, K2)
    np.testing.assert_array_equal(intr.dist, dist2.ravel()[:5])
    assert intr.dist[4] == 0.0


@pytest.mark.parametrize("kwargs, library, command_line", [
    ({"pairs": [("left_ir0", "nope")]}, r"^pairs \(left_ir0, nope\) names camera 'nope', which has no images$",
     r"^--pair \(left_ir0, nope\) names camera 'nope'"),
    ({"pairs": [], "reference": "nope"}, r"^reference 'nope' is not among the cameras \(left_ir0\)$",
     r"^--reference 'nope' is not among the cameras \(left_ir0\)$"),
])
def test_a_rig_parameter_naming_no_camera_is_a_value_error_and_a_usage_error_naming_the_flag(views, kwargs, library,
                                                                                            command_line):
    board, cam, dets = views
    intr = {cam.name: calibrate_intrinsics(dets, board, max_obliquity_deg=None)}
    with pytest.raises(ValueError, match=library):
        calibrate_rig(intr, board, **kwargs)
    with pytest.raises(UsageError, match=command_line):
        with _as_command_line():
            calibrate_rig(intr, board, **kwargs)
