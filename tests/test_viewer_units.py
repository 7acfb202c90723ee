"""The viewer's clocks, frame maps, phone lookup and manifold panel, against brute force and analytic truth."""

import numpy as np
import pytest

from lipcap.meshseq import MeshSequence, Sentence, write_mesh_sequence
from lipcap.phones import Phone
from viewer.bench import talking_cap
from viewer.backend import has_display, offscreen_backend

needs_gl = pytest.mark.skipif(
    not has_display() and offscreen_backend() is None, reason="no OpenGL library for offscreen rendering (libEGL or libOSMesa)"
)


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_playback_drops_frames_to_keep_real_time_when_rendering_is_slow():
    from viewer.player import Clock

    now = FakeClock()
    c = Clock(120, 60.0, now=now)
    c.toggle()
    shown = []
    for _ in range(10):
        now.t += 0.05  # a render takes 50 ms: 3 frames' worth at 60 Hz
        shown.append(c.due())
    assert shown == [3 * (k + 1) for k in range(10)]  # wall-clock position, every third frame
    now.t += 2.0 - 0.5  # 2 s in all: 120 frames: wraps to the start when looping
    assert c.due() == 0
    c.set_speed(0.5)
    now.t += 1.0
    assert c.due() == 30


def test_playback_without_loop_stops_on_the_last_frame_and_steps_wrap_only_when_looping():
    from viewer.player import Clock

    now = FakeClock()
    c = Clock(10, 60.0, loop=False, now=now)
    c.toggle()
    now.t += 1.0
    assert c.due() == 9 and not c.playing
    c.step(1)
    assert c.position == 9
    c.loop = True
    c.step(1)
    assert c.position == 0
    c.step(-1)
    assert c.position == 9


def test_phone_at_matches_a_linear_scan():
    from viewer.timeline import phone_at

    rng = np.random.default_rng(1)
    edges = np.cumsum(rng.uniform(0.02, 0.2, 30))
    phones = [Phone(float(a), float(b), lab) for a, b, lab in zip(edges[:-1], edges[1:], ["aa", "p", "iy"] * 10)]
    for t in rng.uniform(-0.1, edges[-1] + 0.1, 500):
        want = next((p.label for p in phones if p.start <= t < p.end), "")
        assert phone_at(phones, t) == want


def test_timeline_keeps_sequences_of_different_rates_in_step(tmp_path):
    v, f, g, _ = talking_cap(60)
    a = MeshSequence(write_mesh_sequence(tmp_path / "a", v, f, g, fps=60.0))
    b = MeshSequence(write_mesh_sequence(tmp_path / "b", v[::2], f, g, fps=30.0))
    from viewer.timeline import Timeline

    tl = Timeline([a, b])
    assert tl.fps == 60.0 and tl.n_frames == 60
    np.testing.assert_array_equal(tl.frame_map(1), [tl.frame_of(1, i) for i in range(60)])
    for i in range(60):
        # the 30 Hz frame shown is the one nearest in time
        j = tl.frame_of(1, i)
        assert abs(j / 30.0 - i / 60.0) <= 1 / 60.0 + 1e-12
        assert 0 <= j < 30


def test_timeline_labels_name_sentence_time_and_phone(tmp_path):
    v, f, g, _ = talking_cap(30)
    sents = [Sentence("s1", 0, 12, "a", [Phone(0.0, 0.1, "m"), Phone(0.1, 0.2, "aa")]), Sentence("s2", 12, 18, "b", [Phone(0.0, 0.3, "sh")])]
    s = MeshSequence(write_mesh_sequence(tmp_path / "s", v, f, g, sentences=sents))
    from viewer.timeline import Timeline

    tl = Timeline([s])
    i0, i1, i2 = tl.info(0, 3), tl.info(0, 7), tl.info(0, 12)
    assert (i0.sentence, i0.phone) == ("s1", "m") and i0.time_s == pytest.approx(3 / 60)
    assert (i1.sentence, i1.phone) == ("s1", "aa")
    assert (i2.sentence, i2.phone, i2.time_s) == ("s2", "sh", 0.0)
    assert "s2" in i2.label() and "/sh/" in i2.label()


