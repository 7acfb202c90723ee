"""The registration template: a neutral mesh of the subject and its painted markers.

A template folder holds::

    mesh/          the neutral face as a one-frame mesh sequence (shared format):
                   its topology is the topology of every registered frame
    markers.json   the marker layout painted on the subject, as it lies on the
                   template: {"markers": [{"id", "kind": "point"|"contour",
                   "triangle", "bary": [b0, b1, b2], "contour"?: name}, ...]}
    template.json  how it was made (optional): take, frame, base mesh,
                   options and content keys of the inputs

The layout is made once per subject: placed automatically by
``lipcap template`` (:mod:`registration.wrap`) from the markers seen in
one frame, or, for benchmarks, copied from a rendered take's
``truth/markers.json`` (:mod:`sample_rigs.template`, same keys).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipcap.atomic import atomic_dir, load_json, load_npy, save_json, save_npy
from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence, write_mesh_sequence
from lipcap.outdir import check_output_folder

__all__ = ["Template", "read_template", "write_template", "read_markers"]

ARTEFACT = "registration template"  # the kind recorded in the folder's manifest


@dataclass
class Template:
    """A neutral mesh and its marker layout."""

    vertices: np.ndarray  # [V, 3] float64, mm
    faces: np.ndarray  # [T, 3] int32
    groups: dict
    ids: list[str]
    kinds: np.ndarray  # [M] str: "point" or "contour"
    triangles: np.ndarray  # [M] int
    bary: np.ndarray  # [M, 3]
    #: the base's articulation in the template's frame (:func:`read_articulation`), or None
    articulation: dict | None = None

    def marker_positions(self, vertices=None) -> np.ndarray:
        """Marker positions [M, 3] on ``vertices`` (the template by default)."""
        v = self.vertices if vertices is None else vertices
        return np.einsum("mk,mkj->mj", self.bary, v[self.faces[self.triangles]])

    @property
    def points(self) -> np.ndarray:
        return np.flatnonzero(self.kinds == "point")

    @property
    def contour(self) -> np.ndarray:
        return np.flatnonzero(self.kinds == "contour")


def write_template(path, vertices, faces, groups, markers: list[dict], *, overwrite: bool = False,
                   record: dict | None = None, articulation: dict | None = None) -> Path:
    """Write a template folder (``mesh/`` + ``markers.json``).

    Parameters
    ----------
    path : path-like
        The template folder, published whole; it replaces only an earlier
        template (:func:`lipcap.atomic.atomic_dir`), or, with ``overwrite``,
        only lipcap's own files in any folder.
    vertices : array [V, 3]
    faces : array [T, 3] of indices into ``vertices``
    groups : dict of str to index lists
    markers : list of dict
        ``id``, ``kind``, ``triangle``, ``bary`` and optionally ``contour`` of every marker.
    overwrite : bool
    record : dict, optional
        How the template was made (inputs, options), written as ``template.json``.
    articulation : dict, optional
        The base's jaw and lip modes moved into the template's frame:
        ``jaw`` (``hinge_mm``, ``axis``, ``slide_mm_per_deg``, ``open_deg``) or
        None, ``jaw_weights`` [V], ``mode_names``, ``coefficients`` [K] and
        ``modes`` [K, V, 3] (mm per unit coefficient); written as
        ``articulation.json`` and ``articulation/*.npy``.
    """
    path = check_output_folder(path, "the template")
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3 \
            or (faces.size and int(faces.max()) + 1 != vertices.shape[0]):
        raise LipcapError(f"{path}: the template needs vertices [V, 3] and faces [T, 3] indexing all of them, "
                          f"got {vertices.shape} and {faces.shape}")
    markers = _check_markers(markers, faces.shape[0], path / "markers.json")
    keep = ("id", "kind", "triangle", "bary", "contour")
    with atomic_dir(path, artefact=ARTEFACT, overwrite=overwrite) as tmp:
        write_mesh_sequence(tmp / "mesh", vertices[None], faces, groups)
        save_json(tmp / "markers.json", {"markers": [{k: m[k] for k in keep if k in m} for m in markers]})
        if record is not None:
            save_json(tmp / "template.json", record)
        if articulation is not None:
            if articulation.get("jaw") is not None and articulation.get("jaw_weights") is None:
                raise ValueError("an articulation with a jaw needs its jaw_weights")
            (tmp / "articulation").mkdir()
            for name in ("jaw_weights", "modes"):
                if articulation.get(name) is not None:
                    save_npy(tmp / "articulation" / f"{name}.npy", np.asarray(articulation[name], np.float64))
            save_json(tmp / "articulation.json", {"jaw": articulation.get("jaw"),
                                                  "mode_names": list(articulation.get("mode_names", [])),
                                                  "coefficients": [float(c) for c in articulation.get("coefficients", [])]})
            read_articulation(tmp, vertices.shape[0])  # what is published reads back, or nothing is
    return path


def read_articulation(path, n_vertices: int) -> dict | None:
    """A template's ``articulation.json`` and arrays (see :func:`write_template`), or None without one.

    One-line errors naming the file for anything inconsistent.
    """
    path = Path(path)
    rec_path = path / "articulation.json"
    if not rec_path.is_file():
        return None
    rec = load_json(rec_path)
    bad = LipcapError(f"{rec_path}: not a template articulation (jaw: hinge_mm, axis, slide_mm_per_deg, open_deg; "
                      "mode_names and coefficients of one length)")
    if not isinstance(rec, dict) or not isinstance(rec.get("mode_names"), list) \
            or not isinstance(rec.get("coefficients"), list) or len(rec["mode_names"]) != len(rec["coefficients"]) \
            or not all(_is_number(c) for c in rec["coefficients"]):
        raise bad
    out = {"jaw": None, "jaw_weights": None, "modes": None, "mode_names": [str(n) for n in rec["mode_names"]],
           "coefficients": np.asarray(rec["coefficients"], np.float64)}
    jaw = rec.get("jaw")
    if jaw is not None:
        try:
            out["jaw"] = {k: np.asarray(jaw[k], np.float64).reshape(3) for k in ("hinge_mm", "axis", "slide_mm_per_deg")}
            out["jaw"]["open_deg"] = float(jaw["open_deg"])
        except (KeyError, TypeError, ValueError, OverflowError):
            raise bad from None
        if not all(np.isfinite(v).all() for v in out["jaw"].values()) or np.linalg.norm(out["jaw"]["axis"]) == 0:
            raise bad
        w = path / "articulation" / "jaw_weights.npy"
        out["jaw_weights"] = _real_array(w, (n_vertices,), f"jaw weights must be {n_vertices} finite numbers")
    if out["mode_names"]:
        m = path / "articulation" / "modes.npy"
        out["modes"] = _real_array(m, (len(out["mode_names"]), n_vertices, 3),
                                   f"lip modes must be [{len(out['mode_names'])}, {n_vertices}, 3] finite numbers")
    return out


def _real_array(path: Path, shape: tuple, what: str) -> np.ndarray:
    a = load_npy(path)
    if a.shape != shape or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)) \
            or not np.isfinite(a).all():
        raise LipcapError(f"{path}: {what}, got shape {a.shape} of {a.dtype}")
    return a.astype(np.float64)


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_)) and np.isfinite(v)


def _check_markers(markers, n_triangles: int, where) -> list[dict]:
    """``markers`` if every one is a valid marker on ``n_triangles`` triangles, else a one-line error naming ``where``."""
    if not isinstance(markers, list):
        raise LipcapError(f"{where}: 'markers' is {type(markers).__name__}, expected a list of markers")
    seen = set()
    for j, m in enumerate(markers):
        if not isinstance(m, dict) or any(k not in m for k in ("id", "kind", "triangle", "bary")):
            raise LipcapError(f"{where}: marker {j} needs id, kind, triangle and bary")
        name = f"marker {j} ({m['id']!r})"
        if not isinstance(m["id"], (str, int)) or isinstance(m["id"], bool) or str(m["id"]) in seen:
            raise LipcapError(f"{where}: {name}: the id must be a string or integer that no other marker has")
        seen.add(str(m["id"]))
        if m["kind"] not in ("point", "contour"):
            raise LipcapError(f"{where}: {name} has kind {m['kind']!r}, expected point or contour")
        if not _is_int(m["triangle"]) or not 0 <= m["triangle"] < n_triangles:
            raise LipcapError(f"{where}: {name} has triangle {m['triangle']!r}, expected an index below the template's {n_triangles} triangles")
        b = m["bary"]
        if not isinstance(b, (list, tuple, np.ndarray)) or len(b) != 3 or not all(_is_number(x) for x in b):
            raise LipcapError(f"{where}: {name} has bary {b!r}, expected 3 finite barycentric coordinates")
        if abs(sum(float(x) for x in b) - 1) > 1e-6:
            raise LipcapError(f"{where}: {name} has barycentric coordinates summing to {sum(float(x) for x in b)}, expected 1")
    return markers


def read_markers(path, n_triangles: int) -> list[dict]:
    """The markers of a ``markers.json`` layout on a mesh of ``n_triangles`` triangles.

    Raises
    ------
    LipcapError
        Naming the file and the marker that is malformed.
    """
    layout = load_json(path)
    if not isinstance(layout, dict) or "markers" not in layout:
        raise LipcapError(f"{path}: expected an object with a 'markers' list")
    return _check_markers(layout["markers"], n_triangles, path)


def read_template(path) -> Template:
    """Read a template folder; one-line errors naming the file for anything inconsistent."""
    path = Path(path)
    if not path.is_dir():
        raise LipcapError(f"{path}: no template here (not a folder)")
    seq = MeshSequence(path / "mesh")
    if seq.n_frames < 1:
        raise LipcapError(f"{path / 'mesh'}: the template mesh has no frame")
    vertices = np.asarray(seq.vertices[0], np.float64)
    if not np.isfinite(vertices).all():
        raise LipcapError(f"{path / 'mesh' / 'vertices.npy'}: vertex {int(np.flatnonzero(~np.isfinite(vertices).all(1))[0])} "
                          "of the template has NaN or infinite coordinates")
    ms = read_markers(path / "markers.json", len(seq.faces))
    ids = [str(m["id"]) for m in ms]
    kinds = np.array([m["kind"] for m in ms], dtype="<U7")
    tri = np.array([m["triangle"] for m in ms], np.int64)
    bary = np.array([m["bary"] for m in ms], np.float64).reshape(-1, 3)
    return Template(vertices, np.asarray(seq.faces), dict(seq.groups), ids, kinds, tri, bary,
                    read_articulation(path, len(vertices)))
