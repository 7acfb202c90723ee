"""lipcap replaces only folders it can prove it wrote; nothing a user owns is deleted."""

import hashlib
import json
import os
import signal
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from fuzzing import examples  # noqa: E402

from lipcap.atomic import MANIFEST, atomic_dir, check_replaceable, make_temp_dir, replace_dir, sweep_stale_temps
from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence, write_mesh_sequence

FACES = np.array([[0, 1, 2]])
V = np.zeros((2, 3, 3), np.float32)


def _snapshot(folder: Path) -> dict:
    """Every file under ``folder`` (hidden ones too) and its bytes, read independently of lipcap."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            p = Path(root) / f
            out[p.relative_to(folder).as_posix()] = p.read_bytes()
    return out


def _user_folder(tmp_path) -> Path:
    u = tmp_path / "U"
    (u / "sub").mkdir(parents=True)
    (u / "thesis.txt").write_text("years of work")
    (u / "sub" / "data.csv").write_text("1,2,3")
    (u / "meta.json").write_text("{}")  # looks like a mesh sequence's file, but lipcap did not write it
    return u


def test_a_folder_holding_a_signature_file_is_not_replaced_from_the_command_line(tmp_path, capsys):
    u = _user_folder(tmp_path)
    before = _snapshot(u)
    rc = main(["rig", "speech", "--seconds", "0.5", "--vertices", "600", "--out", str(u), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert str(u) in err and "--overwrite" in err
    assert _snapshot(u) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["U"]  # no temporary folder left


def test_overwrite_writes_beside_the_users_files_and_replaces_none(tmp_path):
    u = _user_folder(tmp_path)
    before = _snapshot(u)
    with pytest.raises(LipcapError, match="refusing"):
        write_mesh_sequence(u, V, FACES, {})
    # the user's meta.json holds a name this output writes: refused before anything moves
    with pytest.raises(LipcapError, match="meta.json.*move it away"):
        write_mesh_sequence(u, V + 1, FACES, {}, overwrite=True)
    assert _snapshot(u) == before and sorted(p.name for p in tmp_path.iterdir()) == ["U"]
    (u / "meta.json").rename(tmp_path / "meta.json.mine")
    write_mesh_sequence(u, V + 1, FACES, {}, overwrite=True)
    assert (u / "thesis.txt").read_text() == "years of work"
    assert (u / "sub" / "data.csv").read_text() == "1,2,3"
    assert np.allclose(MeshSequence(u).vertices, 1.0)
    # the user's files stay unlisted: the folder is still not lipcap's to replace as a whole
    with pytest.raises(LipcapError, match="thesis.txt|data.csv"):
        check_replaceable(u, "mesh sequence")
    manifest = json.loads((u / MANIFEST).read_text())
    assert "thesis.txt" not in manifest["files"] and "sub/data.csv" not in manifest["files"]
    # a second overwrite replaces what lipcap wrote and removes what the new output lacks, nothing else
    write_mesh_sequence(u, V + 2, FACES, {}, overwrite=True, extras={"x": np.zeros(2)})
    write_mesh_sequence(u, V + 3, FACES, {}, overwrite=True)
    assert not (u / "extras" / "x.npy").exists()
    assert np.allclose(MeshSequence(u).vertices, 3.0)
    # a file lipcap once wrote but the user has since edited (even to the same size) is the user's now
    write_mesh_sequence(u, V, FACES, {}, overwrite=True, extras={"x": np.zeros(2)})
    x = u / "extras" / "x.npy"
    data = bytearray(x.read_bytes())
    data[-1] ^= 0xFF
    x.write_bytes(bytes(data))
    write_mesh_sequence(u, V, FACES, {}, overwrite=True)
    assert x.read_bytes() == bytes(data)
    with pytest.raises(LipcapError, match="x.npy"):
        write_mesh_sequence(u, V, FACES, {}, overwrite=True, extras={"x": np.zeros(2)})
    assert x.read_bytes() == bytes(data)
    # a user's file where the output makes a folder, or a forged manifest: refused, nothing moved
    (u / "extras").rename(tmp_path / "extras.mine")
    (u / "extras").write_text("mine")
    with pytest.raises(LipcapError, match="extras"):
        write_mesh_sequence(u, V, FACES, {}, overwrite=True, extras={"x": np.zeros(2)})
    assert (u / "extras").read_text() == "mine"


def test_an_edit_that_keeps_the_size_is_still_the_users(tmp_path):
    seq = tmp_path / "seq"
    write_mesh_sequence(seq, V, FACES, {}, sentences=None)
    p = seq / "sentences.json"
    text = p.read_text()
    p.write_text(text.replace('"s0"', '"s1"'))  # same size, new content and time
    with pytest.raises(LipcapError, match="sentences.json"):
        write_mesh_sequence(seq, V + 1, FACES, {})
    assert p.read_text() == text.replace('"s0"', '"s1"')


def test_a_folder_lipcap_wrote_is_replaced_and_its_manifest_lists_exactly_its_files(tmp_path):
    seq = tmp_path / "seq"
    write_mesh_sequence(seq, V, FACES, {}, extras={"x": np.zeros(2)})
    m = json.loads((seq / MANIFEST).read_text())
    listed = {k: v for k, v in m["files"].items()}
    on_disk = {k: [len(b), hashlib.blake2b(b, digest_size=16).hexdigest()] for k, b in _snapshot(seq).items() if k != MANIFEST}
    assert listed == on_disk and m["program"] == "lipcap" and m["artefact"] == "mesh sequence"
    write_mesh_sequence(seq, V + 1, FACES, {})  # a rerun replaces it, extras and all
    assert np.allclose(MeshSequence(seq).vertices, 1.0) and not (seq / "extras").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]


@pytest.mark.parametrize("change", ["added file", "hidden file", "edited file", "empty sub-folder", "symlink",
                                    "forged manifest", "other artefact"])
def test_a_lipcap_folder_that_someone_changed_is_refused(tmp_path, change):
    seq = tmp_path / "seq"
    write_mesh_sequence(seq, V, FACES, {})
    keep = tmp_path / "elsewhere.txt"
    keep.write_text("keep")
    if change == "added file":
        (seq / "phones" / "notes.txt").write_text("mine")
    elif change == "hidden file":
        (seq / ".notes").write_text("mine")
    elif change == "edited file":
        with open(seq / "sentences.json", "a") as f:
            f.write(" ")
    elif change == "empty sub-folder":
        (seq / "mine").mkdir()
    elif change == "symlink":
        os.symlink(keep, seq / "link.txt")
    elif change == "forged manifest":
        (seq / MANIFEST).write_text('{"program": "other"}')
    elif change == "other artefact":
        m = json.loads((seq / MANIFEST).read_text())
        m["artefact"] = "manifold model"
        (seq / MANIFEST).write_text(json.dumps(m))
    before = _snapshot(seq)
    with pytest.raises(LipcapError, match="refusing") as e:
        write_mesh_sequence(seq, V + 1, FACES, {})
    assert "\n" not in str(e.value)
    assert _snapshot(seq) == before and keep.read_text() == "keep"


def test_a_model_folder_is_not_replaced_by_another_kind_of_output(tmp_path):
    model = tmp_path / "model"
    with atomic_dir(model, artefact="manifold model") as tmp:
        (tmp / "model.json").write_text("{}")
    with pytest.raises(LipcapError, match="manifold model"):
        write_mesh_sequence(model, V, FACES, {})
    assert (model / "model.json").read_text() == "{}"


def test_an_output_path_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "out"
    f.write_text("mine")
    with pytest.raises(LipcapError, match="is a file"):
        write_mesh_sequence(f, V, FACES, {})
    with pytest.raises(LipcapError, match="is a file"):
        with atomic_dir(f, artefact="calibration report"):
            raise AssertionError("the check comes before the work")
    assert f.read_text() == "mine"


def test_temporaries_of_a_killed_run_are_removed_by_the_next_run(tmp_path):
    seq = tmp_path / "seq"
    code = textwrap.dedent(f"""
        import os, signal, numpy as np
        from lipcap.meshseq import MeshSequenceWriter
        w = MeshSequenceWriter({str(seq)!r}, np.array([[0, 1, 2]]), {{}})
        w.begin_sentence("s0")
        w.append(np.zeros((3, 3), np.float32))
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True)
    assert r.returncode == -signal.SIGKILL
    left = [p for p in tmp_path.iterdir() if p.name != "seq"]
    assert len(left) == 1 and left[0].is_dir() and left[0].name.startswith(".seq.lipcap-")
    live = make_temp_dir(seq)  # this process's own temporary folder is live: kept
    foreign = tmp_path / ".seq.lipcap-00000000-1-abc.tmp"  # another host's: kept
    foreign.mkdir()
    user = tmp_path / ".seq.backup.tmp"  # a user's file of a similar name: kept
    user.write_text("mine")
    write_mesh_sequence(seq, V, FACES, {})
    names = {p.name for p in tmp_path.iterdir()}
    assert left[0].name not in names
    assert {"seq", live.name, foreign.name, user.name} == names
    assert sweep_stale_temps(tmp_path) == []


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_artefacts_respect_the_umask(tmp_path, mask):
    seq = tmp_path / "seq"
    code = (f"import os, numpy as np; os.umask({mask}); from lipcap.meshseq import write_mesh_sequence;"
            f"write_mesh_sequence({str(seq)!r}, np.zeros((2, 3, 3), np.float32), np.array([[0, 1, 2]]), {{}})")
    subprocess.run([sys.executable, "-c", code], check=True)
    modes = {p.relative_to(seq).as_posix(): stat.S_IMODE(p.stat().st_mode) for p in [seq, *seq.rglob("*")]}
    for name, mode in modes.items():
        want = (0o777 if (seq / name).is_dir() else 0o666) & ~mask
        assert mode == want, (name, oct(mode), oct(want))


