"""What a command shows on the terminal: log messages through :mod:`logging`, progress bars on a terminal only.

Every verb has ``-q/--quiet`` (warnings and errors only, no progress bars)
and ``-v/--verbose`` (debug messages); ``--json`` keeps stdout for the one
JSON object and hides the bars too.
"""

from __future__ import annotations

import logging
import sys

__all__ = ["configure", "progress_enabled", "log"]

#: The project's logger; stages log under ``lipcap.<stage>``.
log = logging.getLogger("lipcap")


class _Format(logging.Formatter):
    def format(self, record):
        level = "" if record.levelno == logging.INFO else f"{record.levelname.lower()}: "
        return f"lipcap: {level}{record.getMessage()}"


def configure(*, quiet: bool = False, verbose: bool = False) -> None:
    """Send lipcap's log messages to stderr, one line each, at the level the flags ask for."""
    level = logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Format())
    log.handlers[:] = [handler]
    log.setLevel(level)
    log.propagate = False


def progress_enabled(args=None) -> bool:
    """Progress bars only on a terminal, and not with ``-q`` or ``--json``."""
    if args is not None and (getattr(args, "quiet", False) or getattr(args, "json", False)):
        return False
    return sys.stderr.isatty()
