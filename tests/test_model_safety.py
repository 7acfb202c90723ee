"""A corrupt manifold model folder is a one-line error naming the file; output paths that are files are refused first."""

import collections
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from fuzzing import examples  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from corruption import corrupt_json, corrupt_npy, json_corruptions, npy_corruptions  # noqa: E402
from talkers import ring_talker as _talker  # noqa: E402

from lipcap.cli import main  # noqa: E402
from lipcap.errors import LipcapError  # noqa: E402
from manifold import ManifoldModel, ManifoldOptions  # noqa: E402
from manifold.report import summarise  # noqa: E402
from manifold.schema import ARRAYS  # noqa: E402
from synthesis.space import load_space  # noqa: E402

#: outcome of every generated folder of the property test (for inspection: loaded / refused)
OUTCOMES = collections.Counter()


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    d = tmp_path_factory.mktemp("safety")
    seq, _ = _talker(d / "seq", n_sentences=2, frames=60, seed=1)
    ManifoldModel(ManifoldOptions().with_values(
        {"pca.n_components": 6, "states.n_states": 8, "task_space.dims": 4, "phases.neighbors": 10})).fit(seq).save(d / "model")
    return d / "model"


def _copy(model, tmp_path):
    dst = tmp_path / "model"
    shutil.copytree(model, dst)
    return dst


def _edit_json(path, edit):
    meta = json.loads((path / "model.json").read_text())
    edit(meta)
    (path / "model.json").write_text(json.dumps(meta))


def _npy(path, fn):
    np.save(path, fn(np.load(path)))


def _one_line_error_naming(path, file):
    with pytest.raises(LipcapError) as e:
        ManifoldModel.load(path)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(str(path / file) + ":"), msg
    return msg


def test_an_intact_copy_loads_with_the_saved_arrays(model, tmp_path):
    m = ManifoldModel.load(_copy(model, tmp_path))
    np.testing.assert_array_equal(m.markov_centers_, np.load(model / "markov_centers.npy"))
    np.testing.assert_array_equal(m.components_, np.load(model / "components.npy"))
    assert m.n_vertices_ == json.loads((model / "model.json").read_text())["n_vertices"]


def test_markov_centres_of_the_wrong_shape_are_refused_with_the_expected_shape(model, tmp_path):
    p = _copy(model, tmp_path)
    K, d = np.load(p / "markov_centers.npy").shape
    np.save(p / "markov_centers.npy", np.zeros((12, 3)))
    msg = _one_line_error_naming(p, "markov_centers.npy")
    assert f"shape (12, 3), expected (Km, dm) with Km = {K}" in msg and f"dm = {d}" in msg


