"""Per-frame and per-take work through a ``concurrent.futures.Executor``.

Stages submit pure, picklable task functions whose inputs and outputs are
artefacts addressed by path. The default executor is a local process pool;
any ``Executor`` works, e.g. a Dask cluster's
``distributed.Client(...).get_executor()``.
"""

from __future__ import annotations

import os
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed

__all__ = ["default_jobs", "make_executor", "run_tasks", "raise_first_failure"]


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
        except BaseException as e:  # noqa: BLE001 - handed to the caller via the future
            f.set_exception(e)
        return f


def make_executor(jobs: int | None = None) -> Executor:
    """A process pool of ``jobs`` workers (all CPUs by default); inline for 1."""
    jobs = default_jobs() if jobs in (None, 0) else int(jobs)
    if jobs <= 1:
        return _InlineExecutor()
    import multiprocessing as mp

    return ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"))


def run_tasks(fn, tasks, *, executor: Executor | None = None, jobs: int | None = None, desc: str = "", progress: bool = True):
    """Run ``fn(task)`` for every task, with a progress bar.

    Parameters
    ----------
    fn : picklable callable
    tasks : iterable
        Picklable task descriptions (usually paths and options).
    executor : Executor, optional
        Used as given (not shut down); otherwise one is made from ``jobs``.

    Returns
    -------
    list of (task, result, exception)
        In the order of ``tasks``; ``exception`` is ``None`` on success, so one
        failed frame does not lose the others.
    """
    from tqdm import tqdm

    tasks = list(tasks)
    own = executor is None
    ex = make_executor(jobs) if own else executor
    results = [None] * len(tasks)
    try:
        futures = {ex.submit(fn, t): i for i, t in enumerate(tasks)}
        with tqdm(total=len(tasks), desc=desc, disable=not progress, unit="task", leave=False) as bar:
            for f in as_completed(futures):
                i = futures[f]
                e = f.exception()
                results[i] = (tasks[i], None if e else f.result(), e)
                bar.update(1)
    finally:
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
