"""The process-wide executor default (``lipcap.executor.use_executor``) and nested runs, on the local pool."""

import argparse
import os

import pytest

from lipcap.errors import UsageError
from lipcap.executor import executor_from_args, use_executor
from lipcap.parallel import run_tasks


def _pid(task):
    return os.getpid()


def _nested(task):
    """A task that runs tasks of its own, as a whole take submitted as one task does."""
    inner = run_tasks(_pid, range(3), jobs=2, progress=False)
    return os.getpid(), [r for _, r, _ in inner]


def _pids(**kw):
    res = run_tasks(_pid, range(4), progress=False, **kw)
    assert all(e is None for _, _, e in res)
    return {r for _, r, _ in res}


def test_local_spec_is_the_default_of_runs_given_neither_executor_nor_jobs():
    with use_executor("local:1"):
        assert _pids() == {os.getpid()}
        with use_executor("local:2"):  # nested blocks: the innermost counts, then the outer again
            inner = _pids()
        assert _pids() == {os.getpid()}
    assert os.getpid() not in inner and 1 <= len(inner) <= 2


def test_explicit_jobs_override_the_default():
    with use_executor("local:2"):
        assert _pids(jobs=1) == {os.getpid()}


def test_a_task_that_runs_tasks_runs_them_inline_in_its_worker():
    res = run_tasks(_nested, range(2), jobs=2, progress=False)
    for _, (worker, inner), e in res:
        assert e is None and worker != os.getpid() and inner == [worker] * 3


def _args(**kw):
    return argparse.Namespace(**{"executor_spec": None, "jobs": None, **kw})


def test_executor_option_overrides_the_variable_which_overrides_the_pool(monkeypatch):
    monkeypatch.setenv("LIPCAP_EXECUTOR", "local:1")
    with executor_from_args(_args()):
        assert _pids() == {os.getpid()}
    monkeypatch.setenv("LIPCAP_EXECUTOR", "no such executor")
    with executor_from_args(_args(executor_spec="local:1")):  # the variable is not read
        assert _pids() == {os.getpid()}
    with pytest.raises(UsageError, match="LIPCAP_EXECUTOR 'no such executor'"):
        executor_from_args(_args())
    with pytest.raises(UsageError, match="both given"):
        executor_from_args(_args(executor_spec="local:2", jobs=2))
