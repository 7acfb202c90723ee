"""Export a mesh sequence for Blender, Maya, Unreal and 3ds Max.

Four formats, each written under a temporary name and renamed when complete:

- **OBJ sequence**: a folder of one OBJ per frame (:func:`write_obj_sequence`).
- **PC2 point cache** over one OBJ (:func:`write_pc2`): the binary cache read
  by Blender's Mesh Cache modifier and 3ds Max.
- **glTF 2.0** binary ``.glb`` (:func:`write_glb`): the mean shape as the base
  mesh, a PCA basis of the sequence as morph targets and their weights
  animated over time (:func:`pca_morph_basis`).
- **USD**: a ``UsdGeom.Mesh`` with time-sampled points (:func:`write_usd`,
  needs ``usd-core``).

A mesh sequence is in millimetres in the face frame (x to the subject's left,
y up, z out of the face). :func:`to_units` converts to the exported units and
up axis; z up turns the face frame by +90 degrees about x, ``(x, y, z) ->
(x, -z, y)``, so the face looks along -y, towards Blender's front view.

The phone labels go beside the export as JSON (:func:`phones_sidecar`):
absolute times in seconds and in frames.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from lipcap import __version__
from lipcap.atomic import atomic_path
from lipcap.errors import LipcapError
from lipcap.take import frame_file

__all__ = [
    "UNITS",
    "UPS",
    "to_units",
    "from_units",
    "MorphBasis",
    "pca_morph_basis",
    "frame_morph_basis",
    "write_obj",
    "write_obj_sequence",
    "write_pc2",
    "write_glb",
    "write_usd",
    "phones_sidecar",
]

#: Millimetres per exported unit.
UNITS = {"m": 1000.0, "cm": 10.0, "mm": 1.0}
UPS = ("y", "z")
PC2_MAGIC = b"POINTCACHE2\0"
GLB_MAGIC = 0x46546C67  # "glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
#: The error a float32 glTF reader may add on top of the basis's own (about 1e-8 m at face size).
_READER_MARGIN_MM = 5e-4


def _check_units(units: str, up: str) -> None:
    if units not in UNITS:
        raise ValueError(f"units {units!r}: expected one of {', '.join(UNITS)}")
    if up not in UPS:
        raise ValueError(f"up {up!r}: expected y or z")


def to_units(vertices, units: str = "m", up: str = "y") -> np.ndarray:
    """Convert face-frame millimetres to ``units`` with ``up`` as the up axis.

    Parameters
    ----------
    vertices : array [..., 3]
        Millimetres, face frame (y up).
    units : {"m", "cm", "mm"}
    up : {"y", "z"}
        ``"z"`` maps ``(x, y, z)`` to ``(x, -z, y)``: a right-handed turn of
        +90 degrees about x, the one Blender's importers undo for y-up files.

    Returns
    -------
    ndarray [..., 3] float64
    """
    _check_units(units, up)
    v = np.asarray(vertices, dtype=np.float64) / UNITS[units]
    if up == "z":
        v = np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)
    return v


def from_units(points, units: str = "m", up: str = "y") -> np.ndarray:
    """Undo :func:`to_units`: exported coordinates back to face-frame millimetres (float64)."""
    _check_units(units, up)
    p = np.asarray(points, dtype=np.float64)
    if up == "z":
        p = np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)
    return p * UNITS[units]


# -- morph targets ----------------------------------------------------------------------------

class MorphBasis:
    """A base mesh, morph targets and per-frame weights (float32, exported units).

    Frame ``i`` is ``base + weights[i] @ targets`` (targets flattened to
    ``[K, 3V]``).

    Attributes
    ----------
    base : ndarray [V, 3] float32
    targets : ndarray [K, V, 3] float32
        Displacements from ``base``.
    weights : ndarray [N, K] float32
    interpolation : str
        The glTF sampler interpolation: ``"LINEAR"`` or ``"STEP"``.
    kind : str
        ``"pca"`` or ``"frames"``.
    max_error_mm : float
        The largest vertex distance between a rebuilt frame and the sequence.
    """

    def __init__(self, base, targets, weights, *, interpolation: str, kind: str, max_error_mm: float):
        self.base = np.ascontiguousarray(base, dtype=np.float32)
        self.targets = np.ascontiguousarray(targets, dtype=np.float32)
        self.weights = np.ascontiguousarray(weights, dtype=np.float32)
        self.interpolation = interpolation
        self.kind = kind
        self.max_error_mm = float(max_error_mm)

    def frames(self) -> np.ndarray:
        """Rebuild every frame [N, V, 3] (float64) from the float32 arrays, as a reader would."""
        k, v = self.targets.shape[:2]
        flat = self.targets.astype(np.float64).reshape(k, 3 * v)
        return self.base.astype(np.float64)[None] + (self.weights.astype(np.float64) @ flat).reshape(-1, v, 3)


def _max_error_mm(rebuilt, source_mm, units, up) -> float:
    if source_mm.size == 0:
        return 0.0
    return float(np.linalg.norm(from_units(rebuilt, units, up) - source_mm, axis=-1).max())


def _quantised(mean, vt, coeff, k):
    """Base, targets and weights of a ``k``-component basis, scaled so that weights lie in [-1, 1]."""
    w = coeff[:, :k]
    scale = np.abs(w).max(axis=0) if w.size else np.ones(k)
    scale[scale == 0] = 1.0
    targets = vt[:k] * scale[:, None]
    return mean.astype(np.float32), targets.astype(np.float32), (w / scale).astype(np.float32)


def pca_morph_basis(vertices_mm, units: str = "m", up: str = "y", *, tol_mm: float = 0.01,
                    max_targets: int = 256) -> MorphBasis:
    """The smallest PCA basis that rebuilds every frame within ``tol_mm`` after float32 quantisation.

    The base mesh is the mean shape; the targets are the principal directions
    (float64 SVD of the centred frames), each scaled by the largest magnitude
    of its weight so that the weights lie in [-1, 1] (shape-key sliders in
    Blender and Maya stay in range). The number of components grows until
    the largest vertex error, measured on the float32 base, targets and
    weights a file holds, is within ``tol_mm`` less a small margin for a
    float32 reader; at most ``max_targets`` components.

    Parameters
    ----------
    vertices_mm : array [N, V, 3]
        The sequence in face-frame millimetres.
    units, up : str
        As for :func:`to_units`.
    tol_mm : float
        The largest vertex error allowed, in millimetres.
    max_targets : int
        The cap on the number of morph targets.

    Returns
    -------
    MorphBasis
        Interpolated ``"LINEAR"`` between frames (a linear blend of weights is
        a linear blend of the frames).

    Raises
    ------
    LipcapError
        If ``max_targets`` components do not reach ``tol_mm``.
    """
    source_mm = np.asarray(vertices_mm, dtype=np.float64)
    n, v = source_mm.shape[:2]
    x = to_units(source_mm, units, up).reshape(n, 3 * v)
    mean = x.mean(axis=0) if n else np.zeros(3 * v)
    centred = x - mean
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    rank = int((s > s[0] * 1e-12).sum()) if s.size and s[0] > 0 else 0
    coeff = centred @ vt[:rank].T
    goal = max(tol_mm - _READER_MARGIN_MM, tol_mm / 2)

    def error(k):
        base, targets, weights = _quantised(mean, vt, coeff, k)
        rebuilt = MorphBasis(base.reshape(v, 3), targets.reshape(k, v, 3), weights, interpolation="LINEAR",
                             kind="pca", max_error_mm=0).frames()
        return _max_error_mm(rebuilt, source_mm, units, up)

    # try 0, 1, 2, 4, ... up to the cap, then bisect to the smallest passing k (the error falls with k)
    cap = min(rank, max_targets)
    tries = [0] + [2**j for j in range(cap.bit_length()) if 2**j < cap] + [cap]
    lo, hi = -1, None
    for k in tries:
        if error(k) <= goal:
            hi = k
            break
        lo = k
    if hi is None:
        raise LipcapError(
            f"a PCA basis of {cap} morph targets rebuilds the sequence only within {error(cap):.4f} mm, "
            f"not {tol_mm} mm; raise max_targets, or raise tol_mm, or export pc2 or usd")
    while hi - lo > 1:
        mid = (hi + lo) // 2
        if error(mid) <= goal:
            hi = mid
        else:
            lo = mid
    base, targets, weights = _quantised(mean, vt, coeff, hi)
    return MorphBasis(base.reshape(v, 3), targets.reshape(hi, v, 3), weights, interpolation="LINEAR", kind="pca",
                      max_error_mm=error(hi))


def frame_morph_basis(vertices_mm, units: str = "m", up: str = "y") -> MorphBasis:
    """One morph target per frame (its offset from the mean), switched on by STEP weights.

    The alternative for clips where a compact basis is not wanted: exact to
    float32, but ``N`` targets and ``N x N`` weights.
    """
    source_mm = np.asarray(vertices_mm, dtype=np.float64)
    n, v = source_mm.shape[:2]
    x = to_units(source_mm, units, up)
    base = x.mean(axis=0).astype(np.float32) if n else np.zeros((v, 3), np.float32)
    targets = (x - base.astype(np.float64)).astype(np.float32)
    basis = MorphBasis(base, targets, np.eye(n, dtype=np.float32), interpolation="STEP", kind="frames", max_error_mm=0)
    basis.max_error_mm = _max_error_mm(basis.frames(), source_mm, units, up)
    return basis


# -- writers ----------------------------------------------------------------------------------

def _obj_text(points, faces, header: str = "") -> str:
    """An OBJ file: vertices at float32 precision (9 significant digits), 1-based triangles."""
    p = np.asarray(points, dtype=np.float32)
    lines = [f"# {header}"] if header else []
    lines += [f"v {a:.9g} {b:.9g} {c:.9g}" for a, b, c in p.tolist()]
    lines += [f"f {a} {b} {c}" for a, b, c in (np.asarray(faces, dtype=np.int64) + 1).tolist()]
    return "\n".join(lines) + "\n"


def write_obj(path, points, faces, *, header: str = "") -> Path:
    """Write one OBJ mesh atomically.

    Parameters
    ----------
    path : path-like
    points : array [V, 3]
        In the exported units and axes.
    faces : array [T, 3]
        0-based triangle indices.
    header : str
        A comment line.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(_obj_text(points, faces, header))
    return path


