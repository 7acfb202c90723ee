"""Rig calibration from corner positions with known noise (sample_rigs truth, no images).

The corners are the exact projections of sample_rigs' board poses through
its true rig (``sample_rigs.boards.true_corners``) plus Gaussian noise, so
the floors are checked against truth without the cost of rendering.
"""

import cv2
import numpy as np
import pytest

from capture.detect import Detection
from capture.extrinsics import align_rig, calibrate_rig, project_points, relative_pose
from capture.intrinsics import calibrate_intrinsics
from capture.calib_report import distortion_error_px, epipolar_errors
from lipcap import LipcapError
from lipcap.board import parse_board
from lipcap.rigfile import Camera, Rig
from sample_rigs.boards import board_poses, covering_poses, true_corners
from sample_rigs.rig import default_rig

# per-axis corner noise: a little more than the board detector achieves on sample_rigs'
# rendered sessions (RMS 0.045 px 2D, 0.032 px per axis, against the true projections at
# 1280x1024 in `lipcap bench calibrate`; see also test_calibrate_images)
NOISE_PX = 0.035


def _angle_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def _detections(rig, board, poses, noise, seed=0, min_corners=6):
    rng = np.random.default_rng(seed)
    dets = {}
    for n, cam in rig.cameras.items():
        out = []
        for i, T in enumerate(poses):
            uv = true_corners(cam, board, T)
            ids = np.nonzero(np.isfinite(uv).all(1))[0].astype(np.int32)
            if len(ids) < min_corners:
                ids = ids[:0]
            xy = uv[ids] + rng.normal(0, noise, (len(ids), 2))
            out.append(Detection(n, f"{i:06d}", "", cam.size, ids, xy))
        dets[n] = out
    return dets


@pytest.fixture(scope="module")
def solved():
    board = parse_board("charuco:11x8:15:11:DICT_5X5_100")
    truth = default_rig(1280, 1024)[0]  # the real rig's size: no images are rendered here
    poses = covering_poses(20, board, truth, seed=3, pool=150)  # a session that reaches every image corner
    dets = _detections(truth, board, poses, NOISE_PX)
    intr = {n: calibrate_intrinsics(d, board) for n, d in dets.items()}
    res = calibrate_rig(intr, board, pairs=truth.pairs)
    return board, truth, dets, intr, res


def test_vectorised_projection_matches_opencv():
    rng = np.random.default_rng(1)
    P = rng.uniform(0, 150, (50, 3)) * [1, 1, 0]
    rv_v, t_v = rng.normal(size=3) * 0.3, np.array([-60.0, -40, 30])
    rv_c, t_c = rng.normal(size=3) * 0.2, np.array([10.0, -5, 480])
    intr = np.array([900.0, 905, 330, 250, -0.2, 0.1, 1e-3, -5e-4, -0.03])
    uv = project_points(P, np.tile(rv_v, (50, 1)), np.tile(t_v, (50, 1)), np.tile(rv_c, (50, 1)),
                        np.tile(t_c, (50, 1)), np.tile(intr, (50, 1)))
    Rv, Rc = cv2.Rodrigues(rv_v)[0], cv2.Rodrigues(rv_c)[0]
    R = Rc @ Rv
    t = Rc @ t_v + t_c
    K = np.array([[900.0, 0, 330], [0, 905, 250], [0, 0, 1]])
    ref, _ = cv2.projectPoints(P, cv2.Rodrigues(R)[0], t, K, intr[4:])
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-8)


def test_intrinsics_within_floors_of_truth(solved):
    _, truth, _, _, res = solved
    for n, c in res.rig.cameras.items():
        t = truth[n]
        assert abs(c.K[0, 0] / t.K[0, 0] - 1) < 1e-3, n
        assert abs(c.K[1, 1] / t.K[1, 1] - 1) < 1e-3, n
        assert np.abs(c.K[:2, 2] - t.K[:2, 2]).max() < 0.5, n
        seen = np.concatenate([o[1] for k, o in res.observations.items() if k[0] == n])
        assert distortion_error_px(c.K, c.dist, t.K, t.dist, t.size, region=seen) < 0.1, n
        # over the whole image, corners included (the session covers them)
        assert distortion_error_px(c.K, c.dist, t.K, t.dist, t.size) < 0.1, n