_names = st.sampled_from(["a.txt", ".hidden", "meta.json", "model.json", "faces.npy", "sub/b.txt", "sub/.c",
                          "phones/s0.phn", MANIFEST, "deep/er/x.bin"])


@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(user=st.dictionaries(_names, st.binary(max_size=40), max_size=5),
       lipcap_first=st.booleans(), overwrite=st.booleans(), empty_dirs=st.lists(st.sampled_from(["e", "sub/e"]), max_size=2))
def test_no_user_file_is_ever_lost(tmp_path_factory, user, lipcap_first, overwrite, empty_dirs):
    """Whatever a folder holds, writing an output there keeps every file lipcap did not write."""
    root = tmp_path_factory.mktemp("prop")
    out = root / "out"
    if lipcap_first:
        write_mesh_sequence(out, V, FACES, {})
    out.mkdir(exist_ok=True)
    for rel, data in user.items():
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_bytes(data)
    for d in empty_dirs:
        (out / d).mkdir(parents=True, exist_ok=True)
    before = _snapshot(out)
    lipcap_files = set(json.loads((out / MANIFEST).read_text())["files"]) if lipcap_first and MANIFEST not in user else set()
    try:
        write_mesh_sequence(out, V + 1, FACES, {}, overwrite=overwrite)
        wrote = True
    except LipcapError:
        wrote = False
    after = _snapshot(out)
    if not wrote:
        assert after == before
        return
    new = set(json.loads((out / MANIFEST).read_text())["files"]) | {MANIFEST}
    for rel, data in before.items():
        if rel in new or rel in lipcap_files and rel not in user:
            continue  # lipcap's own file, replaced or removed
        assert after.get(rel) == data, rel  # every other file untouched
    for d in empty_dirs:
        if not overwrite:
            break
        assert (out / d).is_dir()
    assert [p.name for p in root.iterdir()] == ["out"]


