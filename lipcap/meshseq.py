"""The mesh-sequence format: one topology, many frames, streamed to disk.

A mesh sequence is a folder::

    meta.json          format, version, fps, units, n_frames, n_vertices, groups
    faces.npy          int32   [T, 3]      triangle vertex indices
    vertices.npy       float32 [N, V, 3]   millimetres, face frame (memory-mappable)
    frame_sentence.npy int32   [N]         index into sentences.json of each frame
    frame_time.npy     float64 [N]         seconds since the start of the frame's sentence
    sentences.json     [{"id", "text", "start", "frames"}]  in frame order
    phones/<id>.phn    TIMIT phone labels of each sentence (times from the sentence start)
    extras/<name>.npy  optional per-frame arrays [N, ...] (e.g. ground truth)
    audio.wav          optional: the sound (meta.json "audio" says where it starts)

The face frame: x towards the subject's left, y up, z out of the face
towards the cameras; millimetres; time in frames at ``fps`` (60 by default).

:class:`MeshSequenceWriter` streams frames to disk sentence by sentence and
publishes the folder atomically on :meth:`~MeshSequenceWriter.close`;
:class:`MeshSequence` reads it lazily (``vertices`` is a read-only memmap)
and in chunks.
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lipcap.atomic import MANIFEST, check_replaceable, load_json, load_npy, make_temp_dir, replace_dir, save_json, save_npy
from lipcap.errors import LipcapError
from lipcap.npyfile import read_header
from lipcap.phones import Phone, format_phn, read_labels, read_phn

__all__ = ["MeshSequence", "MeshSequenceWriter", "Sentence", "write_mesh_sequence", "REQUIRED_GROUPS", "attach_phones",
           "read_sentence_labels", "attach_label_folder", "SILENCE"]

FORMAT = "lipcap-mesh-sequence"
ARTEFACT = "mesh sequence"  # the kind recorded in the folder's manifest
VERSION = 1
REQUIRED_GROUPS = ("lips", "inner_lips", "upper_face")
MAX_FPS = 10_000  # frames a second accepted in meta.json
_HEADER_BYTES = 256  # reserved .npy header, rewritten with the final shape on close
_OWN_FILES = frozenset(("meta.json", "faces.npy", "vertices.npy", "frame_sentence.npy", "frame_time.npy",
                        "sentences.json", "phones", "extras"))


@dataclass
class Sentence:
    """One sentence (or take) of a mesh sequence: frames ``start`` to ``start + frames``."""

    id: str
    start: int
    frames: int
    text: str = ""
    phones: list[Phone] = field(default_factory=list)

    @property
    def stop(self) -> int:
        return self.start + self.frames

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)


def _npy_header(shape, dtype) -> bytes:
    d = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False, "shape": tuple(shape)}
    body = repr(d).encode("latin1")
    pad = _HEADER_BYTES - 10 - len(body) - 1
    if pad < 0:
        raise ValueError("shape too large for the reserved header")
    return b"\x93NUMPY\x01\x00" + (_HEADER_BYTES - 10).to_bytes(2, "little") + body + b" " * pad + b"\n"


class MeshSequenceWriter:
    """Write a mesh sequence frame by frame without holding it in memory.

    Parameters
    ----------
    path : path-like
        The folder to create. It appears (replacing an old one) only when
        :meth:`close` succeeds; until then everything lives in a hidden
        temporary folder beside it.
    faces : array [T, 3]
    groups : dict of str to index arrays
        Named vertex groups; ``lips``, ``inner_lips`` and ``upper_face`` are
        required by the manifold stage.
    fps : float
    meta : dict, optional
        Extra entries for ``meta.json``.
    overwrite : bool
        Accept an output folder that lipcap cannot prove it wrote; only
        lipcap's files there are replaced (:func:`lipcap.atomic.replace_dir`).

    Examples
    --------
    >>> with MeshSequenceWriter(out, faces, groups) as w:        # doctest: +SKIP
    ...     w.begin_sentence("s001", text="...", phones=phones)
    ...     for frame in frames:
    ...         w.append(frame)
    """

    def __init__(self, path, faces, groups, *, fps: float = 60.0, meta: dict | None = None, overwrite: bool = False):
        self.path = Path(path)
        self.faces = np.ascontiguousarray(faces, dtype=np.int32)
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f"faces must be [T, 3], got {self.faces.shape}")
        self.n_vertices = int(self.faces.max()) + 1 if self.faces.size else 0
        self.groups = {k: [int(i) for i in np.asarray(v).ravel()] for k, v in groups.items()}
        self.fps = float(fps)
        self.meta = dict(meta or {})
        self.overwrite = bool(overwrite)
        check_replaceable(self.path, ARTEFACT, overwrite=self.overwrite)  # fail before the work, not after it
        self._tmp = make_temp_dir(self.path)
        self._vf = open(self._tmp / "vertices.npy", "wb")
        self._vf.write(b"\0" * _HEADER_BYTES)
        self._n = 0
        self._sentence_of_frame: list[np.ndarray] = []
        self._time_of_frame: list[np.ndarray] = []
        self._sentences: list[Sentence] = []
        self._extras: dict[str, list[np.ndarray]] = {}
        self._closed = False

    # -- writing -------------------------------------------------------------------
    def begin_sentence(self, id: str, *, text: str = "", phones=()) -> None:
        """Start a new sentence; following frames belong to it."""
        if any(s.id == id for s in self._sentences):
            raise ValueError(f"duplicate sentence id {id!r}")
        if "/" in id or id.startswith("."):
            raise ValueError(f"sentence id {id!r} must be a plain file name")
        self._sentences.append(Sentence(id=id, start=self._n, frames=0, text=text, phones=list(phones)))

    def append(self, frames, **extras) -> None:
        """Append one frame [V, 3] or a block of frames [n, V, 3] to the current sentence.

        Keyword arguments are per-frame extra arrays ([n, ...] or one row for
        a single frame), stored under ``extras/<name>.npy``.
        """
        if not self._sentences:
            raise ValueError("begin_sentence() must be called before append()")
        frames = np.asarray(frames, dtype=np.float32)
        single = frames.ndim == 2
        if single:
            frames = frames[None]
        if frames.shape[1:] != (self.n_vertices, 3):
            raise ValueError(f"frames must be [n, {self.n_vertices}, 3], got {frames.shape}")
        if not np.isfinite(frames).all():
            raise ValueError(f"frame {self._n}: vertices contain NaN or inf")
        n = frames.shape[0]
        s = self._sentences[-1]
        self._vf.write(np.ascontiguousarray(frames).tobytes())
        self._sentence_of_frame.append(np.full(n, len(self._sentences) - 1, np.int32))
        self._time_of_frame.append((s.frames + np.arange(n)) / self.fps)
        s.frames += n
        self._n += n
        for name, value in extras.items():
            value = np.asarray(value)
            if single:
                value = value[None]
            if value.shape[0] != n:
                raise ValueError(f"extra {name!r} has {value.shape[0]} rows for {n} frames")
            self._extras.setdefault(name, []).append(value)

    def set_phones(self, phones) -> None:
        """Set the phone labels of the current sentence (seconds from its start)."""
        self._sentences[-1].phones = list(phones)

    def attach(self, name: str, source) -> Path:
        """Copy the file ``source`` into the sequence as ``name`` (e.g. its sound, ``audio.wav``).

        The copy is made now, into the temporary folder, so that the folder's
        manifest lists it when :meth:`close` publishes the sequence.

        Raises
        ------
        ValueError
            For a name that is not a plain file name, or one of the format's own files.
        LipcapError
            When ``source`` cannot be read.
        """
        if self._closed:
            raise ValueError("attach() after close()")
        if not name or "/" in name or "\\" in name or name.startswith(".") or name in _OWN_FILES:
            raise ValueError(f"attached file name {name!r} must be a plain file name, not one of the format's own")
        dst = self._tmp / name
        try:
            shutil.copyfile(source, dst)
        except OSError as e:
            raise LipcapError(f"{source}: cannot be copied into the sequence ({e.strerror})") from None
        return dst

    # -- finishing -----------------------------------------------------------------
    def close(self) -> Path:
        """Finish all files and publish the folder at ``path``."""
        if self._closed:
            return self.path
        self._vf.seek(0)
        self._vf.write(_npy_header((self._n, self.n_vertices, 3), np.float32))
        self._vf.close()
        t = self._tmp
        save_npy(t / "faces.npy", self.faces)
        cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)  # noqa: E731
        save_npy(t / "frame_sentence.npy", cat(self._sentence_of_frame, np.int32))
        save_npy(t / "frame_time.npy", cat(self._time_of_frame, np.float64))
        (t / "phones").mkdir(exist_ok=True)
        for s in self._sentences:
            if s.phones:
                (t / "phones" / f"{s.id}.phn").write_text(format_phn(s.phones))
        save_json(t / "sentences.json", [{"id": s.id, "text": s.text, "start": s.start, "frames": s.frames} for s in self._sentences])
        if self._extras:
            (t / "extras").mkdir(exist_ok=True)
            for name, parts in self._extras.items():
                save_npy(t / "extras" / f"{name}.npy", np.concatenate(parts))
        meta = {
            "format": FORMAT,
            "version": VERSION,
            "fps": self.fps,
            "units": "mm",
            "coordinates": "face frame: x to the subject's left, y up, z out of the face towards the cameras",
            "n_frames": self._n,
            "n_vertices": self.n_vertices,
            "n_faces": int(self.faces.shape[0]),
            **self.meta,
            "groups": self.groups,
        }
        save_json(t / "meta.json", meta)
        replace_dir(t, self.path, artefact=ARTEFACT, overwrite=self.overwrite)
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Discard everything written so far."""
        if not self._closed:
            self._vf.close()
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


