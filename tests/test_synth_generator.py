"""Synthesis on held-out sentences of the synthetic talker (sample_rigs.speech), model by the manifold stage.

Training speech and held-out speech come from disjoint halves of the corpus
(``subset="train"`` / ``"heldout"``: no held-out sentence is spoken in
training); the targets are the states of the held-out frames at the phone
mid-points; the truth is the held-out recording itself.
"""

import numpy as np
import pytest

from lipcap.meshseq import MeshSequence

speech = pytest.importorskip("sample_rigs.speech")
manifold_model = pytest.importorskip("manifold.model")


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    from synthesis.space import load_space
    from synthesis.synth import Synthesiser

    d = tmp_path_factory.mktemp("talker")
    # the paper's 8 minutes: the Markov model's transition statistics need them
    # disjoint sentences: the held-out ones are never spoken in training
    train = speech.generate(d / "train", seconds=480, seed=0, n_vertices=600, progress=False, subset="train")
    # held-out seed 5: used for no choice of method or parameter (seeds 1-3 were; 4 and 7 only confirmed)
    held = speech.generate(d / "held", seconds=60, seed=5, n_vertices=600, progress=False, subset="heldout")
    manifold_model.ManifoldModel(manifold_model.ManifoldOptions().with_values(
        {"pca.n_components": 12, "states.n_states": 100, "task_space.landmarks": 1500})).fit(train).save(d / "model")
    return Synthesiser().fit(load_space(d / "model")), MeshSequence(held)


@pytest.fixture(scope="module")
def report(fitted):
    from synthesis.evaluate import evaluate_heldout

    synth, held = fitted
    return evaluate_heldout(synth, held, methods=("default", "paper", "linear_y", "spline_y", "linear_x", "spline_x",
                                                  "linear_x_context"), progress=False)


def _lip_error_at_targets(synth, held, make_targets, shapes):
    """Per estimate, the lip vertex error (mm) at the target frames against the recording.

    ``make_targets(sentence, raw_vertices) -> Targets``; ``shapes``: name -> ``fn(targets) -> F^x rows``.
    """
    space = synth.space_
    lips = held.group("lips")
    err = {k: [] for k in shapes}
    for s in held.sentences:
        raw = np.asarray(held.vertices[s.slice], np.float32)
        truth = np.asarray(space.stabilise(raw), np.float64)
        tg = make_targets(s, raw)
        for name, fn in shapes.items():
            m = space.meshes_from_x(fn(tg)).astype(np.float64)
            err[name].append(np.linalg.norm(m - truth[tg.frames], axis=2)[:, lips].max(axis=1))
    return {k: float(np.concatenate(v).mean()) for k, v in err.items()}


def test_target_shapes_given_the_phone_are_closer_to_the_recording_than_the_states_means(fitted):
    from synthesis.targets import midpoint_targets

    synth, held = fitted
    space = synth.space_
    e = _lip_error_at_targets(
        synth, held,
        lambda s, raw: midpoint_targets(space, space.transform(raw, [slice(0, s.frames)]), held.phones(s.id), fps=held.fps),
        {"context": lambda tg: synth.target_shapes(tg)[0], "state": lambda tg: synth.state_x_[tg.states]})
    c, st = e["context"], e["state"]
    print(f"lip vertex error at the targets: given the phone {c:.4f} mm, the state's mean {st:.4f} mm")
    # measured: 0.802 against 0.945 mm (15 %; 20 % with held-out seed 1); asserted: 10 %
    assert c < 0.90 * st


