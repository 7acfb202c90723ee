"""The check, before any work, that an output folder can be made where the user asked."""

from __future__ import annotations

from pathlib import Path

from lipcap.errors import LipcapError

__all__ = ["check_output_folder"]


def check_output_folder(path, what: str) -> Path:
    """Refuse an output folder path that is a file or lies under one.

    Parameters
    ----------
    path : path-like
        The folder a command will write into (it may not exist yet).
    what : str
        What the folder is for, for the message (e.g. ``"the report"``).

    Returns
    -------
    Path

    Raises
    ------
    LipcapError
        If ``path`` or one of its existing parents is not a folder.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise LipcapError(f"{path}: is a file, not a folder for {what}; choose a folder (new or existing)")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise LipcapError(f"{path}: {parent} is a file, so no folder for {what} can be made under it")
            break
    return path
