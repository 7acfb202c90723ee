"""The per-step timer of the benchmarks (``lipcap.benchutil.record_steps`` / ``step``)."""

import time

import pytest

from lipcap.benchutil import record_steps, step


def test_steps_inside_a_recorder_add_up_their_wall_time_per_name():
    with record_steps() as steps:
        for _ in range(2):
            with step("sleep"):
                time.sleep(0.05)
        with step("outer"):
            with step("inner"):
                time.sleep(0.03)
    assert set(steps) == {"sleep", "outer", "inner"}
    assert 0.1 <= steps["sleep"] < 1.0
    assert steps["outer"] >= steps["inner"] >= 0.03


def test_steps_outside_a_recorder_record_nothing_and_recorders_do_not_leak():
    with step("alone"):
        pass
    outer = {}
    with record_steps(outer):
        with record_steps() as inner:
            with step("a"):
                pass
        with step("b"):
            pass
    assert set(inner) == {"a"} and set(outer) == {"b"}


def test_steps_of_a_worker_thread_are_added_to_the_callers_recorder():
    import threading

    from lipcap.benchutil import add_steps

    worker = {}

    def run():
        with record_steps(worker):  # a thread starts without the caller's recorder
            with step("matching"):
                time.sleep(0.03)

    with record_steps() as steps:
        with step("matching"):
            time.sleep(0.02)
        t = threading.Thread(target=run)
        t.start()
        t.join()
        own = dict(steps)  # the caller's step alone: the thread recorded nothing into it
        add_steps(worker)
    assert worker["matching"] >= 0.03 and own["matching"] >= 0.02
    assert steps["matching"] == pytest.approx(own["matching"] + worker["matching"], rel=1e-12)
    add_steps({"x": 1.0})  # outside a recorder: nothing, no error
