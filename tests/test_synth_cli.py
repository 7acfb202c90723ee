"""``lipcap synth`` end to end on a manifold model, and its one-line errors on bad input."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from talkers import make_talker  # noqa: E402

from lipcap.cli import main  # noqa: E402
from lipcap.meshseq import MeshSequence, write_mesh_sequence  # noqa: E402
from lipcap.phones import Phone, write_phn, write_textgrid  # noqa: E402


@pytest.fixture(scope="module")
def model(tmp_path_factory, speech_talker, speech_model):
    import shutil

    d = tmp_path_factory.mktemp("synthcli")
    shutil.copytree(speech_talker, d / "train")  # the training sequence in d, where the source tests look for it
    held = make_talker(d / "held", seed=12, n_sentences=3)
    return d, speech_model, held


def _phones():
    return [Phone(0.0, 0.1, "h#"), Phone(0.1, 0.18, "b"), Phone(0.18, 0.3, "aa"), Phone(0.3, 0.37, "m"),
            Phone(0.37, 0.5, "uw"), Phone(0.5, 0.62, "h#")]


def test_synth_from_phn_writes_a_mesh_sequence_with_path_and_probability(model, capsys):
    d, m, _ = model
    write_phn(d / "u.phn", _phones())
    assert main(["synth", str(m), "--phn", str(d / "u.phn"), "-o", str(d / "out"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    seq = MeshSequence(d / "out")
    n = int(round(0.62 * 60))
    assert seq.n_frames == n == summary["frames"]
    sp = seq.extra("state_path")
    assert sp.shape == (n,) and sp.dtype == np.int32 and sp.min() >= 0
    y = seq.extra("y")
    assert y.shape[0] == n and y.dtype == np.float32
    lp = seq.meta["log_probability"]
    assert lp is not None and lp < 0
    tf = seq.meta["synthesis"]["target_frames"]
    ts = seq.meta["synthesis"]["target_states"]
    np.testing.assert_array_equal(sp[tf], ts)  # the path passes through its targets
    assert [p.label for p in seq.phones(seq.sentences[0].id)] == [p.label for p in _phones()]
    # lips nearer closed on the bilabials than on /aa/: upper minus lower lip height
    lips = seq.group("lips")
    v = np.asarray(seq.vertices)
    up, lo = lips[v[0, lips, 1] > 0.5], lips[v[0, lips, 1] < -0.5]
    gap = v[:, up, 1].mean(1) - v[:, lo, 1].mean(1)
    f = lambda t: int(round(t * 60))  # noqa: E731
    assert gap[f(0.14)] < gap[f(0.24)] and gap[f(0.335)] < gap[f(0.24)]


def test_synth_from_textgrid_and_paper_method(model):
    d, m, _ = model
    write_textgrid(d / "u.TextGrid", _phones())
    assert main(["synth", str(m), "--textgrid", str(d / "u.TextGrid"), "-o", str(d / "out2"), "--method", "paper"]) == 0
    assert MeshSequence(d / "out2").meta["synthesis"]["method"] == "paper"


def test_synth_evaluate_prints_every_method_and_writes_plots(model, capsys):
    d, m, held = model
    assert main(["synth", "evaluate", str(m), str(held), "--json", "--plots", str(d / "plots")]) == 0
    rep = json.loads(capsys.readouterr().out)
    for k in ("default", "paper", "linear_y", "spline_y", "linear_x", "spline_x"):
        assert set(rep[k]) >= {"lve_mm", "mean_vertex_error_mm", "velocity_error_mm_per_frame", "y_trajectory_error", "sentences"}
        assert len(rep[k]["sentences"]) == 3
    assert (d / "plots" / "methods.png").is_file()
    assert len(list((d / "plots").glob("fig3_paper_*.png"))) == 3


@pytest.mark.parametrize("lines, message", [
    ("0 1600 h#\n1600 3200 xx\n", "unknown phone 'xx'"),
    ("0 1600 h#\n1000 3200 aa\n", "overlapping or unordered"),
    ("", "empty utterance"),
])
def test_bad_phone_labels_give_one_line_errors(model, capsys, lines, message):
    d, m, _ = model
    p = d / "bad.phn"
    p.write_text(lines)
    assert main(["synth", str(m), "--phn", str(p), "-o", str(d / "never")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("lipcap: error:") and message in err and "\n" not in err and str(p) in err
    assert not (d / "never").exists()


def test_model_of_a_different_topology_is_a_one_line_error(model, capsys):
    d, m, _ = model
    rng = np.random.default_rng(0)
    v = rng.normal(size=(20, 10, 3)).astype(np.float32)
    faces = np.array([[0, 1, 2], [2, 3, 4], [5, 6, 7], [7, 8, 9]])
    other = write_mesh_sequence(d / "other", v, faces, {"lips": [0, 1], "inner_lips": [0], "upper_face": [5, 6, 7]},
                                sentences=None)
    (other / "phones").mkdir(exist_ok=True)
    write_phn(other / "phones" / "s0.phn", [Phone(0.0, 0.1, "h#"), Phone(0.1, 0.3, "aa")])
    assert main(["synth", "evaluate", str(m), str(other), "--json"]) == 1
    err = capsys.readouterr().err.strip()
    assert "topology" in err and "\n" not in err


def test_missing_model_is_a_one_line_error(tmp_path, capsys):
    write_phn(tmp_path / "u.phn", _phones())
    assert main(["synth", str(tmp_path / "nomodel"), "--phn", str(tmp_path / "u.phn"), "-o", str(tmp_path / "o")]) == 1
    assert "no manifold model" in capsys.readouterr().err


def test_synth_from_text_and_unknown_word(model, capsys, monkeypatch):
    d, m, _ = model
    assert main(["synth", str(m), "--text", "a bit", "-o", str(d / "out3")]) == 0
    seq = MeshSequence(d / "out3")
    labels = [p.label for p in seq.phones(seq.sentences[0].id)]
    assert labels[0] == "h#" and labels[-1] == "h#" and "b" in labels
    capsys.readouterr()
    monkeypatch.setattr("lipcap.espeak._library", lambda: None)  # no pronunciation fallback
    assert main(["synth", str(m), "--text", "a zzqxw", "-o", str(d / "never2")]) == 1
    err = capsys.readouterr().err.strip()
    assert "zzqxw" in err and "\n" not in err
    assert not (d / "never2").exists()


def _users_folder(root: Path) -> Path:
    u = root / "U"
    (u / "sub").mkdir(parents=True)
    (u / "thesis.txt").write_text("years of work")
    (u / "meta.json").write_text("{}")
    (u / "model.json").write_text("{}")
    (u / "summary.json").write_text("{}")
    return u


def _tree(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): (p.read_bytes() if p.is_file() else None) for p in folder.rglob("*")}


@pytest.mark.parametrize("verb", ["synth", "manifold build", "manifold report", "template"])
def test_no_output_path_deletes_a_users_folder_that_looks_like_an_artefact(model, tmp_path, capsys, verb):
    d, m, held = model
    u = _users_folder(tmp_path)
    before = _tree(u)
    argv = {"synth": ["synth", str(m), "--text", "hello", "-o", str(u)],
            "manifold build": ["manifold", "build", str(held), "-o", str(u), "--quiet"],
            "manifold report": ["manifold", "report", str(m), "--out", str(u)],
            "template": ["template", str(tmp_path / "no-take"), "-o", str(u)]}[verb]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(u) in err and "--overwrite" in err
    assert _tree(u) == before and sorted(p.name for p in tmp_path.iterdir()) == ["U"]
    if verb in ("synth", "manifold report"):
        # --overwrite writes beside the user's files but never over one: the look-alike is refused
        assert main(argv + ["--overwrite"]) == 1
        assert "move it away" in capsys.readouterr().err and _tree(u) == before
        for name in ("meta.json", "summary.json"):
            (u / name).rename(tmp_path / f"{name}.mine")
        assert main(argv + ["--overwrite"]) == 0
        capsys.readouterr()
        assert (u / "thesis.txt").read_text() == "years of work" and (u / "sub").is_dir()
        assert (u / "model.json").read_text() == "{}"


@pytest.mark.slow
def test_a_report_rerun_replaces_the_earlier_report(model, tmp_path, capsys):
    _, m, _ = model
    out = tmp_path / "report"
    assert main(["manifold", "report", str(m), "--out", str(out)]) == 0
    (out / "scree.png").unlink()  # a report missing a figure is still lipcap's own to replace
    assert main(["manifold", "report", str(m), "--out", str(out)]) == 0
    assert (out / "scree.png").is_file()
    (out / "my-notes.txt").write_text("mine")  # a report the user added to is not
    capsys.readouterr()
    assert main(["manifold", "report", str(m), "--out", str(out)]) == 1
    assert "my-notes.txt" in capsys.readouterr().err and (out / "my-notes.txt").read_text() == "mine"


def _model_with_sources(m, dst, paths):
    """A copy of model ``m`` whose ``model.json`` records the training sequences as ``paths``."""
    import shutil

    shutil.copytree(m, dst)
    meta = json.loads((dst / "model.json").read_text())
    meta["sources"] = [{**r, "path": p} for r, p in zip(meta["sources"], paths)]
    (dst / "model.json").write_text(json.dumps(meta))
    return dst


def test_fit_records_the_training_sequence_by_absolute_path_and_synth_runs_from_elsewhere(tmp_path, monkeypatch):
    mm = pytest.importorskip("manifold.model")
    make_talker(tmp_path / "SP", seed=13, n_sentences=8)
    monkeypatch.chdir(tmp_path)
    mm.ManifoldModel(mm.ManifoldOptions().with_values({"pca.n_components": 6, "states.n_states": 20})).fit("SP").save(tmp_path / "m")
    recorded = json.loads((tmp_path / "m" / "model.json").read_text())["sources"]
    assert [r["path"] for r in recorded] == [str((tmp_path / "SP").resolve())]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["synth", str(tmp_path / "m"), "--text", "a bit", "-o", "o1"]) == 0
    assert "b" in [p.label for p in MeshSequence(elsewhere / "o1").phones(MeshSequence(elsewhere / "o1").sentences[0].id)]


@pytest.mark.parametrize("recorded", ["absolute", "relative", "damaged"])
def test_the_recorded_training_sequence_is_provenance_never_read(model, tmp_path, monkeypatch, recorded):
    import shutil

    d, m, _ = model
    if recorded == "damaged":
        damaged = shutil.copytree(d / "train", tmp_path / "train")
        (damaged / "sentences.json").write_text("[{")
        path = str(damaged)
    else:
        path = str(tmp_path / "SP") if recorded == "absolute" else "SP"  # a sequence that is not there
    moved = _model_with_sources(m, tmp_path / "m", [path])
    monkeypatch.chdir(tmp_path)
    assert main(["synth", str(moved), "--text", "a bit", "-o", str(tmp_path / "o")]) == 0
    assert main(["synth", str(m), "--text", "a bit", "-o", str(tmp_path / "ref")]) == 0
    np.testing.assert_array_equal(MeshSequence(tmp_path / "o").vertices, MeshSequence(tmp_path / "ref").vertices)


def test_any_recorded_source_path_loads(model, tmp_path):
    from hypothesis import HealthCheck, given, settings, strategies as st

    from synthesis.space import load_space

    d, m, _ = model
    copy = _model_with_sources(m, tmp_path / "m", [str(d / "train")])
    meta = json.loads((copy / "model.json").read_text())
    paths = st.one_of(st.text(max_size=40), st.sampled_from(["train", "../train", "", ".", "/", "model.json", "\x00"]),
                      st.builds(lambda t: str(d / t), st.text(max_size=12)))

    @settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(paths)
    def check(p):
        meta["sources"][0]["path"] = p
        (copy / "model.json").write_text(json.dumps(meta))
        assert load_space(copy).training_phones  # provenance only: whatever it says, the model loads

    check()


def test_evaluation_on_a_pool_and_on_dask_gives_the_serial_figures(model):
    """One held-out sentence per task: the report is evaluate_heldout's in one process, key for key."""
    pytest.importorskip("distributed")
    from lipcap.executor import parse_spec, use_executor
    from synthesis.evaluate import evaluate_heldout, evaluate_model, phone_label_method
    from synthesis.space import load_space
    from synthesis.synth import EXTRA_METHODS, METHODS, Synthesiser

    _, m, held = model
    synth = Synthesiser().fit(load_space(m))
    serial = evaluate_heldout(synth, MeshSequence(held), methods=METHODS + EXTRA_METHODS, progress=False,
                              extra_methods=[("phones", phone_label_method(synth))])
    pooled = evaluate_model(m, held, jobs=2, progress=False)
    with use_executor(parse_spec("dask-local:2")):
        dask = evaluate_model(m, held, progress=False)
    assert len(serial["default"]["sentences"]) == 3
    # the same figures; a worker's BLAS on one thread sums in another order, so equal to rounding
    _same_figures(pooled, serial)
    _same_figures(dask, serial)


def _same_figures(a, b):
    if isinstance(b, dict):
        assert isinstance(a, dict) and list(a) == list(b)
        for k in b:
            _same_figures(a[k], b[k])
    elif isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-12)
    else:
        assert a == b
