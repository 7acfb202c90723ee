"""Where per-frame work runs: ``--executor SPEC``, ``LIPCAP_EXECUTOR`` and the process-wide default.

A SPEC is one of

``local[:N]``
    a process pool of ``N`` workers on this machine (all CPUs without
    ``N``; ``local:1`` runs everything in this process). The default.
``dask://HOST:PORT``
    an existing Dask scheduler (``distributed.Client("tcp://HOST:PORT")``).
``dask-local[:N]``
    a ``distributed.LocalCluster`` of ``N`` single-threaded worker
    processes, started for the command and closed after it.

:func:`use_executor` makes a SPEC the default of every
:func:`lipcap.parallel.run_tasks` call that is given neither ``executor``
nor ``jobs``, so that the stages take a cluster without a parameter of
their own; the command line opens it around the verbs of
:data:`PARALLEL_VERBS`. On Dask, tasks are submitted with ``pure=False``
(a frame whose image was fixed is computed again, not answered from the
cache of the earlier failure) and without ``retries`` (a genuine failure
is reported, not redone); the scheduler itself reruns the tasks of a
worker that is lost, up to ``distributed.scheduler.allowed-failures``
times per task. Task paths must be absolute: the stages resolve them
before they submit, since workers run in other directories.

``distributed`` is imported only when a Dask SPEC is opened: it is heavy
and optional.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import threading
from dataclasses import dataclass

from lipcap.errors import LipcapError, UsageError

__all__ = ["ENV_VAR", "EPILOG", "PARALLEL_VERBS", "ExecutorSpec", "parse_spec", "use_executor", "current_default", "in_worker",
           "mark_worker", "add_executor_option", "executor_from_args"]

#: the environment variable read when a verb is given no ``--executor``
ENV_VAR = "LIPCAP_EXECUTOR"

#: set in the process pool's workers (:func:`mark_worker`): a task there runs its own tasks inline
WORKER_ENV = "LIPCAP_IN_WORKER"

#: the verbs whose work runs per frame, view or camera through ``run_tasks``; they take ``--executor``.
#: ``manifold build`` runs its block tasks on a Dask SPEC and in its own process on a local one (they are
#: BLAS-bound; docs/manifold.md "Out of core"); ``synth`` runs ``synth evaluate``'s held-out sentences on it
#: (one utterance's synthesis has no parallel work). (``rig speech`` and ``template`` run in one process.)
PARALLEL_VERBS = ("rig render", "rig boards", "calibrate", "reconstruct", "register", "manifold build", "synth",
                  "batch")

GRAMMAR = "local, local:N, dask://HOST:PORT or dask-local:N"

#: the top-level ``lipcap --help`` text on where the work runs
EPILOG = (f"--executor SPEC ({GRAMMAR}; default ${ENV_VAR}, else the local pool of all CPUs) runs the per-frame work "
          f"of: {', '.join(PARALLEL_VERBS)}. See docs/scale-out.md.")


@dataclass(frozen=True)
class ExecutorSpec:
    """A parsed SPEC: ``kind`` is ``"local"``, ``"dask"`` or ``"dask-local"``.

    ``workers`` is the pool's size (``None``: all CPUs); ``address`` the
    scheduler's (``tcp://HOST:PORT``) for ``"dask"``.
    """

    kind: str
    workers: int | None = None
    address: str | None = None

    def __str__(self) -> str:
        if self.kind == "dask":
            return "dask://" + self.address.removeprefix("tcp://")
        return self.kind + ("" if self.workers is None else f":{self.workers}")


_COUNT = re.compile(r"[1-9][0-9]{0,5}")
_HOST = re.compile(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?)")


def parse_spec(spec: str, *, source: str = "--executor") -> ExecutorSpec:
    """Parse a SPEC (see the module notes).

    Parameters
    ----------
    spec : str
    source : str
        Where the SPEC came from, for the message (``--executor`` or
        ``LIPCAP_EXECUTOR``).

    Raises
    ------
    UsageError
        One line naming ``source`` and the grammar.
    """
    if not isinstance(spec, str):
        raise TypeError(f"spec must be a str, not {type(spec).__name__}")
    s = spec.strip()
    bad = UsageError(f"{source} {spec!r}: not an executor; give {GRAMMAR}")
    if s.startswith("dask://"):
        host, sep, port = s[len("dask://"):].rpartition(":")
        if not (sep and _HOST.fullmatch(host) and re.fullmatch(r"[0-9]{1,5}", port) and 0 < int(port) < 65536):
            raise UsageError(f"{source} {spec!r}: a scheduler is dask://HOST:PORT, e.g. dask://localhost:8786")
        return ExecutorSpec("dask", address=f"tcp://{host}:{int(port)}")
    kind, sep, n = s.partition(":")
    if kind not in ("local", "dask-local"):
        raise bad
    if not sep:
        return ExecutorSpec(kind)
    if not _COUNT.fullmatch(n):
        raise UsageError(f"{source} {spec!r}: the number of workers must be a whole number of at least 1")
    return ExecutorSpec(kind, workers=int(n))


# the process-wide default: a module global, not a context variable, so that the threads of a pool
# (and of an in-process Dask worker) see what the command opened
_default: tuple[ExecutorSpec, object] | None = None
_default_lock = threading.Lock()


def current_default():
    """``(spec, executor)`` opened by the innermost :func:`use_executor`, or ``None``.

    ``executor`` is a shared ``concurrent.futures.Executor`` for Dask specs
    and ``None`` for ``local`` ones (``run_tasks`` makes its pool per run).
    """
    return _default


def in_worker() -> bool:
    """Whether this code runs inside a task: in a pool worker of lipcap's or in a Dask worker."""
    if os.environ.get(WORKER_ENV) == "1":
        return True
    distributed = sys.modules.get("distributed")  # a Dask worker has imported it; anyone else need not
    if distributed is None:
        return False
    try:
        distributed.get_worker()
    except ValueError:
        return False
    return True


