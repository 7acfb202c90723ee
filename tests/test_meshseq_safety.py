"""A corrupt mesh-sequence or template folder is a one-line error naming the file, never another exception."""

import collections
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from fuzzing import examples  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from corruption import corrupt_json, corrupt_npy, json_corruptions, npy_corruptions  # noqa: E402

from lipcap.errors import LipcapError  # noqa: E402
from lipcap.meshseq import MeshSequence, Sentence, write_mesh_sequence  # noqa: E402
from lipcap.phones import Phone  # noqa: E402
from registration.layout import read_template, write_template  # noqa: E402

FACES = np.array([[0, 1, 2], [1, 2, 3]], np.int32)
GROUPS = {"lips": [0, 1], "inner_lips": [1], "upper_face": [2, 3]}
MARKERS = [{"id": "p0", "kind": "point", "triangle": 0, "bary": [0.2, 0.3, 0.5]},
           {"id": "c0", "kind": "contour", "triangle": 1, "bary": [1.0, 0.0, 0.0], "contour": "upper"}]
SEQ_FILES = ["meta.json", "sentences.json", "faces.npy", "vertices.npy", "frame_sentence.npy", "frame_time.npy",
             "extras/jaw.npy", "phones/s1.phn"]
#: outcome of every generated folder of the property tests (for inspection)
OUTCOMES = collections.Counter()


def _write_seq(path):
    v = np.random.default_rng(0).normal(size=(5, 4, 3)).astype(np.float32)
    sents = [Sentence("s1", 0, 3, "mum", [Phone(0.0, 0.02, "h#"), Phone(0.02, 0.05, "m")]), Sentence("s2", 3, 2)]
    return write_mesh_sequence(path, v, FACES, GROUPS, sentences=sents, extras={"jaw": np.arange(5, dtype=np.float32)})


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    d = tmp_path_factory.mktemp("seqsafety")
    seq = _write_seq(d / "seq")
    tpl = write_template(d / "tpl", np.random.default_rng(1).normal(size=(4, 3)), FACES, GROUPS, MARKERS)
    return seq, tpl


def _copy(src, tmp_path):
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    return dst


def _edit(path, edit):
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


def _npy(path, fn):
    np.save(path, fn(np.load(path)))


def _open_all(path):
    """Open the sequence and read everything in it, as the stages do."""
    seq = MeshSequence(path)
    for s in seq.sentences:
        seq.phones(s.id)
    for name in seq.extras():
        np.asarray(seq.extra(name))
    for _ in seq.chunks(2):
        pass
    seq.group("lips")
    return seq


SEQ_CASES = {
    "truncated vertices": ("vertices.npy", lambda p: (p / "vertices.npy").write_bytes((p / "vertices.npy").read_bytes()[:-7]), "truncated"),
    "a vertices header of 10^12 frames": ("vertices.npy", lambda p: corrupt_npy(p / "vertices.npy", ("header", 10**12)), "truncated"),
    "two-column faces": ("faces.npy", lambda p: _npy(p / "faces.npy", lambda a: a[:, :2]), "expected integers [T, 3]"),
    "faces of floats": ("faces.npy", lambda p: _npy(p / "faces.npy", lambda a: a.astype(float)), "float64"),
    "faces past the vertices": ("faces.npy", lambda p: _npy(p / "faces.npy", lambda a: a + 4), "outside the 4 vertices"),
    "frame_sentence too short": ("frame_sentence.npy", lambda p: _npy(p / "frame_sentence.npy", lambda a: a[:-1]), "expected integers [5]"),
    "frame_sentence against sentences.json": ("frame_sentence.npy", lambda p: _npy(p / "frame_sentence.npy", lambda a: a[::-1]),
                                              "frame 0 is given sentence 1"),
    "frame_time of two columns": ("frame_time.npy", lambda p: _npy(p / "frame_time.npy", lambda a: np.c_[a, a]), "shape (5, 2)"),
    "a NaN frame_time": ("frame_time.npy", lambda p: _npy(p / "frame_time.npy", lambda a: a * np.nan), "NaN"),
    "meta.json without n_frames": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m.pop("n_frames")), "no 'n_frames' entry"),
    "a string fps": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m.update(fps="60")), "'fps' is '60'"),
    "an fps of 1e308": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m.update(fps=1e308)), "'fps' is 1e+308"),
    "an infinite fps": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m.update(fps=1e400)), "'fps' is inf"),
    "an fps above 10000": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m.update(fps=10000.5)), "(0, 10000]"),
    "an fps of 0": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m.update(fps=0)), "(0, 10000]"),
    "units of metres": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m.update(units="m")), "'units' is 'm', expected 'mm'"),
    "units that are not text": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m.update(units=1)), "'units' is 1"),
    "n_faces against faces.npy": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m.update(n_faces=3)),
                                  "says 3 faces, faces.npy holds 2"),
    "a float face count": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m.update(n_faces=2.0)), "'n_faces' is 2.0"),
    "a float frame count": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m.update(n_frames=5.0)), "'n_frames' is 5.0"),
    "groups as a list": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m.update(groups=[1, 2])), "'groups'"),
    "a group past the vertices": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m["groups"]["lips"].append(9)), "group 'lips'"),
    "a group of strings": ("meta.json", lambda p: _edit(p / "meta.json", lambda m: m["groups"].update(lips=["a"])), "group 'lips'"),
    "meta.json a list": ("meta.json", lambda p: (p / "meta.json").write_text("[]"), "expected a JSON object"),
    "sentences short of n_frames": ("sentences.json", lambda p: _edit(p / "sentences.json", lambda s: s.pop()), "cover 3 frames"),
    "a string start": ("sentences.json", lambda p: _edit(p / "sentences.json", lambda s: s[1].update(start="3")), "sentence 1 needs"),
    "an id that is a path": ("sentences.json", lambda p: _edit(p / "sentences.json", lambda s: s[1].update(id="../x")), "plain file name"),
    "two sentences of one id": ("sentences.json", lambda p: _edit(p / "sentences.json", lambda s: s[1].update(id="s1")), "unique"),
}


