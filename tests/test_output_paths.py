"""Outputs never replace what the user owns: folders checked before the work, single files proven or refused."""

from pathlib import Path

import numpy as np
import pytest

from lipcap.atomic import FILES, atomic_output, check_file_replaceable
from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.rigfile import read_rig, write_rig


def test_register_refuses_a_users_output_folder_before_any_work(tmp_path, capsys):
    take = tmp_path / "take"
    take.mkdir()  # no rig, no surfaces: any work would fail differently
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["register", str(take), "--template", str(tmp_path / "t"), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "notes.txt" in err and "--overwrite" in err and len(err.strip().splitlines()) == 1
    assert (out / "notes.txt").read_text() == "mine"


def test_a_single_output_file_is_replaced_only_when_lipcap_wrote_it(tmp_path):
    p = tmp_path / "rig.yaml"
    p.write_text("# my hand-tuned rig\ncameras: []\n")
    with pytest.raises(LipcapError, match="rig.yaml.*overwrite=True"):
        check_file_replaceable(p)
    assert p.read_text().startswith("# my hand-tuned rig")
    p.unlink()
    with atomic_output(p) as tmp:
        tmp.write_text("one")
    assert (tmp_path / FILES).is_file()
    with atomic_output(p) as tmp:  # lipcap's own, unchanged: replaced
        tmp.write_text("two")
    assert p.read_text() == "two"
    p.write_text("tow")  # edited by the user (same size): theirs now
    with pytest.raises(LipcapError, match="rig.yaml"):
        with atomic_output(p) as tmp:
            raise AssertionError("the check comes before the work")
    with atomic_output(p, overwrite=True) as tmp:  # asked for by name
        tmp.write_text("three")
    assert p.read_text() == "three"


def test_calibrate_does_not_overwrite_a_users_rig_file(tmp_path, capsys):
    p = tmp_path / "myrig.yaml"
    p.write_text("# my hand-tuned rig\ncameras: []\n")
    before = p.read_text()
    (tmp_path / "boards").mkdir()
    assert main(["calibrate", str(tmp_path / "boards"), "--board", "charuco:11x8:15:11:DICT_5X5_100",
                 "-o", str(p)]) == 1
    err = capsys.readouterr().err
    assert "myrig.yaml" in err and "--overwrite" in err and p.read_text() == before


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_view_save_does_not_overwrite_a_users_file(tmp_path, capsys, suffix):
    from lipcap.meshseq import write_mesh_sequence

    seq = tmp_path / "seq"
    write_mesh_sequence(seq, np.zeros((2, 3, 3), np.float32), np.array([[0, 1, 2]]),
                        {"lips": [0], "inner_lips": [1], "upper_face": [2]})
    f = tmp_path / f"thesis{suffix}"
    f.write_text("my thesis")
    assert main(["view", str(seq), "--save", str(f)]) != 0
    err = capsys.readouterr().err
    assert f.name in err and "--overwrite" in err and f.read_text() == "my thesis"