def mark_worker() -> None:
    """Mark this process as a pool worker (see :func:`in_worker`)."""
    os.environ[WORKER_ENV] = "1"


@contextlib.contextmanager
def _dask_client(spec: ExecutorSpec):
    try:
        import distributed
    except ImportError:
        raise UsageError(f"--executor {spec}: needs the 'distributed' package (pip install 'lipcap[dask]')") from None
    import logging

    cluster = None
    if spec.kind == "dask":
        try:
            client = distributed.Client(spec.address, timeout="10s")
        except (OSError, TimeoutError) as e:
            raise LipcapError(f"--executor {spec}: no Dask scheduler answers at {spec.address} ({type(e).__name__}); "
                              f"start one with 'dask scheduler' or check the address") from None
    else:
        from lipcap.parallel import default_jobs

        # single-threaded worker processes, as the local pool's: the stages' numerics use their own threads
        cluster = distributed.LocalCluster(n_workers=spec.workers or default_jobs(), threads_per_worker=1, processes=True,
                                           dashboard_address=":0", silence_logs=logging.ERROR)
        client = distributed.Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@contextlib.contextmanager
def use_executor(spec):
    """Make ``spec`` the default of :func:`lipcap.parallel.run_tasks` within the block.

    Parameters
    ----------
    spec : str, ExecutorSpec or None
        A SPEC; ``None`` leaves the default as it is.

    Yields
    ------
    concurrent.futures.Executor or None
        The Dask executor (submitting with ``pure=False``), or ``None`` for
        a local spec. A cluster started here (``dask-local``) is closed,
        and the client's tasks cancelled, on leaving the block.
    """
    global _default
    if spec is None:
        yield None
        return
    s = parse_spec(spec) if isinstance(spec, str) else spec
    if not isinstance(s, ExecutorSpec):
        raise TypeError(f"spec must be a str or an ExecutorSpec, not {type(spec).__name__}")
    with contextlib.ExitStack() as stack:
        ex = None
        if s.kind != "local":
            client = stack.enter_context(_dask_client(s))
            ex = client.get_executor(pure=False)
        with _default_lock:
            before, _default = _default, (s, ex)
        try:
            yield ex
        finally:
            with _default_lock:
                _default = before


# -- the command line ---------------------------------------------------------------------------
def add_executor_option(verb) -> None:
    """``--executor SPEC`` on ``verb`` if it is one of :data:`PARALLEL_VERBS`."""
    name = verb.prog.partition(" ")[2]
    if name not in PARALLEL_VERBS:
        return
    g = verb.add_argument_group("where the work runs")
    g.add_argument("--executor", dest="executor_spec", metavar="SPEC", default=None,
                   help=f"{GRAMMAR}: a local pool (the default, all CPUs), an existing Dask scheduler, or a Dask "
                        f"cluster of N processes started for this command (default: ${ENV_VAR}, else local; "
                        f"--jobs N is local:N; see docs/scale-out.md)")


def executor_from_args(args):
    """The :func:`use_executor` block for a parsed command line.

    ``--executor`` overrides ``LIPCAP_EXECUTOR``, which overrides the local
    pool; ``--jobs N`` is ``local:N``. A verb without ``--executor`` gets
    ``contextlib.nullcontext()``.

    Raises
    ------
    UsageError
        ``--jobs`` and ``--executor`` both given, or a bad SPEC.
    """
    if not hasattr(args, "executor_spec"):
        return contextlib.nullcontext()
    jobs = getattr(args, "jobs", None)
    if args.executor_spec is not None and jobs is not None:
        raise UsageError(f"--jobs {jobs} and --executor {args.executor_spec} both given: give one (--jobs N is --executor local:N)")
    if args.executor_spec is not None:
        return use_executor(parse_spec(args.executor_spec))
    if jobs is not None:
        return contextlib.nullcontext()  # the stage passes jobs on to run_tasks itself
    env = os.environ.get(ENV_VAR, "").strip()
    return use_executor(parse_spec(env, source=ENV_VAR)) if env else contextlib.nullcontext()
