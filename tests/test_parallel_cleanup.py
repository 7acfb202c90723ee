"""The worker pool ends with its parent: a killed parent or a stopped run leaves no worker behind."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest

from lipcap.parallel import run_tasks

ROOT = Path(__file__).resolve().parents[1]

# a script file rather than `python -c`: spawn workers import the task function from it
SCRIPT = textwrap.dedent("""
    import os, sys, time

    import lipcap.parallel

    if os.environ.get("POOL_TEST_NO_PRCTL"):  # (also run in the workers, which import this file)
        lipcap.parallel._set_parent_death_signal = lambda: False

    def slow(task):
        folder, seconds = task
        open(os.path.join(folder, str(os.getpid())), "w").close()
        time.sleep(seconds)
        return os.getpid()

    if __name__ == "__main__":
        from lipcap.parallel import run_tasks

        run_tasks(slow, [(sys.argv[1], 60.0)] * 6, jobs=2, progress=False)
""")


def _wait_for(cond, timeout):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return True
        time.sleep(0.05)
    return False


def _gone(pid) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _kill_left_over(pids):
    for pid in pids:
        try:
            psutil.Process(pid).kill()
        except psutil.NoSuchProcess:
            pass


@pytest.mark.parametrize("how", ["prctl", "watchdog"])
def test_killing_the_parent_ends_its_pool_workers(tmp_path, how):
    script = tmp_path / "pool_parent.py"
    script.write_text(SCRIPT)
    marks = tmp_path / "started"
    marks.mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    if how == "watchdog":
        env["POOL_TEST_NO_PRCTL"] = "1"
    parent = subprocess.Popen([sys.executable, str(script), str(marks)], env=env)
    workers = []
    try:
        assert _wait_for(lambda: len(list(marks.iterdir())) >= 2, 60), "the workers never started their tasks"
        workers = [int(p.name) for p in marks.iterdir()]
        # they are the parent's own pool workers, busy with a 60-s task
        assert {psutil.Process(w).ppid() for w in workers} == {parent.pid}
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        assert _wait_for(lambda: all(_gone(w) for w in workers), 5), \
            [w for w in workers if not _gone(w)]
    finally:
        parent.kill()
        _kill_left_over(workers)


def _note_and_sleep(task):
    folder, i, seconds = task
    (Path(folder) / f"{i}-{os.getpid()}").touch()
    time.sleep(seconds if i else 0.0)
    return i


@pytest.mark.parametrize("stop", [KeyboardInterrupt, RuntimeError])
def test_a_stopped_run_cancels_pending_tasks_and_ends_its_workers(tmp_path, stop):
    def on_result(i, task, result, exc):
        raise stop("stop")

    with pytest.raises(stop):
        # task 0 ends at once; the others would each keep a worker 30 s
        run_tasks(_note_and_sleep, [(str(tmp_path), i, 30.0) for i in range(40)], jobs=2, progress=False,
                  on_result=on_result)
    started = list(tmp_path.iterdir())
    workers = {int(p.name.split("-")[1]) for p in started}
    assert 1 <= len(workers) <= 2
    # ended mid-task, not left to finish it
    assert _wait_for(lambda: all(_gone(w) for w in workers), 5)
    # a few tasks per worker were handed out; the other ~35 never started
    time.sleep(0.5)
    assert len(list(tmp_path.iterdir())) <= 8


def test_on_result_stops_an_inline_run_after_the_failing_task(tmp_path):
    seen = []

    def on_result(i, task, result, exc):
        seen.append(i)
        if i == 2:
            raise RuntimeError("enough")

    with pytest.raises(RuntimeError, match="enough"):
        run_tasks(_note_and_sleep, [(str(tmp_path), 0, 0.0)] * 3 + [(str(tmp_path), 9, 0.0)] * 5, jobs=1, progress=False,
                  on_result=on_result)
    assert seen == [0, 1, 2]
    assert not any(p.name.startswith("9-") for p in tmp_path.iterdir())


def test_results_keep_task_order_and_failures(tmp_path):
    res = run_tasks(_note_and_sleep, [(str(tmp_path), 0, 0.0)] * 3 + [(None, 1, 0.0)], jobs=2, progress=False)
    assert [r[1] for r in res[:3]] == [0, 0, 0]
    assert res[3][1] is None and isinstance(res[3][2], TypeError)


def _interrupted_at_2(task):
    folder, i, _ = task
    (Path(folder) / f"{i}-{os.getpid()}").touch()
    if i == 2:
        raise KeyboardInterrupt
    return i


def test_ctrl_c_in_an_inline_task_stops_the_run(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        run_tasks(_interrupted_at_2, [(str(tmp_path), i, 0.0) for i in range(6)], jobs=1, progress=False)
    assert sorted(p.name.split("-")[0] for p in tmp_path.iterdir()) == ["0", "1", "2"]