def test_default_beats_linear_x_on_lip_vertex_error_on_generator_sentences(report):
    d, lx = report["default"]["lve_mm"], report["linear_x"]["lve_mm"]
    lc = report["linear_x_context"]["lve_mm"]
    print(f"default {d:.4f} mm, linear_x {lx:.4f} mm, linear_x_context {lc:.4f} mm")
    # measured on new sentences: default 0.741 mm, linear_x 0.872 mm (margin 15 %; 21 %, 18 %, 18 %
    # and 21 % with held-out seeds 1-4); asserted: 12 %
    assert d < 0.88 * lx
    # both halves count: the target shapes given the phone (linear_x_context 0.762 mm), and the
    # recorded movements between them (2.8 % more); asserted: 2 % and 5 %
    assert d < 0.98 * lc < 0.95 * lx


def test_default_beats_linear_y_on_y_trajectory_error_on_generator_sentences(report):
    d, ly = report["default"]["y_trajectory_error"], report["linear_y"]["y_trajectory_error"]
    print(f"default {d:.4f}, linear_y {ly:.4f}")
    # measured on new sentences: default 2.22, linear_y 2.79 (margin 20 %; 20 %, 18 % and 20 % with
    # held-out seeds 1-3); asserted: 12 %
    assert d < 0.88 * ly


def test_every_method_is_finite_and_lip_errors_are_millimetre_scale(report):
    for m, r in report.items():
        assert np.isfinite(r["lve_mm"]) and 0.05 < r["lve_mm"] < 10.0, m
        assert r["mean_vertex_error_mm"] < r["lve_mm"], m


def test_paper_beats_linear_y_on_y_trajectory_error_on_generator_sentences(report):
    p, ly = report["paper"]["y_trajectory_error"], report["linear_y"]["y_trajectory_error"]
    print(f"paper {p:.4f}, linear_y {ly:.4f}")
    # measured on new sentences: paper 2.63, linear_y 2.79 (margin 5.7 %; 5.5 %, 2.1 %, 2.8 % and
    # 5.5 % with held-out seeds 1-4); asserted: 2 %
    assert p < 0.98 * ly


def test_label_targets_shapes_are_the_instances_mean_closer_than_the_chosen_states(fitted):
    from synthesis.targets import PhoneTargetModel

    synth, held = fitted
    tm = PhoneTargetModel().fit(synth.space_)
    e = _lip_error_at_targets(
        synth, held,
        lambda s, raw: tm.targets(held.phones(s.id), s.frames, fps=held.fps),  # from the labels alone
        {"mean": lambda tg: tg.x, "state": lambda tg: synth.state_x_[tg.states]})
    mean, st = e["mean"], e["state"]
    print(f"lip vertex error at label targets: instances' mean {mean:.4f} mm, chosen state's mean {st:.4f} mm")
    # measured: 1.680 against 2.129 mm (21 %); asserted: 10 %
    assert mean < 0.90 * st


def test_label_targets_chosen_within_reach_need_fewer_fallbacks(fitted):
    from synthesis.targets import PhoneTargetModel

    synth, held = fitted
    counts = {}
    for name, tm in (("free", PhoneTargetModel().fit(synth.space_)),
                     ("reach", PhoneTargetModel().fit(synth.space_, synth.markov_))):
        counts[name] = sum(len(synth.state_path(tm.targets(held.phones(s.id), s.frames, fps=held.fps)).fallbacks)
                           for s in held.sentences)
    print(counts)
    # measured: 73 against 160 (38 against 146 on the 8-minute 4,261-vertex model); asserted:
    # at most 60 %
    assert counts["reach"] < 0.6 * counts["free"]


def test_target_shapes_of_another_width_are_a_one_line_error(fitted):
    from lipcap.errors import LipcapError
    from synthesis.synth import Targets

    synth, _ = fitted
    k = synth.state_x_.shape[1]
    with pytest.raises(LipcapError, match="columns"):
        synth.synthesise(Targets(frames=[0, 4], states=[0, 1], labels=["aa", "b"], n_frames=6, x=np.zeros((2, k - 1))))
    with pytest.raises(LipcapError, match="one row per target"):
        Targets(frames=[0, 4], states=[0, 1], labels=["aa", "b"], n_frames=6, x=np.zeros((3, k)))
