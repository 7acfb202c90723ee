"""``lipcap batch MANIFEST.yaml``: the manifest reader, and a corpus run through every stage and resumed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings, strategies as st

from fuzzing import examples
from lipcap.batch import Manifest, read_manifest
from lipcap.errors import LipcapError


# -- the manifest ---------------------------------------------------------------------------------
@pytest.fixture
def folders(tmp_path):
    """A manifest's folders: boards/<camera>/, two takes, a label folder."""
    (tmp_path / "boards" / "cam0").mkdir(parents=True)
    for t in ("t1", "t2"):
        (tmp_path / t / "images").mkdir(parents=True)
    (tmp_path / "labels").mkdir()
    (tmp_path / "labels" / "s1.phn").write_text("0 1600 h#\n")
    return tmp_path


def _write(folder: Path, doc, name="m.yaml") -> Path:
    p = folder / name
    p.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    return p


def _good():
    return {"sessions": [{"name": "day1", "boards": "boards", "board": "chessboard:9x6:25",
                          "takes": ["t1", {"path": "t2", "name": "second", "labels": "labels"}],
                          "template": {"take": "second", "frame": 2}}]}


def _error(folder: Path, doc) -> str:
    with pytest.raises(LipcapError) as e:
        read_manifest(_write(folder, doc))
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(folder / "m.yaml") + ": ")
    return msg


def test_manifest_paths_are_taken_from_its_folder_and_defaults_filled(folders, monkeypatch):
    monkeypatch.chdir("/")
    m = read_manifest(_write(folders, _good()))
    (s,) = m.sessions
    assert s.boards == (folders / "boards").resolve() and s.board == "chessboard:9x6:25"
    assert [t.name for t in s.takes] == ["t1", "second"]
    assert [t.path for t in s.takes] == [(folders / "t1").resolve(), (folders / "t2").resolve()]
    assert s.takes[0].labels == () and s.takes[1].labels == ((folders / "labels" / "s1.phn").resolve(),)
    assert (s.template_take, s.template_frame) == ("second", 2)
    doc = _good()
    del doc["sessions"][0]["template"]
    assert read_manifest(_write(folders, doc)).sessions[0].template_take == "t1"  # the first take's frame 0
    assert read_manifest(_write(folders, doc)).sessions[0].template_frame == 0


@pytest.mark.parametrize("edit, key, words", [
    (lambda d: d["sessions"][0].pop("boards"), "sessions[0].boards", "missing"),
    (lambda d: d.pop("sessions"), "sessions", "missing"),
    (lambda d: d["sessions"][0].__setitem__("takes", 3), "sessions[0].takes", "expected a list"),
    (lambda d: d["sessions"][0].__setitem__("name", ["x"]), "sessions[0].name", "expected text"),
    (lambda d: d["sessions"][0]["template"].__setitem__("frame", -1), "sessions[0].template.frame", "whole number"),
    (lambda d: d["sessions"][0]["template"].__setitem__("take", "t9"), "sessions[0].template.take", "none of"),
    (lambda d: d["sessions"][0].__setitem__("colour", 1), "sessions[0].colour", "unknown key"),
    (lambda d: d["sessions"][0]["takes"].__setitem__(0, "nowhere"), "sessions[0].takes[0].path", "no such folder"),
    (lambda d: d["sessions"][0].__setitem__("boards", "nowhere"), "sessions[0].boards", "no such folder"),
    (lambda d: d["sessions"][0]["takes"][1].__setitem__("labels", "none.phn"), "sessions[0].takes[1].labels",
     "does not exist"),
    (lambda d: d["sessions"][0].__setitem__("board", "@nowhere.txt"), "sessions[0].board", "does not exist"),
    (lambda d: d["sessions"][0].__setitem__("board", "hexagons:3"), "sessions[0].board", ""),
    (lambda d: d["sessions"].append(json.loads(json.dumps(d["sessions"][0]))), "sessions[1].name", "two sessions"),
    (lambda d: d["sessions"][0]["takes"].append("t1"), "sessions[0].takes[2]", "second take named"),
    (lambda d: d["sessions"].append({"name": "day2", "boards": "boards", "takes": [{"path": "t2", "name": "x"}]}),
     "sessions[1].takes[0]", "is also sessions[0].takes[1]"),
])
def test_each_manifest_error_is_one_line_naming_its_key(folders, edit, key, words):
    doc = _good()
    edit(doc)
    msg = _error(folders, doc)
    assert f": {key}: " in msg and words in msg