def write_mesh_sequence(path, vertices, faces, groups, *, fps=60.0, sentences=None, meta=None, extras=None,
                        overwrite: bool = False) -> Path:
    """Write an in-memory sequence (small data, tests) in the mesh-sequence format.

    Parameters
    ----------
    vertices : array [N, V, 3]
    sentences : list of Sentence, optional
        Covering all frames in order; one sentence ``"s0"`` by default.
    extras : dict of str to [N, ...] arrays, optional
    overwrite : bool
        As for :class:`MeshSequenceWriter`.
    """
    vertices = np.asarray(vertices, dtype=np.float32)
    if sentences is None:
        sentences = [Sentence("s0", 0, vertices.shape[0])]
    extras = extras or {}
    with MeshSequenceWriter(path, faces, groups, fps=fps, meta=meta, overwrite=overwrite) as w:
        for s in sentences:
            w.begin_sentence(s.id, text=s.text, phones=s.phones)
            w.append(vertices[s.slice], **{k: np.asarray(v)[s.slice] for k, v in extras.items()})
    return Path(path)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


#: meta.json keys the reader needs: key -> (test, what the value must be); "groups" is checked on its own
_META_KEYS = {
    "format": (lambda v: v == FORMAT, f"{FORMAT!r}"),
    "version": (lambda v: _is_int(v) and v == VERSION, f"{VERSION}"),
    "n_frames": (lambda v: _is_int(v) and v >= 0, "a non-negative integer"),
    "n_vertices": (lambda v: _is_int(v) and v >= 0, "a non-negative integer"),
    "groups": (lambda v: isinstance(v, dict), "an object of vertex-index lists"),
}
#: optional meta.json keys: key -> (test, what the value must be, default)
_META_OPTIONAL = {
    # a capture rate; above it, per-frame arrays sized by fps x seconds would be huge
    "fps": (lambda v: _is_number(v) and 0 < v <= MAX_FPS, f"a number of frames a second in (0, {MAX_FPS}]", 60.0),
    # vertices.npy is read as millimetres: a sequence in other units would be scaled wrongly everywhere
    "units": (lambda v: v == "mm", "'mm' (vertices in millimetres)", "mm"),
    "n_faces": (lambda v: _is_int(v) and v >= 0, "a non-negative integer", None),
}