def write_obj_sequence(folder, frames, faces, *, stem: str = "frame", header: str = "") -> list[Path]:
    """Write one OBJ per frame, ``<stem>_000000.obj`` on, into ``folder``.

    ``folder`` is normally the temporary folder of
    :func:`lipcap.atomic.atomic_dir`, so the sequence appears whole.

    Parameters
    ----------
    folder : path-like
    frames : array [N, V, 3]
        In the exported units and axes.
    faces : array [T, 3]

    Returns
    -------
    list of Path
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, f in enumerate(frames):
        paths.append(write_obj(folder / frame_file(i, ".obj", stem=f"{stem}_"), f, faces, header=f"{header} frame {i}".strip()))
    return paths


def write_pc2(path, frames, *, start_frame: float = 0.0, sample_rate: float = 1.0) -> Path:
    """Write a PC2 point cache atomically.

    Parameters
    ----------
    path : path-like
    frames : array [N, V, 3]
        In the exported units and axes, vertex order as the mesh it drives.
    start_frame : float
        The first sample's frame.
    sample_rate : float
        Frames between samples (1 = one sample per frame); PC2 holds no
        frame rate.

    Notes
    -----
    Little-endian: ``"POINTCACHE2\\0"``, int32 version 1, int32 points,
    float32 start frame, float32 sample rate, int32 samples, then float32
    xyz per point per sample.
    """
    path = Path(path)
    frames = np.ascontiguousarray(frames, dtype="<f4")
    n, v = frames.shape[:2]
    header = PC2_MAGIC + struct.pack("<iiffi", 1, v, float(start_frame), float(sample_rate), n)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(header)
        f.write(frames.tobytes())
    return path


def _glb_json(basis: MorphBasis, faces, fps: float, name: str, generator: str, extras: dict):
    """The glTF JSON and the binary chunk of a morph-target animation."""
    v = basis.base.shape[0]
    k = basis.targets.shape[0]
    n = basis.weights.shape[0]
    blob = bytearray()
    views, accessors = [], []

    def add(array, *, component, type_, target=None, minmax=False):
        while len(blob) % 4:
            blob.append(0)
        data = np.ascontiguousarray(array).tobytes()
        view = {"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        views.append(view)
        blob.extend(data)
        arr = np.asarray(array)
        width = {"SCALAR": 1, "VEC3": 3}[type_]
        acc = {"bufferView": len(views) - 1, "componentType": component, "count": int(arr.size // width), "type": type_}
        if minmax:
            flat = arr.reshape(-1, width)
            acc["min"] = [float(x) for x in flat.min(axis=0)]
            acc["max"] = [float(x) for x in flat.max(axis=0)]
        accessors.append(acc)
        return len(accessors) - 1

    FLOAT, UINT16, UINT32 = 5126, 5123, 5125
    ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
    faces = np.asarray(faces)
    idx = faces.astype(np.uint16 if v <= 65535 else np.uint32).ravel()
    indices = add(idx, component=UINT16 if idx.dtype == np.uint16 else UINT32, type_="SCALAR",
                  target=ELEMENT_ARRAY_BUFFER, minmax=False)
    position = add(basis.base, component=FLOAT, type_="VEC3", target=ARRAY_BUFFER, minmax=True)
    targets = [{"POSITION": add(t, component=FLOAT, type_="VEC3", target=ARRAY_BUFFER, minmax=True)} for t in basis.targets]
    primitive = {"attributes": {"POSITION": position}, "indices": indices, "mode": 4}
    mesh = {"name": name, "primitives": [primitive]}
    if k:
        primitive["targets"] = targets
        mesh["weights"] = [0.0] * k
        mesh["extras"] = {"targetNames": [f"{basis.kind}{j:03d}" for j in range(k)]}
    gltf = {
        "asset": {"version": "2.0", "generator": generator},
        "scene": 0,
        "scenes": [{"name": name, "nodes": [0]}],
        "nodes": [{"name": name, "mesh": 0}],
        "meshes": [mesh],
    }
    if k and n:
        t = (np.arange(n) / fps).astype(np.float32)
        if not (np.isfinite(t).all() and (np.diff(t) > 0).all()):
            raise LipcapError(f"{n} frames at {fps:g} fps: float32 key times would not increase; set fps to another frame rate")
        times = add(t, component=FLOAT, type_="SCALAR", minmax=True)
        weights = add(basis.weights, component=FLOAT, type_="SCALAR")
        gltf["animations"] = [{
            "name": name,
            "samplers": [{"input": times, "output": weights, "interpolation": basis.interpolation}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
        }]
    gltf["accessors"] = accessors
    gltf["bufferViews"] = views
    while len(blob) % 4:
        blob.append(0)
    gltf["buffers"] = [{"byteLength": len(blob)}]
    if extras:
        gltf["extras"] = extras
    return gltf, bytes(blob)


def write_glb(path, basis: MorphBasis, faces, *, fps: float, name: str = "lipcap", extras: dict | None = None) -> Path:
    """Write a binary glTF 2.0 (``.glb``) of a morph-target animation, atomically.

    The GLB is assembled here with ``struct`` (a 12-byte header, a JSON
    chunk padded with spaces, a BIN chunk padded with zeros), so export needs
    no glTF library and the files can be checked by independent readers.

    Parameters
    ----------
    path : path-like
    basis : MorphBasis
        In metres with y up, as glTF 2.0 requires.
    faces : array [T, 3]
    fps : float
        Frame ``i`` is keyed at ``i / fps`` seconds.
    name : str
        The scene, node, mesh and animation name.
    extras : dict, optional
        JSON-serialisable application data for the asset's ``extras``.
    """
    if fps <= 0:
        raise ValueError(f"fps {fps}: must be positive")
    gltf, blob = _glb_json(basis, faces, fps, name, f"lipcap {__version__}", extras or {})
    text = json.dumps(gltf, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(blob)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(struct.pack("<III", GLB_MAGIC, 2, total))
        f.write(struct.pack("<II", len(text), _CHUNK_JSON))
        f.write(text)
        f.write(struct.pack("<II", len(blob), _CHUNK_BIN))
        f.write(blob)
    return Path(path)


def write_usd(path, frames, faces, *, fps: float, units: str = "m", up: str = "y", name: str = "lipcap",
              custom: dict | None = None) -> Path:
    """Write a ``UsdGeom.Mesh`` with time-sampled points, atomically (needs ``usd-core``).

    Parameters
    ----------
    path : path-like
        ``.usd`` or ``.usdc`` (binary) or ``.usda`` (text).
    frames : array [N, V, 3]
        In ``units`` with ``up`` as the up axis; frame ``i`` is time code ``i``.
    faces : array [T, 3]
    fps : float
        The stage's timeCodesPerSecond and framesPerSecond.
    units, up : str
        Recorded as the stage's metersPerUnit and upAxis.
    name : str
        The mesh prim's name under ``/Root`` (made a valid identifier).
    custom : dict, optional
        Plain values for the mesh's ``customData``.
    """
    try:  # lazy: usd-core is optional and takes seconds to load
        from pxr import Gf, Tf, Usd, UsdGeom, Vt
    except ImportError:
        raise LipcapError("USD export needs usd-core: pip install 'lipcap[export]' (or pip install usd-core)") from None
    _check_units(units, up)
    frames = np.asarray(frames, dtype=np.float32)
    n = frames.shape[0]
    faces = np.asarray(faces, dtype=np.int32)
    path = Path(path)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up == "y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, UNITS[units] / 1000.0)
    stage.SetTimeCodesPerSecond(float(fps))
    stage.SetFramesPerSecond(float(fps))
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max(n - 1, 0))
    root = UsdGeom.Xform.Define(stage, "/Root")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, root.GetPath().AppendChild(Tf.MakeValidIdentifier(name) or "lipcap"))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # a scanned surface, not a subdivision cage
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(faces.shape[0], 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel()))
    points = mesh.CreatePointsAttr()
    extent = mesh.CreateExtentAttr()
    for i, f in enumerate(frames):
        points.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(f)), Usd.TimeCode(i))
        extent.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, f.min(axis=0))), Gf.Vec3f(*map(float, f.max(axis=0)))]),
                   Usd.TimeCode(i))
    for key, value in (custom or {}).items():
        mesh.GetPrim().SetCustomDataByKey(key, value)
    with atomic_path(path) as tmp:
        if not stage.GetRootLayer().Export(str(tmp)):
            raise LipcapError(f"{path}: USD could not write the stage")
    return path


def phones_sidecar(seq, fps: float | None = None) -> dict:
    """The phone labels of every sentence at absolute times, for a side-car JSON.

    Parameters
    ----------
    seq : lipcap.meshseq.MeshSequence
    fps : float, optional
        The exported frame rate (the sequence's by default). Frames are not
        resampled, so a phone keeps its frame and its time in seconds is
        ``frame / fps``.

    Returns
    -------
    dict
        ``{"fps", "n_frames", "sentences": [{"id", "text", "start_frame",
        "frames", "start", "phones": [{"label", "start", "end",
        "start_frame", "end_frame"}]}]}``; times in seconds from frame 0,
        frames fractional (a phone boundary falls between frames).
    """
    out_fps = float(fps or seq.fps)
    sentences = []
    for s in seq.sentences:
        phones = []
        for p in seq.phones(s.id):
            a, b = s.start + p.start * seq.fps, s.start + p.end * seq.fps  # frames, at the recorded rate
            phones.append({"label": p.label, "start": a / out_fps, "end": b / out_fps, "start_frame": a, "end_frame": b})
        sentences.append({"id": s.id, "text": s.text, "start_frame": s.start, "frames": s.frames,
                          "start": s.start / out_fps, "phones": phones})
    return {"format": "lipcap-phones", "version": 1, "fps": out_fps, "n_frames": seq.n_frames,
            "time": "seconds from frame 0 of the export; frames count from 0", "sentences": sentences}
