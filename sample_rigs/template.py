"""The registration template of a rendered take made from its truth (benchmarks and tests only).

``lipcap template`` wraps the base face onto a take's reconstructed surface
(:mod:`registration.wrap`) and never reads ``truth/``. Benchmarks and tests
also want the exact template, the reference they judge the wrapped one
against: the talker's reference face (``truth/reference.npy``) in the true
mesh's topology, with the marker layout painted on it
(``truth/markers.json``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lipcap.atomic import load_json, load_npy
from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence

__all__ = ["template_from_truth", "check_truth_template", "write_base_face"]


def check_truth_template(take) -> None:
    """Check the files of a rendered take that its truth template is made from.

    ``truth/mesh`` (a mesh sequence), ``truth/reference.npy`` (its neutral
    vertices [V, 3]) and ``truth/markers.json`` (markers on its triangles).

    Raises
    ------
    LipcapError
        Naming the file that is missing or malformed.
    """
    from registration.layout import read_markers

    truth = Path(take) / "truth"
    seq = MeshSequence(truth / "mesh")
    ref = load_npy(truth / "reference.npy")
    if ref.shape != (seq.n_vertices, 3) or ref.dtype.kind not in "fiu" or not np.isfinite(ref).all():
        raise LipcapError(f"{truth / 'reference.npy'}: {ref.dtype} array of shape {ref.shape}, expected finite "
                          f"[{seq.n_vertices}, 3] coordinates (the vertices of {truth / 'mesh'})")
    read_markers(truth / "markers.json", len(seq.faces))


def template_from_truth(take, out, *, overwrite: bool = False) -> Path:
    """Write the exact template of a rendered take: its reference face and its marker layout.

    Parameters
    ----------
    take : path-like
        A take rendered by :func:`sample_rigs.take.render_take`.
    out : path-like
        The template folder (:func:`registration.layout.write_template`).
    overwrite : bool

    Returns
    -------
    Path
        ``out``.
    """
    from registration.layout import write_template

    take = Path(take)
    check_truth_template(take)
    truth = MeshSequence(take / "truth" / "mesh")
    ref = load_npy(take / "truth" / "reference.npy")
    layout = load_json(take / "truth" / "markers.json")["markers"]
    return write_template(out, ref, truth.faces, {k: v.tolist() for k, v in truth.groups.items()}, layout,
                          overwrite=overwrite)


#: The generator's lip fields shipped as the base face's articulation modes (sample_rigs.articulation).
BASE_LIP_MODES = ("closure", "protrusion", "spread", "raise", "tuck")


def write_base_face(folder, *, n_vertices: int = 4261) -> tuple[Path, Path]:
    """Write the generic base face (subject 0) as ``base_face.ply`` + ``base_face.json`` in ``folder``.

    The files shipped in ``registration/data/`` were written by this
    function; the sidecar holds the vertex groups, the lip outline (the
    vermilion border the lip contour is painted along, mm, on the base),
    the jaw (hinge point, axis and how much each vertex follows it) and the
    lip articulation modes: the generator's displacement fields of subject 0
    named in :data:`BASE_LIP_MODES` (mm per unit of the generator's
    parameter), [5, V, 3] float32 in ``base_face_modes.npy``.

    Returns
    -------
    (Path, Path)
        The PLY and its JSON sidecar.
    """
    from lipcap.atomic import save_json, save_npy
    from sample_rigs.articulation import FIELD_NAMES, JAW_SLIDE_MM_PER_DEG, displacement_fields, jaw_weights
    from sample_rigs.face import JAW_HINGE_MM, build_face
    from sample_rigs.markers import vermilion_outline

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    face = build_face(n_vertices=n_vertices, subject=0)
    ply = folder / "base_face.ply"
    _write_ply(ply, face.vertices, face.faces)
    side = folder / "base_face.json"
    fields = displacement_fields(face)[[FIELD_NAMES.index(n) for n in BASE_LIP_MODES]]
    save_npy(folder / "base_face_modes.npy", fields.astype(np.float32))
    save_json(side, {"format": "lipcap-base-mesh", "version": 1,
                     "source": f"sample_rigs.face.build_face(n_vertices={n_vertices}, subject=0)",
                     "groups": {k: np.asarray(v).astype(int).tolist() for k, v in sorted(face.groups.items())},
                     "lip_outline_mm": np.round(vermilion_outline(face), 6).tolist(),
                     "jaw": {"hinge_mm": JAW_HINGE_MM.tolist(), "axis": [1.0, 0.0, 0.0],
                             "slide_mm_per_deg": JAW_SLIDE_MM_PER_DEG.tolist(),
                             "weights": np.round(jaw_weights(face), 6).tolist()},
                     "modes": {"file": "base_face_modes.npy", "names": list(BASE_LIP_MODES)}})
    return ply, side


def _write_ply(path: Path, vertices, faces) -> None:
    # a binary little-endian PLY with double vertices, read back by lipcap.ply.read_ply_mesh
    v = np.asarray(vertices, "<f8")
    f = np.asarray(faces, "<i4")
    header = (f"ply\nformat binary_little_endian 1.0\ncomment lipcap base face\nelement vertex {len(v)}\n"
              "property double x\nproperty double y\nproperty double z\n"
              f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n").encode("ascii")
    rec = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"], rec["i"] = 3, f
    with open(path, "wb") as fh:
        fh.write(header + v.tobytes() + rec.tobytes())
