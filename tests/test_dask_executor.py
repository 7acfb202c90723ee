"""The stages on a real ``distributed`` cluster, against the local pool run inline (``local:1``).

One in-process ``LocalCluster`` of two single-threaded workers (on TCP, so
that ``--executor dask://HOST:PORT`` reaches it) serves the comparisons;
one cluster of two worker *processes*, started by a subprocess whose
working directory is ``/``, serves the lost-worker and other-directory
cases.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

distributed = pytest.importorskip("distributed")

from lipcap.cli import main  # noqa: E402
from lipcap.errors import LipcapError, UsageError  # noqa: E402
from lipcap.executor import ExecutorSpec, parse_spec, use_executor  # noqa: E402
from lipcap.parallel import run_tasks  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dask_spec():
    """``dask://127.0.0.1:PORT`` of an in-process cluster of two single-threaded workers."""
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp",
                                       dashboard_address=":0", silence_logs=logging.CRITICAL)
    yield "dask://" + cluster.scheduler_address.removeprefix("tcp://")
    cluster.close()


_CLUSTER_SCRIPT = """
import logging, sys
from distributed import LocalCluster
cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                       silence_logs=logging.CRITICAL, host="127.0.0.1")
print(cluster.scheduler_address, flush=True)
sys.stdin.read()  # until the test closes the pipe
cluster.close()
"""


