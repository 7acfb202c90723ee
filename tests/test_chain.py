"""The captured chain of ``lipcap demo --quick``: every stage ran without the truth, and the result is near it.

One run (the ``quick_demo`` fixture of conftest.py, shared with tests/test_demo.py): render boards
and a take, move their ``truth/`` away, calibrate, reconstruct, wrap the template, register, build
the manifold and synthesise; put the truth back and judge. The registered meshes are compared with
the true ones after a rigid alignment computed here with SciPy (not lipcap's Kabsch).
"""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lipcap.meshseq import MeshSequence
from lipcap.pipeline import demo_steps

#: measured on the quick demo (seed 1, 640 x 512, 60 frames, 12 board views): see docs/chain.md
SKIN_RMS_FLOOR_MM, LIP_RMS_FLOOR_MM = 1.0, 1.2
#: the face frame from the template's base against the true face frame: the talker (subject 1)
#: differs from the base face by a few mm, so the two frames agree to a few mm, not exactly
FACE_FRAME_FLOOR_MM = 6.0

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo(quick_demo):
    return quick_demo


def _align(X, T):
    """``X`` [N, V, 3] rigidly aligned onto ``T`` over all its points (SciPy's ``align_vectors``)."""
    cx, ct = X.reshape(-1, 3).mean(0), T.reshape(-1, 3).mean(0)
    rot, _ = Rotation.align_vectors((T - ct).reshape(-1, 3), (X - cx).reshape(-1, 3))
    return rot.apply((X - cx).reshape(-1, 3)).reshape(X.shape) + ct


def _aligned(reg: MeshSequence, truth: MeshSequence):
    """Registered vertices aligned onto the true ones of their take frames, and those true vertices."""
    frames = np.asarray(reg.extra("take_frame"), int)
    T = np.asarray(truth.vertices, np.float64)[frames]
    return _align(np.asarray(reg.vertices, np.float64), T), T


def _rms(e) -> float:
    return float(np.sqrt(np.mean(e ** 2)))


def test_the_truth_is_away_for_every_stage_and_back_for_judging(demo):
    out, summary, _ = demo
    titles = [t for t, _ in demo_steps(out, quick=True)]
    steps = dict(demo_steps(out, quick=True))
    hide, back = titles.index("move truth/ away while the stages run"), titles.index("put truth/ back for judging")
    commands = [(i, steps[t]) for i, t in enumerate(titles) if isinstance(steps[t], list)]
    stages = [a[0] if a[0] not in ("rig", "manifold") else " ".join(a[:2]) for i, a in commands if hide < i < back]
    assert stages == ["calibrate", "reconstruct", "template", "register", "manifold build", "manifold report",
                      "synth", "view"]
    assert all(a[:2] in (["rig", "boards"], ["rig", "render"]) for i, a in commands if i < hide)
    assert all(a[0] == "view" and "--error" in a for i, a in commands if i > back)
    assert [s["stage"] for s in summary["stages"]] == titles  # every step ran
    assert (out / "take" / "truth").is_dir() and (out / "boards" / "truth").is_dir()
    assert not (out / "take" / ".truth-away").exists()


def test_the_stages_records_name_the_calibrated_rig_and_no_truth(demo):
    out, _, _ = demo
    rig = str(out / "rig.yaml")
    assert json.loads((out / "template" / "template.json").read_text())["rig"] == rig
    assert json.loads((out / "take" / "registered" / "meta.json").read_text())["rig"] == rig
    records = [out / "template" / "template.json", out / "take" / "registered" / "meta.json",
               out / "registered" / "meta.json", out / "model" / "model.json",
               *sorted((out / "take" / "surfaces").glob("*.json"))]
    assert len(records) > 4
    for p in records:
        assert "truth" not in p.read_text(), p


def test_registered_meshes_are_near_the_truth_after_a_rigid_alignment(demo):
    out, _, _ = demo
    reg = MeshSequence(out / "take" / "registered")
    truth = MeshSequence(out / "take" / "truth" / "mesh")
    assert np.array_equal(reg.faces, truth.faces)
    X, T = _aligned(reg, truth)
    e = np.linalg.norm(X - T, axis=2)
    cavity = truth.groups.get("cavity", np.zeros(0, int))
    skin, lips = np.setdiff1d(truth.group("skin"), cavity), np.setdiff1d(truth.group("lips"), cavity)
    # the template posed rigidly on every frame, aligned the same way: what registration has to beat
    # the template, unmoved on every frame and aligned the same way: what registration has to beat
    rest = np.repeat(np.asarray(MeshSequence(out / "template" / "mesh").vertices, np.float64), reg.n_frames, 0)
    e0 = np.linalg.norm(_align(rest, T) - T, axis=2)
    assert _rms(e[:, skin]) < SKIN_RMS_FLOOR_MM and _rms(e[:, skin]) < 0.8 * _rms(e0[:, skin])
    assert _rms(e[:, lips]) < LIP_RMS_FLOOR_MM


def test_judging_copy_is_the_rigid_alignment_scipy_finds(demo):
    out, _, _ = demo
    X, _ = _aligned(MeshSequence(out / "take" / "registered"), MeshSequence(out / "take" / "truth" / "mesh"))
    got = np.asarray(MeshSequence(out / "registered_in_truth_frame").vertices, np.float64)
    assert np.abs(got - X).max() < 0.01  # float32 storage


def test_face_frame_from_the_template_base_is_near_the_true_face_frame(demo):
    # the manifold's training take, put in the face frame from the take's own template (no truth), sits
    # where the true meshes are (the renderer's rig frame is the face frame at rest)
    out, _, _ = demo
    face = MeshSequence(out / "registered")
    truth = MeshSequence(out / "take" / "truth" / "mesh")
    frames = np.asarray(face.extra("take_frame"), int)
    d = np.linalg.norm(np.asarray(face.vertices, np.float64) - np.asarray(truth.vertices, np.float64)[frames], axis=2)
    upper = truth.group("upper_face")
    assert float(np.median(d[:, upper])) < FACE_FRAME_FLOOR_MM
    # and far from the calibrated rig's frame it came from (the reference camera's, some 400 mm away)
    raw = np.asarray(MeshSequence(out / "take" / "registered").vertices, np.float64)
    assert float(np.median(np.linalg.norm(raw - np.asarray(truth.vertices, np.float64)[frames], axis=2))) > 50
    assert [s.id for s in face.sentences] == [s.id for s in MeshSequence(out / "take" / "registered").sentences]
