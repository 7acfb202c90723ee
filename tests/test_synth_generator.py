"""Synthesis on held-out sentences of the synthetic talker (sample_rigs.speech), model by the manifold stage.

Training speech and held-out speech come from different seeds (different
sentences); the targets are the states of the held-out frames at the phone
mid-points; the truth is the held-out recording itself.
"""

import numpy as np
import pytest

from lipcap.meshseq import MeshSequence

speech = pytest.importorskip("sample_rigs.speech")
manifold_model = pytest.importorskip("manifold.model")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    from synthesis.evaluate import evaluate_heldout
    from synthesis.space import load_space
    from synthesis.synth import Synthesiser

    d = tmp_path_factory.mktemp("talker")
    train = speech.generate(d / "train", seconds=180, seed=0, n_vertices=600, progress=False)
    held = speech.generate(d / "held", seconds=30, seed=1, n_vertices=600, progress=False)
    manifold_model.ManifoldModel(n_components=12, n_states=100, landmarks=1500).fit(train).save(d / "model")
    synth = Synthesiser().fit(load_space(d / "model"))
    return evaluate_heldout(synth, MeshSequence(held), progress=False)


def test_default_beats_linear_x_on_lip_vertex_error_on_generator_sentences(report):
    d, lx = report["default"]["lve_mm"], report["linear_x"]["lve_mm"]
    print(f"default {d:.4f} mm, linear_x {lx:.4f} mm")
    # measured with 3 minutes of training speech: default 1.148 mm, linear_x 1.171 mm
    # (margin ~2 %; ~2.5 % on another held-out seed, ~8 % with the paper's 8 minutes); asserted: 1 %
    assert d < 0.99 * lx


def test_default_beats_linear_y_on_y_trajectory_error_on_generator_sentences(report):
    d, ly = report["default"]["y_trajectory_error"], report["linear_y"]["y_trajectory_error"]
    print(f"default {d:.4f}, linear_y {ly:.4f}")
    # measured: default 3.24, linear_y 3.51 (margin ~8 %; ~9 % on another held-out seed); asserted: 3 %
    assert d < 0.97 * ly


def test_every_method_is_finite_and_lip_errors_are_millimetre_scale(report):
    for m, r in report.items():
        assert np.isfinite(r["lve_mm"]) and 0.05 < r["lve_mm"] < 10.0, m
        assert r["mean_vertex_error_mm"] < r["lve_mm"], m