CORRUPTIONS = {
    "components of the wrong width": ("components.npy", lambda p: np.save(p / "components.npy", np.zeros((6, 9))), "shape (6, 9)"),
    "a mean of the wrong length": ("mean.npy", lambda p: np.save(p / "mean.npy", np.zeros(5)), "expected (3V,)"),
    "faces past the vertices": ("faces.npy", lambda p: np.save(p / "faces.npy", np.full((4, 3), 10**4, np.int32)), "index below V"),
    "faces of floats": ("faces.npy", lambda p: np.save(p / "faces.npy", np.load(p / "faces.npy").astype(float)), "dtype float64"),
    "phone frames of another length": ("phone_frames.npy", lambda p: np.save(p / "phone_frames.npy", np.zeros(2, int)), "expected (P,)"),
    "phone frames past the frames": ("phone_frames.npy",
                                     lambda p: np.save(p / "phone_frames.npy", np.load(p / "phone_frames.npy") + 10**4), "index below N"),
    "labels past the states": ("labels.npy", lambda p: np.save(p / "labels.npy", np.load(p / "labels.npy") + 100), "index below K"),
    "markov labels past the markov states": ("markov_labels.npy",
                                             lambda p: np.save(p / "markov_labels.npy", np.load(p / "markov_labels.npy") + 10**3), "index below Km"),
    "a NaN in Fx": ("Fx.npy", lambda p: np.save(p / "Fx.npy", np.where(np.eye(*np.load(p / "Fx.npy").shape) > 0, np.nan, 0)), "NaN or infinite"),
    "a truncated Fx": ("Fx.npy", lambda p: (p / "Fx.npy").write_bytes((p / "Fx.npy").read_bytes()[:200]), "truncated"),
    "a header claiming 10^12 frames": ("Y.npy", lambda p: corrupt_npy(p / "Y.npy", ("header", 10**12)), "truncated"),
    "markov centres without their labels": ("markov_centers.npy", lambda p: (p / "markov_labels.npy").unlink(), "without markov_labels.npy"),
    "a missing key": ("model.json", lambda p: _edit_json(p, lambda m: m.pop("alpha")), "no 'alpha' entry"),
    "a missing nested key": ("model.json", lambda p: _edit_json(p, lambda m: m["task_space"].pop("power")), "no 'task_space.power' entry"),
    "a string for a count": ("model.json", lambda p: _edit_json(p, lambda m: m["options"]["states"].update(n_states="8")),
                             "option states.n_states = '8'"),
    "an unknown option": ("model.json", lambda p: _edit_json(p, lambda m: m["options"].update(colour=1)), "unknown option colour"),
    "a state count out of range": ("model.json", lambda p: _edit_json(p, lambda m: m["options"]["states"].update(n_states=0)),
                                   "option states.n_states = 0: must be a whole number >= 1"),
    "no options": ("model.json", lambda p: _edit_json(p, lambda m: m.pop("options")), "no 'options' entry"),
    "a string for a legacy count": ("model.json", lambda p: _edit_json(p, lambda m: m.update(params={"n_states": "8"}) or
                                                                    m.pop("options")), "'params.n_states' is '8'"),
    "an unknown legacy parameter": ("model.json", lambda p: _edit_json(p, lambda m: m.update(params={"colour": 1}) or
                                                                       m.pop("options")), "unknown entry 'params.colour'"),
    "a string in a vertex group": ("model.json", lambda p: _edit_json(p, lambda m: m["groups"]["lips"].append("x")), "'groups.lips["),
    "a vertex group past the vertices": ("model.json", lambda p: _edit_json(p, lambda m: m["groups"]["lips"].append(10**5)), "group 'lips'"),
    "sources that leave a gap": ("model.json", lambda p: _edit_json(p, lambda m: m["sources"][0].update(start=3)), "sources[0]"),
    "more frames than the sources": ("model.json", lambda p: _edit_json(p, lambda m: m.update(n_frames=m["n_frames"] + 1)),
                                     "the sources cover"),
    "more frames than the arrays": ("Y.npy", lambda p: _edit_json(p, lambda m: (m.update(n_frames=m["n_frames"] + 1),
                                                                                m["sources"][-1].update(stop=m["n_frames"]))),
                                    "expected (N, dY) with N = "),
    "S of the wrong length": ("model.json", lambda p: _edit_json(p, lambda m: m["S"].append(0.0)), "'S' has"),
    "a power that is not the method's": ("model.json", lambda p: _edit_json(p, lambda m: m["task_space"].update(power=2)),
                                         "'task_space.power' is 2, expected 1 for 'pca'"),
    "more components than asked for": ("components.npy",
                                       lambda p: _npy(p / "components.npy", lambda a: np.resize(a, (7, a.shape[1]))),
                                       "7 components, expected n_x"),
    "more task-space dimensions than asked for": ("Y.npy", lambda p: _npy(p / "Y.npy", lambda a: np.c_[a, a[:, :1]]),
                                                  "5 task-space dimensions, expected 1 to options.task_space.dims = 4"),
    "an fps of 1e308": ("model.json", lambda p: _edit_json(p, lambda m: m.update(fps=1e308)), "'fps' is 1e+308, expected a number"),
    "an fps of 1e6": ("model.json", lambda p: _edit_json(p, lambda m: m.update(fps=1e6)), "in (0, 10000]"),
    "an infinite fps": ("model.json", lambda p: _edit_json(p, lambda m: m.update(fps=float("inf"))), "'fps' is inf"),
    "a zero fps": ("model.json", lambda p: _edit_json(p, lambda m: m.update(fps=0)), "'fps' is 0"),
    "a NaN alpha": ("model.json", lambda p: _edit_json(p, lambda m: m.update(alpha=float("nan"))), "'alpha' is nan"),
}


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_a_corrupt_model_folder_is_a_one_line_error_naming_the_file(model, tmp_path, case):
    file, corrupt, words = CORRUPTIONS[case]
    p = _copy(model, tmp_path)
    corrupt(p)
    msg = _one_line_error_naming(p, file)
    assert words in msg, msg