class MeshSequence:
    """A mesh sequence on disk, read lazily.

    Parameters
    ----------
    path : path-like
        The sequence folder.

    Attributes
    ----------
    vertices : np.memmap [N, V, 3] float32, read-only
    faces : ndarray [T, 3] int32
    meta : dict
    fps : float
    groups : dict of str to int ndarray
    sentences : list of Sentence (phones loaded lazily via :meth:`phones`)
    frame_sentence, frame_time : ndarray [N]

    Raises
    ------
    LipcapError
        If a file is missing, truncated or inconsistent with the others,
        naming the file and what is wrong.
    """

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise LipcapError(f"{self.path}: no mesh sequence here (not a folder)")
        self.meta = self._read_meta()
        self.fps = float(self.meta.get("fps", 60.0))
        self.vertices = self._open_vertices()
        n, v = self.vertices.shape[:2]
        mp = self.path / "meta.json"
        if self.meta["n_frames"] != n or self.meta["n_vertices"] != v:
            raise LipcapError(f"{mp}: says {self.meta['n_frames']} frames x {self.meta['n_vertices']} vertices, "
                              f"vertices.npy holds {n} x {v}")
        self.faces = self._int_array("faces.npy", lambda s: len(s) == 2 and s[1] == 3, "[T, 3]")
        if self.faces.size and (self.faces.max() >= v or self.faces.min() < 0):
            raise LipcapError(f"{self.path / 'faces.npy'}: vertex index {int(self.faces.max() if self.faces.max() >= v else self.faces.min())} "
                              f"outside the {v} vertices of vertices.npy")
        if "n_faces" in self.meta and self.meta["n_faces"] != len(self.faces):
            raise LipcapError(f"{mp}: says {self.meta['n_faces']} faces, faces.npy holds {len(self.faces)}")
        self.faces = self.faces.astype(np.int32)
        self.groups = {}
        for k, g in self.meta["groups"].items():
            # type(i) is int: what _is_int accepts of JSON's values (not bool), checked in C for long groups
            if not isinstance(g, list) or not set(map(type, g)) <= {int}:
                raise LipcapError(f"{mp}: vertex group {k!r} is not a list of integer vertex indices")
            g = np.asarray(g, dtype=np.int64)
            if g.size and (g.max() >= v or g.min() < 0):
                raise LipcapError(f"{mp}: vertex group {k!r} holds index {int(g.max() if g.max() >= v else g.min())}, "
                                  f"outside the {v} vertices")
            self.groups[k] = g
        self.sentences = self._read_sentences(n)
        fs = self._int_array("frame_sentence.npy", lambda s: s == (n,), f"[{n}] (one per frame)")
        expect = np.repeat(np.arange(len(self.sentences)), [s.frames for s in self.sentences])
        if not np.array_equal(fs, expect):
            i = int(np.flatnonzero(fs != expect)[0])
            raise LipcapError(f"{self.path / 'frame_sentence.npy'}: frame {i} is given sentence {int(fs[i])}, "
                              f"sentences.json puts it in sentence {int(expect[i])}")
        self.frame_sentence = fs.astype(np.int32)
        ft = load_npy(self.path / "frame_time.npy")
        if ft.shape != (n,) or ft.dtype.kind not in "fiu":
            raise LipcapError(f"{self.path / 'frame_time.npy'}: {ft.dtype} array of shape {ft.shape}, expected [{n}] numbers (one per frame)")
        if not np.isfinite(ft).all():
            raise LipcapError(f"{self.path / 'frame_time.npy'}: frame {int(np.flatnonzero(~np.isfinite(ft))[0])} has a NaN or infinite time")
        self.frame_time = ft.astype(np.float64)

    def _read_meta(self) -> dict:
        p = self.path / "meta.json"
        meta = load_json(p)
        if not isinstance(meta, dict):
            raise LipcapError(f"{p}: expected a JSON object, found {type(meta).__name__}")
        if meta.get("format") != FORMAT:
            raise LipcapError(f"{p}: not a lipcap mesh sequence (format is {meta.get('format')!r})")
        for key, (ok, what) in _META_KEYS.items():
            if key not in meta:
                raise LipcapError(f"{p}: no {key!r} entry")
            if not ok(meta[key]):
                raise LipcapError(f"{p}: {key!r} is {meta[key]!r}, expected {what}")
        for key, (ok, what, _) in _META_OPTIONAL.items():
            if key in meta and not ok(meta[key]):
                shown = repr(meta[key])
                raise LipcapError(f"{p}: {key!r} is {shown if len(shown) <= 40 else shown[:37] + '...'}, "
                                  f"expected {what}")
        return meta

    def _int_array(self, name, shape_ok, what) -> np.ndarray:
        p = self.path / name
        a = load_npy(p)
        if a.dtype.kind not in "iu" or not shape_ok(a.shape):
            raise LipcapError(f"{p}: {a.dtype} array of shape {a.shape}, expected integers {what}")
        return a

    def _read_sentences(self, n) -> list:
        p = self.path / "sentences.json"
        raw = load_json(p)
        if not isinstance(raw, list):
            raise LipcapError(f"{p}: expected a list of sentences, found {type(raw).__name__}")
        out, pos, seen = [], 0, set()
        for j, s in enumerate(raw):
            if not (isinstance(s, dict) and isinstance(s.get("id"), str) and _is_int(s.get("start")) and _is_int(s.get("frames"))
                    and isinstance(s.get("text", ""), str)):
                raise LipcapError(f"{p}: sentence {j} needs a string id, integer start and frames (and a string text)")
            sid = s["id"]
            if not sid or "/" in sid or "\\" in sid or sid.startswith(".") or sid in seen:
                raise LipcapError(f"{p}: sentence {j} has id {sid!r}, not a unique plain file name")
            if s["start"] != pos or s["frames"] < 0:
                raise LipcapError(f"{p}: sentence {sid!r} starts at frame {s['start']} with {s['frames']} frames, expected a start at {pos}")
            seen.add(sid)
            out.append(Sentence(id=sid, start=s["start"], frames=s["frames"], text=s.get("text", "")))
            pos += s["frames"]
        if pos != n:
            raise LipcapError(f"{p}: sentences cover {pos} frames, vertices.npy holds {n}")
        return out

    def _open_vertices(self):
        p = self.path / "vertices.npy"
        shape, fortran, dtype, offset = read_header(p)
        if len(shape) != 3 or shape[2] != 3 or dtype != np.float32 or fortran:
            raise LipcapError(f"{p}: expected C-order float32 [frames, vertices, 3], found {dtype} {shape}")
        self._vertices_offset = int(offset)
        if shape[0] == 0 or shape[1] == 0:
            return np.zeros(shape, np.float32)
        return np.memmap(p, dtype=np.float32, mode="r", offset=offset, shape=tuple(shape))

    # -- access ----------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[1])

    def __len__(self) -> int:
        return self.n_frames

    def group(self, name: str) -> np.ndarray:
        """Vertex indices of a named group; one-line error if it is missing."""
        try:
            return self.groups[name]
        except KeyError:
            raise LipcapError(f"{self.path / 'meta.json'}: no vertex group {name!r} (has {', '.join(self.groups) or 'none'})") from None

    def read(self, start: int, stop: int) -> np.ndarray:
        """Frames ``start:stop`` [n, V, 3] float32, read from the file (not through the memmap).

        Pages touched through :attr:`vertices` stay mapped, and count in
        this process's resident memory, for as long as the sequence is
        open: a pass over a 7 GB sequence would end with 7 GB resident. A
        plain read leaves them in the page cache only, so a streaming pass
        holds one block.
        """
        n, v = self.vertices.shape[:2]
        start, stop = max(0, int(start)), min(n, int(stop))
        if stop <= start:
            return np.zeros((0, v, 3), np.float32)
        frame_bytes = v * 3 * 4
        out = np.empty((stop - start, v, 3), np.float32)
        with open(self.path / "vertices.npy", "rb") as f:
            f.seek(self._vertices_offset + start * frame_bytes)
            got = f.readinto(memoryview(out).cast("B"))
        if got != out.nbytes:
            raise LipcapError(f"{self.path / 'vertices.npy'}: shorter than its header says (frames {start}:{stop} unreadable)")
        return out

    def chunks(self, size: int = 1024):
        """Yield ``(start, block)`` with ``block`` a float32 copy of up to ``size`` frames (:meth:`read`)."""
        for a in range(0, self.n_frames, size):
            yield a, self.read(a, a + size)

    def sentence(self, id: str) -> Sentence:
        for s in self.sentences:
            if s.id == id:
                return s
        raise LipcapError(f"{self.path}: no sentence {id!r}")

    def phones(self, id: str) -> list[Phone]:
        """Phone labels of sentence ``id`` (empty if it has none)."""
        p = self.path / "phones" / f"{id}.phn"
        return read_phn(p) if p.is_file() else []

    def extra(self, name: str, *, mmap: bool = True) -> np.ndarray:
        """A per-frame extra array ``extras/<name>.npy``."""
        arr = load_npy(self.path / "extras" / f"{name}.npy", mmap_mode="r" if mmap else None)
        if arr.ndim == 0 or arr.shape[0] != self.n_frames:
            raise LipcapError(f"{self.path / 'extras' / (name + '.npy')}: shape {arr.shape}, expected {self.n_frames} rows (one per frame)")
        return arr

    def extras(self) -> list[str]:
        d = self.path / "extras"
        return sorted(p.stem for p in d.glob("*.npy")) if d.is_dir() else []

    def __repr__(self) -> str:
        return f"MeshSequence({str(self.path)!r}, frames={self.n_frames}, vertices={self.n_vertices}, sentences={len(self.sentences)})"


