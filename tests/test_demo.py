"""``lipcap demo --quick`` end to end, its artefacts judged against truth and independent readers.

The demo runs once, as a user runs it (a separate process); the tests read what it wrote.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lipcap.meshseq import MeshSequence
from lipcap.pipeline import demo_steps
from lipcap.rigfile import read_rig

ROOT = Path(__file__).resolve().parents[1]
#: measured on the quick demo (render seed 1, 640 x 512, 6 frames; 12 board views): 1.72 mm over
#: the skin against 3.95 mm for the unregistered template, 0.67 mm over the lips; focal lengths
#: within 0.04 %, baselines within 0.07 mm
RMS_FLOOR_MM, LIP_RMS_FLOOR_MM = 2.5, 1.0
FOCAL_FLOOR, BASELINE_FLOOR_MM = 0.002, 0.5

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    r = subprocess.run([sys.executable, "-m", "lipcap.cli", "demo", "--quick", "--json", "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, json.loads(r.stdout), r.stderr


def _frame_count(video: Path) -> tuple[int, tuple]:
    """Frames decoded by FFmpeg through imageio (not lipcap's writer), and the frame shape."""
    import imageio.v2 as imageio

    reader = imageio.get_reader(str(video), format="FFMPEG")
    try:
        shapes = [np.asarray(frame).shape for frame in reader]
    finally:
        reader.close()
    return len(shapes), shapes[0]


def test_demo_runs_every_step_in_order(demo):
    out, summary, err = demo
    assert Path(summary["out"]) == out.resolve()
    assert [s["stage"] for s in summary["stages"]] == [title for title, _ in demo_steps(out, quick=True)]
    assert "[demo] skip" not in err


def test_videos_decode_with_one_frame_per_mesh(demo):
    out, _, _ = demo
    n, shape = _frame_count(out / "registered_vs_truth.mp4")
    assert n == MeshSequence(out / "take" / "registered").n_frames == 6  # 0.1 s at 60 Hz
    assert shape == (720, 1280, 3)
    n, _ = _frame_count(out / "synth.mp4")
    assert n == MeshSequence(out / "synth").n_frames


def test_take_and_surfaces_have_every_frame(demo):
    import trimesh

    out, _, _ = demo
    take = out / "take"
    assert json.loads((take / "take.json").read_text())["frames"] == 6
    truth = MeshSequence(take / "truth" / "mesh")
    assert truth.n_frames == 6
    for f in range(6):
        surface = trimesh.load(take / "surfaces" / f"{f:06d}.ply", process=False)
        assert len(surface.vertices) > 1000 and len(surface.faces) > 1000


def test_registered_sequence_is_close_to_the_true_mesh(demo):
    out, _, _ = demo
    reg = MeshSequence(out / "take" / "registered")
    truth = MeshSequence(out / "take" / "truth" / "mesh")
    rest = np.asarray(MeshSequence(out / "template" / "mesh").vertices[0], np.float64)
    skin = truth.group("skin")
    assert np.array_equal(reg.faces, truth.faces)
    diff = np.asarray(reg.vertices, np.float64)[:, skin] - np.asarray(truth.vertices, np.float64)[:, skin]
    rms = float(np.sqrt(np.mean(np.sum(diff ** 2, axis=2))))
    unreg = float(np.sqrt(np.mean(np.sum((np.asarray(truth.vertices, np.float64)[:, skin] - rest[skin]) ** 2, axis=2))))
    lips = truth.group("lips")
    diff = np.asarray(reg.vertices, np.float64)[:, lips] - np.asarray(truth.vertices, np.float64)[:, lips]
    assert rms < RMS_FLOOR_MM and rms < 0.6 * unreg
    assert float(np.sqrt(np.mean(np.sum(diff ** 2, axis=2)))) < LIP_RMS_FLOOR_MM


def test_calibrated_rig_agrees_with_the_true_rig(demo):
    out, _, _ = demo
    got = read_rig(out / "boards" / "rig.yaml")
    true = read_rig(out / "boards" / "truth" / "rig.yaml")
    assert got.pairs == true.pairs
    for name, cam in got.cameras.items():
        assert abs(cam.K[0, 0] / true[name].K[0, 0] - 1) < FOCAL_FLOOR
    for a, b in got.pairs:
        baseline = np.linalg.norm(got[a].centre - got[b].centre)
        assert abs(baseline - np.linalg.norm(true[a].centre - true[b].centre)) < BASELINE_FLOOR_MM


def test_model_folder_loads_and_reports(demo):
    from manifold import ManifoldModel

    out, _, _ = demo
    model = ManifoldModel.load(out / "model")
    speech = MeshSequence(out / "speech")
    assert speech.n_frames >= 1800  # 0.5 minutes at 60 Hz, in whole sentences
    assert [r["path"] for r in model.sources_] == [str((out / "speech").resolve())]
    assert len(model.frame_sentence_) == speech.n_frames and model.n_vertices_ == speech.n_vertices
    assert np.array_equal(model.faces_, speech.faces)
    summary = json.loads((out / "model" / "report" / "summary.json").read_text())
    assert summary and (out / "model" / "report" / "scree.png").is_file()


def test_synthesis_lasts_the_sentence(demo):
    from synthesis.inputs import read_utterance

    out, _, _ = demo
    (argv,) = [a for _, a in demo_steps(out, quick=True) if a[0] == "synth"]
    sentence = argv[argv.index("--text") + 1]
    seq = MeshSequence(out / "synth")
    phones, _, _ = read_utterance(text=sentence)
    assert seq.n_frames == int(round(phones[-1].end * 60))
    words = len(sentence.split())
    assert words / 6 < seq.n_frames / 60 < words / 1.5  # 1.5 to 6 words a second
    assert [p.label for p in seq.phones(seq.sentences[0].id)] == [p.label for p in phones]
