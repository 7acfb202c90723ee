"""registration.pose.refine_pose: the rigid motion recovered against a known one, and against SciPy's Kabsch."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from registration.pose import refine_pose


def _face_like(n=120):
    """Points and unit normals of a curved surface with a ridge (a nose): z = f(x, y) over 60 x 60 mm."""
    x, y = np.meshgrid(np.linspace(-30, 30, n), np.linspace(-30, 30, n))
    bump = 12.0 * np.exp(-x ** 2 / 40.0 - (y - 5.0) ** 2 / 300.0)
    z = -0.01 * (x ** 2 + 0.5 * y ** 2) + bump
    gx = -0.02 * x - bump * 2 * x / 40.0
    gy = -0.01 * y - bump * 2 * (y - 5.0) / 300.0
    nrm = np.stack([-gx, -gy, np.ones_like(z)], -1)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    # placed where a rig's frame puts a face, half a metre off: a motion composed about the wrong centre shows
    return np.stack([x, y, z], -1).reshape(-1, 3) + OFFSET, nrm.reshape(-1, 3)


OFFSET = np.array([40.0, -30.0, 600.0])


def test_surface_and_markers_give_back_a_known_motion():
    sv, sn = _face_like()
    rng = np.random.default_rng(3)
    R0 = Rotation.from_rotvec(np.radians([1.0, -0.7, 0.5])).as_matrix()
    t0 = np.array([0.4, -0.3, 0.25])
    skin_true = sv[rng.choice(len(sv), 1500, replace=False)]
    # the posed skin is the true skin moved by the inverse motion: refine_pose must find (R0, t0)
    skin = (skin_true - t0) @ R0
    mk_true = sv[rng.choice(len(sv), 12, replace=False)]
    markers = (mk_true - t0) @ R0
    R, t, info = refine_pose(skin, markers, mk_true, sv, sn)  # the default four iterations
    assert np.degrees(Rotation.from_matrix(R @ R0.T).magnitude()) < 0.01
    moved = skin @ R.T + t
    assert np.sqrt(np.mean(np.sum((moved - skin_true) ** 2, 1))) < 0.01
    assert info["skin_pairs"] > 1000


def test_the_surface_corrects_a_pose_its_noisy_markers_alone_tilt():
    sv, sn = _face_like()
    rng = np.random.default_rng(5)
    skin_true = sv[rng.choice(len(sv), 1500, replace=False)]
    mk_true = sv[rng.choice(len(sv), 8, replace=False)]
    targets = mk_true + rng.normal(0, 0.3, mk_true.shape)
    # the markers alone: the Kabsch pose of their noisy positions (SciPy's), which tilts the true skin
    rot, _ = Rotation.align_vectors(targets - targets.mean(0), mk_true - mk_true.mean(0))
    Rk = rot.as_matrix()
    tk = targets.mean(0) - Rk @ mk_true.mean(0)
    skin, markers = skin_true @ Rk.T + tk, mk_true @ Rk.T + tk
    before = np.sqrt(np.mean(np.sum((skin - skin_true) ** 2, 1)))
    R, t, _ = refine_pose(skin, markers, targets, sv, sn, iterations=8)
    after = np.sqrt(np.mean(np.sum((skin @ R.T + t - skin_true) ** 2, 1)))
    assert before > 0.1 and after < 0.25 * before


def test_without_skin_the_pose_is_the_markers_own_kabsch_fit():
    rng = np.random.default_rng(1)
    markers = rng.normal(0, 20, (10, 3)) + OFFSET
    R0 = Rotation.from_rotvec([0.02, 0.01, -0.015]).as_matrix()
    targets = markers @ R0.T + [0.5, 0.2, -0.1] + rng.normal(0, 0.1, markers.shape)
    sv, sn = _face_like(20)
    R, t, info = refine_pose(np.zeros((0, 3)), markers, targets, sv, sn, iterations=10)
    rot, _ = Rotation.align_vectors(targets - targets.mean(0), markers - markers.mean(0))
    assert np.degrees((Rotation.from_matrix(R) * rot.inv()).magnitude()) < 1e-3
    assert np.allclose(markers @ R.T + t, markers @ rot.as_matrix().T + targets.mean(0)
                       - rot.apply(markers.mean(0)), atol=1e-4)
    assert info["skin_pairs"] == 0


def test_unseen_markers_are_left_out():
    rng = np.random.default_rng(2)
    markers = rng.normal(0, 20, (8, 3)) + OFFSET
    targets = markers + [0.3, 0.0, 0.0]
    targets[2] = np.nan  # unseen in the frame
    targets[5] = targets[5] + 50.0  # would tilt the pose if used...
    markers = markers.copy()
    markers[5] = np.nan  # ...but its template position is unknown
    sv, sn = _face_like(20)
    R, t, _ = refine_pose(np.zeros((0, 3)), markers, targets, sv, sn)
    assert np.allclose(R, np.eye(3), atol=1e-6) and np.allclose(t, [0.3, 0.0, 0.0], atol=1e-5)


def test_skin_farther_than_the_gate_from_the_surface_is_not_paired():
    sv, sn = _face_like()
    rng = np.random.default_rng(4)
    skin = sv[rng.choice(len(sv), 800, replace=False)]
    far = skin[:200] + np.array([0.0, 0.0, 20.0])  # 20 mm off the surface
    R, t, info = refine_pose(np.concatenate([skin, far]), skin[:6], skin[:6], sv, sn, gate_mm=3.0)
    assert info["skin_pairs"] == 800
    assert np.allclose(R, np.eye(3), atol=1e-6) and np.allclose(t, 0.0, atol=1e-4)
