"""The take workspace: one module names a take's paths, and the chain runs on a take without its truth.

A rendered take (320 x 256, one frame) keeps its true calibration under
``truth/``; the stages read ``TAKE/rig.yaml`` or ``--rig``. Here the true rig
is copied out (standing in for ``lipcap calibrate``'s), the template is made,
and ``truth/`` is moved out of the take before reconstruct and register run:
they succeed, so they read no truth, and their surfaces are judged against
the moved truth.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from capture.reconstruct import surface_errors
from fuzzing import examples
from lipcap.board import BoardSpec, parse_board, read_board_file
from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence
from lipcap.resume import content_key
from lipcap.rigfile import Rig, read_rig, write_rig
from lipcap.take import BoardSession, Take, frame_file, frame_name, is_frame_name
from registration.bench import registration_errors
from sample_rigs.template import template_from_truth as template_for_take
from sample_rigs.rig import default_rig

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("capture", "registration", "lipcap", "sample_rigs", "viewer", "manifold", "synthesis")


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    root = tmp_path_factory.mktemp("workspace")
    take = root / "take"
    assert main(["rig", "render", "--seconds", str(1 / 60), "--width", "320", "--height", "256", "--seed", "7",
                 "--jobs", "1", "--out", str(take)]) == 0
    rig = root / "calibration" / "rig.yaml"
    rig.parent.mkdir()
    shutil.copy2(take / "truth" / "rig.yaml", rig)
    tpl = template_for_take(take, root / "template")  # from the truth, before it goes
    truth = root / "truth_moved"
    os.rename(take / "truth", truth)
    return {"root": root, "take": take, "rig": rig, "template": tpl, "truth": truth}


@pytest.fixture(scope="module")
def reconstructed(chain):
    assert main(["reconstruct", str(chain["take"]), "--rig", str(chain["rig"]), "--jobs", "1"]) == 0
    return chain


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


# -- the module's names --------------------------------------------------------------------------
def test_frame_names_are_six_digit_zero_padded_and_exact():
    assert frame_name(12) == "000012" and frame_name(1234567) == "1234567"
    assert frame_file(3, ".ply") == "000003.ply" and frame_file(3, ".obj", stem="frame_") == "frame_000003.obj"
    assert is_frame_name("000012") and not is_frame_name("12") and not is_frame_name("0000012")
    assert not is_frame_name("00001a") and not is_frame_name("")
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="frame"):
            frame_name(bad)


def test_take_paths_are_the_documented_layout():
    t = Take("/x/TAKE")
    assert t.rig_path == Path("/x/TAKE/rig.yaml") and t.truth.rig == Path("/x/TAKE/truth/rig.yaml")
    assert t.image("left_ir0", 7) == Path("/x/TAKE/images/left_ir0/000007.png")
    assert t.surface(7) == Path("/x/TAKE/surfaces/000007.ply")
    assert t.surface_record(7) == Path("/x/TAKE/surfaces/000007.json")
    assert t.quality() == Path("/x/TAKE/surfaces/quality.json")
    assert t.surface(7, "/elsewhere/s") == Path("/elsewhere/s/000007.ply")
    assert t.registered() == Path("/x/TAKE/registered") and t.registered_work() == Path("/x/TAKE/registered.work")
    assert t.registered_work("/o/seq") == Path("/o/seq.work")
    assert t.phones("s1") == Path("/x/TAKE/phones/s1.phn") and t.work == Path("/x/TAKE/.work")
    assert t.truth.depth("left_ir0", 7) == Path("/x/TAKE/truth/depth/left_ir0/000007.npy")
    assert BoardSession("/b").board_txt == Path("/b/board.txt") and BoardSession("/b").truth.rig == Path("/b/truth/rig.yaml")
    with pytest.raises(TypeError, match="root"):
        Take(3)


def test_only_lipcap_take_formats_frame_file_names():
    hits = []
    for pkg in PACKAGES:
        for p in sorted((REPO / pkg).rglob("*.py")):
            if p.relative_to(REPO).as_posix() == "lipcap/take.py":
                continue
            hits += [f"{p.relative_to(REPO)}:{i}" for i, ln in enumerate(p.read_text().splitlines(), 1) if "06d}" in ln]
    assert hits == []


# -- the chain without truth ---------------------------------------------------------------------
def test_a_rendered_take_keeps_its_true_rig_under_truth_only(chain):
    assert not (chain["take"] / "rig.yaml").exists() and not (chain["take"] / "truth").exists()
    assert read_rig(chain["truth"] / "rig.yaml").names == read_rig(chain["rig"]).names


def test_reconstruct_with_rig_reads_no_truth_and_matches_the_moved_truth(reconstructed):
    take, truth = reconstructed["take"], reconstructed["truth"]
    seq = MeshSequence(truth / "mesh")
    for f in (0,):
        s = surface_errors(take / "surfaces" / f"{f:06d}.ply", np.asarray(seq.vertices[f]), seq.faces)
        assert s["surface_rms_mm"] <= 1.2  # the floor of test_reconstruct_take at this size
        rec = json.loads((take / "surfaces" / f"{f:06d}.json").read_text())
        assert rec["key"]["inputs"]["rig"] == content_key(reconstructed["rig"])
        assert Path(rec["rig"]).resolve() == reconstructed["rig"].resolve()
    q = json.loads((take / "surfaces" / "quality.json").read_text())
    assert Path(q["rig"]).resolve() == reconstructed["rig"].resolve()


def test_register_with_rig_reads_no_truth(reconstructed, capsys):
    take, truth = reconstructed["take"], reconstructed["truth"]
    assert main(["register", str(take), "--template", str(reconstructed["template"]), "--rig",
                 str(reconstructed["rig"]), "--jobs", "1"]) == 0
    reg = MeshSequence(take / "registered")
    tru = MeshSequence(truth / "mesh")
    assert reg.n_frames == 1 and np.array_equal(reg.faces, tru.faces)
    errs = registration_errors(take / "registered", truth / "mesh", [0])
    rest = np.asarray(MeshSequence(reconstructed["template"] / "mesh").vertices[0], np.float64)
    skin = tru.group("skin")
    unreg = np.sqrt(np.mean(np.linalg.norm(np.asarray(tru.vertices)[:1][:, skin] - rest[skin], axis=2) ** 2))
    assert errs["rms_vertex_error_mm"] < 0.5 * unreg


def test_a_copy_of_the_rig_keeps_the_frames_and_a_changed_rig_redoes_them(reconstructed, tmp_path, capsys):
    take = tmp_path / "take"
    shutil.copytree(reconstructed["take"], take)  # modification times kept: the frames resume
    copy = tmp_path / "same.yaml"
    shutil.copy(reconstructed["rig"], copy)
    fast = ["--json", "--jobs", "1"]
    assert main(["reconstruct", str(take), "--rig", str(copy), *fast]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["reused"] == 1 and s["redone"] == {}
    rig = read_rig(copy)
    cam = rig[rig.pairs[0][1]]
    cam.t = cam.t + np.array([0.3, 0.0, 0.0])  # the baseline of the left pair 0.3 mm longer
    write_rig(copy, rig)
    assert main(["reconstruct", str(take), "--rig", str(copy), *fast]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["redone"] == {"inputs": 1} and s["reused"] == 0


def test_a_take_with_no_rig_is_a_one_line_error_saying_what_to_do(chain, capsys):
    take = chain["take"]
    assert main(["reconstruct", str(take)]) == 1
    msg = _one_line_error(capsys)
    assert f"{take}: no rig.yaml; calibrate the rig (lipcap calibrate ... -o RIG.yaml)" in msg
    assert "--rig RIG.yaml" in msg and str(take / "rig.yaml") in msg
    assert main(["register", str(take), "--template", str(chain["template"])]) == 1
    assert f"{take}: no rig.yaml" in _one_line_error(capsys)
    missing = chain["root"] / "nowhere.yaml"
    assert main(["reconstruct", str(take), "--rig", str(missing)]) == 1
    assert f"{missing}: no such rig file" in _one_line_error(capsys)


def test_a_rig_of_other_image_sizes_is_refused_naming_the_rig_file_and_camera(reconstructed, tmp_path, capsys):
    other = tmp_path / "other.yaml"
    write_rig(other, default_rig(640, 512, seed=7)[0])  # the same cameras, twice the size
    take = reconstructed["take"]
    assert main(["reconstruct", str(take), "--rig", str(other)]) == 1
    msg = _one_line_error(capsys)
    assert msg.startswith(f"lipcap: error: {other}: camera 'left_ir0' is 640x512 in the rig but its images are 320x256")
    assert main(["register", str(take), "--template", str(reconstructed["template"]), "--rig", str(other)]) == 1
    msg = _one_line_error(capsys)
    assert f"{other}: camera 'left_colour' is 480x384 in the rig but its images are 240x192" in msg


def test_a_rig_of_other_camera_names_is_refused_naming_the_rig_file_and_camera(chain, tmp_path, capsys):
    rig = read_rig(chain["rig"])
    renamed = {("right_ir9" if n == "right_ir1" else n): c for n, c in rig.cameras.items()}
    for n, c in renamed.items():
        c.name = n
    other = tmp_path / "renamed.yaml"
    write_rig(other, Rig(renamed, [("left_ir0", "left_ir1"), ("right_ir0", "right_ir9")]))
    assert main(["reconstruct", str(chain["take"]), "--rig", str(other)]) == 1
    msg = _one_line_error(capsys)
    assert f"{other}: camera 'right_ir9' has no folder or video in {chain['take'] / 'images'}" in msg


# -- board.txt -----------------------------------------------------------------------------------
BOARD = "charuco:9x7:17:12:DICT_4X4_50"


def test_board_txt_is_the_rendered_board_and_calibrates_as_the_spec(tmp_path, capsys):
    from sample_rigs.boards import render_board_session

    full = default_rig(640, 512)[0]
    pair = ("left_ir0", "left_ir1")
    session = render_board_session(tmp_path / "s", views=6, board=BOARD, width=640, height=512, supersample=1,
                                   jobs=1, progress=False, rig=Rig({n: full[n] for n in pair}, [pair]))
    board_txt = session / "board.txt"
    assert read_board_file(board_txt) == parse_board(BOARD) == BoardSpec("charuco", 9, 7, 17.0, 12.0, "DICT_4X4_50")
    assert (session / "truth" / "rig.yaml").is_file() and not (session / "rig.yaml").exists()
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    assert main(["calibrate", str(session / "images"), "--board", f"@{board_txt}", "-o", str(a), "--jobs", "1"]) == 0
    assert main(["calibrate", str(session / "images"), "--board", BOARD, "-o", str(b), "--jobs", "1"]) == 0
    ra, rb = read_rig(a), read_rig(b)
    assert ra.names == rb.names == list(pair)
    for n in pair:
        for k in ("K", "dist", "R", "t"):
            assert np.array_equal(getattr(ra[n], k), getattr(rb[n], k)), (n, k)
    capsys.readouterr()
    bad = tmp_path / "bad.txt"
    bad.write_text("charuco:9x7:17\n")
    assert main(["calibrate", str(session / "images"), "--board", f"@{bad}", "-o", str(tmp_path / "c.yaml")]) == 1
    assert f"{bad}: board 'charuco:9x7:17'" in _one_line_error(capsys)


@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.one_of(st.binary(max_size=200),
                      st.text(max_size=60).map(lambda s: s.encode("utf-8", "surrogatepass")),
                      st.sampled_from([BOARD, "chessboard:9x6:25", " charuco:11x8:15:11:DICT_5X5_100 \n"]).map(str.encode)))
def test_any_board_file_gives_a_board_or_a_one_line_error_naming_it(tmp_path, data):
    p = tmp_path / "board.txt"
    p.write_bytes(data)
    try:
        spec = read_board_file(p)
    except LipcapError as e:
        msg = str(e)
        assert msg.startswith(f"{p}: ") and "\n" not in msg
    else:
        assert spec == parse_board(data.decode("utf-8").strip())
        assert re.fullmatch(r"(charuco|chessboard):\d+x\d+:.*", str(spec))
