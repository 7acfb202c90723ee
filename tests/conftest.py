"""Data the test modules share, built once per session (once per xdist worker).

Each fixture writes under ``tmp_path_factory`` and is read-only to the tests:
a test that changes the data works on its own copy or writes beside it.
Plain functions that build test data live in ``talkers.py`` (mesh sequences)
and ``scenes.py`` (speckle pairs, speckle takes, rigs).
"""

from __future__ import annotations

import pytest

from talkers import make_talker

#: the speech talker of the synthesis and label tests: seed 11, 25 sentences (about 42 s at 60 Hz)
TALKER_SEED, TALKER_SENTENCES = 11, 25
#: the manifold model fitted on it
MODEL_COMPONENTS, MODEL_STATES = 12, 60


@pytest.fixture(scope="session")
def speech_talker(tmp_path_factory):
    """A mesh-sequence folder: :func:`talkers.make_talker` with seed 11 and 25 sentences."""
    d = tmp_path_factory.mktemp("talker")
    return make_talker(d / "train", seed=TALKER_SEED, n_sentences=TALKER_SENTENCES)


@pytest.fixture(scope="session")
def speech_model(speech_talker, tmp_path_factory):
    """A manifold model folder fitted on :func:`speech_talker` (12 components, 60 states)."""
    mm = pytest.importorskip("manifold.model")
    out = tmp_path_factory.mktemp("speech_model") / "model"
    mm.ManifoldModel(mm.ManifoldOptions().with_values(
        {"pca.n_components": MODEL_COMPONENTS, "states.n_states": MODEL_STATES})).fit(speech_talker).save(out)
    return out


@pytest.fixture(scope="session")
def rendered_take(tmp_path_factory):
    """A rendered take: 0.05 s (3 frames) at 640 x 512 IR (480 x 384 colour), seed 7, not reconstructed.

    At this size the point markers are 4-6 px across in the colour cameras.
    """
    from lipcap.cli import main

    take = tmp_path_factory.mktemp("rendered") / "take"
    assert main(["rig", "render", "--seconds", "0.05", "--width", "640", "--height", "512", "--seed", "7",
                 "--jobs", "2", "--out", str(take)]) == 0
    return take
