"""Per-frame and per-take work through a ``concurrent.futures.Executor``.

Stages submit pure, picklable task functions whose inputs and outputs are
artefacts addressed by absolute paths. The default executor is a local
process pool; :func:`lipcap.executor.use_executor` sets another for the
calls given neither ``executor`` nor ``jobs`` (e.g. a Dask cluster, as
``lipcap ... --executor dask://HOST:PORT`` does); any ``Executor`` can be
passed, e.g. ``distributed.Client(...).get_executor(pure=False)``. Inside a
task (a pool or Dask worker) nested work runs inline: a worker starts no
pool of its own.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from concurrent.futures import FIRST_COMPLETED, Executor, ProcessPoolExecutor, wait

from lipcap.executor import current_default, in_worker, mark_worker

__all__ = ["default_jobs", "make_executor", "process_pool", "worker_threads", "run_tasks", "raise_first_failure", "shared_executor"]

#: how often a worker without ``prctl`` checks that its parent is still there, seconds
WATCHDOG_INTERVAL_S = 0.5

#: the thread pools a pool worker sizes to its share of the CPUs (read when each library is first imported)
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def default_jobs() -> int:
    """The number of CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class _InlineExecutor(Executor):
    """Runs tasks in this process (``jobs=1``): same interface, no pickling."""

    def submit(self, fn, /, *args, **kwargs):
        from concurrent.futures import Future

        f = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except Exception as e:  # noqa: BLE001 - handed to the caller via the future
            f.set_exception(e)  # (not KeyboardInterrupt or SystemExit: those stop the run)
        return f