@pytest.mark.parametrize("case", list(SEQ_CASES))
def test_a_corrupt_mesh_sequence_is_a_one_line_error_naming_the_file(folders, tmp_path, case):
    file, corrupt, words = SEQ_CASES[case]
    p = _copy(folders[0], tmp_path)
    _open_all(p)  # intact, it reads
    corrupt(p)
    with pytest.raises(LipcapError) as e:
        _open_all(p)
    msg = str(e.value)
    assert msg.startswith(f"{p / file}:") and "\n" not in msg, msg
    assert words in msg, msg


def test_an_fps_of_10000_and_no_units_or_n_faces_are_accepted(folders, tmp_path):
    p = _copy(folders[0], tmp_path)
    assert json.loads((p / "meta.json").read_text())["units"] == "mm"
    _edit(p / "meta.json", lambda m: (m.update(fps=10000), m.pop("units"), m.pop("n_faces")))
    assert _open_all(p).fps == 10000.0


@pytest.mark.parametrize("text, words", [("0 800 h#\n800 m\n", ":2: expected 'start end phone'"),
                                          ("0 800 h#\n400 900 m\n", ":2: starts at sample 400"),
                                          ("0 800 zz\n", ":1: unknown phone 'zz'")])
def test_a_malformed_phn_of_a_sentence_is_a_one_line_error_naming_file_and_line(folders, tmp_path, text, words):
    p = _copy(folders[0], tmp_path)
    (p / "phones" / "s1.phn").write_text(text)
    seq = MeshSequence(p)
    with pytest.raises(LipcapError) as e:
        seq.phones("s1")
    assert str(e.value).startswith(f"{p / 'phones' / 's1.phn'}{words}"), str(e.value)


def test_an_extra_without_rows_is_a_one_line_error(folders, tmp_path):
    p = _copy(folders[0], tmp_path)
    np.save(p / "extras" / "jaw.npy", np.float32(1.0))
    with pytest.raises(LipcapError, match=r"jaw.npy: shape \(\), expected 5 rows"):
        MeshSequence(p).extra("jaw")


def _corrupt(folder, kind, name, how):
    f = folder / name
    if not f.is_file():
        return
    if kind == "npy":
        corrupt_npy(f, how)
    elif kind == "json":
        corrupt_json(f, how)
    else:
        f.write_text(how)


def _file_corruption(files):
    npy = [f for f in files if f.endswith(".npy")]
    js = [f for f in files if f.endswith(".json")]
    phn = [f for f in files if f.endswith(".phn")]
    line = st.tuples(st.integers(-5, 3000), st.integers(-5, 3000), st.sampled_from(["h#", "m", "aa", "zz", ""]))
    phn_text = st.one_of(st.text(max_size=30), st.lists(line, max_size=4).map(lambda ls: "".join(f"{a} {b} {c}\n" for a, b, c in ls)))
    return st.one_of(st.tuples(st.just("npy"), st.sampled_from(npy), npy_corruptions),
                     st.tuples(st.just("json"), st.sampled_from(js), json_corruptions),
                     *([st.tuples(st.just("phn"), st.sampled_from(phn), phn_text)] if phn else []))


@settings(max_examples=examples(150), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(_file_corruption(SEQ_FILES), min_size=1, max_size=2))
def test_any_corrupt_mesh_sequence_reads_or_gives_a_lipcap_error(folders, corruptions):
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "seq"
        shutil.copytree(folders[0], p)
        for c in corruptions:
            _corrupt(p, *c)
        try:
            _open_all(p)
            OUTCOMES["sequence read"] += 1
        except LipcapError as e:
            assert "\n" not in str(e)
            OUTCOMES["sequence LipcapError"] += 1


