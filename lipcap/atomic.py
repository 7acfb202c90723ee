"""Writes that never leave a half-written artefact behind.

Every artefact is written under a temporary name in the same folder and
renamed over its final name only once it is complete, so an interrupted run
leaves either the previous artefact or none, never a truncated one.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

__all__ = [
    "atomic_path",
    "atomic_dir",
    "check_replaceable",
    "save_npy",
    "save_json",
    "save_text",
    "load_npy",
    "load_json",
]


def _tmp_name(path: Path) -> Path:
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    return Path(name)


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary file name that is renamed to ``path`` on success.

    The temporary name keeps ``path``'s suffix so that writers which pick
    a format from the extension (OpenCV, imageio) still work.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


@contextlib.contextmanager
def atomic_dir(path):
    """Yield a temporary folder that replaces the folder ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        replace_dir(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


#: A folder holding one of these, as the new output does, is a previous version of it.
_SIGNATURES = ("meta.json", "model.json", "calibration.json", "summary.json", "session.json", "settings.json")


def _replaceable(src: Path, dst: Path):
    """``None`` if ``dst`` may be replaced by ``src``, else the name of a file it would lose."""
    if not dst.is_dir():
        return dst.name
    new = {p.name for p in src.iterdir()}
    old = [p.name for p in dst.iterdir() if not p.name.startswith(".")]
    if any(n in new and (dst / n).is_file() for n in _SIGNATURES):
        return None  # an earlier version of the same kind of output
    foreign = [n for n in old if n not in new]
    return foreign[0] if foreign else None


def check_replaceable(dst, signature: str, what: str) -> None:
    """Refuse, before any work, an output folder that is not an earlier version of the output.

    ``dst`` may be absent, empty, or hold ``signature`` (e.g. ``meta.json``);
    otherwise a one-line :class:`~lipcap.errors.LipcapError` names a file
    that would be lost. :func:`replace_dir` applies the same rule when the
    output is published; this check only makes it fail early.
    """
    from lipcap.errors import LipcapError

    dst = Path(dst)
    if not dst.exists() or (dst / signature).is_file():
        return
    if not dst.is_dir():
        raise LipcapError(f"{dst}: is a file, not {what} folder; refusing to replace it")
    other = next((p.name for p in dst.iterdir() if not p.name.startswith(".")), None)
    if other is not None:
        raise LipcapError(f"{dst}: holds {other!r} and is not {what}; refusing to replace it (choose a new or empty folder)")


def replace_dir(src, dst) -> None:
    """Move the finished folder ``src`` to ``dst``, replacing an earlier version of it.

    ``dst`` is replaced only when it is absent, empty, or an earlier version
    of the same output (it holds nothing the new one does not, or the same
    signature file such as ``meta.json``); anything else is refused with a
    one-line error and left as it was, so a mistyped output path never
    deletes a user's files.
    """
    from lipcap.errors import LipcapError

    src, dst = Path(src), Path(dst)
    if dst.exists() or dst.is_symlink():
        lost = _replaceable(src, dst)
        if lost is not None:
            shutil.rmtree(src, ignore_errors=True)
            what = "is a file, not an output folder" if not dst.is_dir() else f"holds {lost!r}, which is not part of this output"
            raise LipcapError(f"{dst}: {what}; refusing to replace it (choose a new or empty folder)")
        old = dst.with_name(f".{dst.name}.old-{os.getpid()}")
        os.replace(dst, old)
        os.replace(src, dst)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(src, dst)


def save_npy(path, array) -> None:
    """Save an array atomically as ``.npy`` (never with pickled objects)."""
    array = np.asarray(array)
    if array.dtype.hasobject:
        raise TypeError("object arrays cannot be saved: lipcap files never hold pickles")
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.save(f, array, allow_pickle=False)


def save_json(path, obj) -> None:
    """Save ``obj`` as indented JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, default=_json_default) + "\n")


def save_text(path, text: str) -> None:
    """Save a text file atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def load_npy(path, *, mmap_mode=None) -> np.ndarray:
    """Load an ``.npy`` file without ever unpickling; one-line error if bad."""
    from lipcap.errors import LipcapError

    path = Path(path)
    if not path.is_file():
        raise LipcapError(f"{path}: file not found")
    try:
        return np.load(path, mmap_mode=mmap_mode, allow_pickle=False)
    except ValueError as e:
        raise LipcapError(f"{path}: not a valid .npy array file ({e})") from None
    except (OSError, EOFError) as e:
        raise LipcapError(f"{path}: unreadable or truncated ({e})") from None


def load_json(path):
    """Load a JSON file; one-line error if missing or malformed."""
    from lipcap.errors import LipcapError

    path = Path(path)
    if not path.is_file():
        raise LipcapError(f"{path}: file not found")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LipcapError(f"{path}: malformed JSON ({e})") from None
