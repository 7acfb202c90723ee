"""``read_rig`` on malformed, implausible and foreign rig files.

The reader parses with PyYAML and checks every camera; OpenCV never reads a
rig file. Fuzzed inputs are read in a child process per batch
(``tests/rigfuzz.py``) so that a hang or a native abort fails the test
instead of ending the test run.
"""

import functools
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from fuzzing import examples  # noqa: E402

import rigfuzz
from lipcap import LipcapError
from lipcap.rigfile import MAX_RIG_BYTES, MAX_RIG_VALUES, Camera, Rig, read_rig, write_rig

REPO = Path(__file__).resolve().parent.parent


def _rig(n=3):
    rng = np.random.default_rng(0)
    rig = Rig()
    for i, kind in zip(range(n), ["ir", "ir", "colour"]):
        R, _ = cv2.Rodrigues(rng.normal(size=3) * 0.2)
        rig.cameras[f"cam{i}"] = Camera(f"cam{i}", [[1500, 0, 640.3], [0, 1501, 500.7], [0, 0, 1]],
                                        rng.normal(size=5) * 0.01, R, rng.normal(size=3) * 100, (1280, 1024), kind)
    rig.pairs = [("cam0", "cam1")]
    return rig


@pytest.fixture
def rig_text(tmp_path):
    """The text ``write_rig`` writes for a three-camera rig."""
    write_rig(tmp_path / "written.yaml", _rig())
    return (tmp_path / "written.yaml").read_text()


def _matrix(text, cam, key):
    """(start, end) of the ``key`` matrix block of camera ``cam`` in ``text``."""
    start = text.index(f"\n   {key}: ", text.index(f"\n{cam}:\n"))
    end = text.index("\n   ", text.index("data: [", start))
    while text[end + 4] == " ":  # data continued on more lines
        end = text.index("\n", end + 1)
    return start, end


def _set_matrix(text, cam, key, values, rows, cols):
    start, end = _matrix(text, cam, key)
    block = (f"\n   {key}: !!opencv-matrix\n      rows: {rows}\n      cols: {cols}\n      dt: d\n"
             f"      data: [ {', '.join(values)} ]")
    return text[:start] + block + text[end:]


