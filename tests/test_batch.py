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
    assert main(["batch", str(_write(folders, doc)), "-o", str(out)]) == 1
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
