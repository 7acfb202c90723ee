"""The manifold past one machine's RAM: the landmark route chosen by size, out of core, and K-means for the size.

Each route is judged against a dense reference computed here with NumPy
and SciPy (the exact PCA of the rows of the full distance matrix, scikit-
learn's full K-means), on the shared 25-sentence talker with the size
thresholds lowered by option.
"""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from lipcap.cli import main
from lipcap.meshseq import MeshSequence
from manifold.distance import procrustes_error
from manifold.model import ManifoldModel
from manifold.options import ManifoldOptions

#: the talker's manifold as tests/conftest.py fits it
BASE = {"pca.n_components": 12, "states.n_states": 60}
#: the thresholds lowered below the talker's 2,710 frames, and the landmarks of the route they force
SMALL = {"task_space.exact_max_frames": 1000, "task_space.auto_landmarks": 1200, "states.minibatch_frames": 1000,
         "block_rows": 700}


def _dense_pca_of_distance_rows(G, k=3):
    """The exact task space (first k dimensions): PCA of the rows of D, by a dense eigendecomposition."""
    from scipy.linalg import eigh

    D = cdist(G, G)
    Dc = D - D.mean(0)
    n = D.shape[0]
    _, V = eigh(Dc.T @ Dc, subset_by_index=[n - k, n - 1])
    return Dc @ V[:, ::-1]


@pytest.fixture(scope="module")
def scaled(speech_talker, tmp_path_factory):
    """``(model, scratch folder)``: the talker's manifold with the size thresholds lowered."""
    scratch = tmp_path_factory.mktemp("scratch")
    opts = ManifoldOptions().with_values(dict(BASE, **SMALL, scratch_dir=str(scratch)))
    return ManifoldModel(opts).fit(speech_talker), scratch


@pytest.fixture(scope="module")
def dense_exact(scaled):
    """The dense exact embedding (first 3 dimensions) of the G rows of :func:`scaled`."""
    model, _ = scaled
    return _dense_pca_of_distance_rows(model.g_matrix(model.Fx_.astype(np.float64), model.frame_sentence_))


def test_past_the_size_the_landmark_route_agrees_with_the_dense_exact_embedding(scaled, dense_exact, speech_model):
    model, _ = scaled
    assert model._ts.landmark_index_ is not None and model._ts.landmark_index_.size == 1200
    exact = dense_exact
    # 1,200 landmarks of 2,710 frames: 2.6 % measured (a lost sqrt(n/M) scaling or centring is tens of %);
    # the route the default threshold takes on the same frames is exact (6e-8 measured)
    assert procrustes_error(model.Y_[:, :3], exact) < 0.05
    below = ManifoldModel.load(speech_model)
    assert below._ts.landmark_index_ is None
    assert procrustes_error(below.Y_[:, :3], exact) < 1e-4


def test_landmark_distances_live_in_a_memmapped_scratch_file_removed_after(speech_talker, tmp_path, monkeypatch):
    import manifold.blocks as bk

    seen = []
    real = bk.distance_block

    def spy(task):
        out = real(task)
        D = np.load(task["out"], mmap_mode="r", allow_pickle=False)
        seen.append((task["out"], type(D), D.shape, D.dtype, np.asarray(D[task["start"]:task["stop"]]).copy()))
        return out

    monkeypatch.setattr(bk, "distance_block", spy)
    opts = ManifoldOptions().with_values(dict(BASE, **SMALL, scratch_dir=str(tmp_path / "scratch")))
    model = ManifoldModel(opts).fit(speech_talker)
    n, M = model.n_frames_, 1200
    assert len(seen) == -(-n // 700)  # one task per block of 700 rows
    path, kind, shape, dtype, _ = seen[0]
    assert path.startswith(str((tmp_path / "scratch").resolve())) and kind is np.memmap
    assert shape == (n, M) and dtype == np.float32
    # what the tasks wrote is the distances to the landmarks, against SciPy's
    G = model.g_matrix(model.Fx_.astype(np.float64), model.frame_sentence_)
    last = seen[-1]
    ref = cdist(G[n - last[4].shape[0]:], G[model._ts.landmark_index_])
    np.testing.assert_allclose(last[4], ref, rtol=1e-5, atol=1e-6)
    assert list((tmp_path / "scratch").iterdir()) == []  # the scratch subfolder is removed


def test_manifold_build_on_a_dask_cluster_runs_the_block_tasks_there_and_gives_the_in_process_model(
        speech_talker, scaled, dense_exact, tmp_path):
    distributed = pytest.importorskip("distributed")
    in_process, scratch = scaled
    sets = [a for k, v in dict(BASE, **SMALL).items() for a in ("--set", f"{k}={v}")]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=logging.CRITICAL) as cluster, distributed.Client(cluster) as client:
        spec = "dask://" + cluster.scheduler_address.removeprefix("tcp://")
        with distributed.get_task_stream(client) as stream:
            assert main(["manifold", "build", str(speech_talker), "-o", str(tmp_path / "model"), "-q", *sets,
                         "--set", f"scratch_dir={scratch}", "--executor", spec]) == 0
        ran = {t["key"].partition("-")[0] for t in stream.data}
    assert {"pca_pass_block", "pca_project_block", "distance_block", "gram_block", "project_block"} <= ran
    on_dask = ManifoldModel.load(tmp_path / "model")
    # the same model as the in-process build, to float32 rounding
    k = in_process.n_x_
    assert np.abs(on_dask.Fx_[:, :k] - in_process.Fx_[:, :k]).max() < 1e-5 * np.abs(in_process.Fx_[:, :k]).max()
    assert np.abs(on_dask.Y_ - in_process.Y_).max() < 1e-5 * np.abs(in_process.Y_).max()
    assert procrustes_error(on_dask.Y_[:, :3], dense_exact) < 0.05
    assert list(scratch.iterdir()) == []