def test_only_a_proven_artefact_is_removed(tmp_path):
    from lipcap.atomic import remove_artefact

    seq = tmp_path / "seq"
    write_mesh_sequence(seq, V, FACES, {})
    assert not remove_artefact(seq, "manifold model") and seq.is_dir()  # another kind
    (seq / "mine.txt").write_text("mine")
    assert not remove_artefact(seq, "mesh sequence") and (seq / "mine.txt").read_text() == "mine"
    (seq / "mine.txt").unlink()
    assert remove_artefact(seq, "mesh sequence") and not seq.exists()
    assert list(tmp_path.iterdir()) == []


def test_an_artefact_inside_another_is_proven_by_its_own_manifest(tmp_path):
    model = tmp_path / "model"
    with atomic_dir(model, artefact="manifold model") as tmp:
        (tmp / "model.json").write_text("{}")
    write_mesh_sequence(model / "report", V, FACES, {})  # lipcap's own, inside the model
    check_replaceable(model, "manifold model")
    (model / "report" / "notes.txt").write_text("mine")  # unless the user added to it
    with pytest.raises(LipcapError, match="notes.txt"):
        check_replaceable(model, "manifold model")
    (model / "report" / "notes.txt").unlink()
    with atomic_dir(model, artefact="manifold model") as tmp:
        (tmp / "model.json").write_text('{"v": 2}')
    assert (model / "model.json").read_text() == '{"v": 2}' and not (model / "report").exists()