# -- phone labels of a sequence's sentences ----------------------------------------------------
#: The label given to the frames of a sequence that no labelled sentence covers (kept, as silence).
SILENCE = "h#"
#: Label files read by :func:`read_sentence_labels`, by suffix (lower case).
LABEL_SUFFIXES = (".phn", ".textgrid")
# .phn times are whole samples at 16 kHz: an end read back may lie half a sample past the frame it ended in
_END_SLACK_S = 0.5 / 16000


def read_sentence_labels(folder, *, fps: float, order=None) -> list:
    """The sentences of a folder of per-sentence label files, placed one after another.

    Parameters
    ----------
    folder : path-like
        Holds ``<sentence>.phn`` (TIMIT) or ``<sentence>.TextGrid`` (Praat)
        files, each timed from its sentence's first frame.
    fps : float, keyword-only
        Frames a second of the sequence they label.
    order : list of str, optional
        Sentence ids in spoken order (a take's ``take.json`` ``sentences``);
        by default the files' names in sorted order. Ids without a file
        are skipped.

    Returns
    -------
    list of (str, int, list of Phone)
        ``(id, first frame, phones)``: the first sentence starts at frame 0,
        each next one where the previous one's last phone ends, rounded up to
        whole frames (the sentences of a take are spoken back to back).

    Raises
    ------
    LipcapError
        When the folder holds no label file, two files label one sentence,
        or a file cannot be read (naming it).
    """
    folder = Path(folder)
    files = {}
    for p in sorted(folder.iterdir()) if folder.is_dir() else []:
        if p.is_file() and p.suffix.lower() in LABEL_SUFFIXES:
            if p.stem in files:
                raise LipcapError(f"{p}: sentence {p.stem!r} is also labelled by {files[p.stem].name}; keep one of them")
            files[p.stem] = p
    if not files:
        raise LipcapError(f"{folder}: no phone labels (<sentence>.phn or <sentence>.TextGrid); label the sentences "
                          f"spoken in the take (e.g. align its recording with MFA) and put the files there")
    ids = [i for i in order if i in files] if order else sorted(files)
    out, start = [], 0
    for sid in ids:
        phones = read_labels(files[sid])
        if not phones:
            continue
        out.append((sid, start, phones))
        start += int(math.ceil(phones[-1].end * fps - _END_SLACK_S * fps))
    return out