@pytest.fixture(scope="module")
def process_cluster():
    """``dask://...`` of two worker processes started in ``/`` (not this checkout)."""
    # tests/ too: the workers import this module's task functions
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")])}
    p = subprocess.Popen([sys.executable, "-c", _CLUSTER_SCRIPT], cwd="/", env=env, stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True)
    address = p.stdout.readline().strip()
    assert address.startswith("tcp://"), "the cluster did not start"
    yield "dask://" + address.removeprefix("tcp://")
    p.stdin.close()
    p.wait(timeout=60)


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A rendered take of two frames at 320 x 256, reconstructed and registered inline (the reference)."""
    from capture.reconstruct import reconstruct_take
    from sample_rigs.template import template_from_truth as template_for_take
    from registration.take import register_take
    from sample_rigs.take import render_take

    root = tmp_path_factory.mktemp("dask")
    t = render_take(root / "take", seconds=2 / 60, width=320, height=256, seed=7, n_markers=12, jobs=1, progress=False)
    shutil.copy2(t / "truth" / "rig.yaml", t / "rig.yaml")  # the take's calibration: here the true one
    assert reconstruct_take(t, jobs=1, progress=False)["failures"] == []
    tpl = template_for_take(t, root / "template")
    register_take(t, tpl, jobs=1, progress=False)
    return t, tpl


def _files(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# -- the SPEC and the command line --------------------------------------------------------------
def test_specs_parse_to_their_kind_and_size():
    assert parse_spec("local") == ExecutorSpec("local")
    assert parse_spec("local:1") == ExecutorSpec("local", workers=1)
    assert parse_spec("dask-local:3") == ExecutorSpec("dask-local", workers=3)
    assert parse_spec("dask://sched.lab:8786") == ExecutorSpec("dask", address="tcp://sched.lab:8786")
    for bad in ("", "local:0", "local:-2", "local:x", "dask://host", "dask://:8786", "dask://h:99999", "slurm:4", "local:2:3"):
        with pytest.raises(UsageError, match="--executor"):
            parse_spec(bad)


@settings(max_examples=60, deadline=None)
@given(st.text(max_size=24) | st.from_regex(r"(local|dask-local|dask://[a-z0-9.]{0,6})(:[0-9-]{0,6})?", fullmatch=True))
def test_any_spec_is_an_executor_or_a_usage_error_and_prints_back_to_itself(text):
    try:
        s = parse_spec(text)
    except UsageError as e:
        assert "\n" not in str(e)
        return
    assert parse_spec(str(s)) == s


def test_bad_specs_and_jobs_with_executor_are_one_line_usage_errors(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("LIPCAP_EXECUTOR", raising=False)
    assert main(["reconstruct", str(tmp_path), "--executor", "cluster"]) == 2
    assert main(["reconstruct", str(tmp_path), "--executor", "local:2", "--jobs", "2"]) == 2
    monkeypatch.setenv("LIPCAP_EXECUTOR", "dask-local:zero")
    assert main(["reconstruct", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and "not an executor" in err[0] and "both given" in err[1] and "LIPCAP_EXECUTOR" in err[2]
    # --executor overrides the variable: the bad value is not read, the take's absence is the error
    assert main(["reconstruct", str(tmp_path / "none"), "--executor", "local:1"]) == 1
    assert "take folder not found" in capsys.readouterr().err


def test_only_the_verbs_with_parallel_work_take_executor(capsys):
    from lipcap.cli import build_parser, _leaf_parsers
    from lipcap.executor import PARALLEL_VERBS

    have = {v.prog.partition(" ")[2] for v in _leaf_parsers(build_parser())
            if any("--executor" in a.option_strings for a in v._actions)}
    assert have == set(PARALLEL_VERBS) == {"rig render", "rig boards", "calibrate", "reconstruct", "register", "manifold build",
                                              "synth", "batch"}


def test_unreachable_scheduler_is_a_one_line_error(tmp_path, capsys):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    (tmp_path / "t").mkdir()
    with pytest.raises(LipcapError, match=f"no Dask scheduler answers at tcp://127.0.0.1:{port}"):
        with use_executor(f"dask://127.0.0.1:{port}"):
            pass


# -- the stages, byte for byte ------------------------------------------------------------------
def test_render_on_dask_is_byte_identical_to_the_local_pool(take, dask_spec, tmp_path):
    from sample_rigs.take import render_take

    with use_executor(dask_spec):
        out = render_take(tmp_path / "take", seconds=2 / 60, width=320, height=256, seed=7, n_markers=12, progress=False)
    ref, got = _files(take[0]), _files(out)
    # the truth sequence records the folder it was cut from (and its manifest that file's size): all else is equal
    source = {"truth/mesh/meta.json", "truth/mesh/.lipcap-manifest.json"}
    keys = [k for k in ref if k.split("/")[0] in ("images", "truth") and k not in source]
    assert len(keys) > 30 and [k for k in keys if got.get(k) != ref[k]] == []
    a, b = (json.loads((t / "truth/mesh/meta.json").read_text()) for t in (take[0], out))
    assert a.pop("source") != b.pop("source") and a == b


def test_reconstruct_and_register_on_dask_are_byte_identical_to_the_local_pool(take, dask_spec):
    from capture.reconstruct import reconstruct_take
    from registration.take import register_take

    t, tpl = take
    with use_executor(dask_spec):
        s = reconstruct_take(t, out="surfaces_dask", progress=False)
        r = register_take(t, tpl, out=t / "registered_dask", progress=False)
    assert s["failures"] == [] and s["done"] == [0, 1]
    for f in ("000000.ply", "000001.ply"):
        assert (t / "surfaces_dask" / f).read_bytes() == (t / "surfaces" / f).read_bytes()
    # registration's detection, lifting and fit (one task per anchored frame) ran on the two workers
    assert r["frames"] == [0, 1] and r["redone"] == {"new": 2}
    ref, got = _files(t / "registered"), _files(t / "registered_dask")
    assert len(ref) > 5 and ref == got
    wref, wgot = _files(t / "registered.work"), _files(t / "registered_dask.work")
    assert len(wref) >= 4 and wref == wgot


@pytest.fixture(scope="module")
def boards(tmp_path_factory):
    from sample_rigs.boards import render_board_session
    from sample_rigs.rig import default_rig
    from lipcap.rigfile import Rig

    full = default_rig(640, 512)[0]
    pair = ("left_ir0", "left_ir1")
    return render_board_session(tmp_path_factory.mktemp("boards") / "s", views=4, board="charuco", width=640, height=512,
                                supersample=1, jobs=1, progress=False, rig=Rig({n: full[n] for n in pair}, [pair]))


def test_board_detection_on_dask_matches_the_local_pool(boards, dask_spec):
    from capture.detect import detect_session
    from lipcap.board import parse_board

    board = parse_board((boards / "board.txt").read_text().strip())
    ref = detect_session(boards / "images", board, jobs=1, progress=False, min_views=1)
    with use_executor(dask_spec):
        got = detect_session(boards / "images", board, progress=False, min_views=1)
    assert set(got) == set(ref)
    for cam in ref:
        assert [(d.view, d.path, d.size, d.note) for d in got[cam]] == [(d.view, d.path, d.size, d.note) for d in ref[cam]]
        for a, b in zip(got[cam], ref[cam]):
            assert np.array_equal(a.ids, b.ids) and np.array_equal(a.corners, b.corners)
        assert sum(d.found for d in ref[cam]) >= 2  # a comparison of empty detections would prove nothing


def test_a_corrupt_image_fails_alone_by_name_and_succeeds_on_the_rerun_once_fixed(boards, dask_spec, tmp_path):
    from capture.detect import detect_session
    from lipcap.board import parse_board

    d = tmp_path / "images"
    shutil.copytree(boards / "images", d)
    board = parse_board((boards / "board.txt").read_text().strip())
    bad = d / "left_ir1" / "000002.png"
    good = bad.read_bytes()
    bad.write_bytes(good[:200])  # cut short
    cache = tmp_path / "cache"
    with use_executor(dask_spec):
        with pytest.raises(LipcapError, match=str(bad)):
            detect_session(d, board, progress=False, min_views=1, cache=cache)
        # every other image finished and was kept
        cached = sorted(p.relative_to(cache).as_posix() for p in cache.rglob("*.npz"))
        assert len(cached) == 7 and "left_ir1/000002.png.npz" not in cached
        bad.write_bytes(good)  # fixed: the same task again, in the same client, is computed anew
        got = detect_session(d, board, progress=False, min_views=1, cache=cache)
    assert [x.view for x in got["left_ir1"]] == ["000000", "000001", "000002", "000003"]


# -- lost workers and other working directories -------------------------------------------------
def _slow_task(task):
    """Marks its start with this process's id, sleeps, returns the id."""
    Path(task["dir"], f"{task['i']}.{os.getpid()}").touch()
    time.sleep(task["seconds"])
    return os.getpid()


