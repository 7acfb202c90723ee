"""Resuming reconstruct and register: per-frame keys, locks, frame ranges and strict surfaces.

One small rendered take (320 x 256, three frames) is reconstructed once with
the fast SGBM matcher and registered once (:data:`CHEAP`); each test works on a copy
(``shutil.copytree`` keeps modification times, so the copy's frames resume).
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from capture.reconstruct import reconstruct_take
from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.lock import lock_path, stage_lock
from capture.options import ReconstructOptions
from lipcap.meshseq import MeshSequence
from lipcap.ply import read_ply_mesh
from lipcap.resume import parse_frames
from lipcap.rigfile import read_rig, write_rig
from sample_rigs.template import template_from_truth
from registration.options import RegisterOptions
from registration.take import _frames_with_surfaces, register_take

SGBM = ReconstructOptions(method="sgbm")
#: SGBM with a mesh grid step of 3 px instead of 2.
STRIDE3 = SGBM.with_values({"fuse.stride": 3})
FAST = {"jobs": 1, "progress": False, "options": SGBM}
FAST3 = {**FAST, "options": STRIDE3}
#: Registration with one round of two iterations: a quarter of the default's time, same code paths.
CHEAP = {"jobs": 1, "progress": False, "options": RegisterOptions(iterations=2, rounds=1)}


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    root = tmp_path_factory.mktemp("resume")
    take = root / "take"
    assert main(["rig", "render", "--seconds", "0.05", "--width", "320", "--height", "256", "--seed", "7",
                 "--jobs", "1", "--out", str(take)]) == 0
    shutil.copy2(take / "truth" / "rig.yaml", take / "rig.yaml")  # the take's rig: here the true one
    tpl = template_from_truth(take, root / "template")
    images_only = root / "images_only"
    images_only.mkdir()
    shutil.copytree(take / "images", images_only / "images")
    shutil.copy2(take / "rig.yaml", images_only / "rig.yaml")
    shutil.copy2(take / "take.json", images_only / "take.json")
    s = reconstruct_take(take, **FAST)
    assert s["done"] == [0, 1, 2] and s["redone"] == {"new": 3}
    r = register_take(take, tpl, **CHEAP)
    assert r["redone"] == {"new": 3}
    return {"take": take, "template": tpl, "images_only": images_only}


def _copy(src, dst):
    shutil.copytree(src, dst)  # copy2: modification times kept
    return dst


def _surface(take, frame):
    return read_ply_mesh(take / "surfaces" / f"{frame:06d}.ply")


def _same_surface(a, b, frame):
    va, fa, na = _surface(a, frame)
    vb, fb, nb = _surface(b, frame)
    return np.array_equal(va, vb) and np.array_equal(fa, fb) and np.array_equal(na, nb)


def _stamps(take):
    return {f: (take / "surfaces" / f"{f:06d}.ply").stat().st_mtime_ns for f in (0, 1, 2)}


# -- reconstruct --------------------------------------------------------------------------------
def test_changed_stride_and_save_depth_redo_every_frame_and_equal_a_fresh_run(base, tmp_path):
    take = _copy(base["take"], tmp_path / "take")
    again = reconstruct_take(take, **FAST)
    assert again["reused"] == 3 and again["redone"] == {} and again["done"] == []
    s = reconstruct_take(take, **FAST3)
    assert s["redone"] == {"settings": 3} and s["reused"] == 0
    fresh = _copy(base["images_only"], tmp_path / "fresh")
    reconstruct_take(fresh, **FAST3)
    for f in (0, 1, 2):
        assert _same_surface(take, fresh, f)
        assert not _same_surface(take, base["take"], f)  # stride 2 and 3 differ: the check can fail
    # depth maps asked for: every frame again; then a run without them reuses those frames
    d = reconstruct_take(take, save_depth=True, **FAST3)
    assert d["redone"] == {"settings": 3}
    assert sorted(p.name for p in (take / "depth" / "left_ir0").iterdir()) == ["000000.npy", "000001.npy", "000002.npy"]
    assert reconstruct_take(take, **FAST3)["reused"] == 3
    (take / "depth" / "left_ir0" / "000001.npy").unlink()
    assert reconstruct_take(take, save_depth=True, **FAST3)["redone"] == {"missing": 1}


def test_changed_matcher_redoes_the_frames_asked_for_and_equals_a_fresh_run(base, tmp_path):
    take = _copy(base["take"], tmp_path / "take")
    before = _stamps(take)
    s = reconstruct_take(take, frames="1:2", jobs=1, progress=False, options=ReconstructOptions())
    assert s["done"] == [1] and s["redone"] == {"settings": 1}
    after = _stamps(take)
    assert after[0] == before[0] and after[2] == before[2] and after[1] != before[1]
    fresh = _copy(base["images_only"], tmp_path / "fresh")
    reconstruct_take(fresh, frames="1:2", jobs=1, progress=False, options=ReconstructOptions())
    assert _same_surface(take, fresh, 1) and not _same_surface(take, base["take"], 1)
    # and back: the SGBM frames 0 and 2 were kept, frame 1 is redone
    back = reconstruct_take(take, **FAST)
    assert back["redone"] == {"settings": 1} and back["skipped"] == [0, 2]
    assert _same_surface(take, base["take"], 1)


def test_changed_rig_content_redoes_every_frame_but_touching_it_does_not(base, tmp_path):
    take = _copy(base["take"], tmp_path / "take")
    os.utime(take / "rig.yaml")  # touched, same content
    assert reconstruct_take(take, **FAST)["reused"] == 3
    rig = read_rig(take / "rig.yaml")
    cam = rig[rig.pairs[0][1]]
    cam.t = cam.t + np.array([0.3, 0.0, 0.0])  # the baseline of the left pair 0.3 mm longer
    write_rig(take / "rig.yaml", rig)
    s = reconstruct_take(take, **FAST)
    assert s["redone"] == {"inputs": 3} and s["reused"] == 0
    fresh = _copy(base["images_only"], tmp_path / "fresh")
    shutil.copy2(take / "rig.yaml", fresh / "rig.yaml")
    reconstruct_take(fresh, **FAST)
    for f in (0, 1, 2):
        assert _same_surface(take, fresh, f) and not _same_surface(take, base["take"], f)


def test_replaced_image_redoes_exactly_its_frame(base, tmp_path, capsys):
    take = _copy(base["take"], tmp_path / "take")
    before = _stamps(take)
    img = take / "images" / "right_ir1" / "000001.png"
    shutil.copy(take / "images" / "right_ir1" / "000002.png", img)  # another frame's picture
    assert main(["reconstruct", str(take), "--jobs", "1", "--method", "sgbm", "--json"]) == 0
    out = capsys.readouterr().out
    s = json.loads(out)
    assert s["redone"] == {"inputs": 1} and s["reused"] == 2 and s["done"] == [1]
    after = _stamps(take)
    assert after[0] == before[0] and after[2] == before[2] and after[1] != before[1]
    fresh = _copy(base["images_only"], tmp_path / "fresh")
    shutil.copy(img, fresh / "images" / "right_ir1" / "000001.png")
    reconstruct_take(fresh, frames="1:2", **FAST)
    assert _same_surface(take, fresh, 1) and not _same_surface(take, base["take"], 1)
    # the terminal line says the same
    assert main(["reconstruct", str(take), "--jobs", "1", "--method", "sgbm"]) == 0
    assert "reconstructed 0 frame(s), 3 finished frame(s) reused" in capsys.readouterr().out


def test_a_finished_surface_cut_short_later_is_refused_then_redone_once_moved_away(base, tmp_path):
    take = _copy(base["take"], tmp_path / "take")
    ply = take / "surfaces" / "000002.ply"
    ply.write_bytes(ply.read_bytes()[:1000])
    # no longer the file its .json records: lipcap cannot prove it its own, so it is not replaced
    with pytest.raises(LipcapError, match=f"^{ply}: .*move it away"):
        reconstruct_take(take, **FAST)
    assert ply.stat().st_size == 1000
    ply.rename(take / "cut.ply")
    s = reconstruct_take(take, **FAST)
    assert s["redone"] == {"new": 1} and s["done"] == [2]
    assert _same_surface(take, base["take"], 2)


def _refused_one_line(capsys, argv, path):
    rc = main(argv)
    cap = capsys.readouterr()
    err = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert rc == 1 and len(err) == 1 and "Traceback" not in cap.err, cap.err
    assert err[0].startswith(f"lipcap: error: {path}: ") and "move it away" in err[0]


def test_a_users_surface_without_a_json_is_refused_before_any_work_and_kept(base, tmp_path, capsys):
    take = _copy(base["images_only"], tmp_path / "take")
    mine = take / "surfaces" / "000000.ply"
    mine.parent.mkdir()
    mine.write_bytes(b"ply\nmy own scan\n")
    _refused_one_line(capsys, ["reconstruct", str(take), "--jobs", "1", "--method", "sgbm"], mine)
    assert mine.read_bytes() == b"ply\nmy own scan\n"
    assert sorted(p.name for p in mine.parent.iterdir()) == ["000000.ply"]  # no frame done, no quality.json
    # --redo replaces lipcap's frames only: the user's file is refused all the same
    _refused_one_line(capsys, ["reconstruct", str(take), "--jobs", "1", "--method", "sgbm", "--redo"], mine)


def test_a_users_quality_json_is_refused_and_kept_but_lipcaps_own_is_replaced(base, tmp_path, capsys):
    take = _copy(base["images_only"], tmp_path / "take")
    q = take / "surfaces" / "quality.json"
    q.parent.mkdir()
    q.write_text('{"frames": [], "my notes": "keep"}\n')
    _refused_one_line(capsys, ["reconstruct", str(take), "--jobs", "1", "--method", "sgbm"], q)
    assert q.read_text() == '{"frames": [], "my notes": "keep"}\n'
    assert not (take / "surfaces" / "000000.ply").exists()
    own = _copy(base["take"], tmp_path / "own")  # quality.json written by reconstruct: rewritten by a rerun
    reconstruct_take(own, frames="0:1", **FAST3)
    assert json.loads((own / "surfaces" / "quality.json").read_text())["resume"]["redone"] == {"settings": 1}


def test_a_users_depth_map_is_refused_and_kept(base, tmp_path):
    take = _copy(base["take"], tmp_path / "take")
    ref = json.loads((take / "surfaces" / "000001.json").read_text())["reference_cameras"][0]
    mine = take / "depth" / ref / "000001.npy"
    mine.parent.mkdir(parents=True)
    np.save(mine, np.zeros((2, 2), np.float32))
    data = mine.read_bytes()
    with pytest.raises(LipcapError, match=f"^{mine}: .*move it away"):
        reconstruct_take(take, save_depth=True, **FAST)
    assert mine.read_bytes() == data and not (take / "depth" / ref / "000000.npy").exists()


def test_each_frames_json_records_its_files_as_renamed_into_place(base, tmp_path):
    take = _copy(base["take"], tmp_path / "take")
    reconstruct_take(take, frames="0:1", save_depth=True, **FAST)
    q = json.loads((take / "surfaces" / "000000.json").read_text())
    files = ["surfaces/000000.ply"] + [f"{d}/{c}/000000.npy" for d in ("depth", "confidence") for c in q["reference_cameras"]]
    assert sorted(q["outputs"]) == sorted(files)
    for rel in files:
        st = (take / rel).stat()
        assert q["outputs"][rel][0] == [st.st_size, st.st_mtime_ns]


def test_a_run_stopped_between_the_json_and_the_rename_leaves_a_frame_to_redo(base, tmp_path, monkeypatch):
    import lipcap.atomic as atomic

    take = _copy(base["take"], tmp_path / "take")
    ply = take / "surfaces" / "000001.ply"
    old = ply.read_bytes()
    real = os.replace

    def stop_before_ply(src, dst):
        if str(dst) == str(ply):
            raise KeyboardInterrupt  # the run killed after the new .json, before the mesh's rename
        return real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", stop_before_ply)
    with pytest.raises(KeyboardInterrupt):
        reconstruct_take(take, frames="1:2", **FAST3)
    monkeypatch.setattr(atomic.os, "replace", real)
    assert ply.read_bytes() == old and json.loads((take / "surfaces" / "000001.json").read_text())["key"]["settings"]["fuse"]["stride"] == 3
    # the old mesh is still proven lipcap's (the new .json records what it replaced), and it is not the new frame
    s = reconstruct_take(take, frames="1:2", **FAST3)
    assert s["done"] == [1] and s["redone"] == {"missing": 1}
    assert ply.read_bytes() != old


def test_frame_ranges_that_select_nothing_are_one_line_errors(base, tmp_path, capsys):
    take = base["take"]
    for spec, words in (("5:2", "--frames 5:2: empty range"), ("2:2", "empty range"), ("a:b", "expected A:B"),
                        ("3", "expected A:B"), ("1:2:3", "expected A:B"), ("7:9", "outside the frames available"),
                        ("0:9", "has frames 0..2"), ("-1:", "outside"), ("-:", "expected A:B")):
        rc = main(["reconstruct", str(take), f"--frames={spec}", "--method", "sgbm"])
        err = capsys.readouterr().err
        assert rc == 2 and words in err and len(err.strip().splitlines()) == 1, (spec, err)
    rc = main(["register", str(take), "--template", str(base["template"]), "--frames", "5:2"])
    assert rc == 2 and "--frames 5:2: empty range" in capsys.readouterr().err
    with pytest.raises(LipcapError, match="frame 7 is not in"):
        reconstruct_take(take, frames=[1, 7], **FAST)


# -- register -----------------------------------------------------------------------------------
def test_register_redoes_frames_whose_surface_changed_and_keeps_the_others(base, tmp_path, capsys):
    take = _copy(base["take"], tmp_path / "take")
    stale = MeshSequence(take / "registered").vertices[:].copy()
    (take / "registered.work" / "notes.txt").write_text("mine")
    # frame 1 reconstructed otherwise: frame 1 redone for its surface; frame 2 starts from the template
    # posed by its own markers, not from frame 1, so it is kept
    assert reconstruct_take(take, frames="1:2", **FAST3)["redone"] == {"settings": 1}
    s = register_take(take, base["template"], **CHEAP)
    assert s["redone"] == {"inputs": 1} and s["reused"] == 2
    assert MeshSequence(take / "registered").meta["resume"] == {"reused": 2, "redone": {"inputs": 1}}
    got = MeshSequence(take / "registered").vertices[:]
    fresh = register_take(take, base["template"], out=tmp_path / "fresh_registered", **CHEAP)
    assert fresh["redone"] == {"new": 3}
    assert np.array_equal(got, MeshSequence(tmp_path / "fresh_registered").vertices[:])
    assert np.array_equal(got[0], stale[0]) and not np.array_equal(got[1], stale[1])
    assert np.array_equal(got[2], stale[2])
    # other settings (the command's defaults) on one frame: redone, the work folder kept with what else it holds
    shutil.copy(take / "surfaces" / "000001.ply", take / "surfaces" / "000001 copy.ply")
    rc = main(["register", str(take), "--template", str(base["template"]), "--jobs", "1", "--frames", "2:3"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "registered 1 frames to" in cap.out and "1 computed (settings 1), 0 finished frame(s) reused" in cap.out
    warn = [ln for ln in cap.err.splitlines() if ln.startswith("lipcap:")]
    assert len(warn) == 1 and warn[0].startswith("lipcap: warning: ") and "000001 copy.ply: ignored" in warn[0]
    assert (take / "registered.work" / "notes.txt").read_text() == "mine"
    assert (take / "registered.work" / "000000.npy").is_file()


def test_register_after_reconstruct_with_another_matcher_matches_a_fresh_register(base, tmp_path):
    take = _copy(base["take"], tmp_path / "take")
    stale = MeshSequence(take / "registered").vertices[:].copy()
    reconstruct_take(take, redo=True, jobs=1, progress=False, options=STRIDE3)
    s = register_take(take, base["template"], **CHEAP)
    assert s["redone"] == {"inputs": 3}
    got = MeshSequence(take / "registered").vertices[:]
    register_take(take, base["template"], out=tmp_path / "fresh", **CHEAP)
    assert np.array_equal(got, MeshSequence(tmp_path / "fresh").vertices[:])
    assert np.abs(got - stale).max() > 1e-3


def test_truncated_surface_is_a_one_line_error_and_nothing_is_published(base, tmp_path, capsys):
    take = _copy(base["take"], tmp_path / "take")
    shutil.rmtree(take / "registered")
    ply = take / "surfaces" / "000001.ply"
    data = ply.read_bytes()
    ply.write_bytes(data[: len(data) * 3 // 4])
    rc = main(["register", str(take), "--template", str(base["template"]), "--jobs", "1"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("lipcap")]  # not the progress bars
    assert rc == 1 and len(err) == 1
    assert err[0].startswith(f"lipcap: error: {ply}: truncated PLY file")
    assert not (take / "registered").exists()


def test_surfaces_named_otherwise_are_ignored_with_a_warning(tmp_path):
    d = tmp_path / "surfaces"
    d.mkdir()
    for name in ("000000.ply", "000000.json", "000003.ply", "000003.json", "000001 copy.ply", "1.ply", "1.json",
                 "0000012.ply", ".000004.ply.abc.tmp.ply", "000005.ply", "notes.txt"):
        (d / name).write_text("x")
    warnings = []
    assert _frames_with_surfaces(tmp_path, warnings) == [0, 3]  # 000005 has no .json: unfinished
    assert sorted(w.split(":")[0].rsplit("/", 1)[1] for w in warnings) == ["000001 copy.ply", "0000012.ply", "1.ply"]


# -- locks --------------------------------------------------------------------------------------
def _hold(path):
    fd = os.open(path, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


@pytest.mark.parametrize("stage, verb", [("reconstruct", "reconstructed"), ("register", "registered")])
def test_a_second_run_on_a_locked_take_is_refused_at_once(base, tmp_path, capsys, stage, verb):
    take = _copy(base["take"], tmp_path / "take")
    before = _stamps(take)
    fd = _hold(lock_path(take, stage))
    try:
        args = [stage, str(take), "--jobs", "1", "--redo"] if stage == "reconstruct" else \
            [stage, str(take), "--template", str(base["template"]), "--jobs", "1"]
        rc = main(args)
        err = capsys.readouterr().err.strip()
    finally:
        os.close(fd)
    assert rc == 1 and len(err.splitlines()) == 1
    assert err.startswith("lipcap: error: ")
    assert f"{take} is being {verb} by another lipcap process (pid {os.getpid()}); wait for it" in err
    assert _stamps(take) == before
    with stage_lock(take, stage):  # released with its holder
        pass


def test_the_lock_of_a_killed_process_is_released(tmp_path):
    code = textwrap.dedent(f"""
        import os, sys, time
        from lipcap.lock import stage_lock
        with stage_lock({str(tmp_path)!r}, "reconstruct"):
            print("held", flush=True)
            time.sleep(60)
    """)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert p.stdout.readline().strip() == "held"
        with pytest.raises(LipcapError, match=f"pid {p.pid}"):
            with stage_lock(tmp_path, "reconstruct"):
                pass
    finally:
        p.kill()
        p.wait()
    with stage_lock(tmp_path, "reconstruct"):
        assert lock_path(tmp_path, "reconstruct").read_text().strip() == str(os.getpid())


def test_parse_frames_chooses_the_half_open_range():
    frames = [0, 1, 2, 3, 5, 6]
    assert parse_frames(None, frames) == frames
    assert parse_frames("1:4", frames) == [1, 2, 3]
    assert parse_frames(" 2 : ", frames) == [2, 3, 5, 6]
    assert parse_frames(":1", frames) == [0]
    assert parse_frames("0:7", frames) == frames
    with pytest.raises(ValueError, match="^frames 4:5: no frame in that range"):
        parse_frames("4:5", frames)
