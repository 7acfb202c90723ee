"""ManifoldModel end to end on a small talker with known aperture and head motion."""

import json

import numpy as np
import pytest

from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence, Sentence, write_mesh_sequence
from manifold import ManifoldModel, ManifoldOptions
from manifold.stabilise import kabsch
from manifold.tangent import phase_agreement, true_phase_filters
from talkers import ring_talker as _talker


def _opts(components, states):
    return ManifoldOptions().with_values({"pca.n_components": components, "states.n_states": states})


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    d = tmp_path_factory.mktemp("talker")
    path, clean = _talker(d / "seq")
    model = ManifoldModel(_opts(20, 30)).fit(path)
    return model, path, clean, d


def test_stabilisation_removes_head_motion(fitted):
    model, path, clean, _ = fitted
    F = model.frames(np.arange(0, 800, 7))
    ref = clean[::7]
    # stabilised frames equal the head-free ones up to one global rigid transform
    R, t = kabsch(ref.reshape(-1, 3), F.reshape(-1, 3))
    err = np.sqrt((((ref.reshape(-1, 3) @ R.T + t) - F.reshape(-1, 3)) ** 2).sum(-1).mean())
    assert err < 0.05  # mm; the added vertex noise is 0.01 mm per axis
    assert model.stabilise_residual_mm_.mean() < 0.03


def test_out_of_sample_projection_of_training_frames_reproduces_embedding(fitted, tmp_path):
    model, path, _, _ = fitted
    seq = MeshSequence(path)
    sl = seq.sentences[1].slice
    Y = model.transform_sequence(np.asarray(seq.vertices[sl]))
    ref = model.Y_[sl].astype(np.float64)
    assert np.linalg.norm(Y - ref) / np.linalg.norm(ref) < 1e-6
    loaded = ManifoldModel.load(model.save(tmp_path / "model"))
    Y2 = loaded.transform(path)
    assert np.linalg.norm(Y2 - model.Y_) / np.linalg.norm(model.Y_) < 1e-6


def test_phase_classification_agrees_with_true_aperture(fitted):
    model, path, _, _ = fitted
    ap = np.asarray(MeshSequence(path).extra("aperture_mm"))
    fast, fast_acc, speed, accel = true_phase_filters(ap, model.frame_sentence_, speed_threshold=10.0, accel_threshold=200.0)
    true = np.where(speed > 0, np.where(accel > 0, 0, 1), np.where(accel < 0, 2, 3))
    oc, fw = phase_agreement(model.phases_, true, fast, fast_acc)
    assert fast.mean() > 0.5 and fast_acc.mean() > 0.4
    assert oc >= 0.90
    assert fw >= 0.80


def test_opening_coordinate_tracks_true_aperture(fitted):
    model, path, _, _ = fitted
    ap = np.asarray(MeshSequence(path).extra("aperture_mm"))
    shape, _ = model.opening_coordinates(model.Fx_)
    # the midline inner-lip gap moves by 0.7 mm per mm of aperture in this face
    slope = np.polyfit(ap, shape, 1)[0]
    assert np.corrcoef(shape, ap)[0, 1] > 0.999
    assert slope == pytest.approx(0.7, rel=0.02)


def test_no_transition_or_velocity_across_sentence_boundary(tmp_path):
    # two sentences that end and start far apart in shape
    path, _ = _talker(tmp_path / "jump", n_sentences=2, frames=150, seed=3, head=False, offset=25.0)
    m = ManifoldModel(_opts(10, 12)).fit(path)
    b = 150
    shape, vel = m.opening_coordinates(m.Fx_)
    assert abs(shape[b] - shape[b - 1]) > 10  # the jump is there in shape ...
    assert np.abs(vel).max() < 2.0  # ... but in no velocity (mm per frame)
    same = m.frame_sentence_[1:] == m.frame_sentence_[:-1]
    C = np.zeros_like(m.transition_counts_)
    np.add.at(C, (m.labels_[:-1][same], m.labels_[1:][same]), 1)
    np.testing.assert_array_equal(m.transition_counts_, C)
    assert m.transition_counts_.sum() == 2 * 150 - 2


def test_training_frames_are_rebuilt_from_x_within_the_vertex_noise(fitted):
    model, path, _, _ = fitted
    seq = MeshSequence(path)
    idx = [0, 401, 799]
    stab = model.stabilise(np.asarray(seq.vertices[idx])).reshape(len(idx), -1).astype(np.float64)
    # the orthogonal projection of the stabilised frames onto the X basis, by NumPy
    C = model.components_.astype(np.float64)
    proj = model.mean_ + (stab - model.mean_) @ C.T @ C
    np.testing.assert_allclose(model.frames(idx).reshape(len(idx), -1), proj, atol=2e-3)
    # and within the 0.01 mm per-axis vertex noise of the frames themselves
    assert np.sqrt(((model.frames(idx).reshape(len(idx), -1) - stab) ** 2).mean()) < 0.02
    np.testing.assert_allclose(model.to_x(np.asarray(seq.vertices[idx])), model.Fx_[idx], rtol=0,
                               atol=1e-4 * np.abs(model.Fx_).max())


