"""The options of the manifold and synthesis stages: checked, recorded, listed and settable."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from lipcap.cli import main
from lipcap.meshseq import MeshSequence
from lipcap.phones import Phone, write_phn
from manifold.options import ManifoldOptions
from synthesis.options import SynthOptions


def _walk(obj, prefix=""):
    """Every leaf field of a dataclass instance as dotted path -> value (an independent walk)."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            out.update(_walk(v, f"{prefix}{f.name}."))
        else:
            out[prefix + f.name] = v
    return out


#: For each options class, values other than the defaults at some of its paths.
CHANGED = {
    ManifoldOptions: {"pca.n_components": 7, "pca.method": "em", "pca.n_x": 5, "task_space.dims": 6,
                      "task_space.method": "mds", "task_space.landmarks": 300, "states.n_states": 40,
                      "states.dims": 2, "markov.n_states": 90, "markov.dims": 5, "phases.dims": 4,
                      "phases.neighbors": 12, "chunk_size": 100, "random_state": None},
    SynthOptions: {"method": "paper", "smooth_sigma": 0.0, "markov.smoothing": 0.5, "viterbi.backend": "numpy",
                   "viterbi.free_ends": False, "inverse.dims": 5, "inverse.neighbours": 9,
                   "inverse.paper_meshes": "frames", "exemplars.bandwidth": 1.5, "context.max_frames": 10,
                   "targets.min_instances": 2, "durations.rate": 2.0},
}


@pytest.mark.parametrize("cls", list(CHANGED), ids=lambda c: c.__name__)
def test_options_round_trip_through_their_json_form(cls):
    opts = cls().with_values(CHANGED[cls])
    back = cls.from_dict(json.loads(json.dumps(opts.to_dict())))
    assert back == opts and back != cls()
    walked = _walk(back)
    assert all(walked[k] == v for k, v in CHANGED[cls].items())


@pytest.mark.parametrize("cls, path, value", [
    (ManifoldOptions, "states.n_states", 0),
    (ManifoldOptions, "pca.x_fraction", 1.5),
    (ManifoldOptions, "pca.method", "svd"),
    (ManifoldOptions, "states.dims", 11),  # more than task_space.dims = 10
    (ManifoldOptions, "phases.dims", 20),
    (ManifoldOptions, "task_space.landmarks", 10),  # not more than task_space.dims
    (ManifoldOptions, "pca.n_x", 101),  # more than pca.n_components
    (SynthOptions, "inverse.min_weight", 0.9),
    (SynthOptions, "method", "nearest"),
    (SynthOptions, "markov.smoothing", -1.0),
    (SynthOptions, "durations.rate", 9.0),
    (SynthOptions, "exemplars.bandwidth", 0.0),
])
def test_a_value_out_of_range_is_refused_naming_its_key(cls, path, value):
    with pytest.raises(ValueError, match=rf"option {path.replace('.', '[.]')}\b"):
        cls().with_values({path: value})
    with pytest.raises(ValueError, match=path.split(".")[-1]):
        cls.from_dict(_nested(path, value))


def _nested(path, value):
    *heads, last = path.split(".")
    d = {last: value}
    for h in reversed(heads):
        d = {h: d}
    return d


@pytest.mark.parametrize("argv, cls", [
    (["manifold", "build"], ManifoldOptions),
    (["bench", "manifold"], ManifoldOptions),
    (["synth"], SynthOptions),
    (["synth", "evaluate"], SynthOptions),
    (["bench", "synth"], SynthOptions),
])
def test_show_options_lists_every_field_with_its_default(argv, cls, capsys):
    with pytest.raises(SystemExit) as e:
        main([*argv, "--show-options", "--json"])
    assert e.value.code == 0
    shown = json.loads(capsys.readouterr().out)
    walked = _walk(cls())
    assert [r["name"] for r in shown["fields"]] == list(walked)
    assert {r["name"]: r["default"] for r in shown["fields"]} == walked
    assert all(r["help"] for r in shown["fields"])


def test_show_options_reflects_a_shorthand_flag(capsys):
    with pytest.raises(SystemExit):
        main(["manifold", "build", "--states", "40", "--markov-states", "auto", "--show-options", "--json"])
    shown = json.loads(capsys.readouterr().out)["options"]
    assert shown["states"]["n_states"] == 40 and shown["markov"]["n_states"] is None


