"""The shared geometry: Kabsch (lipcap.geometry.rigid_fit) and a camera's rays and undistortion
(lipcap.rigfile.Camera), against SciPy and OpenCV."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lipcap.geometry import rigid_fit
from lipcap.rigfile import Camera
from manifold.stabilise import kabsch
from registration.take import camera_rays
from registration.take import rigid_fit as take_rigid_fit

CRIT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


def _reference(src, dst, w):
    """Weighted centroids, then SciPy's optimal rotation of the centred vectors."""
    cs, cd = np.average(src, axis=0, weights=w), np.average(dst, axis=0, weights=w)
    R = Rotation.align_vectors(dst - cd, src - cs, weights=w)[0].as_matrix()
    return R, cd - R @ cs


@pytest.mark.parametrize("weighted", [False, True])
def test_rigid_fit_matches_scipy_align_vectors_on_noisy_points(weighted):
    rng = np.random.default_rng(0)
    for k in range(20):
        R0 = Rotation.random(random_state=k).as_matrix()
        src = rng.normal(size=(40, 3)) * 30
        dst = src @ R0.T + rng.normal(size=3) * 100 + rng.normal(0, 2.0, (40, 3))
        w = rng.uniform(0.1, 3.0, 40) if weighted else np.ones(40)
        R, t = rigid_fit(src, dst, weights=w if weighted else None)
        Rr, tr = _reference(src, dst, w)
        np.testing.assert_allclose(R, Rr, atol=1e-10)
        np.testing.assert_allclose(t, tr, atol=1e-8)
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_rigid_fit_recovers_an_exact_motion():
    rng = np.random.default_rng(1)
    R0 = Rotation.random(random_state=7).as_matrix()
    t0 = np.array([12.0, -40.0, 600.0])
    src = rng.normal(size=(10, 3)) * 50
    R, t = rigid_fit(src, src @ R0.T + t0)
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(t, t0, atol=1e-9)


def test_rigid_fit_of_a_mirrored_set_is_a_proper_rotation_as_scipy_finds():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(30, 3)) * 20
    dst = src * [1, 1, -1]  # a reflection: the best proper rotation, not the mirror
    R, t = rigid_fit(src, dst)
    Rr, tr = _reference(src, dst, np.ones(30))
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R, Rr, atol=1e-9)


def test_batched_rigid_fit_is_the_fit_of_each_frame():
    rng = np.random.default_rng(3)
    dst = rng.normal(size=(25, 3)) * 40
    src = np.stack([(dst - rng.normal(size=3)) @ Rotation.random(random_state=i).as_matrix() + rng.normal(0, 1, (25, 3))
                    for i in range(6)])
    w = rng.uniform(0.5, 2.0, 25)
    R, t = rigid_fit(src, dst, weights=w)
    assert R.shape == (6, 3, 3) and t.shape == (6, 3)
    for i in range(6):
        Rr, tr = _reference(src[i], dst, w)
        np.testing.assert_allclose(R[i], Rr, atol=1e-10)
        np.testing.assert_allclose(t[i], tr, atol=1e-8)


def test_stabilisation_and_registration_fits_are_the_shared_fit():
    rng = np.random.default_rng(4)
    src = rng.normal(size=(20, 3)) * 30
    dst = src @ Rotation.random(random_state=3).as_matrix().T + 5 + rng.normal(0, 0.5, (20, 3))
    for R, t in (kabsch(src, dst), take_rigid_fit(src, dst)):
        Rr, tr = _reference(src, dst, np.ones(20))
        np.testing.assert_allclose(R, Rr, atol=1e-10)
        np.testing.assert_allclose(t, tr, atol=1e-8)
    # registration's fit leaves out correspondences with a NaN on either side
    s, d = src.copy(), dst.copy()
    s[2], d[5] = np.nan, np.nan
    keep = np.ones(20, bool)
    keep[[2, 5]] = False
    R, t = take_rigid_fit(s, d)
    Rr, tr = _reference(src[keep], dst[keep], np.ones(keep.sum()))
    np.testing.assert_allclose(R, Rr, atol=1e-10)
    np.testing.assert_allclose(t, tr, atol=1e-8)


