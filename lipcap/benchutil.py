"""Small helpers shared by the ``lipcap bench <stage>`` commands."""

from __future__ import annotations

import contextlib
import contextvars
import multiprocessing
import resource
import sys
import threading
import time

import psutil

__all__ = ["PeakMemory", "peak_rss_mb", "Timer", "add_steps", "emit", "record_steps", "step"]


def peak_rss_mb(include_children: bool = True) -> float:
    """Peak resident set size of this process (and finished children), MiB."""
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if include_children:
        kb = max(kb, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
    return kb / 1024.0 if sys.platform != "darwin" else kb / 1024.0**2


class PeakMemory:
    """Samples the RSS of this process plus its live children while in use.

    ``ru_maxrss`` only knows the whole process's lifetime peak; this measures
    the peak of one step, children included (``peak_mb``).

    The children are this process's ``multiprocessing`` children (the
    workers of a local process pool), known in-process: ``psutil``'s
    ``children()`` scans every process of the machine, and at every 50 ms
    sample that scan slowed a timed Python loop in the same process by a
    third (the sampler's many reads of ``/proc`` contend for the GIL).
    """

    def __init__(self, interval: float = 0.05):
        self.interval = interval
        self.peak_mb = 0.0
        self._stop = threading.Event()

    def _sample(self):
        me = psutil.Process()
        procs = {}
        while not self._stop.is_set():
            try:
                rss = me.memory_info().rss
            except psutil.Error:
                rss = 0
            try:
                children = multiprocessing.active_children()
            except RuntimeError:  # the set of children changed while it was read: next sample
                children = []
            for child in children:
                try:
                    proc = procs.get(child.pid) or procs.setdefault(child.pid, psutil.Process(child.pid))
                    rss += proc.memory_info().rss
                except (psutil.Error, TypeError):  # ended, or not started yet (no pid)
                    pass
            self.peak_mb = max(self.peak_mb, rss / 2**20)
            self._stop.wait(self.interval)

    def __enter__(self):
        self._t = threading.Thread(target=self._sample, daemon=True)
        self._t.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()
        return False


class Timer:
    """``with Timer() as t: ...`` then ``t.seconds``."""

    def __enter__(self):
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self._t0
        return False


#: The step times being recorded in this context (None: not recording, the usual case).
_STEPS: contextvars.ContextVar[dict | None] = contextvars.ContextVar("lipcap_steps", default=None)


@contextlib.contextmanager
def record_steps(into: dict | None = None):
    """Record the seconds spent in each :func:`step` run inside this block.

    Parameters
    ----------
    into : dict, optional
        Where to add the seconds (step name -> seconds); a new dict by default.
        Times of a step entered several times add up.

    Yields
    ------
    dict
        ``into``.

    Notes
    -----
    Context-local (:mod:`contextvars`): a bench records its own steps only, and
    code run without a recorder pays one variable lookup per step.
    """
    steps = {} if into is None else into
    token = _STEPS.set(steps)
    try:
        yield steps
    finally:
        _STEPS.reset(token)


class _NoStep:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


_NO_STEP = _NoStep()


class _Step:
    __slots__ = ("steps", "name", "t0")

    def __init__(self, steps, name):
        self.steps, self.name = steps, name

    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.steps[self.name] = self.steps.get(self.name, 0.0) + time.perf_counter() - self.t0
        return False


def step(name: str):
    """``with step("cost"): ...``: adds the block's wall seconds to the active :func:`record_steps`, if any.

    A nested step's time also counts in its enclosing one.
    """
    steps = _STEPS.get()
    return _NO_STEP if steps is None else _Step(steps, name)


def add_steps(seconds: dict) -> None:
    """Add step seconds recorded elsewhere (a worker thread's own :func:`record_steps`) to the active recorder, if any.

    A thread does not inherit the recorder (it starts in a fresh context);
    recording into a dict of its own and adding it here when joined keeps
    each update in one thread.
    """
    steps = _STEPS.get()
    if steps is not None:
        for name, s in seconds.items():
            steps[name] = steps.get(name, 0.0) + s


def _warm_worker(task: dict) -> int:
    """Import ``task["modules"]``, then wait until ``task["workers"]`` workers have checked in (pid files)."""
    import importlib
    import os
    from pathlib import Path

    for m in task["modules"]:
        importlib.import_module(m)
    d = Path(task["dir"])
    (d / str(os.getpid())).touch()
    deadline = time.monotonic() + task["timeout_s"]
    while len(list(d.iterdir())) < task["workers"] and time.monotonic() < deadline:
        time.sleep(0.02)
    return os.getpid()


def warm_pool(executor, workers: int, modules=(), *, timeout_s: float = 300.0) -> float:
    """Start every worker of a pool and import ``modules`` in each; the seconds it took.

    A process pool starts its workers as tasks come, and a worker imports a
    stage's libraries on its first task: a benchmark of the steady state
    warms the pool first. Each of ``workers`` tasks waits until all have
    started, so that no worker takes two of them and every worker is warmed.
    """
    import tempfile

    from lipcap.parallel import raise_first_failure, run_tasks

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="lipcap-warm-") as d:
        res = run_tasks(_warm_worker, [{"modules": list(modules), "dir": d, "workers": workers, "timeout_s": timeout_s}
                                       for _ in range(workers)], executor=executor, progress=False)
        raise_first_failure(res, lambda t, n: f"warming the pool failed ({n} worker(s))")
    return time.perf_counter() - t0


def emit(result: dict, as_json: bool) -> None:
    """Print a benchmark's figures: one JSON object, or aligned lines."""
    import json

    if as_json:
        print(json.dumps(result, default=lambda o: o.item() if hasattr(o, "item") else str(o)))
    else:
        for k, v in result.items():
            print(f"{k:>36s}  {v}")
