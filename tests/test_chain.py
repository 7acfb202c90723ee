"""The captured chain of ``lipcap demo --quick``: every stage ran without the truth, and the result is near it.

The rigid frames of :mod:`lipcap.chain` are checked on small sequences against SciPy's rotations
first (quick); then one run (the ``quick_demo`` fixture of conftest.py, shared with tests/test_demo.py): render boards
and a take, move their ``truth/`` away, calibrate, reconstruct, wrap the template, register, build
the manifold and synthesise; put the truth back and judge. The registered meshes are compared with
the true ones after a rigid alignment computed here with SciPy (not lipcap's Kabsch).
"""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lipcap.chain import base_frame_transform, fit_transform, hide_truth, restore_truth, truth_hidden, write_transformed
from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence, write_mesh_sequence
from lipcap.pipeline import demo_steps
from talkers import make_talker

#: measured on the quick demo (seed 5, 640 x 512, 15 frames, 12 board views): skin 0.76 mm RMS, lips
#: 0.72 mm, against 1.06 / 0.90 mm for the unfitted base face (docs/chain.md)
SKIN_RMS_FLOOR_MM, LIP_RMS_FLOOR_MM, BASE_FRACTION = 1.0, 1.0, 0.85
#: the face frame from the template's base against the true face frame: the talker (subject 1)
#: differs from the base face by a few mm, so the two frames agree to about a millimetre (0.86 mm
#: median over the upper face measured), not exactly
FACE_FRAME_FLOOR_MM = 2.0

ROTATION = Rotation.from_euler("xyz", [170.0, -20.0, 35.0], degrees=True)
SHIFT = np.array([12.0, -380.0, 455.0])


@pytest.fixture(scope="module")
def talker(tmp_path_factory):
    return make_talker(tmp_path_factory.mktemp("chain") / "talker", seed=3, n_sentences=3)


@pytest.fixture(scope="module")
def demo(quick_demo):
    return quick_demo


def test_fit_transform_recovers_a_known_rigid_motion(talker, tmp_path):
    seq = MeshSequence(talker)
    moved = write_mesh_sequence(tmp_path / "moved", ROTATION.apply(np.asarray(seq.vertices).reshape(-1, 3)).reshape(
        seq.vertices.shape) + SHIFT, seq.faces, seq.groups)
    R, t = fit_transform(moved, talker)
    assert np.allclose(R, ROTATION.inv().as_matrix(), atol=1e-5)
    assert np.allclose(t, -ROTATION.inv().apply(SHIFT), atol=1e-3)


def test_write_transformed_moves_vertices_and_positions_and_keeps_the_labels(talker, tmp_path):
    seq = MeshSequence(talker)
    n = seq.n_frames
    marks = np.random.default_rng(0).normal(size=(n, 4, 3)).astype(np.float32)
    marks[0, 1] = np.nan  # an unseen marker stays unseen
    src = write_mesh_sequence(tmp_path / "src", seq.vertices, seq.faces, seq.groups, sentences=[
        type(s)(s.id, s.start, s.frames, s.text, seq.phones(s.id)) for s in seq.sentences],
        extras={"markers_3d": marks, "take_frame": np.arange(n, dtype=np.int32) + 7})
    out = MeshSequence(write_transformed(src, tmp_path / "out", ROTATION.as_matrix(), SHIFT))
    want = ROTATION.apply(np.asarray(seq.vertices, np.float64).reshape(-1, 3)).reshape(seq.vertices.shape) + SHIFT
    assert np.abs(np.asarray(out.vertices) - want).max() < 1e-3
    got_marks = out.extra("markers_3d")
    assert np.isnan(got_marks[0, 1]).all()
    ok = np.isfinite(marks).all(2)
    assert np.abs(got_marks[ok] - (ROTATION.apply(marks[ok].astype(np.float64)) + SHIFT)).max() < 1e-3
    assert np.array_equal(out.extra("take_frame"), np.arange(n) + 7)
    assert [(s.id, s.start, s.frames) for s in out.sentences] == [(s.id, s.start, s.frames) for s in seq.sentences]
    assert all(out.phones(s.id) == seq.phones(s.id) for s in seq.sentences)