def test_past_the_size_kmeans_is_minibatch_and_as_tight_as_full_kmeans(scaled, speech_model):
    from sklearn.cluster import KMeans

    model, _ = scaled
    assert model.kmeans_method_ == "minibatch" and ManifoldModel.load(speech_model).kmeans_method_ == "full"
    for Y, labels, centers in ((model.Y_[:, :3], model.labels_, model.centers_),
                               (model.Y_[:, :model.markov_centers_.shape[1]], model.markov_labels_,
                                model.markov_centers_)):
        Y = Y.astype(np.float64)
        # every frame carries its nearest centre
        assert np.array_equal(labels, cdist(Y, centers).argmin(1))
        inertia = float(((Y - centers[labels]) ** 2).sum())
        full = KMeans(n_clusters=centers.shape[0], n_init=3, random_state=0).fit(Y).inertia_
        assert inertia < 1.15 * full  # measured: 1.04 (60 states), 0.99 (387 Markov states)


def test_scaled_model_from_the_command_line_reads_without_pickle_and_passes_the_schema(speech_talker, tmp_path):
    out = tmp_path / "model"
    sets = [a for k, v in dict(BASE, **SMALL).items() for a in ("--set", f"{k}={v}")]
    assert main(["manifold", "build", str(speech_talker), "-o", str(out), "-q", *sets,
                 "--set", f"scratch_dir={tmp_path / 'scratch'}"]) == 0
    meta = json.loads((out / "model.json").read_text())
    assert meta["task_space"]["route"] == "landmarks" and meta["task_space"]["landmarks"] == 1200
    assert meta["kmeans"] == "minibatch" and meta["options"]["task_space"]["exact_max_frames"] == 1000
    for f in out.glob("*.npy"):
        np.load(f, allow_pickle=False)
    m = ManifoldModel.load(out)  # every entry and array against manifold/schema.py
    assert m._ts.landmark_index_.size == 1200
    # a route the schema does not know is refused in one line naming model.json
    meta["task_space"]["route"] = "approximate"
    (out / "model.json").write_text(json.dumps(meta))
    from lipcap.errors import LipcapError

    with pytest.raises(LipcapError, match="model.json"):
        ManifoldModel.load(out)


def test_sequence_blocks_are_read_from_the_file_as_the_memmap_holds_them(speech_talker):
    seq = MeshSequence(speech_talker)
    n = seq.n_frames
    for a, b in ((0, 1), (5, 700), (n - 3, n + 10), (n, n + 1)):
        np.testing.assert_array_equal(seq.read(a, b), np.asarray(seq.vertices[max(a, 0):min(b, n)]))
    blocks = list(seq.chunks(1000))
    assert [a for a, _ in blocks] == list(range(0, n, 1000))
    np.testing.assert_array_equal(np.concatenate([b for _, b in blocks]), np.asarray(seq.vertices))


@pytest.mark.parametrize("kind", ["file", "under_a_file"])
def test_a_scratch_dir_that_cannot_hold_files_is_one_line_before_any_work(speech_talker, tmp_path, capsys, kind):
    f = tmp_path / "a_file"
    f.write_text("mine")
    scratch = f if kind == "file" else f / "sub"
    rc = main(["manifold", "build", str(speech_talker), "-o", str(tmp_path / "model"), "--set",
               f"scratch_dir={scratch}", "--components", "8", "--states", "20"])
    err = capsys.readouterr().err
    assert rc == 1 and f"option scratch_dir = {scratch}: cannot hold scratch files there" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert f.read_text() == "mine" and not (tmp_path / "model").exists()
