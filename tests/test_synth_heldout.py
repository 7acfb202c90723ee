"""Synthesis on held-out sentences with phone mid-point targets, measured against the recording.

(Small and self-contained: the generator's talker and the manifold stage are used in
``test_synth_generator.py``.)

The data: a small synthetic talker whose lips follow second-order
(critically damped) articulator dynamics driven by per-phone targets, so
trajectories overshoot and curve between the mid-points as real ones do, and
a shape+velocity task space built from it exactly as the paper describes
(PCA of the frames, G = [alpha(F^x - mu), beta(F'^x - mu')], PCA of G,
K-means states). Training and held-out sentences come from different seeds.
"""

import numpy as np
import pytest
from scipy.spatial import Delaunay

from lipcap.meshseq import MeshSequence, Sentence, write_mesh_sequence
from lipcap.phones import Phone
from synthesis.evaluate import evaluate_heldout
from synthesis.space import SynthesisSpace
from synthesis.synth import Synthesiser

# phone -> (jaw opening, rounding, upper-lip raise) articulatory targets
ARTIC = {
    "aa": (1.0, 0.0, 0.3), "ae": (0.8, -0.3, 0.4), "iy": (0.25, -0.8, 0.2), "uw": (0.3, 1.0, 0.0),
    "ow": (0.6, 0.8, 0.1), "eh": (0.6, -0.4, 0.3), "ah": (0.7, 0.0, 0.2), "er": (0.4, 0.6, 0.2),
    "b": (-0.1, 0.0, -0.2), "p": (-0.1, 0.0, -0.2), "m": (-0.05, 0.0, -0.1), "f": (0.1, -0.2, -0.4),
    "v": (0.1, -0.2, -0.4), "w": (0.15, 1.1, 0.0), "s": (0.15, -0.6, 0.3), "t": (0.2, -0.2, 0.2),
    "d": (0.2, -0.2, 0.2), "k": (0.35, 0.0, 0.1), "l": (0.35, -0.1, 0.2), "r": (0.3, 0.7, 0.1),
    "sh": (0.2, 0.9, 0.3), "n": (0.25, -0.2, 0.1), "h#": (0.0, 0.0, 0.0),
}
VOW = ["aa", "ae", "iy", "uw", "ow", "eh", "ah", "er"]
CON = ["b", "p", "m", "f", "v", "w", "s", "t", "d", "k", "l", "r", "sh", "n"]


def _mesh():
    gx, gy = np.meshgrid(np.linspace(-30, 30, 9), np.linspace(-25, 25, 9))
    xy = np.c_[gx.ravel(), gy.ravel()]
    z = 20 * np.exp(-(xy ** 2).sum(1) / 900.0)
    rest = np.c_[xy, z]
    faces = Delaunay(xy).simplices.astype(np.int32)
    r = np.hypot(xy[:, 0] / 1.4, xy[:, 1])
    lips = np.flatnonzero(r < 13)
    groups = {"lips": lips, "inner_lips": lips[np.abs(xy[lips, 1]) < 4], "upper_face": np.flatnonzero(xy[:, 1] > 20)}
    return rest, faces, groups


def _deform(rest, a):
    """Meshes [n, V, 3] from articulator trajectories a [n, 3], with a non-linear term."""
    x, y = rest[:, 0], rest[:, 1]
    near = np.exp(-(x ** 2 + y ** 2) / 400.0)
    lower = (y < 0) * np.exp(-(x ** 2) / 600.0)
    upper = (y > 0) * near
    o, rd, up = a[:, :1], a[:, 1:2], a[:, 2:3]
    out = np.repeat(rest[None], a.shape[0], axis=0).astype(np.float64)
    out[:, :, 1] += -8.0 * o * lower + 3.0 * up * upper
    out[:, :, 0] += -4.0 * rd * near * np.sign(x) * np.minimum(np.abs(x) / 10, 1)
    out[:, :, 2] += 5.0 * rd * near + 2.5 * (o ** 2) * lower
    return out.astype(np.float32)


def _sentence_phones(rng):
    phones, t = [Phone(0.0, 0.12, "h#")], 0.12
    for _ in range(int(rng.integers(6, 11))):
        for lab in (rng.choice(CON), rng.choice(VOW)):
            d = float(rng.uniform(0.05, 0.09) if lab in CON else rng.uniform(0.08, 0.16))
            phones.append(Phone(t, t + d, str(lab)))
            t += d
    phones.append(Phone(t, t + 0.15, "h#"))
    return phones


def _articulate(phones, n, fps=60.0, omega=38.0):
    """Critically damped second-order response to the phones' step targets."""
    tgt = np.zeros((n, 3))
    times = np.arange(n) / fps
    for p in phones:
        tgt[(times >= p.start) & (times < p.end)] = ARTIC[p.label]
    dt = 1.0 / fps / 8
    x, v = tgt[0].copy(), np.zeros(3)
    out = np.zeros((n, 3))
    for i in range(n):
        for _ in range(8):
            acc = omega ** 2 * (tgt[i] - x) - 2 * omega * v
            v += acc * dt
            x += v * dt
        out[i] = x
    return out


