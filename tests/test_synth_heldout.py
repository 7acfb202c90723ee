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

from lipcap.meshseq import MeshSequence
from synthesis.evaluate import evaluate_heldout
from synthesis.space import SynthesisSpace
from synthesis.synth import Synthesiser
from talkers import make_talker

# every test reads the module's fitted synthesiser and held-out report (about 30 s of CPU)
pytestmark = pytest.mark.slow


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