def attach_phones(seq_dir, labels, *, frame_offset: int = 0, frame_numbers=None) -> Path:
    """Split a published mesh sequence into labelled sentences and store their phone labels.

    The sequence's sentences, ``frame_sentence.npy``, ``frame_time.npy`` and
    ``phones/`` are replaced; its frames, faces, extras and every other file
    stay as they are (hard-linked into the new folder where the file system
    allows, else copied), and the folder is published atomically.

    Parameters
    ----------
    seq_dir : path-like
        A mesh sequence written by :class:`MeshSequenceWriter`.
    labels : list of (str, int, list of Phone)
        ``(sentence id, first frame, phones)`` in spoken order, the first
        frame counted as ``frame_numbers`` count (see
        :func:`read_sentence_labels`); phones in seconds from that frame. A
        sentence lasts until its last phone ends (rounded up to whole
        frames), or until the next sentence starts.
    frame_offset : int, keyword-only
        Frame number of the sequence's first frame (frame ``k`` is number
        ``frame_offset + k``).
    frame_numbers : array [N] of int, keyword-only, optional
        The number of every frame, strictly increasing (e.g. the take frame
        of each registered frame when some were not registered); overrides
        ``frame_offset``.

    Returns
    -------
    Path

    Notes
    -----
    Frames outside every labelled sentence are kept, as silence: each run of
    them becomes a sentence ``silence-<first frame number>`` labelled
    :data:`SILENCE` throughout. A labelled sentence none of whose frames is
    in the sequence is left out. A sentence never runs past a labelled
    sentence's boundary, so the manifold's velocities and state transitions
    (which stay within sentences) never cross from one spoken sentence to
    the next.
    """
    seq = MeshSequence(seq_dir)
    n = seq.n_frames
    num = np.arange(n, dtype=np.int64) + int(frame_offset) if frame_numbers is None else np.asarray(frame_numbers, np.int64)
    if num.shape != (n,):
        raise ValueError(f"frame_numbers: {num.shape[0] if num.ndim else 0} numbers for the {n} frames of {seq.path}")
    if n > 1 and not (np.diff(num) > 0).all():
        raise ValueError("frame_numbers must be strictly increasing")
    sentences = _label_frames(seq, num, labels)
    tmp = make_temp_dir(seq.path)
    try:
        _link_tree(seq.path, tmp, skip={"sentences.json", "frame_sentence.npy", "frame_time.npy", "phones", MANIFEST})
        fs = np.repeat(np.arange(len(sentences), dtype=np.int32), [s.frames for s in sentences])
        ft = np.concatenate([np.arange(s.frames) / seq.fps for s in sentences]) if sentences else np.zeros(0)
        save_npy(tmp / "frame_sentence.npy", fs)
        save_npy(tmp / "frame_time.npy", ft.astype(np.float64))
        (tmp / "phones").mkdir()
        for s in sentences:
            (tmp / "phones" / f"{s.id}.phn").write_text(format_phn(s.phones))
        save_json(tmp / "sentences.json", [{"id": s.id, "text": s.text, "start": s.start, "frames": s.frames} for s in sentences])
        replace_dir(tmp, seq.path, artefact=ARTEFACT)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return seq.path