def _refused(tmp_path, text, *fragments):
    """Read ``text`` as rig.yaml; the one-line LipcapError names the file and every fragment."""
    p = tmp_path / "rig.yaml"
    p.write_text(text)
    with pytest.raises(LipcapError) as e:
        read_rig(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg, msg
    for f in fragments:
        assert f in msg, msg
    return msg


# --- the defects -----------------------------------------------------------

def test_k_without_cols_is_a_one_line_error_naming_camera_and_key(tmp_path, rig_text):
    start, _ = _matrix(rig_text, "cam1", "K")
    cut = rig_text[:start] + rig_text[start:].replace("      cols: 3\n", "", 1)
    msg = _refused(tmp_path, cut, "camera 'cam1'", "K", "cols")
    assert "line" in msg


def test_k_without_cols_is_a_one_line_cli_error_not_an_abort(tmp_path, rig_text):
    take = tmp_path / "take"
    (take / "images").mkdir(parents=True)
    start, _ = _matrix(rig_text, "cam0", "K")
    (take / "rig.yaml").write_text(rig_text[:start] + rig_text[start:].replace("      cols: 3\n", "", 1))
    code = "import sys; from lipcap.cli import main; sys.exit(main())"
    r = subprocess.run([sys.executable, "-c", code, "reconstruct", str(take)], capture_output=True, text=True,
                       cwd=REPO, timeout=60, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "rig.yaml" in lines[0] and "'cam0'" in lines[0] and "Traceback" not in r.stderr
    assert (take / "rig.yaml").is_file()


@pytest.mark.parametrize("key", ["K", "t", "dist"])
@pytest.mark.parametrize("spelling", [".Nan", ".Inf", "-.Inf", "nan", "-inf", "1e999"])
def test_non_finite_values_are_refused_naming_camera_and_key(tmp_path, rig_text, key, spelling):
    start, end = _matrix(rig_text, "cam2", key)
    block = rig_text[start:end]
    first = block[block.index("data: [ ") + 8:].split(",")[0]
    bad = rig_text[:start] + block.replace("data: [ " + first, "data: [ " + spelling, 1) + rig_text[end:]
    _refused(tmp_path, bad, "camera 'cam2'", f"{key} holds", "finite")


@pytest.mark.parametrize("R, what", [
    (np.diag([1.0, 1.0, 1.01]), "not a rotation"),                    # scaled
    (np.array([[1, 0.01, 0], [0, 1, 0], [0, 0, 1.0]]), "not a rotation"),  # sheared
    (np.diag([1.0, 1.0, -1.0]), "determinant -1"),                   # a reflection
    (-np.eye(3), "determinant -1"),
])
def test_a_matrix_that_is_not_a_rotation_is_refused(tmp_path, R, what):
    rig = _rig()
    c = rig["cam1"]
    rig.cameras["cam1"] = Camera(c.name, c.K, c.dist, R, c.t, c.size, c.kind)
    write_rig(tmp_path / "w.yaml", rig)
    _refused(tmp_path, (tmp_path / "w.yaml").read_text(), "camera 'cam1'", "R", what)


def test_a_rotation_within_the_tolerance_is_accepted_as_the_nearest_rotation(tmp_path):
    rig = _rig()
    c = rig["cam1"]
    rig.cameras["cam1"] = Camera(c.name, c.K, c.dist, c.R * (1 + 2e-7), c.t, c.size, c.kind)
    write_rig(tmp_path / "rig.yaml", rig)
    R = read_rig(tmp_path / "rig.yaml")["cam1"].R
    np.testing.assert_allclose(R, c.R, atol=1e-12)  # the scale is gone: the exact rotation it came from
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)


def test_a_rotation_written_with_six_decimals_is_accepted_and_made_exact(tmp_path, rig_text):
    rng = np.random.default_rng(3)
    worst, tried = 0.0, 0
    for i in range(200):  # rotations whose 6-decimal rounding is furthest from orthonormal
        R, _ = cv2.Rodrigues(rng.normal(size=3))
        R6 = np.round(R, 6)
        off = np.abs(R6.T @ R6 - np.eye(3)).max()
        if off > worst:
            worst, truth, rounded = off, R, R6
    assert worst > 1e-6  # the tolerance before refused it
    p = tmp_path / "rig.yaml"
    p.write_text(_set_matrix(rig_text, "cam0", "R", [f"{v:.6f}" for v in rounded.ravel()], 3, 3))
    R = read_rig(p)["cam0"].R
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1, abs=1e-14)
    np.testing.assert_allclose(R, truth, atol=2e-6)


@pytest.mark.parametrize("field", ["size_w", "size_h", "K", "t", "dist", "rows", "cols"])
@pytest.mark.parametrize("big", ["9" * 400, "-" + "9" * 400, "1e308", "-1.7e308", "9" * 5000])
def test_a_huge_number_anywhere_is_a_one_line_error(tmp_path, rig_text, field, big):
    if field == "size_w":
        bad = rig_text.replace("size: [ 1280, 1024 ]", f"size: [ {big}, 512 ]", 1)
    elif field == "size_h":
        bad = rig_text.replace("size: [ 1280, 1024 ]", f"size: [ 640, {big} ]", 1)
    elif field in ("rows", "cols"):
        start, end = _matrix(rig_text, "cam0", "t")
        bad = rig_text[:start] + rig_text[start:end].replace(f"{field}: ", f"{field}: {big} #", 1) + rig_text[end:]
    else:
        start, end = _matrix(rig_text, "cam0", field)
        block = rig_text[start:end]
        first = block[block.index("data: [ ") + 8:].split(",")[0]
        bad = rig_text[:start] + block.replace("data: [ " + first, "data: [ " + big, 1) + rig_text[end:]
    # beyond Python's 4300 digits the parser refuses it, by line; otherwise the camera's check does
    msg = _refused(tmp_path, bad, "line", *(["camera 'cam0'"] if len(big) < 4300 else []))
    assert len(msg) < 400, msg


