"""Writes that never leave a half-written artefact behind, nor delete what lipcap did not write.

Every artefact is written under a temporary name in the same folder and
renamed over its final name only once it is complete, so an interrupted run
leaves either the previous artefact or none, never a truncated one.

A folder artefact carries a manifest, ``.lipcap-manifest.json``: the
program and version that wrote it, the kind of artefact, and every file
(with its size and digest) and sub-folder in it. A folder is replaced only when it is
absent, empty, or holds exactly what its manifest lists, for the same kind
of artefact, and nothing else, hidden files included. Anything else is
refused with a one-line error. ``overwrite=True`` writes into any folder
beside the files there: it replaces and removes only files a manifest
proves lipcap's, and refuses, before moving anything, an output file whose
name a file of the user's already holds.

Temporary names carry the host and the process id
(``.<name>.lipcap-<host>-<pid>-<random>.tmp``), so the next run recognises
the leftovers of a killed run on the same host and removes them.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import shutil
import socket
import tempfile
from pathlib import Path

import numpy as np

from lipcap import __version__
from lipcap.errors import LipcapError
from lipcap.npyfile import read_header

__all__ = [
    "MANIFEST",
    "atomic_path",
    "atomic_dir",
    "check_replaceable",
    "check_output_folder",
    "replace_dir",
    "remove_artefact",
    "FILES",
    "atomic_output",
    "check_file_replaceable",
    "record_file",
    "make_temp_dir",
    "temp_dir",
    "sweep_stale_temps",
    "write_manifest",
    "read_manifest",
    "unproven_entry",
    "save_npy",
    "save_json",
    "save_text",
    "load_npy",
    "load_json",
]

#: The file in a folder artefact that lists what lipcap wrote there.
MANIFEST = ".lipcap-manifest.json"
#: The file beside single-file outputs (a rig.yaml, a video) that lists those lipcap wrote in that folder.
FILES = ".lipcap-files.json"
_PROGRAM = "lipcap"
_HOST = hashlib.sha1(socket.gethostname().encode()).hexdigest()[:8]
_TEMP = re.compile(r"^\..+\.lipcap-(?P<host>[0-9a-f]{8})-(?P<pid>\d+)-[A-Za-z0-9_]+\.(?:tmp|old)(?:\..*)?$")


def _umask() -> int:
    # os.umask can only be read by setting it; restored at once.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _respect_umask(path: Path, *, folder: bool) -> None:
    """``mkstemp``/``mkdtemp`` create 0600/0700 whatever the umask; give artefacts the usual mode."""
    with contextlib.suppress(OSError):
        os.chmod(path, (0o777 if folder else 0o666) & ~_umask())


def _temp_prefix(path: Path) -> str:
    return f".{path.name}.lipcap-{_HOST}-{os.getpid()}-"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def sweep_stale_temps(folder) -> list[Path]:
    """Remove the temporary files and folders that killed lipcap runs on this host left in ``folder``.

    Only names of lipcap's own temporary pattern whose process is gone are
    removed; a live run's temporaries, and those of other hosts sharing the
    folder, are kept.

    Returns
    -------
    list of Path
        What was removed.
    """
    folder = Path(folder)
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for e in entries:
        m = _TEMP.match(e.name)
        if not m or m["host"] != _HOST or _pid_alive(int(m["pid"])):
            continue
        p = Path(e.path)
        if e.is_dir(follow_symlinks=False):
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
        removed.append(p)
    return removed


def _tmp_name(path: Path) -> Path:
    fd, name = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    _respect_umask(Path(name), folder=False)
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


def make_temp_dir(path) -> Path:
    """A new temporary folder beside ``path``, after removing a killed run's leftovers there."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale_temps(path.parent)
    tmp = Path(tempfile.mkdtemp(prefix=_temp_prefix(path), suffix=".tmp", dir=path.parent))
    _respect_umask(tmp, folder=True)
    return tmp