def attach_label_folder(seq_dir, folder, *, fps: float, order=None, frame_numbers=None) -> bool:
    """:func:`attach_phones` with the labels of a folder of label files (:func:`read_sentence_labels`).

    Returns
    -------
    bool
        False, and the sequence untouched, when ``folder`` holds no label
        file (the manifold then refuses the sequence, naming it); True once
        the labels are attached.
    """
    folder = Path(folder)
    if not (folder.is_dir() and any(p.suffix.lower() in LABEL_SUFFIXES for p in folder.iterdir())):
        return False
    attach_phones(seq_dir, read_sentence_labels(folder, fps=fps, order=order), frame_numbers=frame_numbers)
    return True


def _label_frames(seq, num, labels) -> list:
    """The sentences of frames numbered ``num`` under ``labels``, silence runs between them."""
    n = int(num.shape[0])
    owner = np.full(n, -1, np.int64)
    starts = [int(st) for _, st, _ in labels]
    for j, (sid, st, phones) in enumerate(labels):
        if not phones:
            continue
        stop = int(st) + int(math.ceil(phones[-1].end * seq.fps - _END_SLACK_S * seq.fps))
        if j + 1 < len(labels):
            stop = min(stop, starts[j + 1])
        owner[(num >= int(st)) & (num < stop)] = j
    out = []
    edges = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]]) if n else np.zeros(0, np.int64)
    for a, b in zip(edges, np.r_[edges[1:], n]):
        a, b, j = int(a), int(b), int(owner[a])
        if j < 0:
            sid, phones = f"silence-{int(num[a])}", [Phone(0.0, (b - a) / seq.fps, SILENCE)]
        else:
            sid, st, phones = labels[j]
            shift = (int(num[a]) - int(st)) / seq.fps  # a sentence whose first frames are not in the sequence
            end = (b - a) / seq.fps
            phones = [Phone(max(p.start - shift, 0.0), min(p.end - shift, end), p.label) for p in phones
                      if p.end - shift > 1e-9 and p.start - shift < end - 1e-9]
        if not sid or "/" in sid or "\\" in sid or sid.startswith(".") or any(s.id == sid for s in out):
            raise LipcapError(f"{seq.path}: sentence id {sid!r} is not a unique plain file name")
        out.append(Sentence(sid, a, b - a, phones=phones))
    return out


def _link_tree(src: Path, dst: Path, *, skip) -> None:
    """Hard-link (else copy) every file under ``src`` into ``dst``, but the top-level names in ``skip``."""
    for p in src.iterdir():
        if p.name in skip:
            continue
        if p.is_dir():
            (dst / p.name).mkdir()
            _link_tree(p, dst / p.name, skip=())
        else:
            try:
                os.link(p, dst / p.name)
            except OSError:  # another file system, or no hard links there
                shutil.copy2(p, dst / p.name)
