"""``lipcap demo --quick`` end to end, its artefacts judged against truth and independent readers.

The demo runs once, as a user runs it (a separate process; the ``quick_demo`` fixture of
conftest.py, shared with tests/test_chain.py); the tests read what it wrote.
"""

import json
import wave
from pathlib import Path

import numpy as np
import pytest

from lipcap.meshseq import MeshSequence
from lipcap.pipeline import QUICK, demo_steps
from lipcap.rigfile import read_rig

ROOT = Path(__file__).resolve().parents[1]
#: 0.25 s at 60 Hz
FRAMES = int(round(QUICK.seconds * 60))
#: the calibration of the quick demo's 12 board views at 640 x 512: focal lengths within 0.2 %,
#: stereo baselines within 0.5 mm of the true rig's
FOCAL_FLOOR, BASELINE_FLOOR_MM = 0.002, 0.5

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo(quick_demo):
    return quick_demo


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
    assert summary["route"] == "capture"
    assert [s["stage"] for s in summary["stages"]] == [title for title, _ in demo_steps(out, quick=True)]
    assert all(s["cpu_seconds"] >= 0 and s["seconds"] >= 0 for s in summary["stages"])
    assert "[demo] skip" not in err


def test_videos_decode_with_one_frame_per_mesh(demo):
    out, _, _ = demo
    n, shape = _frame_count(out / "registered_vs_truth.mp4")
    assert n == MeshSequence(out / "take" / "registered").n_frames == FRAMES
    assert shape == (720, 1280, 3)
    n, _ = _frame_count(out / "synth.mp4")
    assert n == MeshSequence(out / "synth").n_frames


def test_take_and_surfaces_have_every_frame(demo):
    import trimesh

    out, _, _ = demo
    take = out / "take"
    assert json.loads((take / "take.json").read_text())["frames"] == FRAMES
    truth = MeshSequence(take / "truth" / "mesh")
    assert truth.n_frames == FRAMES
    for f in range(0, FRAMES, 7):
        surface = trimesh.load(take / "surfaces" / f"{f:06d}.ply", process=False)
        assert len(surface.vertices) > 1000 and len(surface.faces) > 1000


def test_calibrated_rig_agrees_with_the_true_rigs_of_boards_and_take(demo):
    # the boards and the take are rendered with one rig (same size and seed): the calibration from the
    # boards is the take's calibration; focal lengths and baselines do not depend on the rig's frame
    out, _, _ = demo
    got = read_rig(out / "rig.yaml")
    for true_path in (out / "boards" / "truth" / "rig.yaml", out / "take" / "truth" / "rig.yaml"):
        true = read_rig(true_path)
        assert got.pairs == true.pairs and set(got.cameras) == set(true.cameras)
        for name, cam in got.cameras.items():
            assert abs(cam.K[0, 0] / true[name].K[0, 0] - 1) < FOCAL_FLOOR
        for a, b in got.pairs:
            baseline = np.linalg.norm(got[a].centre - got[b].centre)
            assert abs(baseline - np.linalg.norm(true[a].centre - true[b].centre)) < BASELINE_FLOOR_MM


def test_model_is_trained_on_the_registered_take(demo):
    from manifold import ManifoldModel

    out, _, _ = demo
    model = ManifoldModel.load(out / "model")
    reg = MeshSequence(out / "registered")
    assert reg.n_frames == FRAMES
    assert [r["path"] for r in model.sources_] == [str((out / "registered").resolve())]
    assert len(model.frame_sentence_) == reg.n_frames and model.n_vertices_ == reg.n_vertices
    assert np.array_equal(model.faces_, MeshSequence(out / "take" / "truth" / "mesh").faces)
    # the take's phone labels reached the model: the spoken sentences of the take's phones/ files
    spoken = {s.id for s in reg.sentences if not s.id.startswith("silence-")}
    assert spoken and spoken <= {p.stem for p in (out / "take" / "phones").glob("*.phn")}
    summary = json.loads((out / "model" / "report" / "summary.json").read_text())
    assert summary and (out / "model" / "report" / "scree.png").is_file()


def test_synthesis_lasts_the_sentence_and_carries_its_sound(demo):
    out, _, _ = demo
    (argv,) = [a for _, a in demo_steps(out, quick=True) if isinstance(a, list) and a[0] == "synth"]
    sentence = argv[argv.index("--text") + 1]
    seq = MeshSequence(out / "synth")
    words = len(sentence.split())
    assert words / 6 < seq.n_frames / 60 < words / 1.5  # 1.5 to 6 words a second
    if "--speak" in argv:  # espeak-ng's timings: the mesh lasts as long as its sound (read by the wave module)
        with wave.open(str(out / "synth" / "audio.wav")) as w:
            sound = w.getnframes() / w.getframerate()
        assert abs(seq.n_frames / 60 - sound) < 0.5
    else:
        from synthesis.inputs import read_utterance

        phones, _, _ = read_utterance(text=sentence)
        assert seq.n_frames == int(round(phones[-1].end * 60))
        assert [p.label for p in seq.phones(seq.sentences[0].id)] == [p.label for p in phones]


def test_generator_route_trains_on_the_generators_meshes(tmp_path):
    steps = demo_steps(tmp_path, quick=True, route="generator")
    (build,) = [a for _, a in steps if a[:2] == ["manifold", "build"]]
    (speech,) = [a for _, a in steps if a[:2] == ["rig", "speech"]]
    assert build[2] == speech[speech.index("--out") + 1]
    assert not any(isinstance(a, list) and a[0] in ("reconstruct", "register") for _, a in steps)