def test_a_worker_killed_mid_run_has_its_task_rerun_elsewhere(process_cluster, tmp_path):
    tasks = [{"dir": str(tmp_path), "i": i, "seconds": 3.0} for i in range(2)]
    killed = []

    def kill_first_start():
        while not killed:
            started = list(tmp_path.glob("0.*"))
            if started:
                pid = int(started[0].suffix[1:])
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            time.sleep(0.05)

    with use_executor(process_cluster):
        threading.Thread(target=kill_first_start, daemon=True).start()
        results = run_tasks(_slow_task, tasks, progress=False)
    assert [e for _, _, e in results] == [None, None] and killed, results
    assert results[0][1] != killed[0]  # finished by another worker process
    assert len(list(tmp_path.glob("0.*"))) == 2  # started twice


@pytest.fixture(scope="module")
def small_take(tmp_path_factory):
    """A synthetic speckle take of one frame at 160 x 128 (quick to reconstruct in a fresh worker)."""
    from scenes import make_take

    root = tmp_path_factory.mktemp("small") / "take"
    make_take(root, frames=1, width=160, height=128, noise=1.5, seed=4)
    return root


@pytest.mark.slow
def test_cluster_in_another_directory_reconstructs_a_relative_take_identically(small_take, process_cluster, monkeypatch):
    from capture.reconstruct import reconstruct_take

    t = small_take
    assert reconstruct_take(t, jobs=1, progress=False)["failures"] == []  # the local pool's surfaces
    monkeypatch.chdir(t.parent)
    monkeypatch.delenv("LIPCAP_EXECUTOR", raising=False)
    assert main(["reconstruct", t.name, "--executor", process_cluster, "-o", f"{t.name}/surfaces_cluster", "-q"]) == 0
    assert (t / "surfaces_cluster" / "000000.ply").read_bytes() == (t / "surfaces" / "000000.ply").read_bytes()
    q = json.loads((t / "surfaces_cluster" / "quality.json").read_text())
    assert q["failures"] == [] and [f["frame"] for f in q["frames"]] == [0]


def _nested(task):
    """A task that runs tasks of its own (as a whole take submitted as one task does), with a pool of 2 asked for."""
    inner = run_tasks(_pid_and_cwd, range(3), jobs=2, progress=False)
    assert all(e is None for _, _, e in inner), inner
    return os.getpid(), [r for _, r, _ in inner]


def test_a_task_that_runs_tasks_runs_them_inline_in_its_dask_worker(process_cluster):
    """A Dask worker process is daemonic and may not start a pool: the nested run is inline there."""
    with use_executor(process_cluster) as ex:
        pid, inner = ex.submit(_nested, None).result(timeout=60)
    assert pid != os.getpid() and inner == [(pid, "/")] * 3  # in the worker, which runs in /


def _pid_and_cwd(task):
    return os.getpid(), os.getcwd()


def test_dask_local_starts_a_cluster_of_processes_for_the_block_and_closes_it():
    with use_executor("dask-local:1") as ex:
        res = run_tasks(_pid_and_cwd, range(3), progress=False)
        client = ex._client
        assert len(client.scheduler_info()["workers"]) == 1
    pids = {r[0] for _, r, e in res if e is None}
    assert len(pids) == 1 and os.getpid() not in pids  # one worker process, not this one
    assert client.status == "closed"


def test_a_stopped_run_cancels_the_tasks_it_submitted_to_the_cluster(dask_spec, tmp_path):
    """What Ctrl-C does: the exception propagates and the tasks not yet started never start."""
    tasks = [{"dir": str(tmp_path), "i": i, "seconds": 1.0} for i in range(8)]

    def stop(i, task, result, exc):
        raise KeyboardInterrupt

    with use_executor(dask_spec):
        with pytest.raises(KeyboardInterrupt):
            run_tasks(_slow_task, tasks, progress=False, on_result=stop)
        time.sleep(2.5)  # time enough for two more rounds on two workers, had they not been cancelled
    started = {int(p.name.split(".")[0]) for p in tmp_path.iterdir()}
    assert 1 <= len(started) <= 4 and len(started) < len(tasks)