def test_cli_report_of_a_corrupt_model_prints_one_line(model, tmp_path, capsys):
    p = _copy(model, tmp_path)
    np.save(p / "markov_centers.npy", np.zeros((12, 3)))
    assert main(["manifold", "report", str(p), "--out", str(tmp_path / "r")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"lipcap: error: {p / 'markov_centers.npy'}:") and "\n" not in err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("argv", [
    lambda m, out: ["manifold", "report", str(m), "--out", str(out)],
    lambda m, out: ["manifold", "report", str(m.parent / "no-model"), "--out", str(out)],  # refused before the model is read
    lambda m, out: ["manifold", "build", str(m.parent / "no-seq"), "-o", str(out)],
    lambda m, out: ["template", str(m.parent / "no-take"), "-o", str(out)],
    lambda m, out: ["template", str(m.parent / "no-take"), "-o", str(out / "sub")],  # under a file
], ids=["report", "report-before-model", "build", "template", "template-under-a-file"])
def test_an_output_path_that_is_a_file_is_refused_first_and_kept(model, tmp_path, capsys, argv):
    out = tmp_path / "notes.txt"
    out.write_text("the user's notes")
    assert main(argv(model, out)) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"lipcap: error: {out}") and "is a file" in err and "\n" not in err, err
    assert out.read_text() == "the user's notes"
    assert sorted(q.name for q in tmp_path.iterdir()) == ["notes.txt"]


def _exercise(path):
    """Load the folder and use it as the report and synthesis do."""
    m = ManifoldModel.load(path)
    space = load_space(path)
    space.meshes_from_x(space.Fx[:2])
    space.assign_states(space.Y[:3])
    F = m.frames([0, 1, 2])
    m.transform_sequence(F)
    summarise(m)


@settings(max_examples=examples(120), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.one_of(st.tuples(st.just("npy"), st.sampled_from(sorted(ARRAYS)), npy_corruptions),
                          st.tuples(st.just("json"), st.just("model.json"), json_corruptions)), min_size=1, max_size=2))
def test_any_corrupt_model_folder_loads_or_gives_a_lipcap_error(model, corruptions):
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "model"
        shutil.copytree(model, p)
        for kind, name, how in corruptions:
            f = p / (f"{name}.npy" if kind == "npy" else name)
            if f.is_file():
                (corrupt_npy if kind == "npy" else corrupt_json)(f, how)
        try:
            _exercise(p)
            OUTCOMES["loaded"] += 1
        except LipcapError as e:
            assert "\n" not in str(e)
            OUTCOMES["LipcapError"] += 1


@pytest.mark.parametrize("fps", [1e308, 1e6])
def test_synth_with_a_model_of_an_absurd_fps_is_a_quick_one_line_error(model, tmp_path, capsys, fps):
    p = _copy(model, tmp_path)
    _edit_json(p, lambda m: m.update(fps=fps))
    t0 = time.monotonic()
    rc = main(["synth", str(p), "--text", "she had your dark suit", "-o", str(tmp_path / "out")])
    assert time.monotonic() - t0 < 10
    err = capsys.readouterr().err.strip()
    assert rc == 1 and "\n" not in err and f"{p / 'model.json'}:" in err and "'fps'" in err, err
    assert not (tmp_path / "out").exists()