@pytest.mark.parametrize("edit", [("kind: ir", "kind: " + "9" * 400, 1), ("   - cam1\n", "   - " + "9" * 400 + "\n", 1)])
def test_a_huge_number_where_a_name_belongs_is_a_short_one_line_error(tmp_path, rig_text, edit):
    msg = _refused(tmp_path, rig_text.replace(*edit))
    assert len(msg) < 300 and "..." in msg, msg


def test_a_huge_image_size_is_a_one_line_cli_error(tmp_path, rig_text):
    take = tmp_path / "take"
    (take / "images").mkdir(parents=True)
    (take / "rig.yaml").write_text(rig_text.replace("size: [ 1280, 1024 ]", f"size: [ {'9' * 400}, 512 ]", 1))
    code = "import sys; from lipcap.cli import main; sys.exit(main())"
    r = subprocess.run([sys.executable, "-c", code, "reconstruct", str(take)], capture_output=True, text=True,
                       cwd=REPO, timeout=60, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "rig.yaml" in lines[0] and "size" in lines[0] and "Traceback" not in r.stderr


@pytest.mark.parametrize("n", [8, 12, 14])
def test_dist_with_nonzero_higher_terms_is_refused_naming_the_model(tmp_path, rig_text, n):
    values = ["0.01", "0.02", "0.001", "-0.002", "0.03"] + ["0"] * (n - 5)
    values[n - 1] = "1e-4"
    msg = _refused(tmp_path, _set_matrix(rig_text, "cam2", "dist", values, 1, n), "camera 'cam2'", "dist",
                   "k1 k2 p1 p2 k3", "not all zero")
    assert f"{n} terms" in msg


@pytest.mark.parametrize("n", [8, 12, 14])
def test_dist_with_zero_higher_terms_keeps_its_five(tmp_path, rig_text, n):
    values = ["0.01", "0.02", "0.001", "-0.002", "0.03"] + ["0.", "-0", "0e0", "0"] * 3
    p = tmp_path / "rig.yaml"
    p.write_text(_set_matrix(rig_text, "cam2", "dist", values[:n], 1, n))
    np.testing.assert_array_equal(read_rig(p)["cam2"].dist, [0.01, 0.02, 0.001, -0.002, 0.03])


@pytest.mark.parametrize("fx, fy", [(-1500, 1501), (1500, -1501), (0, 1501), (-1500, -1501)])
def test_a_focal_length_that_is_not_positive_is_refused(tmp_path, rig_text, fx, fy):
    K = [str(fx), "0", "640.3", "0", str(fy), "500.7", "0", "0", "1"]
    _refused(tmp_path, _set_matrix(rig_text, "cam0", "K", K, 3, 3), "camera 'cam0'", "focal", "positive")


@pytest.mark.parametrize("K", [
    ["1500", "0", "640", "3", "1501", "500", "0", "0", "1"],  # lower-left not zero
    ["1500", "0", "640", "0", "1501", "500", "0", "0", "2"],  # last row not [0, 0, 1]
    ["1500", "0", "640", "0", "1501", "500", "0.1", "0", "1"],
])
def test_k_that_is_not_a_camera_matrix_is_refused(tmp_path, rig_text, K):
    _refused(tmp_path, _set_matrix(rig_text, "cam0", "K", K, 3, 3), "camera 'cam0'", "K is not laid out")


def test_a_listed_camera_without_its_node_is_refused(tmp_path, rig_text):
    _refused(tmp_path, rig_text.replace("\ncam1:\n", "\ncamX:\n"), "camera 'cam1'", "no node")


@pytest.mark.parametrize("size", ["[ 0, 1024 ]", "[ 1280, -1024 ]", "[ -1, -1 ]", "[ 1280.5, 1024 ]",
                                  "[ 1280 ]", "[ 1280, 1024, 3 ]", "[ 1280, big ]", "[ 100000, 1024 ]", "1280"])
def test_an_image_size_that_is_not_two_positive_integers_is_refused(tmp_path, rig_text, size):
    bad = rig_text.replace("size: [ 1280, 1024 ]", f"size: {size}", 1)
    _refused(tmp_path, bad, "camera 'cam0'", "size")


@pytest.mark.parametrize("edit, fragments", [
    (("kind: colour", "kind: rgb"), ("camera 'cam2'", "kind 'rgb'")),
    (("   - cam1\n", "   - cam1\n   - cam1\n", 1), ("'cam1'", "listed twice")),
    (("pairs:\n   - cam0\n   - cam1", "pairs:\n   - cam0\n   - cam7"), ("pair (cam0, cam7)",)),
    (("pairs:\n   - cam0\n   - cam1", "pairs:\n   - cam0\n   - cam0"), ("pair (cam0, cam0)", "itself")),
    (("pairs:\n   - cam0\n   - cam1", "pairs:\n   - cam0"), ("odd number",)),
    (("cameras:", "kameras:"), ("no 'cameras'",)),
    (("dt: d", "dt: q", 1), ("camera 'cam0'", "K", "dt 'q'")),
    (("dt: d", "dt: 3d", 1), ("camera 'cam0'", "K", "27")),
    (("rows: 3", "rows: 2", 1), ("camera 'cam0'", "K", "9 data values")),
    (("!!opencv-matrix", "!!python/object:os.system", 1), ("unknown tag",)),
    (("kind: ir", "kind: ir\n   kind: colour", 1), ("duplicate key 'kind'",)),
])
def test_other_malformed_fields_are_refused(tmp_path, rig_text, edit, fragments):
    _refused(tmp_path, rig_text.replace(*edit), *fragments)


@pytest.mark.parametrize("n", [3, 6, 9])
def test_dist_with_a_count_opencv_has_no_model_for_is_refused(tmp_path, rig_text, n):
    _refused(tmp_path, _set_matrix(rig_text, "cam1", "dist", ["0.01"] * n, 1, n), "camera 'cam1'", "dist",
             "4 or 5 or 8 or 12 or 14")


def test_aliases_are_refused(tmp_path, rig_text):
    bomb = "a: &a [0, 0, 0, 0, 0, 0, 0, 0]\n" + "".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n" for p, c in zip("abcdefgh", "bcdefghi"))
    _refused(tmp_path, rig_text + bomb, "aliases")


def test_deep_nesting_is_refused(tmp_path, rig_text):
    _refused(tmp_path, rig_text + "x: " + "[" * 5000 + "]" * 5000 + "\n", "nested")


def test_a_file_over_the_size_limit_is_refused_and_kept(tmp_path, rig_text):
    p = tmp_path / "rig.yaml"
    p.write_text(rig_text + "#" * MAX_RIG_BYTES + "\n")
    with pytest.raises(LipcapError, match="too large for a rig file") as e:
        read_rig(p)
    assert str(p) in str(e.value) and p.stat().st_size > MAX_RIG_BYTES


def test_a_file_of_too_many_values_is_refused_quickly(tmp_path, rig_text):
    many = rig_text + "x: [" + "0," * MAX_RIG_VALUES + "]\n"
    assert len(many.encode()) < MAX_RIG_BYTES
    t0 = time.perf_counter()
    _refused(tmp_path, many, f"more than {MAX_RIG_VALUES} values")
    assert time.perf_counter() - t0 < 10


def test_text_that_is_not_utf8_or_not_yaml_is_refused(tmp_path, rig_text):
    p = tmp_path / "rig.yaml"
    p.write_bytes(rig_text.encode()[:300] + b"\xff\xfe" + rig_text.encode()[300:])
    with pytest.raises(LipcapError, match="not UTF-8") as e:
        read_rig(p)
    assert str(p) in str(e.value)
    _refused(tmp_path, rig_text.replace("kind: ir", "kind: i\x01r", 1), "line 36", "not allowed")
    _refused(tmp_path, "", "empty")
    _refused(tmp_path, "- just\n- a list\n", "not a mapping")


# --- what is accepted --------------------------------------------------------

def test_a_rig_written_by_write_rig_reads_back_exactly_and_as_opencv_reads_it(tmp_path):
    rig = _rig()
    write_rig(tmp_path / "rig.yaml", rig)
    back = read_rig(tmp_path / "rig.yaml")
    assert back.names == rig.names and back.pairs == rig.pairs
    fs = cv2.FileStorage(str(tmp_path / "rig.yaml"), cv2.FILE_STORAGE_READ)  # a file we wrote: safe
    for n, c in rig.cameras.items():
        b = back[n]
        for k in ("K", "dist", "t"):
            np.testing.assert_array_equal(getattr(b, k), getattr(c, k))
        np.testing.assert_allclose(b.R, c.R, atol=1e-15)  # made an exact rotation
        assert b.size == c.size and b.kind == c.kind
        np.testing.assert_array_equal(fs.getNode(n).getNode("K").mat(), b.K)
        np.testing.assert_array_equal(fs.getNode(n).getNode("dist").mat().ravel(), b.dist)
    fs.release()


FOREIGN = """%YAML:1.0
---
# written by another calibration tool
cameras: [ "left", right ]
left:
   K: !!opencv-matrix
      rows: 3
      cols: 3
      dt: f
      data: [ 1.2e+03, 0., 6.403e+02, 0., 1200.5,
          5.12e+02,
          0., 0., 1. ]
   dist: !!opencv-matrix
      rows: 4
      cols: 1
      dt: d
      data: [ -1e-01, 1.5e-2, 0, 0. ]
   R: !!opencv-matrix
      rows: 3
      cols: 3
      dt: d
      data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]
   t: !!opencv-matrix
      rows: 1
      cols: 3
      dt: d
      data: [ 0., 0., 0. ]
   size: [1280,1024]
right:
   K: !!opencv-matrix { rows: 3, cols: 3, dt: d, data: [ 1210., 0., 650., 0., 1211., 500., 0., 0., 1. ] }
   dist: !!opencv-matrix
      rows: 1
      cols: 8
      dt: d
      data: [ 0.01, 0.02, 0.001, -0.002, 0.03, 0., 0, -0. ]
   R: !!opencv-matrix
      rows: 3
      cols: 3
      dt: d
      data: [ 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0 ]
   t: !!opencv-matrix
      rows: 3
      cols: 1
      dt: d
      data: [ -120.5, 0., 1e-300 ]
   size:
      - 1280
      - 1024
   kind: "colour"
pairs:
   - left
   - right
"""


@pytest.mark.parametrize("header", ["%YAML:1.0\n---\n", "%YAML:1.0\n", "%YAML 1.0\n---\n", "%YAML 1.2\n---\n",
                                    "---\n", "", "\ufeff%YAML:1.0\n---\n"])
def test_files_other_tools_write_are_accepted_as_opencv_reads_them(tmp_path, header):
    p = tmp_path / "rig.yaml"
    p.write_text(header + FOREIGN.split("---\n", 1)[1].replace("\n", "\r\n" if "1.2" in header else "\n"))
    rig = read_rig(p)
    assert rig.names == ["left", "right"] and rig.pairs == [("left", "right")]
    left, right = rig["left"], rig["right"]
    assert left.kind == "ir" and right.kind == "colour" and left.size == right.size == (1280, 1024)
    np.testing.assert_array_equal(left.dist, [-0.1, 0.015, 0, 0, 0])
    np.testing.assert_array_equal(right.dist, [0.01, 0.02, 0.001, -0.002, 0.03])  # the 5-term model
    np.testing.assert_array_equal(right.t, [-120.5, 0, 1e-300])
    # the values OpenCV itself reads from this (well-formed) file: dt f rounded to float32
    (tmp_path / "ok.yaml").write_text(FOREIGN)
    fs = cv2.FileStorage(str(tmp_path / "ok.yaml"), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(fs.getNode("left").getNode("K").mat(), left.K)
    np.testing.assert_array_equal(fs.getNode("right").getNode("K").mat(), right.K)
    np.testing.assert_allclose(fs.getNode("left").getNode("R").mat(), left.R, atol=1e-15)
    np.testing.assert_allclose(fs.getNode("right").getNode("R").mat(), right.R, atol=1e-15)
    fs.release()


def test_reading_never_calls_opencv(tmp_path, rig_text, monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("cv2.FileStorage called")

    monkeypatch.setattr(cv2, "FileStorage", refuse)
    p = tmp_path / "rig.yaml"
    p.write_text(rig_text)
    assert read_rig(p).names == ["cam0", "cam1", "cam2"]
    p.write_text(rig_text.replace("      cols: 3\n", "", 1))
    with pytest.raises(LipcapError):
        read_rig(p)


# --- fuzzing in a child process ----------------------------------------------

class _HypothesisPick:
    def __init__(self, draw):
        self.draw = draw

    def int(self, lo, hi):
        return self.draw(st.integers(lo, hi))

    def choice(self, seq):
        return self.draw(st.sampled_from(seq))

    def bytes(self, n):
        return self.draw(st.binary(min_size=n, max_size=n))


def _collect(strategy, n):
    """``n`` inputs drawn by hypothesis, to be read by one child process."""
    out = []

    @settings(max_examples=n, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def draw(x):
        out.append(x)

    draw()
    return out


def _assert_read_safely(inputs, tmp_path):
    paths = []
    for i, data in enumerate(inputs):
        p = tmp_path / f"in{i:04d}" / "rig.yaml"
        p.parent.mkdir()
        p.write_bytes(data)
        paths.append(p)
    b = rigfuzz.run_batch(paths, timeout=120)
    assert not b.crashed, f"{b.crashed} reading {inputs[b.culprit]!r}: {b.stderr}"
    bad = [(o, inputs[i]) for i, o in enumerate(b.outcomes) if o not in ("rig", "error")]
    assert not bad, bad[:3]
    return b.outcomes


@st.composite
def _mutated(draw):
    pick = _HypothesisPick(draw)
    return rigfuzz.mutate(pick.choice(_bases()), pick)


@st.composite
def _random_text(draw):
    # a seeded generator: drawing each of the many tokens through hypothesis would take seconds
    pick = rigfuzz.RandomPick(random.Random(draw(st.integers(0, 2**64))))
    return rigfuzz.yamlish(pick) if draw(st.booleans()) else rigfuzz.rig_like(pick)


@functools.cache
def _bases():
    return rigfuzz.base_rigs()


def test_mutated_rig_files_give_a_rig_or_a_lipcap_error(tmp_path):
    inputs = _collect(_mutated(), examples(500))
    outcomes = _assert_read_safely(inputs, tmp_path)
    assert len(outcomes) == len(inputs) and {"rig", "error"} <= set(outcomes)


def test_random_yaml_text_gives_a_rig_or_a_lipcap_error(tmp_path):
    inputs = _collect(_random_text(), examples(500))
    outcomes = _assert_read_safely(inputs, tmp_path)
    assert len(outcomes) == len(inputs) and {"rig", "error"} <= set(outcomes)


def test_the_fuzz_harness_reports_a_hang_and_an_abort(tmp_path):
    (tmp_path / "fake_reader.py").write_text(
        "import os, time\n"
        "def read(p):\n"
        "    s = open(p).read()\n"
        "    if s == 'abort': os.abort()\n"
        "    if s == 'hang': time.sleep(60)\n"
        "    if s == 'oops': raise KeyError(s)\n")
    paths = []
    for name in ("ok", "oops", "abort", "hang"):
        (tmp_path / name).write_text(name)
        paths.append(tmp_path / name)
    kw = dict(reader="fake_reader:read", extra_path=str(tmp_path))
    b = rigfuzz.run_batch(paths[:3], timeout=30, **kw)
    assert b.outcomes[:2] == ["rig", "other KeyError: 'oops'"] and b.crashed.startswith("exit") and b.culprit == 2
    b = rigfuzz.run_batch([paths[3], paths[0]], timeout=2, **kw)
    assert b.crashed == "hang" and b.culprit == 0 and b.outcomes == []
