"""The check, before any work, that an output folder can be made where the user asked.

It lives in :mod:`lipcap.atomic` beside :func:`~lipcap.atomic.check_replaceable`; this name stays for its callers.
"""

from __future__ import annotations

from lipcap.atomic import check_output_folder

__all__ = ["check_output_folder"]