def test_base_frame_transform_undoes_the_pose_of_a_wrapped_template(talker, tmp_path):
    import trimesh

    seq = MeshSequence(talker)
    base = np.asarray(seq.vertices[0], np.float64)
    trimesh.Trimesh(base, seq.faces, process=False).export(tmp_path / "base.ply")
    tpl = tmp_path / "template"
    write_mesh_sequence(tpl / "mesh", ROTATION.apply(base)[None] + SHIFT, seq.faces, seq.groups)
    (tpl / "template.json").write_text(json.dumps({"base": str(tmp_path / "base.ply")}))
    R, t = base_frame_transform(tpl)
    assert np.allclose(R, ROTATION.inv().as_matrix(), atol=1e-5)
    (tpl / "template.json").write_text(json.dumps({"frame": 0}))
    with pytest.raises(LipcapError, match="template.json"):
        base_frame_transform(tpl)


def test_truth_is_hidden_inside_and_back_after_an_error(tmp_path):
    (tmp_path / "truth").mkdir()
    (tmp_path / "truth" / "rig.yaml").write_text("x")
    with pytest.raises(RuntimeError):
        with truth_hidden(tmp_path, tmp_path / "no_such_folder"):
            assert not (tmp_path / "truth").exists()
            raise RuntimeError
    assert (tmp_path / "truth" / "rig.yaml").read_text() == "x"
    hide_truth(tmp_path)
    hide_truth(tmp_path)  # hidden already: left so
    (tmp_path / "truth").mkdir()
    with pytest.raises(LipcapError, match="both"):
        hide_truth(tmp_path)
    (tmp_path / "truth").rmdir()
    restore_truth(tmp_path)
    assert (tmp_path / "truth" / "rig.yaml").is_file()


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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_registered_meshes_are_near_the_truth_after_a_rigid_alignment(demo):
    import trimesh

    out, _, _ = demo
    reg = MeshSequence(out / "take" / "registered")
    truth = MeshSequence(out / "take" / "truth" / "mesh")
    assert np.array_equal(reg.faces, truth.faces)
    X, T = _aligned(reg, truth)
    e = np.linalg.norm(X - T, axis=2)
    cavity = truth.groups.get("cavity", np.zeros(0, int))
    skin, lips = np.setdiff1d(truth.group("skin"), cavity), np.setdiff1d(truth.group("lips"), cavity)
    # the template posed rigidly on every frame, aligned the same way: what registration has to beat
    # the shipped base face the template was wrapped from, unfitted on every frame and aligned the same
    # way (read with trimesh): what the chain's own data have to improve on
    base = trimesh.load(json.loads((out / "template" / "template.json").read_text())["base"], process=False,
                        force="mesh")
    rest = np.repeat(np.asarray(base.vertices, np.float64)[None], reg.n_frames, 0)
    e0 = np.linalg.norm(_align(rest, T) - T, axis=2)
    assert _rms(e[:, skin]) < SKIN_RMS_FLOOR_MM and _rms(e[:, skin]) < BASE_FRACTION * _rms(e0[:, skin])
    assert _rms(e[:, lips]) < LIP_RMS_FLOOR_MM


@pytest.mark.slow
def test_judging_copy_is_the_rigid_alignment_scipy_finds(demo):
    out, _, _ = demo
    X, _ = _aligned(MeshSequence(out / "take" / "registered"), MeshSequence(out / "take" / "truth" / "mesh"))
    got = np.asarray(MeshSequence(out / "registered_in_truth_frame").vertices, np.float64)
    assert np.abs(got - X).max() < 0.01  # float32 storage


@pytest.mark.slow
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