def test_frame_specs_select_python_style_ranges():
    from viewer.offscreen import parse_frames

    assert parse_frames("0:10:3", 20).tolist() == list(range(20))[0:10:3]
    assert parse_frames("5:", 8).tolist() == [5, 6, 7]
    assert parse_frames("1,4,-1", 8).tolist() == [1, 4, 7]
    assert parse_frames(None, 3).tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match="^frames '9': frame 9 is out of range"):
        parse_frames("9", 8)
    with pytest.raises(ValueError, match="^frames '5:2': selects no frame"):
        parse_frames("5:2", 8)


@pytest.mark.parametrize("fps", [60.0, 50.0, 30.0, 120.0, 59.94])
def test_gif_schedule_keeps_total_duration_within_one_gif_delay(fps):
    from viewer.offscreen import gif_schedule

    n = 157
    keep, dur = gif_schedule(n, fps)
    assert fps / np.diff(keep).mean() <= 50.0 + 1e-9 if len(keep) > 1 else True
    assert dur.min() >= 20 and np.all(dur % 10 == 0)
    assert abs(dur.sum() - 1000 * n / fps) <= 20  # the last kept frame may be padded to the 20 ms minimum


def test_vertex_error_matches_a_brute_force_distance():
    from viewer.errormap import vertex_error

    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 5, 40, 3)).astype(np.float32)
    want = np.array([[np.linalg.norm(a[i, j] - b[i, j]) for j in range(40)] for i in range(5)])
    np.testing.assert_allclose(vertex_error(a, b), want, rtol=1e-6)
    out = np.empty(40, np.float32)
    assert vertex_error(a[0], b[0], out=out) is out
    with pytest.raises(ValueError):
        vertex_error(a[0], b[0, :30])


def test_knn_log_density_follows_the_true_gaussian_density():
    from scipy.stats import multivariate_normal

    from viewer.manifold_panel import knn_log_density

    rng = np.random.default_rng(2)
    X = rng.normal(size=(20000, 3)) * [1.0, 2.0, 0.5]
    est = knn_log_density(X, k=32)
    true = multivariate_normal(mean=np.zeros(3), cov=np.diag([1.0, 4.0, 0.25])).logpdf(X)
    core = true > np.percentile(true, 10)  # away from the sparse tails, where k-NN is biased
    assert np.median(np.abs(est[core] - true[core])) < 0.15
    assert np.corrcoef(est, true)[0, 1] > 0.95