def test_pair_baselines_and_relative_rotations_within_floors(solved):
    _, truth, _, _, res = solved
    for a, b in truth.pairs:
        Rt, Tt = relative_pose(truth[a], truth[b])
        Re, Te = relative_pose(res.rig[a], res.rig[b])
        assert abs(np.linalg.norm(Te) - np.linalg.norm(Tt)) < 0.1
        assert _angle_deg(Rt, Re) < 0.02
        # the reported uncertainty is honest: the error is within 4 standard deviations
        assert abs(np.linalg.norm(Te) - np.linalg.norm(Tt)) < 4 * res.std["baseline_mm"][(a, b)] + 1e-3


def test_whole_rig_poses_match_truth(solved):
    _, truth, _, _, res = solved
    aligned = align_rig(res.rig, truth)
    for n in truth.cameras:
        assert np.linalg.norm(aligned[n].centre - truth[n].centre) < 0.5, n
        assert _angle_deg(aligned[n].R, truth[n].R) < 0.05, n


def test_rms_is_at_the_noise_floor(solved):
    _, _, _, _, res = solved
    # 2D residual RMS of Gaussian noise sigma per axis is sigma * sqrt(2), less the fitted dofs
    floor = NOISE_PX * np.sqrt(2)
    assert 0.85 * floor < res.rms_px < 1.05 * floor


def test_epipolar_error_of_rectified_pairs_is_at_the_noise_floor(solved):
    _, truth, dets, _, res = solved
    for p in truth.pairs:
        e = epipolar_errors(res.rig, p, res.observations)
        ref = epipolar_errors(truth, p, res.observations)  # the true rig on the same corners: noise alone
        # two noisy coordinates (sigma * sqrt(2), in the source cameras' pixels) and what is
        # left of the calibration error: measured 0.0507 px against the true rig's 0.0509 (sqrt(2) sigma: 0.0495)
        assert ref["rms_px"] == pytest.approx(NOISE_PX * np.sqrt(2), rel=0.25)
        assert e["rms_px"] < 1.1 * ref["rms_px"]
        assert e["corners"] > 100


def test_misdetected_view_is_rejected_with_a_reason():
    board = parse_board("charuco:11x8:15:11:DICT_5X5_100")
    truth = default_rig(640, 512)[0]
    poses = board_poses(12, board, seed=5)
    dets = _detections(truth, board, poses, NOISE_PX)["left_ir0"]
    found = [d for d in dets if d.found]
    bad = found[2]
    bad.corners = bad.corners + np.random.default_rng(0).normal(0, 4.0, bad.corners.shape)  # a wrong detection
    # every other view kept and k3 free, so that the result can be compared with plain OpenCV
    intr = calibrate_intrinsics(dets, board, max_obliquity_deg=None, k3="free")
    assert bad.view in intr.rejected and "px" in intr.rejected[bad.view]
    assert bad.view not in intr.observations
    # the result is OpenCV's calibration of the good views alone
    good = [d for d in found if d is not bad]
    objp = board.object_points()
    _, K, _, _, _ = cv2.calibrateCamera([objp[d.ids].astype(np.float32) for d in good],
                                        [d.corners.astype(np.float32) for d in good], good[0].size, None, None)
    np.testing.assert_allclose(intr.K, K, rtol=1e-5)


def test_too_few_views_says_how_many_were_found_and_needed():
    board = parse_board("charuco:11x8:15:11:DICT_5X5_100")
    truth = default_rig(640, 512)[0]
    dets = _detections(truth, board, board_poses(3, board, seed=1), NOISE_PX)["left_ir0"]
    n = sum(d.found for d in dets)
    with pytest.raises(LipcapError, match=rf"{n} usable views .* at least 4 are needed"):
        calibrate_intrinsics(dets, board)