def test_bench_chain_drift_keys_measure_the_first_and_last_second(tmp_path):
    from lipcap.bench_chain import _registration_errors

    rng = np.random.default_rng(0)
    n, v = 150, 30
    truth = rng.normal(size=(n, v, 3)) * 10
    faces = np.arange(v).reshape(-1, 3)
    groups = {"skin": np.arange(v), "lips": np.arange(10), "cavity": np.arange(3)}  # 0-2: the lips' inner side
    # every vertex off by 0.1 mm in the first second, 0.3 mm in the last, 0.2 mm between
    off = np.full(n, 0.2)
    off[:60], off[-60:] = 0.1, 0.3
    direction = rng.normal(size=(n, v, 3))
    direction /= np.linalg.norm(direction, axis=2, keepdims=True)
    reg = truth + off[:, None, None] * direction
    ts = MeshSequence(write_mesh_sequence(tmp_path / "truth", truth, faces, groups))
    rs = MeshSequence(write_mesh_sequence(tmp_path / "reg", reg, faces, groups))
    e = _registration_errors(rs, ts, np.eye(3), np.zeros(3))
    assert e["registration_first_second_rms_mm"] == pytest.approx(0.1, abs=1e-5)
    assert e["registration_last_second_rms_mm"] == pytest.approx(0.3, abs=1e-5)
    assert e["registration_drift_ratio"] == pytest.approx(3.0, rel=1e-4)
    assert e["registration_skin_rms_mm"] == pytest.approx(np.sqrt((60 * 0.01 + 60 * 0.09 + 30 * 0.04) / 150), abs=1e-5)
    # the references from the stored (float32) vertices, as the code reads them
    diff = np.asarray(rs.vertices, np.float64) - np.asarray(ts.vertices, np.float64)
    d = np.linalg.norm(diff, axis=2)
    assert e["registration_lve_mm"] == pytest.approx(d[:, :10].max(axis=1).mean(), rel=1e-9)
    static = np.linalg.norm(diff[:, 3:10].mean(axis=0), axis=1)  # the lip RMS's set: the cavity aside
    assert e["registration_lip_static_rms_mm"] == pytest.approx(np.sqrt(np.mean(static ** 2)), rel=1e-6)
    # an offset every frame shares is all static; the random directions above mostly cancel
    shifted = MeshSequence(write_mesh_sequence(tmp_path / "shifted", truth + [0.0, 0.4, 0.0], faces, groups))
    got = _registration_errors(shifted, ts, np.eye(3), np.zeros(3))
    assert got["registration_lip_static_rms_mm"] == pytest.approx(0.4, abs=1e-5)
    assert e["registration_lip_static_rms_mm"] < 0.05
    short = MeshSequence(write_mesh_sequence(tmp_path / "short", reg[:100], faces, groups))
    assert "registration_drift_ratio" not in _registration_errors(short, ts, np.eye(3), np.zeros(3))