@pytest.mark.parametrize("argv, words", [
    (["--set", "states.n_states=0"], "option states.n_states = 0"),
    (["--states", "5", "--set", "states.n_states=4"], "--set states.n_states=... and --states both given"),
    (["--state-dims", "20"], "--state-dims, option states.dims = 20: must be at most task_space.dims = 10"),
    (["--x-fraction", "1.5"], "--x-fraction, option pca.x_fraction = 1.5"),
    (["--set", "colour=red"], "unknown option colour"),
])
def test_a_bad_manifold_option_is_a_one_line_usage_error_naming_it(tmp_path, capsys, argv, words):
    assert main(["manifold", "build", str(tmp_path / "seq"), "-o", str(tmp_path / "m"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err
    assert not (tmp_path / "m").exists()


@pytest.mark.parametrize("argv, words", [
    (["--set", "inverse.dims=0"], "option inverse.dims = 0"),
    (["--method", "paper", "--set", "method=default"], "--set method=... and --method both given"),
    (["--backend", "numpy", "--set", "viterbi.backend=numba"], "--set viterbi.backend=... and --backend"),
    (["--set", "durations.rate=9"], "option durations.rate = 9.0"),
])
def test_a_bad_synthesis_option_is_a_one_line_usage_error_naming_it(tmp_path, capsys, argv, words):
    assert main(["synth", str(tmp_path / "model"), "--text", "a bit", "-o", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err


@pytest.fixture(scope="module")
def built(speech_talker, tmp_path_factory):
    """``manifold build`` with options set by --set and by a shorthand flag."""
    out = tmp_path_factory.mktemp("opts") / "model"
    assert main(["manifold", "build", str(speech_talker), "-o", str(out), "--components", "8", "-q", "--json",
                 "--set", "states.n_states=40", "--set", "markov.n_states=150", "--set", "phases.neighbors=30"]) == 0
    return out


def test_set_changes_the_built_model_and_the_model_records_its_options(built):
    from manifold import ManifoldModel

    m = ManifoldModel.load(built)
    # the learned state itself, counted from its arrays
    assert m.centers_.shape[0] == 40 and int(m.labels_.max()) + 1 <= 40 and m.transition_counts_.shape == (40, 40)
    assert m.markov_centers_.shape[0] == 150 and m.components_.shape[0] == 8
    want = ManifoldOptions().with_values({"pca.n_components": 8, "states.n_states": 40, "markov.n_states": 150,
                                          "phases.neighbors": 30})
    assert m.options == want
    assert json.loads((built / "model.json").read_text())["options"] == want.to_dict()


def test_a_model_written_with_keyword_params_is_read_with_the_same_options(built, tmp_path):
    import shutil

    from manifold import ManifoldModel

    old = tmp_path / "old"
    shutil.copytree(built, old)
    meta = json.loads((old / "model.json").read_text())
    del meta["options"]
    meta["params"] = {"n_components": 8, "pca_method": "subspace", "x_fraction": 0.99, "n_x": None, "n_y": 10,
                      "method": "pca", "landmarks": None, "n_states": 40, "state_dims": 3, "markov_states": 150,
                      "markov_state_dims": 4, "tangent_dims": 10, "tangent_neighbors": 30, "chunk_size": 1024,
                      "random_state": 0}
    (old / "model.json").write_text(json.dumps(meta))
    assert ManifoldModel.load(old).options == ManifoldModel.load(built).options


def _phones():
    return [Phone(0.0, 0.15, "h#"), Phone(0.15, 0.3, "m"), Phone(0.3, 0.5, "aa"), Phone(0.5, 0.65, "p"),
            Phone(0.65, 0.9, "iy"), Phone(0.9, 1.1, "h#")]


def test_set_changes_the_synthesis_and_the_output_records_its_options(speech_model, tmp_path, capsys):
    from manifold import ManifoldModel

    phn = tmp_path / "u.phn"
    write_phn(phn, _phones())
    raw, smooth = tmp_path / "raw", tmp_path / "smooth"
    assert main(["synth", str(speech_model), "--phn", str(phn), "-o", str(raw), "--json",
                 "--method", "paper", "--set", "smooth_sigma=0"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert main(["synth", str(speech_model), "--phn", str(phn), "-o", str(smooth), "--set", "method=paper"]) == 0
    want = SynthOptions(method="paper", smooth_sigma=0.0)
    meta = MeshSequence(raw).meta["synthesis"]
    assert meta["method"] == "paper" and SynthOptions.from_dict(meta["options"]) == want
    assert summary["options"] == want.to_dict()
    assert SynthOptions.from_dict(MeshSequence(smooth).meta["synthesis"]["options"]) == SynthOptions(method="paper")
    # unsmoothed, the paper's trajectory is the mean training point of each Markov state along the path
    m = ManifoldModel.load(speech_model)
    seq = MeshSequence(raw)
    path, y = np.asarray(seq.extra("state_path")), np.asarray(seq.extra("y"), np.float64)
    Y = m.Y_.astype(np.float64)
    means = np.stack([Y[m.markov_labels_ == s].mean(0) for s in path])
    np.testing.assert_allclose(y, means, rtol=1e-5, atol=1e-5)
    y_smooth = np.asarray(MeshSequence(smooth).extra("y"), np.float64)
    assert not np.allclose(y_smooth, means, atol=1e-3)


def test_synth_evaluate_records_its_options(speech_model, speech_talker, capsys):
    assert main(["synth", "evaluate", str(speech_model), str(speech_talker), "--json", "--max-sentences", "1",
                 "--set", "inverse.dims=5"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert SynthOptions.from_dict(report["options"]) == SynthOptions().with_values({"inverse.dims": 5})
    assert "default" in report and "lve_mm" in report["default"]
