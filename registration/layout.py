"""The registration template: a neutral mesh of the subject and its painted markers.

A template folder holds::

    mesh/          the neutral face as a one-frame mesh sequence (shared format):
                   its topology is the topology of every registered frame
    markers.json   the marker layout painted on the subject, as it lies on the
                   template: {"markers": [{"id", "kind": "point"|"contour",
                   "triangle", "bary": [b0, b1, b2], "contour"?: name}, ...]}

The layout is made once per subject (clicked on the template, or for a
rendered take copied from its ``truth/markers.json``, which uses the same
keys).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipcap.atomic import load_json, save_json
from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence, write_mesh_sequence

__all__ = ["Template", "read_template", "write_template"]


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


def write_template(path, vertices, faces, groups, markers: list[dict]) -> Path:
    """Write a template folder (``mesh/`` + ``markers.json``)."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    write_mesh_sequence(path / "mesh", np.asarray(vertices)[None], faces, groups)
    keep = ("id", "kind", "triangle", "bary", "contour")
    save_json(path / "markers.json", {"markers": [{k: m[k] for k in keep if k in m} for m in markers]})
    return path


def read_template(path) -> Template:
    """Read a template folder; one-line errors for anything inconsistent."""
    path = Path(path)
    seq = MeshSequence(path / "mesh")
    if seq.n_frames < 1:
        raise LipcapError(f"{path / 'mesh'}: the template mesh has no frame")
    layout = load_json(path / "markers.json")
    try:
        ms = layout["markers"]
        ids = [str(m["id"]) for m in ms]
        kinds = np.array([m["kind"] for m in ms])
        tri = np.array([int(m["triangle"]) for m in ms], np.int64)
        bary = np.array([m["bary"] for m in ms], np.float64).reshape(-1, 3)
    except (KeyError, TypeError, ValueError):
        raise LipcapError(f"{path / 'markers.json'}: each marker needs id, kind, triangle and bary") from None
    bad = ~np.isin(kinds, ["point", "contour"])
    if bad.any():
        raise LipcapError(f"{path / 'markers.json'}: marker {ids[int(np.argmax(bad))]!r} has kind {kinds[bad][0]!r}, expected point or contour")
    if len(tri) and (tri.min() < 0 or tri.max() >= len(seq.faces)):
        raise LipcapError(f"{path / 'markers.json'}: a marker's triangle is outside the template's {len(seq.faces)} triangles")
    if len(bary) and (np.abs(bary.sum(1) - 1) > 1e-6).any():
        raise LipcapError(f"{path / 'markers.json'}: barycentric coordinates must sum to 1")
    return Template(np.asarray(seq.vertices[0], np.float64), np.asarray(seq.faces), dict(seq.groups), ids, kinds, tri, bary)