# -- the registration template ---------------------------------------------------------------

def _markers(p, edit):
    _edit(p / "markers.json", lambda d: edit(d["markers"]))


TEMPLATE_CASES = {
    "no markers list": ("markers.json", lambda p: (p / "markers.json").write_text('{"points": []}'), "'markers' list"),
    "a triangle past the mesh": ("markers.json", lambda p: _markers(p, lambda ms: ms[0].update(triangle=5)), "triangle 5"),
    "a float triangle": ("markers.json", lambda p: _markers(p, lambda ms: ms[0].update(triangle=1.5)), "triangle 1.5"),
    "two barycentric coordinates": ("markers.json", lambda p: _markers(p, lambda ms: ms[0].update(bary=[0.5, 0.5])), "3 finite"),
    "a NaN barycentric coordinate": ("markers.json", lambda p: _markers(p, lambda ms: ms[0].update(bary=[float("nan"), 0.5, 0.5])), "3 finite"),
    "barycentric strings": ("markers.json", lambda p: _markers(p, lambda ms: ms[0].update(bary=["0.2", "0.3", "0.5"])), "3 finite"),
    "barycentric coordinates summing to 2": ("markers.json", lambda p: _markers(p, lambda ms: ms[0].update(bary=[1, 0.5, 0.5])), "summing to 2"),
    "an unknown kind": ("markers.json", lambda p: _markers(p, lambda ms: ms[0].update(kind="line")), "kind 'line'"),
    "one id twice": ("markers.json", lambda p: _markers(p, lambda ms: ms[1].update(id="p0")), "no other marker"),
    "a marker without bary": ("markers.json", lambda p: _markers(p, lambda ms: ms[1].pop("bary")), "marker 1 needs"),
    "a NaN template vertex": ("mesh/vertices.npy", lambda p: corrupt_npy(p / "mesh" / "vertices.npy", ("value", 4, float("nan"))), "vertex 1"),
    "template faces past the vertices": ("mesh/faces.npy", lambda p: _npy(p / "mesh" / "faces.npy", lambda a: a * 3), "outside the 4"),
}


@pytest.mark.parametrize("case", list(TEMPLATE_CASES))
def test_a_corrupt_template_is_a_one_line_error_naming_the_file(folders, tmp_path, case):
    file, corrupt, words = TEMPLATE_CASES[case]
    p = _copy(folders[1], tmp_path)
    np.testing.assert_allclose(read_template(p).marker_positions()[0], 0.2 * read_template(p).vertices[0]
                               + 0.3 * read_template(p).vertices[1] + 0.5 * read_template(p).vertices[2])
    corrupt(p)
    with pytest.raises(LipcapError) as e:
        read_template(p)
    msg = str(e.value)
    assert msg.startswith(f"{p / file}:") and "\n" not in msg, msg
    assert words in msg, msg


def test_writing_a_template_over_a_file_is_refused_and_the_file_kept(tmp_path):
    f = tmp_path / "tpl"
    f.write_text("keep me")
    with pytest.raises(LipcapError, match="is a file"):
        write_template(f, np.zeros((4, 3)), FACES, GROUPS, MARKERS)
    assert f.read_text() == "keep me"
    with pytest.raises(LipcapError, match="not a folder"):
        read_template(f)


TEMPLATE_FILES = ["markers.json", "mesh/meta.json", "mesh/sentences.json", "mesh/faces.npy", "mesh/vertices.npy",
                  "mesh/frame_sentence.npy", "mesh/frame_time.npy"]


@settings(max_examples=examples(100), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(_file_corruption(TEMPLATE_FILES), min_size=1, max_size=2))
def test_any_corrupt_template_reads_or_gives_a_lipcap_error(folders, corruptions):
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "tpl"
        shutil.copytree(folders[1], p)
        for c in corruptions:
            _corrupt(p, *c)
        try:
            t = read_template(p)
            assert np.isfinite(t.marker_positions()).all()
            OUTCOMES["template read"] += 1
        except LipcapError as e:
            assert "\n" not in str(e)
            OUTCOMES["template LipcapError"] += 1


def test_manifold_build_on_an_fps_of_1e308_is_a_one_line_error(folders, tmp_path):
    p = _copy(folders[0], tmp_path)
    _edit(p / "meta.json", lambda m: m.update(fps=1e308))
    repo = Path(__file__).resolve().parent.parent
    code = "import sys; from lipcap.cli import main; sys.exit(main())"
    r = subprocess.run([sys.executable, "-c", code, "manifold", "build", str(p), "-o", str(tmp_path / "model")],
                       capture_output=True, text=True, cwd=repo, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(repo)})
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert str(p / "meta.json") in lines[0] and "fps" in lines[0]
    assert not (tmp_path / "model").exists()