def _set_parent_death_signal() -> bool:
    """Ask Linux to send this process SIGTERM when its parent dies; whether that was possible."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        return libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int) -> None:
    import time

    while os.getppid() == parent_pid:
        time.sleep(WATCHDOG_INTERVAL_S)
    os._exit(1)  # orphaned: re-parented to init or a subreaper


def _worker_init(parent_pid: int, threads: int | None = None) -> None:
    """Pool worker initializer: the worker dies with the process that started it.

    With ``threads``, the BLAS, OpenMP and numba thread pools of the worker
    are that size (:data:`THREAD_ENV`, unless the user set them): N workers
    of all CPUs' threads each would oversubscribe the cores N times over.
    The variables are set before the tasks import NumPy or numba.

    A killed parent cannot shut its pool down, and its workers would go on
    with their tasks (and hold memory and CPUs) until those end. On Linux the
    kernel sends SIGTERM on the parent's death (``PR_SET_PDEATHSIG``); else a
    daemon thread polls ``os.getppid()``.
    """
    global _WORKER_THREADS
    mark_worker()  # a task here that runs tasks of its own runs them inline (lipcap.executor.in_worker)
    _WORKER_THREADS = threads
    if threads is not None:
        for name in THREAD_ENV:
            os.environ.setdefault(name, str(threads))
    if not _set_parent_death_signal():
        threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="lipcap-parent-watch").start()
    if os.getppid() != parent_pid:  # the parent died before the signal was asked for
        os._exit(1)


_WORKER_THREADS: int | None = None


def worker_threads() -> int | None:
    """The thread budget this process was started with as a pool worker (None: not a pool worker, or none set).

    A task that runs work in threads of its own (e.g. a frame's stereo pairs)
    keeps within it, so a single-threaded worker stays on one core.
    """
    return _WORKER_THREADS


def make_executor(jobs: int | None = None) -> Executor:
    """A process pool of ``jobs`` workers (all CPUs by default); inline for 1.

    The workers end when this process ends, even when it is killed
    (:func:`_worker_init`). Linux sends the signal when the *thread* that
    started a worker ends, so keep a pool in the thread that made it.
    Inside a worker (:func:`lipcap.executor.in_worker`) it is always inline:
    a Dask worker's process may not have children, and a pool's worker
    already has its CPU.
    """
    jobs = default_jobs() if jobs in (None, 0) else int(jobs)
    if jobs <= 1 or in_worker():
        return _InlineExecutor()
    return process_pool(jobs, max(1, default_jobs() // jobs))  # each worker its share of the CPUs


def process_pool(workers: int, threads: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes, each with thread pools of ``threads`` (even for one worker).

    :func:`make_executor` runs one job inline, with all CPUs' threads; a
    benchmark of how work scales over workers compares pools of
    single-threaded workers, as a cluster of such workers runs it.
    """
    import multiprocessing as mp

    return ProcessPoolExecutor(max_workers=int(workers), mp_context=mp.get_context("spawn"),
                               initializer=_worker_init, initargs=(os.getpid(), int(threads)))


def _stop(ex: Executor, pending, own: bool) -> None:
    """Cancel what has not started; end our own pool's workers without waiting for their tasks."""
    for f in pending:
        f.cancel()
    if not own:
        return
    procs = list((getattr(ex, "_processes", None) or {}).values())  # ProcessPoolExecutor's workers
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        try:
            p.terminate()
        except (OSError, ValueError, AttributeError):  # already gone or closed
            pass


def _choose_executor(executor, jobs):
    """The executor for a run, and whether it is the run's own (to shut down)."""
    if executor is not None:
        return executor, False
    if jobs is None and not in_worker():
        default = current_default()
        if default is not None:
            spec, shared = default
            if shared is not None:
                return shared, False
            jobs = spec.workers
    return make_executor(jobs), True


@contextlib.contextmanager
def shared_executor(executor: Executor | None = None, jobs: int | None = None):
    """One executor for several :func:`run_tasks` calls (a stage's steps), its workers started once.

    Parameters
    ----------
    executor, jobs
        As :func:`run_tasks`: an executor given is yielded as it is (and not
        shut down); otherwise the pool (or the default of
        :func:`lipcap.executor.use_executor`) that ``run_tasks`` would make.

    Yields
    ------
    concurrent.futures.Executor
        Shut down on leaving the block; on an exception (Ctrl-C included) its
        workers are ended without waiting for their tasks.
    """
    ex, own = _choose_executor(executor, jobs)
    if not own:
        yield ex
        return
    try:
        yield ex
    except BaseException:
        _stop(ex, (), True)
        raise
    ex.shutdown()


def run_tasks(fn, tasks, *, executor: Executor | None = None, jobs: int | None = None, desc: str = "", progress: bool = True,
              on_result=None):
    """Run ``fn(task)`` for every task, with a progress bar.

    Parameters
    ----------
    fn : picklable callable
    tasks : iterable
        Picklable task descriptions (usually paths and options).
    executor : Executor, optional
        Used as given (not shut down). Otherwise a pool is made from
        ``jobs``; with neither, the default of
        :func:`lipcap.executor.use_executor` is used (a Dask cluster's
        executor, or a local pool of its size), else a pool of all CPUs.
        Inside a worker the tasks run inline.
    desc : str
        The progress bar's label.
    progress : bool
        Show a progress bar (only when stderr is a terminal).
    on_result : callable, optional
        ``on_result(index, task, result, exception)`` as each task ends. An
        exception it raises stops the run: tasks not yet started are
        cancelled and the exception propagates (e.g. a check on the first
        results that shows the rest to be wasted work).

    Returns
    -------
    list of (task, result, exception)
        In the order of ``tasks``; ``exception`` is ``None`` on success, so one
        failed frame does not lose the others.

    Notes
    -----
    Tasks are handed to the executor a few per worker at a time, in order,
    so that a stopped run (``on_result``, Ctrl-C) leaves little to cancel;
    on any exception, including ``KeyboardInterrupt``, pending tasks are
    cancelled and a pool made here is shut down without waiting for it.
    """
    from tqdm import tqdm

    tasks = list(tasks)
    ex, own = _choose_executor(executor, jobs)
    if isinstance(ex, _InlineExecutor):
        window = 1  # one at a time, so the bar moves and on_result can stop the run
    else:
        workers = getattr(ex, "_max_workers", None)
        # a Dask executor has no _max_workers: all is submitted, and its scheduler spreads it over the workers
        window = 2 * workers if workers else len(tasks)
    results = [None] * len(tasks)
    pending = {}
    try:
        # disable=None: tqdm shows the bar only on a terminal
        with tqdm(total=len(tasks), desc=desc, disable=None if progress else True, unit="task", leave=False) as bar:
            nxt = 0
            while nxt < len(tasks) or pending:
                while nxt < len(tasks) and len(pending) < window:
                    pending[ex.submit(fn, tasks[nxt])] = nxt
                    nxt += 1
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in sorted(done, key=pending.get):
                    i = pending.pop(f)
                    e = f.exception()
                    results[i] = (tasks[i], None if e else f.result(), e)
                    bar.update(1)
                    if on_result is not None:
                        on_result(i, *results[i])
    except BaseException:
        _stop(ex, pending, own)
        raise
    if own:
        ex.shutdown()
    return results


def raise_first_failure(results, describe) -> None:
    """Raise the first failed task of :func:`run_tasks` as one :class:`~lipcap.errors.LipcapError`.

    A ``LipcapError`` is raised as it is; any other exception becomes
    ``describe(task, n_failed) + " (<type>: <message>)"``.
    """
    from lipcap.errors import LipcapError

    failed = [(t, e) for t, _, e in results if e is not None]
    if not failed:
        return
    t, e = failed[0]
    if isinstance(e, LipcapError):
        raise e
    raise LipcapError(f"{describe(t, len(failed))} ({type(e).__name__}: {e})") from e