def make_talker(path, *, seed, n_sentences):
    rng = np.random.default_rng(seed)
    rest, faces, groups = _mesh()
    verts, sents, pos = [], [], 0
    for i in range(n_sentences):
        ph = _sentence_phones(rng)
        n = int(round(ph[-1].end * 60))
        verts.append(_deform(rest, _articulate(ph, n)))
        sents.append(Sentence(f"s{seed}_{i:03d}", pos, n, text="", phones=ph))
        pos += n
    return write_mesh_sequence(path, np.concatenate(verts), faces, groups, sentences=sents)


def build_space(seq, *, k=6, dy=8, n_states=90):
    """The paper's task space of a sequence (PCA, G, PCA of G, K-means)."""
    from sklearn.cluster import KMeans

    V = np.asarray(seq.vertices, np.float64).reshape(seq.n_frames, -1)
    mean = V.mean(0)
    _, _, Wt = np.linalg.svd(V - mean, full_matrices=False)
    comps = Wt[:k]
    fs = seq.frame_sentence

    def vel(Fx, fs):
        d = np.zeros_like(Fx)
        same = fs[1:] == fs[:-1]
        d[1:][same] = (Fx[1:] - Fx[:-1])[same]
        first = np.r_[True, ~same]
        nxt = np.r_[same, False]
        d[first & nxt] = (Fx[1:] - Fx[:-1])[np.flatnonzero(first & nxt)]
        return d

    Fx = (V - mean) @ comps.T
    Fv = vel(Fx, fs)
    mu, muv = Fx.mean(0), Fv.mean(0)
    al, be = 1 / np.abs(Fx - mu).max(), 1 / np.abs(Fv - muv).max()
    G = np.hstack([al * (Fx - mu), be * (Fv - muv)])
    gm = G.mean(0)
    _, _, Wg = np.linalg.svd(G - gm, full_matrices=False)
    Wy = Wg[:dy].T
    Y = (G - gm) @ Wy
    km = KMeans(n_clusters=n_states, n_init=1, random_state=0).fit(Y)

    def transform(vertices, slices):
        X = (np.asarray(vertices, np.float64).reshape(len(vertices), -1) - mean) @ comps.T
        f = np.zeros(len(X), int)
        for j, s in enumerate(slices):
            f[s] = j
        Gn = np.hstack([al * (X - mu), be * (vel(X, f) - muv)])
        return (Gn - gm) @ Wy

    starts = [s.start for s in seq.sentences]
    return SynthesisSpace(
        Y=Y, Fx=Fx, labels=km.labels_, frame_sentence=fs, mean=mean, components=comps,
        faces=seq.faces, groups=seq.groups, frames=lambda ix: np.asarray(seq.vertices[ix]),
        transform=transform, stabilise=lambda v: v, assign=km.predict,
        training_phones=[(st, seq.phones(s.id)) for st, s in zip(starts, seq.sentences)],
        centres=km.cluster_centers_, source="synthetic talker",
    )


@pytest.fixture(scope="module")
def talker(tmp_path_factory):
    d = tmp_path_factory.mktemp("talker")
    train = MeshSequence(make_talker(d / "train", seed=1, n_sentences=45))
    held = MeshSequence(make_talker(d / "held", seed=2, n_sentences=8))
    space = build_space(train)
    synth = Synthesiser().fit(space)
    report = evaluate_heldout(synth, held, progress=False)
    return space, synth, held, report


def test_report_has_every_method_with_every_metric(talker):
    *_, report = talker
    for m in ("default", "paper", "linear_y", "spline_y", "linear_x", "spline_x"):
        for k in ("lve_mm", "mean_vertex_error_mm", "velocity_error_mm_per_frame", "y_trajectory_error", "sentences"):
            assert k in report[m]
        assert len(report[m]["sentences"]) == 8


def test_default_beats_linear_interpolation_in_x_on_lip_vertex_error(talker):
    *_, report = talker
    # measured on this talker: default 0.50 mm, linear_x 0.94 mm (margin ~46 %); asserted: 20 %
    assert report["default"]["lve_mm"] < 0.8 * report["linear_x"]["lve_mm"]
    # and on most sentences individually
    wins = sum(report["default"]["sentences"][k]["lve_mm"] < v["lve_mm"] for k, v in report["linear_x"]["sentences"].items())
    assert wins >= 6


def test_papers_method_beats_linear_interpolation_in_y_on_trajectory_error(talker):
    *_, report = talker
    # measured on this talker: paper 0.161, linear_y 0.269 (margin ~40 %); asserted: 15 %.
    # (On the generator's talker it does not hold; see docs/synthesis.md.)
    assert report["paper"]["y_trajectory_error"] < 0.85 * report["linear_y"]["y_trajectory_error"]


def test_state_paths_hit_the_midpoint_targets(talker):
    space, synth, held, _ = talker
    from synthesis.targets import midpoint_targets

    s = held.sentences[0]
    y = space.transform(np.asarray(held.vertices[s.slice]), [slice(0, s.frames)])
    tg = midpoint_targets(space, y, held.phones(s.id))
    r = synth.synthesise(tg, "paper")
    assert r.vertices.shape == (s.frames, held.n_vertices, 3)
    np.testing.assert_array_equal(r.states[tg.frames], tg.states)
    assert np.isfinite(r.log_probability) and r.log_probability < 0
    assert synth.markov_.log_probability(r.states) == pytest.approx(r.log_probability, abs=1e-6)
