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


@pytest.fixture(scope="session")
def quick_demo(tmp_path_factory):
    """``lipcap demo --quick --json`` run once, as a user runs it (a subprocess): ``(out, summary, stderr)``.

    tests/test_demo.py and tests/test_chain.py read it. Under pytest-xdist
    the workers share one run: the first to get the lock runs it, the others
    read what it left (the lock file's folder is common to the workers).
    With ``LIPCAP_TEST_DEMO_DIR=DIR`` the demo runs into ``DIR/out`` and
    stays there: a later session's demo resumes its renders, surfaces and
    registered frames (every step still runs).
    """
    import fcntl
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = tmp_path_factory.getbasetemp()
    shared = root.parent if root.name.startswith("popen-gw") else root  # xdist: one base folder per worker
    here = Path(os.environ["LIPCAP_TEST_DEMO_DIR"]) if os.environ.get("LIPCAP_TEST_DEMO_DIR") else shared / "quick_demo"
    out, done = here / "out", shared / "quick_demo" / "result.json"
    done.parent.mkdir(parents=True, exist_ok=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(done.parent / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.is_file():
            r = subprocess.run([sys.executable, "-m", "lipcap.cli", "demo", "--quick", "--json", "--out", str(out)],
                               capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1], timeout=1800)
            done.write_text(json.dumps({"rc": r.returncode, "stdout": r.stdout, "stderr": r.stderr}))
    r = json.loads(done.read_text())
    assert r["rc"] == 0, r["stderr"][-3000:]
    return out, json.loads(r["stdout"]), r["stderr"]