@pytest.mark.parametrize("stage, options, key, words", [
    ("reconstruct", {"nosuch": 1}, "reconstruct.set.nosuch", "unknown option"),
    ("reconstruct", {"method": "bogus"}, "reconstruct.set.method", "must be one of"),
    ("reconstruct", {"fuse.stride": "x"}, "reconstruct.set.fuse.stride", "whole number"),
    ("manifold", {"nosuch": 1}, "manifold.set.nosuch", "unknown option"),
    ("manifold", {"states": "many"}, "manifold.set", "--states"),
])
def test_a_stage_option_is_checked_by_the_stage_and_named_by_its_key(folders, stage, options, key, words):
    doc = {**_good(), stage: {"set": options}}
    msg = _error(folders, doc)
    assert f": {key}: " in msg and words in msg, msg
    if stage == "reconstruct":  # a session's own options are named under the session
        doc = _good()
        doc["sessions"][0]["reconstruct"] = {"set": options}
        assert f": sessions[0].{key}: " in _error(folders, doc)


def test_stage_options_reach_the_manifest_as_given(folders):
    doc = {**_good(), "reconstruct": {"set": {"method": "sgbm"}}, "manifold": {"set": {"states": 8, "dims": 3}}}
    doc["sessions"][0]["reconstruct"] = {"set": {"fuse.stride": 3}}
    m = read_manifest(_write(folders, doc))
    assert m.sessions[0].reconstruct == {"method": "sgbm", "fuse.stride": 3}
    assert m.manifold == {"states": 8, "dims": 3}


@pytest.mark.parametrize("text, words", [
    ("", "empty"),
    ("- a\n- b\n", "expected a mapping"),
    ("sessions: &a [1]\nother: *a\n", "aliases"),
    ("sessions: []\nsessions: []\n", "duplicate key"),
    ("sessions: [" * 40 + "]" * 40, "nested more than"),
    ("sessions: !!python/object:os.system {}\n", "not a valid manifest"),
    ("sessions: [\n", "not a valid manifest"),
])
def test_malformed_yaml_is_one_line(folders, text, words):
    msg = _error(folders, text)
    assert words in msg, msg


def test_a_missing_or_huge_manifest_is_one_line(tmp_path):
    with pytest.raises(LipcapError, match="manifest not found"):
        read_manifest(tmp_path / "none.yaml")
    big = tmp_path / "big.yaml"
    big.write_text("#" * (2 << 20))
    with pytest.raises(LipcapError, match="too large"):
        read_manifest(big)


_scalars = st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.floats(allow_nan=True), st.text(max_size=6),
                     st.sampled_from(["boards", "t1", "t2", "labels", "labels/s1.phn", "day1", "@boards",
                                      "chessboard:9x6:25"]))
_keys = st.sampled_from(["sessions", "name", "boards", "board", "takes", "path", "labels", "template", "take",
                         "frame", "reconstruct", "manifold", "set", "x"])
_docs = st.recursive(_scalars, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                        st.dictionaries(_keys, inner, max_size=4)), max_leaves=12)


@settings(max_examples=examples(150), deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(doc=_docs, top=st.booleans())
def test_fuzz_every_manifest_gives_a_manifest_or_a_lipcap_error(folders, doc, top):
    if top:  # most documents reach the checks below the top level
        doc = {"sessions": [doc] if not isinstance(doc, list) else doc}
    try:
        m = read_manifest(_write(folders, yaml.safe_dump(doc)))
    except LipcapError as e:
        assert "\n" not in str(e)
    else:
        assert isinstance(m, Manifest) and m.sessions


@settings(max_examples=examples(150), deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=200) | st.text(alphabet="sessions:[]{}-&*!, \n\t'\"#%@|>name", max_size=200))
def test_fuzz_arbitrary_bytes_give_a_manifest_or_a_lipcap_error(folders, data):
    p = folders / "m.yaml"
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    try:
        read_manifest(p)
    except LipcapError as e:
        assert "\n" not in str(e)