def test_saved_model_is_plain_arrays_and_json(fitted, tmp_path):
    model, path, _, _ = fitted
    out = model.save(tmp_path / "m")
    meta = json.loads((out / "model.json").read_text())
    assert meta["sources"][0]["path"] == str(path) and meta["sources"][0]["stop"] == 800
    for name in ("Y", "labels", "frame_sentence", "components", "Fx"):
        arr = np.load(out / f"{name}.npy", allow_pickle=False)
        assert arr.shape[0] in (800, 20)
    assert np.load(out / "labels.npy").dtype == np.int32
    assert np.load(out / "Y.npy").dtype == np.float32
    m2 = ManifoldModel.load(out)
    np.testing.assert_array_equal(m2.transition_counts_, model.transition_counts_)
    assert m2.phone_means_.keys() == model.phone_means_.keys()


def test_bad_input_gives_one_line_errors(fitted, tmp_path):
    model, path, _, _ = fitted
    other, _ = _talker(tmp_path / "other", n_sentences=1, frames=50)
    seq = MeshSequence(other)
    v = np.asarray(seq.vertices)
    # a different topology
    small = tmp_path / "small"
    write_mesh_sequence(small, v[:, :-3], seq.faces[:-3], {k: g[g < v.shape[1] - 3] for k, g in seq.groups.items()})
    with pytest.raises(LipcapError, match="topology differs") as e:
        ManifoldModel(_opts(5, 3)).fit([path, small])
    assert "\n" not in str(e.value)
    # NaN in a frame (written past the writer's own check)
    nan = tmp_path / "nan"
    labelled = [Sentence(s.id, s.start, s.frames, phones=seq.phones(s.id)) for s in seq.sentences]
    write_mesh_sequence(nan, v, seq.faces, seq.groups, sentences=labelled)
    mm = np.load(nan / "vertices.npy", mmap_mode="r+")
    mm[17, 5, 1] = np.nan
    mm.flush()
    del mm
    with pytest.raises(LipcapError, match="frame 17 has NaN"):
        ManifoldModel(_opts(5, 3)).fit(nan)
    with pytest.raises(LipcapError, match="fewer than the 100 states"):
        ManifoldModel(_opts(5, 100)).fit(other)
    with pytest.raises(LipcapError, match="topology"):
        model.transform(np.zeros((3, 10, 3)))
    # a sequence without phone labels (a take registered without them)
    bare = write_mesh_sequence(tmp_path / "bare", v, seq.faces, seq.groups)
    with pytest.raises(LipcapError, match="no phone labels") as e:
        ManifoldModel(_opts(5, 3)).fit(bare)
    assert str(e.value).startswith(str(bare)) and "\n" not in str(e.value) and "TAKE/phones" in str(e.value)


def test_cli_build_and_report_write_model_figures_and_summary(fitted, tmp_path, capsys):
    from lipcap.cli import main

    _, path, _, _ = fitted
    assert main(["manifold", "build", str(path), "-o", str(tmp_path / "m"), "--components", "12", "--states", "20",
                 "--quiet", "--json"]) == 0
    built = json.loads(capsys.readouterr().out)
    assert built["frames"] == 800 and built["coordinates"] == 3 * 124
    assert main(["manifold", "report", str(tmp_path / "m"), "--out", str(tmp_path / "r"), "--truth"]) == 0
    for name in ("scree", "manifold", "geodesics", "lip_shapes", "bilabials"):
        assert (tmp_path / "r" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert s["phase_agreement"]["open_close"] >= 0.9
    assert s["bilabials"]["p"]["count"] > 10
    assert 0 < s["y_variance_first3"] <= 1


def test_cli_bad_input_exits_1_with_one_line(tmp_path, capsys):
    from lipcap.cli import main

    assert main(["manifold", "build", str(tmp_path / "missing"), "-o", str(tmp_path / "m")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("lipcap: error:") and "\n" not in err
    assert main(["manifold", "report", str(tmp_path / "nothing"), "--out", str(tmp_path / "r")]) == 1


def test_predicting_states_and_phases_of_training_frames_reproduces_fit(fitted):
    model, _, _, _ = fitted
    # K-means labels are the nearest centres at convergence (brute force check)
    d = np.linalg.norm(model.Y_[:, None, :3] - model.centers_[None], axis=-1)
    np.testing.assert_array_equal(d.argmin(1), model.labels_)
    assert np.mean(model.predict_states(model.Y_) == model.labels_) == 1.0
    np.testing.assert_array_equal(model.predict_phases(model.Y_, model.frame_sentence_), model.phases_)


def test_markov_states_are_a_kmeans_partition_that_survives_save_and_load(fitted, tmp_path):
    from scipy.spatial.distance import cdist

    model, _, _, _ = fitted
    N = model.Y_.shape[0]
    K, d = model.markov_shape(N)
    assert K == max(30, N // 7) and d == 4
    assert model.markov_centers_.shape == (K, d)
    # every frame is in the state of its nearest centre (the K-means rule), by brute force
    ref = cdist(model.Y_[:, :d].astype(np.float64), model.markov_centers_).argmin(axis=1)
    assert np.mean(ref == model.markov_labels_) > 0.999
    np.testing.assert_array_equal(model.predict_markov_states(model.Y_), ref)
    loaded = ManifoldModel.load(model.save(tmp_path / "model"))
    np.testing.assert_array_equal(loaded.markov_labels_, model.markov_labels_)
    from synthesis.space import from_manifold

    assert from_manifold(loaded).n_states == K
    # the Markov states are part of the model: a folder without them is a one-line error
    (tmp_path / "model" / "markov_labels.npy").unlink()
    (tmp_path / "model" / "markov_centers.npy").unlink()
    with pytest.raises(LipcapError, match="markov_labels.npy"):
        ManifoldModel.load(tmp_path / "model")