@pytest.mark.parametrize("src, dst, weights, name", [
    (np.zeros((5, 2)), np.zeros((5, 2)), None, "src"),
    (np.zeros((5, 3)), np.zeros((4, 3)), None, "dst"),
    (np.zeros((5, 3)), np.zeros((5, 3)), np.ones(4), "weights"),
    (np.zeros((5, 3)), np.zeros((5, 3)), np.zeros(5), "weights"),
])
def test_rigid_fit_misuse_is_a_value_error_naming_the_parameter(src, dst, weights, name):
    with pytest.raises(ValueError, match=f"^{name} must"):
        rigid_fit(src, dst, weights=weights)


# --------------------------------------------------------------------------- camera rays and undistortion

def _camera(dist=(-0.28, 0.11, 0.001, -0.0007, -0.02)):
    R = Rotation.from_rotvec([0.05, -0.3, 0.02]).as_matrix()
    return Camera("c", [[900.0, 0, 331.5], [0, 905.0, 251.0], [0, 0, 1]], dist, R, [40.0, -5.0, 20.0], (640, 512))


def _pixels(cam, n=400, seed=5):
    return np.random.default_rng(seed).uniform([0, 0], cam.size, (n, 2))


def test_rays_project_back_onto_their_pixels():
    cam = _camera()
    uv = _pixels(cam)
    o, d = cam.rays(uv)
    np.testing.assert_allclose(o, np.broadcast_to(cam.centre, o.shape))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    for s in (100.0, 800.0):
        np.testing.assert_allclose(cam.project(o + s * d), uv, atol=1e-6)
    # in front of the camera
    assert ((o + d) @ cam.R.T + cam.t)[:, 2].min() > 0


def test_undistort_is_opencvs_undistort_points():
    cam = _camera()
    uv = _pixels(cam)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist, criteria=CRIT).reshape(-1, 2)
    np.testing.assert_array_equal(cam.undistort(uv), ref)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist, criteria=crit).reshape(-1, 2)
    np.testing.assert_array_equal(cam.undistort(uv, iterations=40, eps=1e-10), ref)
    # eps=None: a fixed count, as OpenCV's default (5 iterations)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist).reshape(-1, 2)
    np.testing.assert_array_equal(cam.undistort(uv, iterations=5, eps=None), ref)


def test_undistort_into_a_rectified_camera_is_opencvs():
    a = _camera()
    b = Camera("b", a.K, a.dist * 0.5, a.R, a.t + [-60.0, 0, 0], a.size)
    R = b.R @ a.R.T
    T = b.t - R @ a.t
    R1, _, P1, _, _, _, _ = cv2.stereoRectify(a.K, a.dist, b.K, b.dist, a.size, R, T.reshape(3, 1))
    uv = _pixels(a)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), a.K, a.dist, R=R1, P=P1, criteria=CRIT).reshape(-1, 2)
    np.testing.assert_array_equal(a.undistort(uv, R=R1, P=P1), ref)


def test_registration_rays_are_the_cameras_rays():
    cam = _camera()
    uv = _pixels(cam)
    o, d = camera_rays(cam, uv)
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist,
                             criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)).reshape(-1, 2)
    ref = np.c_[xy, np.ones(len(xy))] @ cam.R
    np.testing.assert_allclose(d, ref / np.linalg.norm(ref, axis=1, keepdims=True), atol=1e-15)
    np.testing.assert_allclose(o, np.broadcast_to(-cam.R.T @ cam.t, o.shape), atol=1e-12)


@pytest.mark.parametrize("iterations", [0, -3, 2.5, True])
def test_undistort_misuse_is_a_value_error_naming_the_parameter(iterations):
    with pytest.raises(ValueError, match="^iterations must"):
        _camera().undistort(np.zeros((1, 2)), iterations=iterations)
