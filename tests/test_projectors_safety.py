"""``truth/projectors.yaml`` is read with the rig file's safe parser, and checked."""

import random

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import rigfuzz
from fuzzing import examples
from lipcap import LipcapError
from sample_rigs.rig import default_rig, read_projectors, write_projectors


@pytest.fixture
def written(tmp_path):
    """The text ``write_projectors`` writes for the default rig's projectors, and the projectors."""
    _, projectors = default_rig()
    write_projectors(tmp_path / "written.yaml", projectors)
    return (tmp_path / "written.yaml").read_text(), projectors


def _refused(tmp_path, text, *fragments):
    p = tmp_path / "projectors.yaml"
    p.write_text(text)
    with pytest.raises(LipcapError) as e:
        read_projectors(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg, msg
    for f in fragments:
        assert f in msg, msg
    return msg


def test_projectors_written_read_back_exactly(tmp_path, written):
    text, projectors = written
    p = tmp_path / "projectors.yaml"
    p.write_text(text)
    back = read_projectors(p)
    assert list(back) == list(projectors)
    for name, q in projectors.items():
        b = back[name]
        for k in ("K", "R", "t"):
            np.testing.assert_array_equal(getattr(b, k), getattr(q, k))
        assert (b.size, b.seed, b.dot_sigma_px, b.density, b.power, b.ref_distance_mm) == \
            (q.size, q.seed, q.dot_sigma_px, q.density, q.power, q.ref_distance_mm)


def test_reading_projectors_never_calls_opencv(tmp_path, written, monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("cv2.FileStorage called")

    monkeypatch.setattr(cv2, "FileStorage", refuse)
    p = tmp_path / "projectors.yaml"
    p.write_text(written[0])
    assert len(read_projectors(p)) == 2
    p.write_text(written[0].replace("      cols: 3\n", "", 1))  # the edit that aborts OpenCV's reader
    with pytest.raises(LipcapError):
        read_projectors(p)


@pytest.mark.parametrize("edit, fragments", [
    (("      cols: 3\n", "", 1), ("projector 'left_projector'", "K", "cols", "line")),
    (("size: [ ", "size: [ " + "9" * 400 + ", ", 1), ("projector 'left_projector'", "size")),
    (("seed: ", "seed: " + "9" * 400 + " #", 1), ("projector 'left_projector'", "seed")),
    (("density: ", "density: 1e308 #", 1), ("projector 'left_projector'", "density")),
    (("power: ", "power: .Nan #", 1), ("projector 'left_projector'", "power")),
    (("projectors:", "projektors:", 1), ("no 'projectors'",)),
    (("!!opencv-matrix", "!!python/object:os.system", 1), ("unknown tag",)),
    (("   - right_projector\n", "   - right_projector\n   - ghost\n", 1), ("projector 'ghost'", "no node")),
    (("\nleft_projector:\n", "\nleft_projector:\nleft_projector:\n", 1), ("duplicate key",)),
])
def test_malformed_projector_files_are_one_line_errors(tmp_path, written, edit, fragments):
    text = written[0]
    assert edit[0] in text
    _refused(tmp_path, text.replace(*edit), *fragments)


def test_a_missing_projector_file_is_a_one_line_error(tmp_path):
    with pytest.raises(LipcapError, match="projectors.yaml: file not found"):
        read_projectors(tmp_path / "projectors.yaml")


@settings(max_examples=examples(150), deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32), n_ops=st.integers(1, 3))
def test_mutated_projector_files_give_projectors_or_a_lipcap_error(tmp_path, written, seed, n_ops):
    p = tmp_path / "projectors.yaml"
    p.write_bytes(rigfuzz.mutate(written[0].encode(), rigfuzz.RandomPick(random.Random(seed)), n_ops))
    try:
        out = read_projectors(p)
    except LipcapError as e:
        assert "\n" not in str(e) and str(p) in str(e)
    else:
        assert all(np.isfinite(q.K).all() and q.size[0] >= 1 for q in out.values())
