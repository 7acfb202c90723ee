"""One lipcap process per take and stage.

A stage that writes into a take (``reconstruct``, ``register``) holds an
exclusive, non-blocking ``fcntl.flock`` on ``TAKE/.lipcap-<stage>.lock`` for
the whole run. A second run of the same stage on the same take is refused at
once with a one-line error naming the holder's process id, instead of doing
all the work a second time. The kernel releases the lock when the holder's
process ends, however it ends, so a crashed run never leaves the take locked;
the lock file itself is left in place (removing it would let two processes
lock two different files of the same name).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path

from lipcap.errors import LipcapError

__all__ = ["stage_lock", "lock_path"]

#: How each stage is described in the refusal: "TAKE is being <verb> by another lipcap process".
_VERBS = {"reconstruct": "reconstructed", "register": "registered"}


def lock_path(take, stage: str) -> Path:
    """The lock file of ``stage`` in ``take``."""
    return Path(take) / f".lipcap-{stage}.lock"


@contextlib.contextmanager
def stage_lock(take, stage: str):
    """Hold the lock of ``stage`` on ``take`` for the duration of the ``with`` block.

    Parameters
    ----------
    take : path-like
        The take folder (must exist).
    stage : str
        The stage's command name (``"reconstruct"``, ``"register"``).

    Raises
    ------
    LipcapError
        When another process holds the lock (naming its process id), or the
        lock file cannot be created.
    """
    path = lock_path(take, stage)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise LipcapError(f"{path}: cannot create the lock file of lipcap {stage} ({e.strerror})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            pid = f" (pid {holder})" if holder.isdigit() else ""
            raise LipcapError(
                f"{Path(take)} is being {_VERBS.get(stage, stage + 'ed')} by another lipcap process{pid}; "
                f"wait for it to finish, or stop it and rerun") from None
        # the holder's pid, for the message above (the lock itself is the flock, not this text)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield path
    finally:
        os.close(fd)  # releases the flock