def test_chessboard_view_seen_turned_round_is_turned_back():
    board = parse_board("chessboard:9x6:25")
    truth = default_rig(640, 512)[0]
    poses = board_poses(12, board, seed=2, out_of_frame=0.0)
    dets = _detections(truth, board, poses, NOISE_PX)
    dets = {n: [x for x in ds if len(x.ids) in (0, 54)] for n, ds in dets.items() if n in ("left_ir0", "left_ir1")}
    pairs = [("left_ir0", "left_ir1")]
    intr = {n: calibrate_intrinsics(ds, board) for n, ds in dets.items()}
    straight = calibrate_rig(intr, board, pairs=pairs)
    # a chessboard detector may number the corners from the opposite end in one camera
    d = next(d for d in dets["left_ir1"] if len(d.ids) == 54 and all(d.view in i.observations for i in intr.values()))
    d.corners = d.corners[::-1].copy()
    res = calibrate_rig({n: calibrate_intrinsics(ds, board) for n, ds in dets.items()}, board, pairs=pairs)
    assert res.flips == {("left_ir1", d.view)}
    for n in dets:
        np.testing.assert_allclose(res.rig[n].K, straight.rig[n].K, rtol=1e-7)
        np.testing.assert_allclose(res.rig[n].t, straight.rig[n].t, atol=1e-5)
    assert res.rms_px == pytest.approx(straight.rms_px, rel=1e-6)


def test_camera_sharing_no_view_is_an_error():
    board = parse_board("charuco:11x8:15:11:DICT_5X5_100")
    truth = default_rig(640, 512)[0]
    poses = board_poses(10, board, seed=4)
    dets = _detections(truth, board, poses, NOISE_PX)
    intr = {n: calibrate_intrinsics(dets[n], board) for n in ("left_ir0", "left_ir1")}
    # the same camera again under another name, its views renamed so that none is shared
    other = calibrate_intrinsics(dets["right_ir0"], board)
    other.poses = {f"x{v}": p for v, p in other.poses.items()}
    other.observations = {f"x{v}": o for v, o in other.observations.items()}
    intr["right_ir0"] = other
    with pytest.raises(LipcapError, match="right_ir0 shares no board view"):
        calibrate_rig(intr, board, pairs=[("left_ir0", "left_ir1")])


def test_align_rig_undoes_a_rigid_motion():
    truth = default_rig(320, 256)[0]
    R, _ = cv2.Rodrigues(np.array([0.3, -0.2, 0.5]))
    b = np.array([40.0, -12, 300])
    moved = Rig(pairs=truth.pairs)
    for n, c in truth.cameras.items():  # X_moved = R X + b: cameras see the same points
        moved.cameras[n] = Camera(n, c.K, c.dist, c.R @ R.T, c.t - c.R @ R.T @ b, c.size, c.kind)
    back = align_rig(moved, truth)
    for n in truth.cameras:
        np.testing.assert_allclose(back[n].R, truth[n].R, atol=1e-9)
        np.testing.assert_allclose(back[n].t, truth[n].t, atol=1e-7)


def _left_pod(views, seed):
    board = parse_board("charuco:11x8:15:11:DICT_5X5_100")
    full = default_rig(1280, 1024)[0]
    truth = Rig({n: full[n] for n in ("left_ir0", "left_ir1", "left_colour")}, [("left_ir0", "left_ir1")])
    dets = _detections(truth, board, board_poses(views, board, seed=seed), NOISE_PX, seed=seed)
    return board, truth, dets