# -- runs -----------------------------------------------------------------------------------------
def test_a_session_that_cannot_be_calibrated_fails_its_takes_by_name(folders, capsys):
    from lipcap.cli import main

    doc = _good()
    doc["sessions"][0].pop("template")
    out = folders / "out"
    assert main(["batch", str(_write(folders, doc)), "-o", str(out), "--executor", "local:1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert any("day1/t1 failed at calibrate" in e for e in err) and any("day1/second failed at calibrate" in e for e in err)
    assert err[-1] == "lipcap: 2 take(s) failed: day1/t1, day1/second"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == ["day1/t1", "day1/second"] and summary["takes_done"] == 0
    assert summary["model"]["status"] == "failed"
    state = json.loads((out / "batch-state.json").read_text())
    assert state["stages"]["day1/calibrate"]["status"] == "failed"
    assert not list((folders / "t1").rglob("*.ply")) and not (folders / "t2" / "phones").exists()


def test_an_output_folder_of_the_users_is_refused_before_any_work(folders):
    from lipcap.batch import run_batch

    mine = folders / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    with pytest.raises(LipcapError, match="not a batch's folder"):
        run_batch(_write(folders, _good()), mine)
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]


# -- a corpus through every stage: 2 sessions x 2 takes and a corrupt take, killed and resumed ------
def _mtimes(*folders) -> dict:
    return {str(p): p.stat().st_mtime_ns for f in folders for p in sorted(Path(f).rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory, rendered_take):
    """A corpus run three times: killed in s1/b's registration, resumed to the end, then run again.

    Sessions s1 and s2 each have the board images of one rendered session
    (640 x 512, 10 views) and copies of the shared rendered take; s2/b's
    labels are given by the manifest instead of its phones/, and s2/bad has
    no folder for camera left_ir0.
    """
    import contextlib
    import io
    import shutil

    import registration.take as rt
    from lipcap.batch import run_batch
    from lipcap.cli import main
    from sample_rigs.boards import render_board_session

    root = tmp_path_factory.mktemp("corpus")
    boards = render_board_session(root / "boards1", views=10, board="charuco", width=640, height=512, supersample=1,
                                  jobs=2, progress=False)
    shutil.copytree(boards, root / "boards2")
    for t in ("s1/a", "s1/b", "s2/a", "s2/b", "s2/bad"):
        shutil.copytree(rendered_take, root / t)
    shutil.move(root / "s2/b/phones", root / "labels_b")
    shutil.rmtree(root / "s2/bad/images/left_ir0")
    manifest = _write(root, {
        "sessions": [{"name": "s1", "boards": "boards1/images", "takes": ["s1/a", "s1/b"]},
                     {"name": "s2", "boards": "boards2/images", "board": "@boards2/board.txt",
                      "takes": ["s2/a", {"path": "s2/b", "labels": "labels_b"}, "s2/bad"],
                      "template": {"take": "b", "frame": 0}}],
        "reconstruct": {"set": {"method": "sgbm"}},
        "manifold": {"set": {"components": 4, "states": 4, "markov_states": 4, "neighbors": 4}}}, "corpus.yaml")
    out = root / "out"

    real = rt.register_take

    def killed(take, *a, **k):  # the run is stopped as s1/b's registration starts
        if Path(take).parent.name == "s1" and Path(take).name == "b":
            raise KeyboardInterrupt
        return real(take, *a, **k)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(rt, "register_take", killed)
        with pytest.raises(KeyboardInterrupt):
            run_batch(manifest, out)
    killed_state = json.loads((out / "batch-state.json").read_text())
    after_kill = _mtimes(root / "s1/a/surfaces", root / "s1/a/registered", root / "s1/b/surfaces",
                         out / "sessions/s1")
    err, stdout = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(stdout):
        rc = main(["batch", str(manifest), "-o", str(out), "--json"])
    stderr = err.getvalue()  # this run's: the next one logs to the same handler
    resumed = json.loads(stdout.getvalue())
    after_resume = _mtimes(root / "s1/a/surfaces", root / "s1/a/registered", root / "s1/b/surfaces",
                           out / "sessions/s1")
    model_before = _mtimes(out / "model")
    again = run_batch(manifest, out)
    return {"root": root, "out": out, "killed_state": killed_state, "rc": rc, "stderr": stderr,
            "resumed": resumed, "again": again, "after_kill": after_kill, "after_resume": after_resume,
            "model_before": model_before, "model_after": _mtimes(out / "model")}


@pytest.mark.slow
def test_batch_builds_one_model_over_every_good_take_with_their_sentences(corpus):
    from manifold.model import ManifoldModel

    root, s = corpus["root"], corpus["resumed"]
    good = ["s1/a", "s1/b", "s2/a", "s2/b"]
    assert s["takes_done"] == 4 and [k for k, v in s["takes"].items() if v["status"] == "done"] == good
    model = ManifoldModel.load(corpus["out"] / "model")
    want = [sid for t in good for sid in json.loads((root / t / "take.json").read_text())["sentences"]]
    # sentence ids repeated across sequences are prefixed with the sequence's index
    assert sorted(i.split(":")[-1] for i in model.sentence_ids_) == sorted(want)
    for t in good:
        rec = s["takes"][t]
        assert rec["frames"] == json.loads((root / t / "take.json").read_text())["frames"] == 3
        assert rec["stages"]["reconstruct"]["figures"]["frames"] == 3 and rec["failures"] == 0
        assert rec["stages"]["register"]["figures"]["sentences"] == 1 == rec["stages"]["register"]["figures"]["labelled_sentences"]
    # the manifest's labels were copied into the take that had none, byte for byte
    assert s["takes"]["s2/b"]["labels"] == {"copied": sorted(p.name for p in (root / "labels_b").iterdir())}
    for p in (root / "labels_b").iterdir():
        assert (root / "s2/b/phones" / p.name).read_bytes() == p.read_bytes()
    # the manifest's stage options reached the stages, as their own artefacts record them
    assert all(json.loads((root / t / "surfaces/quality.json").read_text())["options"]["method"] == "sgbm" for t in good)
    assert model.options.states.n_states == 4
    assert s["sessions"]["s2"]["template"]["take"] == "b"
    assert s["sessions"]["s1"]["calibrate"]["figures"]["rms_px"] < 1.0
    assert json.loads((corpus["out"] / "summary.json").read_text())["takes"] == corpus["again"]["takes"]


@pytest.mark.slow
def test_a_corrupt_take_is_reported_by_name_and_the_others_finish(corpus):
    s = corpus["resumed"]
    assert corpus["rc"] == 1 and s["failed"] == ["s2/bad"]
    bad = s["takes"]["s2/bad"]
    assert bad["failed_stage"] == "reconstruct" and "left_ir0" in bad["error"]
    lines = corpus["stderr"].strip().splitlines()
    assert [ln for ln in lines if "s2/bad" in ln and "left_ir0" in ln and "reconstruct" in ln]
    assert lines[-1] == "lipcap: 1 take(s) failed: s2/bad"


@pytest.mark.slow
def test_a_killed_batch_resumes_without_redoing_finished_stages(corpus):
    stages = corpus["killed_state"]["stages"]
    assert stages["s1/b/register"]["status"] == "running"  # killed in it
    assert all(stages[u]["status"] == "done" for u in ("s1/calibrate", "s1/a/reconstruct", "s1/b/reconstruct",
                                                        "s1/template", "s1/a/register"))
    assert not any(u.startswith("s2/") for u in stages)
    s = corpus["resumed"]
    assert s["sessions"]["s1"]["calibrate"]["skipped"] and s["sessions"]["s1"]["template"]["skipped"]
    a, b = s["takes"]["s1/a"]["stages"], s["takes"]["s1/b"]["stages"]
    assert a["reconstruct"]["skipped"] and a["register"]["skipped"] and b["reconstruct"]["skipped"]
    assert not b["register"]["skipped"] and not s["takes"]["s2/a"]["stages"]["reconstruct"]["skipped"]
    # nothing finished before the kill was written again: same files, same times
    assert corpus["after_resume"] == corpus["after_kill"]


@pytest.mark.slow
def test_a_finished_batch_run_again_skips_every_stage(corpus):
    s = corpus["again"]
    assert s["model"]["skipped"] and corpus["model_after"] == corpus["model_before"]
    for name, rec in s["takes"].items():
        if rec["status"] == "done":
            assert all(st["skipped"] for st in rec["stages"].values()), name
        else:  # a failed stage is tried again
            assert name == "s2/bad" and not rec["stages"]["reconstruct"]["skipped"]
    assert all(x["calibrate"]["skipped"] for x in s["sessions"].values())