def test_bench_chain_resume_keeps_its_own_run_folder_and_relinks_the_take(tmp_path, capsys):
    from lipcap.bench_chain import RUN_MARK, _captured_take, _fresh_run
    from lipcap.cli import main

    root = tmp_path / "work"
    run = _fresh_run(root)
    (run / "rig.yaml").write_text("calibrated\n")
    assert _fresh_run(root, resume=True) == run and (run / "rig.yaml").read_text() == "calibrated\n"
    assert _fresh_run(root) == run and not (run / "rig.yaml").exists() and (run / RUN_MARK).is_file()
    # a take folder linked twice (a resumed run): the links follow the rendered take, take.json is refreshed
    for name in ("a", "b"):
        rendered = tmp_path / name
        (rendered / "images").mkdir(parents=True)
        (rendered / "phones").mkdir()
        (rendered / "truth").mkdir()  # a rendered take's: never linked
        (rendered / "take.json").write_text(json.dumps({"rendered": name}))
        take = _captured_take(rendered, run)
        assert (take / "images").resolve() == (rendered / "images").resolve()
        assert json.loads((take / "take.json").read_text()) == {"rendered": name}
        assert not (take / "truth").exists()
    # a real folder where the bench keeps its link is refused, not replaced
    (take / "images").unlink()
    (take / "images").mkdir()
    (take / "images" / "mine.png").write_bytes(b"a user's image")
    with pytest.raises(LipcapError, match="is not the link"):
        _captured_take(rendered, run)
    assert (take / "images" / "mine.png").read_bytes() == b"a user's image"
    # a run folder the bench did not write is never kept nor replaced
    other = tmp_path / "other"
    (other / "run").mkdir(parents=True)
    (other / "run" / "mine.txt").write_text("a user's file\n")
    for resume in (False, True):
        with pytest.raises(LipcapError, match="not written by lipcap bench chain"):
            _fresh_run(other, resume=resume)
    assert (other / "run" / "mine.txt").read_text() == "a user's file\n"
    linked = tmp_path / "linked"
    linked.mkdir()
    (linked / "run").symlink_to(other / "run")
    for resume in (False, True):
        with pytest.raises(LipcapError, match="is a link"):
            _fresh_run(linked, resume=resume)
    assert (other / "run" / "mine.txt").read_text() == "a user's file\n"
    capsys.readouterr()
    assert main(["bench", "chain", "--resume", "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--resume" in err[0] and "--workdir" in err[0]


def test_bench_chain_renders_the_talker_and_seed_asked_for(tmp_path, monkeypatch, capsys):
    import lipcap.bench_chain as bc
    from lipcap.cli import main

    calls = []

    def render(argv):  # the render commands as the bench gives them; a take.json as the renderer writes
        calls.append(argv)
        if argv[:2] == ["rig", "render"]:
            out = Path(argv[argv.index("--out") + 1])
            out.mkdir(parents=True)
            subject = int(argv[argv.index("--subject") + 1]) if "--subject" in argv else 1
            (out / "take.json").write_text(json.dumps({"subject": subject}))

    monkeypatch.setattr(bc, "_lipcap", render)
    bc._renders(tmp_path, seconds=1.0, heldout_seconds=2.0, width=64, height=48, views=4, clock=bc._Clock(),
                seed=9, subject=3)
    boards, take, heldout = calls
    flag = lambda argv, name: argv[argv.index(name) + 1]  # noqa: E731
    assert flag(boards, "--seed") == flag(take, "--seed") == "9" and flag(take, "--subject") == "3"
    assert flag(heldout, "--seed") == "10" and flag(heldout, "--subject") == "3"  # other sentences, the same talker
    calls.clear()
    bc._renders(tmp_path / "default", seconds=1.0, heldout_seconds=2.0, width=64, height=48, views=4, clock=bc._Clock())
    assert "--subject" not in calls[1] and flag(calls[1], "--seed") == str(bc.SEED)  # the renderer's own talker
    for name in ("--seed", "--subject"):
        capsys.readouterr()
        assert main(["bench", "chain", name, "-1", "--json"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"{name} -1" in err[0]


def test_marker_placement_pairs_the_dots_one_to_one_by_hand():
    from registration.bench import marker_placement

    true = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]]
    placed = [[10.1, 0.0, 0.0], [0.0, 0.0, 0.2], [50.0, 50.0, 0.0]]  # two placed, in another order; one stray
    got = marker_placement(placed, true)
    assert got["template_markers_visible"] == 3 and got["template_markers_placed"] == 2
    assert got["template_marker_median_mm"] == pytest.approx(0.2)
    assert got["template_marker_max_mm"] == pytest.approx(np.hypot(50.0, 40.0))  # the stray, paired with what is left
    # nearest-neighbour pairing would give the third true dot no partner and count the first twice
    assert marker_placement(placed[:2], true)["template_markers_placed"] == 2
    none = marker_placement(np.zeros((0, 3)), true)
    assert none["template_markers_placed"] == 0 and none["template_marker_median_mm"] is None


def test_a_resumed_bench_keeps_a_template_only_while_what_it_was_wrapped_from_holds(demo, tmp_path):
    import shutil

    from lipcap.bench_chain import _template_current

    out, _, _ = demo
    take, rig, tpl = out / "take", out / "rig.yaml", out / "template"
    # the record lipcap template wrote in the demo (frame 0, default options) against the files as they are
    assert _template_current(tpl, take, rig)
    other = tmp_path / "rig.yaml"
    other.write_bytes(rig.read_bytes() + b"# recalibrated\n")
    assert not _template_current(tpl, take, other)
    record = json.loads((tpl / "template.json").read_text())
    for change in ({"options": {**record["options"], "min_markers": 3}}, {"frame": 1},
                   {"inputs": {k: v for k, v in record["inputs"].items() if k != "base_sidecar"}},
                   {"inputs": {**record["inputs"], "images": {k: None for k in record["inputs"]["images"]}}},
                   # a further neutral frame's surface, reconstructed again
                   {"inputs": {**record["inputs"], "neutral": {**record["inputs"]["neutral"],
                                                                "1": {**record["inputs"]["neutral"]["1"], "surface": "x"}}}}):
        copy = tmp_path / "tpl"
        shutil.rmtree(copy, ignore_errors=True)
        copy.mkdir()
        (copy / "template.json").write_text(json.dumps({**record, **change}))
        assert not _template_current(copy, take, rig), change
    (copy / "template.json").write_text("{ truncated")
    assert not _template_current(copy, take, rig)