def test_grouped_jacobian_matches_dense_differences_within_its_sparsity():
    from capture.extrinsics import _Problem, _intr_vec, initial_poses

    board, truth, dets = _left_pod(5, 7)
    intr = {n: calibrate_intrinsics(d, board, min_views=3) for n, d in dets.items()}
    cam_T, board_T, _ = initial_poses(intr, board, reference="left_ir0")
    obs = {(c, v): o for c in intr for v, o in intr[c].observations.items()}
    iv = {c: _intr_vec(intr[c].K, intr[c].dist) for c in intr}
    prob = _Problem(list(intr), "left_ir0", sorted(board_T), obs, board.object_points(), True)
    x = prob.pack(cam_T, board_T, iv)
    prob._groups = prob.groups()
    J = prob.jacobian(x, iv)
    ref = np.zeros_like(J)  # brute force: every column on its own
    for j in range(x.size):
        h = 1e-6 * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        ref[:, j] = (prob.residuals(xp, iv) - prob.residuals(xm, iv)) / (2 * h)
    scale = np.abs(ref).max(axis=0) + 1e-12
    assert np.abs((J - ref) / scale).max() < 1e-4
    assert not np.any(J[prob.sparsity().toarray() == 0])
    assert len(prob._groups) == 21


def test_view_inconsistent_with_the_other_cameras_is_rejected():
    board, truth, dets = _left_pod(10, 8)
    # one camera's images of two board poses swapped: each view alone is a fine
    # calibration view, but it disagrees with where the other cameras saw the board
    cam = dets["left_ir1"]
    i, j = [k for k, d in enumerate(cam) if len(d.ids) > 30][:2]
    cam[i].view, cam[j].view = cam[j].view, cam[i].view
    intr = {n: calibrate_intrinsics(d, board) for n, d in dets.items()}
    res = calibrate_rig(intr, board, pairs=truth.pairs)
    assert {("left_ir1", cam[i].view), ("left_ir1", cam[j].view)} <= set(res.rejected)
    Rt, Tt = relative_pose(truth["left_ir0"], truth["left_ir1"])
    Re, Te = relative_pose(res.rig["left_ir0"], res.rig["left_ir1"])
    assert abs(np.linalg.norm(Te) - np.linalg.norm(Tt)) < 0.1
    assert res.rms_px < 2 * NOISE_PX * np.sqrt(2)


def test_k3_is_held_at_zero_when_the_views_do_not_determine_it(solved):
    _, truth, _, intr, res = solved
    for n, it in intr.items():
        # the rig's lenses have |k3| <= 0.015, far inside the fit's uncertainty
        assert it.fixed_k3 and "held at 0" in it.k3_note, n
        assert res.rig[n].dist[4] == 0.0  # and the joint fit keeps it there


def test_strong_k3_of_a_wide_lens_is_fitted_and_recovered():
    board = parse_board("charuco:11x8:15:11:DICT_5X5_100")
    full = default_rig(1280, 1024)[0]
    c = full["left_ir0"]
    dist = np.array([-0.30, 0.05, 0.0, 0.0, 0.9])  # barrel with a strong sixth-order term, monotonic over the image
    cam = Camera(c.name, c.K, dist, c.R, c.t, c.size, c.kind)
    truth = Rig({cam.name: cam}, [])
    poses = covering_poses(20, board, truth, seed=2, pool=300)
    it = calibrate_intrinsics(_detections(truth, board, poses, NOISE_PX)[cam.name], board)
    assert not it.fixed_k3
    assert abs(it.dist[4] - 0.9) < 3 * it.std_dist[4] + 0.05
    held = calibrate_intrinsics(_detections(truth, board, poses, NOISE_PX)[cam.name], board, k3="fixed")
    # one camera alone (no rig) at full size: within half a pixel over the whole image, where
    # holding k3 at 0 would leave pixels of error at the corners
    assert distortion_error_px(it.K, it.dist, cam.K, cam.dist, cam.size) < 0.5
    assert distortion_error_px(held.K, held.dist, cam.K, cam.dist, cam.size) > 1.0