@pytest.fixture(scope="module")
def two_source_model(tmp_path_factory):
    """A small manifold model built from two sequences: ``elsewhere`` (frames first) and ``plain``."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from talkers import make_talker

    from manifold import ManifoldModel, ManifoldOptions

    d = tmp_path_factory.mktemp("panel")
    first = MeshSequence(make_talker(d / "elsewhere", seed=21, n_sentences=4))
    plain = MeshSequence(make_talker(d / "plain", seed=22, n_sentences=3))
    ManifoldModel(ManifoldOptions().with_values({"pca.n_components": 6, "states.n_states": 20})).fit([first, plain]).save(d / "model")
    return d, first.n_frames, plain


def test_manifold_point_comes_from_extras_y_then_model_rows_else_says_why(two_source_model, tmp_path):
    import shutil

    from viewer.manifold_panel import load_manifold, trajectory_for

    d, n0, plain = two_source_model
    m = d / "model"
    Y = np.load(m / "Y.npy")
    n = plain.n_frames
    traj, status = trajectory_for(plain, load_manifold(m))
    np.testing.assert_array_equal(traj, Y[n0 : n0 + n])
    y = np.arange(n * Y.shape[1], dtype=np.float32).reshape(n, -1)
    v = np.asarray(plain.vertices)
    synth = MeshSequence(write_mesh_sequence(tmp_path / "synth", v, plain.faces, plain.groups, extras={"y": y}))
    traj, status = trajectory_for(synth, load_manifold(m))
    np.testing.assert_array_equal(traj, y)
    assert "extras/y.npy" in status
    # the model built elsewhere, its source path no longer valid: the one source of that name and length
    moved = tmp_path / "moved"
    moved.mkdir()
    shutil.copytree(plain.path, moved / "plain")
    traj, status = trajectory_for(MeshSequence(moved / "plain"), load_manifold(m))
    np.testing.assert_array_equal(traj, Y[n0 : n0 + n])
    assert "matched by folder name" in status
    lone = MeshSequence(write_mesh_sequence(tmp_path / "lone", v, plain.faces, plain.groups))
    traj, status = trajectory_for(lone, load_manifold(m))
    assert traj is None and "cannot be shown" in status and "sources" in status


@needs_gl
def test_manifold_panel_moves_its_point_along_the_trajectory(two_source_model):
    from viewer.manifold_panel import ManifoldView
    from viewer.scene import Scene
    from viewer.timeline import open_sequences

    d, n0, plain = two_source_model
    Y = np.load(d / "model" / "Y.npy")
    seqs = open_sequences([plain.path])
    mv = ManifoldView.from_model(d / "model", seqs[0])
    with Scene(seqs, manifold=mv, window_size=(200, 100)) as sc:
        for i in (0, 7, 19):
            sc.set_frame(i)
            np.testing.assert_allclose(mv._marker.GetPosition(), Y[n0 + i, :3], atol=1e-5)
            # the trail is the trajectory's last frames, ending at the point
            trail = np.asarray(mv._trail.points)
            np.testing.assert_allclose(trail[-1], Y[n0 + i, :3], atol=1e-6)
            np.testing.assert_allclose(trail[-min(i + 1, len(trail)):], Y[n0 + max(i + 1 - len(trail), 0) : n0 + 1 + i, :3],
                                       atol=1e-6)
        img = sc.image(5)
    assert img.shape == (100, 200, 3)
    # the manifold panel (right half) has coloured points on the background
    assert np.abs(img[:, 100:].astype(int) - img[0, 199].astype(int)).sum(-1).max() > 60


def test_bad_manifold_folder_is_a_one_line_error(two_source_model, tmp_path):
    import shutil

    from lipcap.errors import LipcapError
    from viewer.manifold_panel import load_manifold

    with pytest.raises(LipcapError, match="no manifold model"):
        load_manifold(tmp_path / "none")
    m = tmp_path / "m"
    m.mkdir()
    (m / "model.json").write_text("{}")
    with pytest.raises(LipcapError, match="not a lipcap manifold model"):
        load_manifold(m)
    m = shutil.copytree(two_source_model[0] / "model", tmp_path / "m2")
    np.save(m / "labels.npy", np.zeros(9, np.int32))
    with pytest.raises(LipcapError, match="labels.npy"):
        load_manifold(m)


def test_offscreen_window_choice_is_undone_for_a_window_and_never_overrides_the_user(monkeypatch):
    from viewer import backend

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.delenv("VTK_DEFAULT_OPENGL_WINDOW", raising=False)
    monkeypatch.setattr(backend, "_chosen", None)
    monkeypatch.setattr(backend, "offscreen_backend", lambda: "vtkEGLRenderWindow")
    backend.configure_offscreen(off_screen=True)
    assert backend.os.environ["VTK_DEFAULT_OPENGL_WINDOW"] == "vtkEGLRenderWindow"
    backend.configure_offscreen(off_screen=False)
    assert "VTK_DEFAULT_OPENGL_WINDOW" not in backend.os.environ
    monkeypatch.setenv("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    backend.configure_offscreen(off_screen=True)
    backend.configure_offscreen(off_screen=False)
    assert backend.os.environ["VTK_DEFAULT_OPENGL_WINDOW"] == "vtkOSOpenGLRenderWindow"


def test_offscreen_without_any_opengl_library_is_a_one_line_error(monkeypatch):
    import sys

    from lipcap.errors import LipcapError
    from viewer import backend

    if not sys.platform.startswith("linux"):
        pytest.skip("the check is for Linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.delenv("VTK_DEFAULT_OPENGL_WINDOW", raising=False)
    monkeypatch.setattr(backend, "offscreen_backend", lambda: None)
    with pytest.raises(LipcapError, match="libegl1"):
        backend.configure_offscreen(off_screen=True)