@contextlib.contextmanager
def temp_dir(path):
    """A scratch folder beside ``path`` for the length of a ``with`` block, named so a killed run's is swept."""
    tmp = make_temp_dir(path)
    try:
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def atomic_dir(path, *, artefact: str, overwrite: bool = False):
    """Yield a temporary folder that replaces the folder ``path`` on success.

    Parameters
    ----------
    path : path-like
        The artefact folder.
    artefact : str
        Its kind (e.g. ``"manifold-model"``), recorded in its manifest: a
        folder of another kind is never replaced.
    overwrite : bool
        See :func:`replace_dir`.

    The folder is checked before the caller's work starts (so a refused
    output costs nothing) and again when it is published.
    """
    path = Path(path)
    check_replaceable(path, artefact, overwrite=overwrite)
    tmp = make_temp_dir(path)
    try:
        yield tmp
        replace_dir(tmp, path, artefact=artefact, overwrite=overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# -- manifests ---------------------------------------------------------------------------------

def _stamp(p: Path) -> list:
    """What proves a file unchanged since lipcap wrote it: its size and a BLAKE2b digest of its bytes.

    The digest, not the modification time, so that an edit within the same
    clock tick is seen and a folder copied elsewhere is still proven.
    """
    h = hashlib.blake2b(digest_size=16)
    with open(p, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return [p.lstat().st_size, h.hexdigest()]


def _proves(stamp, p: Path) -> bool:
    """Whether a manifest's ``stamp`` proves the file ``p`` (size first: no read when it differs)."""
    return isinstance(stamp, list) and len(stamp) == 2 and p.lstat().st_size == stamp[0] and _stamp(p) == stamp


def _tree(folder: Path):
    """Files (relative POSIX paths), sub-folders and links of ``folder``, links not followed."""
    files, dirs, links = [], [], []
    for root, dnames, fnames in os.walk(folder, followlinks=False):
        r = Path(root)
        for d in list(dnames):
            rel = (r / d).relative_to(folder).as_posix()
            if (r / d).is_symlink():
                links.append(rel)
                dnames.remove(d)
            else:
                dirs.append(rel)
        for f in fnames:
            p = r / f
            rel = p.relative_to(folder).as_posix()
            if rel == MANIFEST:
                continue
            if p.is_symlink():
                links.append(rel)
            else:
                files.append(rel)
    return sorted(files), sorted(dirs), sorted(links)


def write_manifest(folder, artefact: str) -> dict:
    """Record everything in ``folder`` as written by lipcap, as artefact kind ``artefact``."""
    folder = Path(folder)
    files, dirs, links = _tree(folder)
    if links:
        raise ValueError(f"{folder / links[0]}: an artefact holds no symbolic links")
    stamps = {rel: _stamp(folder / rel) for rel in files}
    manifest = {"program": _PROGRAM, "version": __version__, "artefact": artefact, "files": stamps, "dirs": dirs}
    save_json(folder / MANIFEST, manifest)
    return manifest


def read_manifest(folder) -> dict | None:
    """The manifest of ``folder``, or ``None`` where there is none that lipcap wrote."""
    p = Path(folder) / MANIFEST
    try:
        m = json.loads(p.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    ok = (isinstance(m, dict) and m.get("program") == _PROGRAM and isinstance(m.get("artefact"), str)
          and isinstance(m.get("files"), dict) and isinstance(m.get("dirs"), list)
          and all(isinstance(v, list) and len(v) == 2 and isinstance(v[0], int) and isinstance(v[1], str)
                  for v in m["files"].values()))
    return m if ok else None


def unproven_entry(folder, artefact: str | None = None) -> str | None:
    """The first entry of ``folder`` that lipcap cannot prove it wrote, or ``None``.

    An entry is proven when the folder's manifest lists it, with the same
    size and digest for a file, and (when ``artefact`` is given) the manifest is of
    that kind of artefact. A sub-folder that is itself a lipcap artefact,
    proven by its own manifest (a report written into a model folder), is
    proven with everything in it. An empty folder proves nothing and needs
    nothing.
    """
    folder = Path(folder)
    files, dirs, links = _tree(folder)
    if links:
        return links[0]
    m = read_manifest(folder)
    if m is None:
        if (folder / MANIFEST).exists():
            return MANIFEST
        return files[0] if files else (dirs[0] if dirs else None)
    if artefact is not None and m["artefact"] != artefact:
        return MANIFEST
    # an artefact lipcap wrote inside this one (a model's report, say) is proven by its own manifest
    nested = []
    for d in dirs:
        if d in m["dirs"] or any(d.startswith(n + "/") for n in nested) or read_manifest(folder / d) is None:
            continue
        sub = unproven_entry(folder / d)
        if sub is not None:
            return f"{d}/{sub}"
        nested.append(d)
    inside = lambda rel: any(rel == n or rel.startswith(n + "/") for n in nested)  # noqa: E731
    files = [k for k in files if not inside(k)]
    dirs = [d for d in dirs if not inside(d)]
    for rel in files:
        if not _proves(m["files"].get(rel), folder / rel):
            return rel
    listed = set(m["dirs"])
    return next((d for d in dirs if d not in listed), None)


def _describe(dst: Path, entry: str, artefact: str) -> str:
    m = read_manifest(dst)
    if entry == MANIFEST and m is not None and m["artefact"] != artefact:
        return f"{dst}: holds a lipcap {m['artefact']}, not a {artefact}"
    if entry == MANIFEST:
        return f"{dst}: holds a {MANIFEST} that lipcap did not write"
    return f"{dst}: holds {entry!r}, which lipcap did not write there"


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


def check_replaceable(dst, artefact: str, *, overwrite: bool = False) -> None:
    """Refuse, before any work, an output folder that lipcap may not replace.

    ``dst`` may be absent, empty, or a folder that holds exactly what its
    manifest says lipcap wrote there, as the same kind of artefact; with
    ``overwrite`` any folder is accepted (only lipcap's files are then
    replaced). Otherwise a one-line :class:`~lipcap.errors.LipcapError`
    names what would be lost and how to proceed.
    """
    dst = Path(dst)
    if dst.is_symlink() or (dst.exists() and not dst.is_dir()):
        raise LipcapError(f"{dst}: is a file, not a {artefact} folder; refusing to replace it (choose a folder name)")
    if not dst.exists() or overwrite:
        return
    entry = unproven_entry(dst, artefact)
    if entry is not None:
        raise LipcapError(f"{_describe(dst, entry, artefact)}; refusing to replace it "
                          f"(choose a new or empty folder, or overwrite=True to replace only lipcap's own files there)")


def replace_dir(src, dst, *, artefact: str, overwrite: bool = False) -> None:
    """Publish the finished folder ``src`` at ``dst`` with its manifest.

    Parameters
    ----------
    src : path-like
        A complete folder (e.g. from :func:`make_temp_dir`); it is consumed.
    dst : path-like
        Replaced as a whole only when :func:`check_replaceable` allows it
        without ``overwrite``: the old folder is then lipcap's, proven file by
        file. Otherwise, with ``overwrite``, each new file is moved into
        ``dst`` and the files the old manifest listed that the new output
        lacks are removed; everything else in ``dst`` stays.
    artefact : str
        The kind of artefact, recorded in the manifest.
    """
    src, dst = Path(src), Path(dst)
    try:
        write_manifest(src, artefact)
        if not (dst.exists() or dst.is_symlink()):
            os.replace(src, dst)
            return
        check_replaceable(dst, artefact, overwrite=overwrite)
        if not dst.is_dir():
            raise LipcapError(f"{dst}: is a file, not a {artefact} folder; refusing to replace it")
        if unproven_entry(dst, artefact) is None:
            old = Path(tempfile.mkdtemp(prefix=_temp_prefix(dst), suffix=".old", dir=dst.parent))
            os.replace(dst, old / "x")
            os.replace(src, dst)
            shutil.rmtree(old, ignore_errors=True)
            return
        _merge_into(src, dst)
    except BaseException:
        shutil.rmtree(src, ignore_errors=True)
        raise


def remove_artefact(path, artefact: str) -> bool:
    """Delete the folder ``path`` only if its manifest proves it a lipcap ``artefact`` and nothing else.

    Returns
    -------
    bool
        Whether it was removed; a folder holding anything else is left as it is.
    """
    path = Path(path)
    if not path.is_dir() or path.is_symlink() or read_manifest(path) is None or unproven_entry(path, artefact) is not None:
        return False
    old = Path(tempfile.mkdtemp(prefix=_temp_prefix(path), suffix=".old", dir=path.parent))
    os.replace(path, old / "x")
    shutil.rmtree(old, ignore_errors=True)
    return True


def _merge_into(src: Path, dst: Path) -> None:
    """``--overwrite``: move ``src``'s files into ``dst`` beside the user's files, replacing none of them.

    Every target is checked before anything moves, so a refused merge leaves
    ``dst`` as it was.
    """
    old = read_manifest(dst)
    old_files = old["files"] if old is not None else {}
    new = read_manifest(src)
    if (dst / MANIFEST).exists() and old is None:
        raise LipcapError(f"{dst / MANIFEST}: a file lipcap did not write holds the name of its manifest; move it away")

    def proven(rel: str) -> bool:
        p = dst / rel
        return p.is_file() and not p.is_symlink() and _proves(old_files.get(rel), p)

    for rel in new["dirs"]:
        p = dst / rel
        if p.is_symlink() or (p.exists() and not p.is_dir()):
            raise LipcapError(f"{p}: a file lipcap did not write is where this output makes a folder; move it away")
    for rel in new["files"]:
        p = dst / rel
        if (p.exists() or p.is_symlink()) and not proven(rel):
            what = "a folder" if p.is_dir() and not p.is_symlink() else "a file lipcap did not write"
            raise LipcapError(f"{p}: {what} is where this output writes a file; move it away or choose a new folder")
    for rel in new["dirs"]:
        (dst / rel).mkdir(parents=True, exist_ok=True)
    for rel in new["files"]:
        os.replace(src / rel, dst / rel)
    for rel in old_files:
        if rel not in new["files"] and proven(rel):
            (dst / rel).unlink()
    # the manifest lists only what lipcap wrote; the user's files stay unlisted, so the folder
    # is never again replaced as a whole without --overwrite
    os.replace(src / MANIFEST, dst / MANIFEST)
    shutil.rmtree(src, ignore_errors=True)


# -- single-file outputs ------------------------------------------------------------------------

def _file_record(folder: Path) -> dict:
    try:
        r = json.loads((folder / FILES).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return {}
    ok = isinstance(r, dict) and r.get("program") == _PROGRAM and isinstance(r.get("files"), dict)
    return r["files"] if ok else {}


def check_file_replaceable(path, *, overwrite: bool = False) -> None:
    """Refuse, before any work, to replace a single output file that lipcap cannot prove it wrote.

    A file is lipcap's when the ``.lipcap-files.json`` beside it records its
    size and digest (:func:`record_file`); a file the user edited since is
    theirs. ``overwrite`` replaces the file named anyway.
    """
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        raise LipcapError(f"{path}: is a folder, not a file; refusing to replace it (choose a file name)")
    if overwrite or not (path.exists() or path.is_symlink()):
        return
    if path.is_symlink() or not _proves(_file_record(path.parent).get(path.name), path):
        raise LipcapError(f"{path}: exists and lipcap did not write it, or it was changed since; refusing to "
                          f"replace it (choose another name, or overwrite=True to replace it)")


def record_file(path) -> None:
    """Record the single output file ``path`` as lipcap's, so that a rerun may replace it."""
    path = Path(path)
    files = {k: v for k, v in _file_record(path.parent).items() if (path.parent / k).exists()}
    files[path.name] = _stamp(path)
    save_json(path.parent / FILES, {"program": _PROGRAM, "version": __version__, "files": files})


@contextlib.contextmanager
def atomic_output(path, *, overwrite: bool = False):
    """:func:`atomic_path` for a single output file the user named: checked first, recorded after."""
    check_file_replaceable(path, overwrite=overwrite)
    with atomic_path(path) as tmp:
        yield tmp
    record_file(path)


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
    """Load an ``.npy`` file without ever unpickling; one-line error if bad.

    The header is checked against the file's size first
    (:func:`lipcap.npyfile.read_header`), so a header that claims more data
    than the file holds is an error, not an allocation of that size.
    """
    path = Path(path)
    if not path.is_file():
        raise LipcapError(f"{path}: file not found")
    if not math.prod(read_header(path)[0]):
        mmap_mode = None  # numpy cannot map an empty array
    try:
        return np.load(path, mmap_mode=mmap_mode, allow_pickle=False)
    except ValueError as e:
        raise LipcapError(f"{path}: not a valid .npy array file ({e})") from None
    except (OSError, EOFError) as e:
        raise LipcapError(f"{path}: unreadable or truncated ({e})") from None


def load_json(path):
    """Load a JSON file; one-line error if missing or malformed."""

    path = Path(path)
    if not path.is_file():
        raise LipcapError(f"{path}: file not found")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LipcapError(f"{path}: malformed JSON ({e})") from None