def test_oblique_views_are_rejected_with_a_reason():
    from sample_rigs.boards import view_obliquity_deg

    board = parse_board("charuco:11x8:15:11:DICT_5X5_100")
    truth = default_rig(640, 512)[0]
    poses = board_poses(30, board, seed=0)
    cam = truth["right_colour"]
    it = calibrate_intrinsics(_detections(truth, board, poses, NOISE_PX)["right_colour"], board)
    oblique = {v for v, why in it.rejected.items() if "from face-on" in why}
    true_angle = {f"{i:06d}": view_obliquity_deg(cam, board, p) for i, p in enumerate(poses)}
    assert oblique  # the random walk has boards seen edge-on
    assert all(true_angle[v] > 57 for v in oblique)  # judged from the fit, within a few degrees of truth
    assert all(true_angle[v] < 63 for v in it.observations)
    assert {v for v, a in true_angle.items() if a > 63 and len(_detections(truth, board, poses[int(v):int(v) + 1], 0.0)
                                                                  ["right_colour"][0].ids) >= 8} <= oblique


def test_uncovered_image_corner_is_reported_with_a_warning(solved):
    import dataclasses

    from capture.calib_report import summary

    _, truth, _, intr, res = solved
    s = summary(res, intr)
    assert s["warnings"] == []
    for n, c in s["cameras"].items():
        # independent count of the occupied cells
        xy = np.concatenate([o[1] for k, o in res.observations.items() if k[0] == n])
        w, h = truth[n].size
        H, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=[8, 6], range=[[0, w], [0, h]])
        assert c["coverage"]["cells_pct"] == pytest.approx(100 * (H > 0).mean(), abs=0.05)
        assert c["coverage"]["image_corners_covered"] == 4
    # the same calibration without the corners detected in left_ir0's top-left corner
    w, h = truth["left_ir0"].size
    obs, resid = {}, {}
    for k, (ids, xy) in res.observations.items():
        keep = ~((xy[:, 0] < w / 8) & (xy[:, 1] < h / 6)) if k[0] == "left_ir0" else np.ones(len(ids), bool)
        obs[k], resid[k] = (ids[keep], xy[keep]), res.residuals[k][keep]
    s = summary(dataclasses.replace(res, observations=obs, residuals=resid), intr)
    assert s["cameras"]["left_ir0"]["coverage"]["uncovered_image_corners"] == ["top-left"]
    assert len(s["warnings"]) == 1 and "left_ir0" in s["warnings"][0] and "top-left" in s["warnings"][0]


def test_marker_clearance_follows_lens_distortion():
    from capture.detect import _marker_clearance_px
    from sample_rigs.boards import _project_board

    board = parse_board("charuco:11x8:15:11:DICT_5X5_100")
    full = default_rig(1280, 1024)[0]
    c = full["left_ir0"]
    cam = Camera(c.name, c.K, np.array([-0.35, 0.12, 0.0, 0.0, 0.0]), c.R, c.t, c.size, c.kind)  # strong barrel
    poses = covering_poses(8, board, Rig({cam.name: cam}, []), seed=1, pool=200)
    gap = (board.square_mm - board.marker_mm) / 2
    checked = 0
    for T in poses:
        uv = true_corners(cam, board, T)
        ids = np.nonzero(np.isfinite(uv).all(1))[0].astype(np.int32)
        if len(ids) < 20:
            continue
        # truth: the nearest marker corner, projected through the true lens
        near = np.stack([_project_board(cam, board, T[None], offset=(a, b))[0][ids] for a in (-gap, gap) for b in (-gap, gap)])
        true = np.nanmin(np.abs(near - uv[ids][None]).max(axis=2), axis=0)
        est = _marker_clearance_px(ids, uv[ids], board)
        ok = np.isfinite(true)
        # px, on clearances of 3 to 12 px (the view's homography alone is off by up to 3.5 px here)
        assert np.abs(est[ok] - true[ok]).max() < 0.25
        checked += ok.sum()
    assert checked > 100
