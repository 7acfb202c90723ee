"""The manifold of the synthetic talker against its exact ground truth."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lipcap.meshseq import MeshSequence
from lipcap.phones import VOWELS
from manifold import ManifoldModel, ManifoldOptions

SPEED_MM_S = 10.0  # opening vs closing scored above this true aperture speed
ACCEL_MM_S2 = 200.0  # four-way class scored where also |acceleration| exceeds this


@pytest.fixture(scope="module")
def talker(tmp_path_factory):
    from sample_rigs.speech import generate

    path = generate(tmp_path_factory.mktemp("speech") / "seq", seconds=45, n_vertices=1200, seed=3, progress=False)
    model = ManifoldModel(ManifoldOptions().with_values({"pca.n_components": 30, "states.n_states": 80})).fit(path)
    return model, MeshSequence(path)


def _true_speed_accel(seq):
    """Central-difference aperture speed and acceleration within each sentence (mm/s, mm/s^2)."""
    ap = np.asarray(seq.extra("aperture_mm"), np.float64)
    v = np.zeros_like(ap)
    a = np.zeros_like(ap)
    for s in seq.sentences:
        if s.frames >= 3:
            v[s.slice] = np.gradient(ap[s.slice]) * seq.fps
            a[s.slice] = np.gradient(v[s.slice]) * seq.fps
    return v, a


def test_phase_classification_agrees_with_generator_phase(talker):
    model, seq = talker
    true = np.asarray(seq.extra("phase")).astype(int)
    v, a = _true_speed_accel(seq)
    pred = model.phases_
    fast = (np.abs(v) > SPEED_MM_S) & (true >= 0) & (pred >= 0)
    both = fast & (np.abs(a) > ACCEL_MM_S2)
    assert fast.sum() > 500 and both.sum() > 300
    open_close = np.mean((pred[fast] <= 1) == (true[fast] <= 1))
    four_way = np.mean(pred[both] == true[both])
    assert open_close >= 0.90
    assert four_way >= 0.80


def test_stabilisation_recovers_true_head_motion(talker):
    model, seq = talker
    pose = np.asarray(seq.extra("head_pose"), np.float64)
    R_true = Rotation.from_rotvec(pose[:, :3]).as_matrix()
    # stored = R_true x_face + t_true; stabilised = R stored + t: R R_true must be one constant rotation
    M = np.einsum("nij,njk->nik", model.rigid_R_, R_true)
    ang = Rotation.from_matrix(np.einsum("ij,njk->nik", M[0].T, M)).magnitude()
    c = np.einsum("nij,nj->ni", model.rigid_R_, pose[:, 3:]) + model.rigid_t_
    assert np.degrees(ang).max() < 0.01
    assert np.abs(c - c[0]).max() < 0.01  # mm
    assert model.stabilise_residual_mm_.max() < 0.01


def test_phone_midpoints_are_the_labelled_mid_frames(talker):
    model, seq = talker
    ref = []
    for s in seq.sentences:
        for ph in seq.phones(s.id):
            ref.append(s.start + min(max(int(round(0.5 * (ph.start + ph.end) * seq.fps)), 0), s.frames - 1))
    np.testing.assert_array_equal(model.phone_frames_, ref)


def test_bilabial_clusters_sit_at_closed_lip_shapes(talker):
    model, seq = talker
    ap = np.asarray(seq.extra("aperture_mm"), np.float64)
    frames = model.phone_frames_
    labels = np.asarray(model.phone_labels_)
    bil = frames[np.isin(labels, ["p", "b", "m"])]
    vow = frames[np.isin(labels, VOWELS)]
    assert bil.size >= 10 and vow.size >= 20
    # the truth: bilabial mid-points are (nearly) closed, vowels open
    assert np.median(ap[bil]) < np.median(ap[vow])
    # the model's opening coordinate orders them the same way, and tracks the true aperture
    shape, _ = model.opening_coordinates(model.Fx_)
    assert np.median(shape[bil]) < np.median(shape[vow])
    assert np.corrcoef(shape, ap)[0, 1] > 0.99
    # along the global shape direction S of the manifold, bilabials lie on the closed side of vowels
    c = model.Y_[:, :3].mean(0)
    s = (model.Y_[:, :3] - c) @ model.S_
    assert np.median(s[bil]) < np.median(s[vow])
    for ph in ("p", "b", "m"):
        if model.bilabial_[ph]["count"]:
            f = model.bilabial_[ph]
            assert f["opening_fraction"] + f["closing_fraction"] == pytest.approx(1.0)
