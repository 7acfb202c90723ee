"""Rigid frames between the captured chain's mesh sequences.

A take registered with a calibrated rig lies in that rig's frame: the
reference camera's, with z away from the camera and y down. The manifold,
the synthesis and the viewer want the face frame (x towards the subject's
left, y up, z out of the face), and a judge wants the registered meshes in
the frame of the true ones. Both are one rigid transform of the whole
sequence:

- :func:`base_frame_transform`: from the template's own record. The template
  (``lipcap template``) is the base face wrapped onto the take, vertex for
  vertex, and ``template.json`` names the base mesh, which is in the face
  frame; the least-squares rigid fit of the template's rigid part onto the
  base takes the take into the face frame without anything but the take's
  own data.
- :func:`fit_transform`: the least-squares rigid fit of one sequence onto
  another of the same topology over all frames' vertices (for judging a
  registered take against its truth only).

:func:`write_transformed` writes the transformed copy, with the sentences,
phones and per-frame extras of the original.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from lipcap.atomic import load_json
from lipcap.errors import LipcapError
from lipcap.geometry import rigid_fit
from lipcap.meshseq import MeshSequence, MeshSequenceWriter
from lipcap.ply import read_ply_mesh
from lipcap.take import TRUTH

__all__ = ["base_frame_transform", "fit_transform", "write_transformed", "to_base_frame", "hide_truth", "restore_truth",
           "truth_hidden", "HIDDEN_TRUTH"]

#: what a rendered folder's ``truth/`` is renamed to while the chain's stages run
HIDDEN_TRUTH = ".truth-away"

#: vertex groups that move rigidly with the head (the jaw and lips do not), tried in order
RIGID_GROUPS = ("upper_face", "skull")
#: extras holding positions (mm) in the sequence's frame: transformed with the vertices
POSITION_EXTRAS = ("markers_3d",)


def _read_base_vertices(path: Path) -> np.ndarray:
    """The vertices of a base mesh (PLY or OBJ) as written, in its face frame."""
    if not path.is_file():
        raise LipcapError(f"{path}: the template's base mesh is missing; the template names it in template.json "
                          "(make the template again with 'lipcap template --base MESH')")
    if path.suffix.lower() == ".ply":
        return read_ply_mesh(path)[0]
    # an OBJ's vertices are its 'v x y z' lines, in file order (the order its faces index)
    try:
        lines = path.read_text(encoding="utf-8", errors="strict").splitlines()
        rows = [ln.split()[1:4] for ln in lines if ln.startswith("v ")]
        vertices = np.array(rows, np.float64)
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise LipcapError(f"{path}: cannot read the template's base mesh ({e})") from None
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not len(vertices) or not np.isfinite(vertices).all():
        raise LipcapError(f"{path}: the template's base mesh has no valid 'v x y z' vertex lines")
    return vertices


def base_frame_transform(template) -> tuple[np.ndarray, np.ndarray]:
    """The rigid transform taking a wrapped template (and the take it was wrapped onto) to its base's face frame.

    Parameters
    ----------
    template : path-like
        A template folder written by ``lipcap template`` (``mesh/`` and
        ``template.json``, whose ``base`` names the base mesh).

    Returns
    -------
    R : ndarray [3, 3]
    t : ndarray [3]
        ``X @ R.T + t`` is ``X`` (the template's or its registered take's
        vertices, mm) in the face frame.

    Raises
    ------
    LipcapError
        The template has no record of its base, or the base's vertices do
        not match the template's.
    """
    template = Path(template)
    record_path = template / "template.json"
    if not record_path.is_file():
        raise LipcapError(f"{record_path}: missing; a template made by 'lipcap template' records its base mesh there")
    record = load_json(record_path)
    base = record.get("base") if isinstance(record, dict) else None
    if not isinstance(base, str) or not base:
        raise LipcapError(f"{record_path}: no 'base' mesh named; make the template with 'lipcap template'")
    tpl = MeshSequence(template / "mesh")
    X = np.asarray(tpl.vertices[0], np.float64)
    B = _read_base_vertices(Path(base))
    if B.shape != X.shape:
        raise LipcapError(f"{base}: {len(B)} vertices, the template {template} has {len(X)}; "
                          "the base was changed after the template was made")
    rigid = next((tpl.group(g) for g in RIGID_GROUPS if g in tpl.groups and len(tpl.groups[g]) >= 3),
                 np.arange(len(X)))
    return rigid_fit(X[rigid], B[rigid])


def fit_transform(seq, reference, *, max_frames: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """The least-squares rigid transform of ``seq`` onto ``reference`` over all their vertices (Kabsch).

    Parameters
    ----------
    seq, reference : path-like or MeshSequence
        Sequences of one topology; frame ``k`` of ``seq`` corresponds to
        frame ``frames[k]`` of ``reference`` when ``seq`` has the extra
        ``take_frame`` (a registered take), else to frame ``k``.
    max_frames : int
        At most this many frames, evenly spaced, enter the fit (memory).

    Returns
    -------
    R : ndarray [3, 3]
    t : ndarray [3]
        ``seq`` vertices ``@ R.T + t`` are closest to ``reference``'s.
    """
    seq = seq if isinstance(seq, MeshSequence) else MeshSequence(seq)
    ref = reference if isinstance(reference, MeshSequence) else MeshSequence(reference)
    if seq.n_vertices != ref.n_vertices:
        raise ValueError(f"seq and reference must share a topology, got {seq.n_vertices} and {ref.n_vertices} vertices")
    frames = reference_frames(seq)
    if frames.max(initial=-1) >= ref.n_frames:
        raise ValueError(f"reference {ref.path} has {ref.n_frames} frames, seq {seq.path} needs frame {int(frames.max())}")
    pick = np.unique(np.linspace(0, seq.n_frames - 1, min(seq.n_frames, max_frames)).round().astype(int))
    src = np.asarray(seq.vertices[pick], np.float64).reshape(-1, 3)
    dst = np.asarray(ref.vertices[frames[pick]], np.float64).reshape(-1, 3)
    return rigid_fit(src, dst)


def reference_frames(seq: MeshSequence) -> np.ndarray:
    """The take frame of each frame of a registered sequence (its ``take_frame`` extra), else 0..N-1."""
    if "take_frame" in seq.extras():
        return np.asarray(seq.extra("take_frame"), np.int64)
    return np.arange(seq.n_frames)


def write_transformed(seq, out, R, t, *, meta: dict | None = None, overwrite: bool = False) -> Path:
    """Write ``seq`` moved rigidly (``X @ R.T + t``) to ``out``, with its sentences, phones and extras.

    Parameters
    ----------
    seq : path-like or MeshSequence
    out : path-like
        The new mesh-sequence folder (published whole).
    R : array [3, 3]
    t : array [3]
    meta : dict, optional
        Extra ``meta.json`` entries; the transform is recorded under ``rigid_transform``.
    overwrite : bool
        As for :class:`lipcap.meshseq.MeshSequenceWriter`.
    """
    seq = seq if isinstance(seq, MeshSequence) else MeshSequence(seq)
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64)
    if R.shape != (3, 3) or t.shape != (3,):
        raise ValueError(f"R must be [3, 3] and t [3], got {R.shape} and {t.shape}")
    record = {**(meta or {}), "source": str(seq.path), "rigid_transform": {"R": R.tolist(), "t": t.tolist()}}
    extras = {name: np.asarray(seq.extra(name, mmap=False)) for name in seq.extras()}
    with MeshSequenceWriter(out, seq.faces, seq.groups, fps=seq.fps, meta=record, overwrite=overwrite) as w:
        for s in seq.sentences:
            w.begin_sentence(s.id, text=s.text, phones=seq.phones(s.id))
            X = np.asarray(seq.vertices[s.slice], np.float64) @ R.T + t
            more = {}
            for name, value in extras.items():
                v = value[s.slice]
                if name in POSITION_EXTRAS and v.shape[-1:] == (3,):
                    v = (v.astype(np.float64) @ R.T + t).astype(value.dtype)  # NaN (unseen) stays NaN
                more[name] = v
            w.append(X, **more)
    return Path(out)


def to_base_frame(registered, template, out, *, overwrite: bool = False) -> Path:
    """Write a registered take in the face frame of its template's base mesh (:func:`base_frame_transform`).

    Parameters
    ----------
    registered : path-like
        ``TAKE/registered`` (``lipcap register``).
    template : path-like
        The template it was registered with (``lipcap template``).
    out : path-like
        The new mesh-sequence folder.
    overwrite : bool
    """
    R, t = base_frame_transform(template)
    return write_transformed(registered, out, R, t, overwrite=overwrite,
                             meta={"stage": "registration", "frame": "face frame of the template's base mesh",
                                   "template": str(Path(template))})


def hide_truth(*folders) -> None:
    """Rename each rendered folder's ``truth/`` to :data:`HIDDEN_TRUTH`, so that no stage can read it.

    A folder whose truth is hidden already (an interrupted run) is left so;
    a folder without ``truth/`` is skipped.

    Raises
    ------
    LipcapError
        A folder holds both ``truth/`` and a hidden one: which is right is
        not known.
    """
    for f in map(Path, folders):
        src, dst = f / TRUTH, f / HIDDEN_TRUTH
        if src.exists() and dst.exists():
            raise LipcapError(f"{f}: holds both {TRUTH}/ and {HIDDEN_TRUTH}/ (an interrupted run); "
                              f"keep the right one and remove the other")
        if src.exists():
            src.rename(dst)


def restore_truth(*folders) -> None:
    """Put back the ``truth/`` that :func:`hide_truth` moved away (a folder with none hidden is skipped)."""
    for f in map(Path, folders):
        src, dst = f / TRUTH, f / HIDDEN_TRUTH
        if dst.exists() and not src.exists():
            dst.rename(src)


@contextlib.contextmanager
def truth_hidden(*folders):
    """``with truth_hidden(take, boards): ...``: :func:`hide_truth` inside, :func:`restore_truth` after, also on error."""
    hide_truth(*folders)
    try:
        yield
    finally:
        restore_truth(*folders)
