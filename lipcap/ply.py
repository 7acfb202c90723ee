"""A strict reader of triangle-mesh PLY files (ASCII and binary).

Open3D's reader returns whatever it managed to read from a truncated or
damaged file without failing; a surface read that way is garbage that the
later stages cannot tell from a real one. This reader parses the header,
checks that the file holds exactly the bytes (or values) the header's
element counts need, that the vertices are finite and that every face index
names a vertex, and otherwise raises one :class:`~lipcap.errors.LipcapError`
naming the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lipcap.errors import LipcapError

__all__ = ["read_ply_mesh"]

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
#: List lengths and indices are integers.
_INTS = {k for k, v in _TYPES.items() if v[0] in "iu"}
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
#: Larger element counts than this in a header are damage, not a face scan.
_MAX_COUNT = 1 << 31


def _header(path: Path, data: bytes):
    if not data.startswith(b"ply\n") and not data.startswith(b"ply\r\n"):
        raise LipcapError(f"{path}: not a PLY file (it does not start with 'ply')")
    end = data.find(b"end_header")
    if end < 0:
        raise LipcapError(f"{path}: PLY header has no end_header (truncated or not a PLY file)")
    nl = data.find(b"\n", end)
    if nl < 0:
        raise LipcapError(f"{path}: PLY file ends at its end_header (truncated: no vertices)")
    try:
        lines = data[:end].decode("ascii").splitlines()[1:]
    except UnicodeDecodeError:
        raise LipcapError(f"{path}: PLY header is not ASCII text") from None
    fmt, elements = None, []
    for i, line in enumerate(lines, start=2):
        w = line.split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        bad = LipcapError(f"{path}: line {i} of the PLY header is malformed ({line.strip()[:60]!r})")
        if w[0] == "format":
            if len(w) != 3 or w[1] not in _FORMATS:
                raise bad
            fmt = w[1]
        elif w[0] == "element":
            if len(w) != 3 or not w[2].isdigit() or int(w[2]) >= _MAX_COUNT:
                raise bad
            if any(e[0] == w[1] for e in elements):  # which one holds the mesh would be a guess
                raise LipcapError(f"{path}: line {i} of the PLY header repeats element {w[1]!r}")
            elements.append((w[1], int(w[2]), []))
        elif w[0] == "property":
            if not elements:
                raise bad
            if len(w) == 5 and w[1] == "list" and w[2] in _INTS and w[3] in _INTS:
                elements[-1][2].append((w[4], _TYPES[w[2]], _TYPES[w[3]]))
            elif len(w) == 3 and w[1] in _TYPES:
                elements[-1][2].append((w[2], _TYPES[w[1]], None))
            else:
                raise bad
            if [q[0] for q in elements[-1][2]].count(elements[-1][2][-1][0]) > 1:
                raise LipcapError(f"{path}: line {i} of the PLY header repeats property {w[-1]!r}")
        else:
            raise bad
    if fmt is None:
        raise LipcapError(f"{path}: PLY header has no format line")
    for name, _, props in elements:
        if not props:
            raise LipcapError(f"{path}: PLY element {name!r} has no properties")
    return fmt, elements, nl + 1


def _short(path, what):
    return LipcapError(f"{path}: truncated PLY file ({what}); reconstruct the frame again")


def _binary(path: Path, data: bytes, pos: int, order: str, elements):
    """Each element's values: a structured array of its scalar properties, and its lists."""
    out = {}
    for name, count, props in elements:
        lists = [p for p in props if p[2] is not None]
        if not lists:
            dt = np.dtype([(p, order + t) for p, t, _ in props])
            need = count * dt.itemsize
            if pos + need > len(data):
                raise _short(path, f"the header gives {count} {name} elements of {dt.itemsize} bytes, "
                                   f"{need} bytes, but {len(data) - pos} follow the header")
            out[name] = (np.frombuffer(data, dt, count, pos), None)
            pos += need
            continue
        if len(props) != 1:
            raise LipcapError(f"{path}: PLY element {name!r} mixes list and other properties (not supported)")
        pname, ct, it = props[0]
        # the common case: every list of 3 (triangles), read at once and then verified
        dt = np.dtype([("n", order + ct), ("i", order + it, (3,))])
        need = count * dt.itemsize
        if pos + need <= len(data):
            rows = np.frombuffer(data, dt, count, pos)
            if np.all(rows["n"] == 3):
                out[name] = (None, rows["i"])
                pos += need
                continue
        cs, isz = np.dtype(ct).itemsize, np.dtype(it).itemsize
        polys = []
        for k in range(count):  # polygons of other sizes: one by one
            if pos + cs > len(data):
                raise _short(path, f"{name} {k} of {count} is cut off")
            n = int(np.frombuffer(data, order + ct, 1, pos)[0])
            pos += cs
            if n < 0 or pos + n * isz > len(data):
                raise _short(path, f"{name} {k} of {count} is cut off")
            polys.append(np.frombuffer(data, order + it, n, pos))
            pos += n * isz
        out[name] = (None, polys)
    if pos != len(data):
        raise LipcapError(f"{path}: PLY file has {len(data) - pos} bytes more than its header describes (damaged)")
    return out


def _ascii(path: Path, data: bytes, pos: int, elements):
    lines = data[pos:].decode("ascii", "replace").split("\n")
    lines = [ln for ln in lines if ln.strip()]
    out, row = {}, 0
    for name, count, props in elements:
        if row + count > len(lines):
            raise _short(path, f"the header gives {count} {name} elements, {len(lines) - row} lines remain")
        scalars = [p for p in props if p[2] is None]
        recs, polys = np.zeros(count, [(p, "f8") for p, _, _ in scalars]), []
        for k in range(count):
            vals = lines[row + k].split()
            try:
                j = 0
                for p, t, it in props:
                    if it is None:
                        recs[p][k] = float(vals[j])
                        j += 1
                    else:
                        n = int(vals[j])
                        polys.append(np.array([int(v) for v in vals[j + 1: j + 1 + n]], np.int64))
                        if len(polys[-1]) != n:
                            raise IndexError
                        j += 1 + n
            except (IndexError, ValueError):
                raise LipcapError(f"{path}: line {k + 1} of PLY element {name!r} is malformed or cut short") from None
            except OverflowError:  # an integer beyond int64
                raise LipcapError(f"{path}: line {k + 1} of PLY element {name!r} holds an integer too large "
                                  "to be a count or an index (damaged surface)") from None
        out[name] = (recs if scalars else None, polys if len(scalars) < len(props) else None)
        row += count
    return out


def read_ply_mesh(path):
    """Read a triangle mesh from a PLY file, strictly.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    vertices : float64 [N, 3]
    faces : int64 [M, 3]
        Polygons with more than three corners are split into fans.
    normals : float64 [N, 3] or None
        The vertex normals, when the file has them.

    Raises
    ------
    LipcapError
        A one-line message naming the file when it is missing, not a PLY
        file, truncated, holds non-finite vertices or face indices outside
        the vertices, or has no faces.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise LipcapError(f"{path}: cannot read the surface ({e.strerror})") from None
    fmt, elements, pos = _header(path, data)
    names = [e[0] for e in elements]
    for need in ("vertex", "face"):
        if need not in names:
            raise LipcapError(f"{path}: PLY file has no {need} element")
    vprops = {p for p, _, it in elements[names.index("vertex")][2] if it is None}
    if not {"x", "y", "z"} <= vprops:
        raise LipcapError(f"{path}: PLY vertices have no x, y, z properties")
    got = _ascii(path, data, pos, elements) if fmt == "ascii" else _binary(path, data, pos, _FORMATS[fmt], elements)
    v = got["vertex"][0]
    vertices = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64)
    normals = np.stack([v["nx"], v["ny"], v["nz"]], 1).astype(np.float64) if {"nx", "ny", "nz"} <= vprops else None
    f = got["face"][1]
    if f is None:
        raise LipcapError(f"{path}: PLY faces have no list of vertex indices")
    if isinstance(f, list):
        tris = [np.stack([p[np.zeros(len(p) - 2, int)], p[1:-1], p[2:]], 1) for p in f if len(p) >= 3]
        faces = np.concatenate(tris).astype(np.int64) if tris else np.zeros((0, 3), np.int64)
    else:
        faces = np.asarray(f, np.int64)
    if len(vertices) == 0 or len(faces) == 0:
        raise LipcapError(f"{path}: empty surface ({len(vertices)} vertices, {len(faces)} faces)")
    if not np.isfinite(vertices).all():
        k = int(np.nonzero(~np.isfinite(vertices).all(1))[0][0])
        raise LipcapError(f"{path}: vertex {k} is not finite (damaged surface)")
    if normals is not None and not np.isfinite(normals).all():
        k = int(np.nonzero(~np.isfinite(normals).all(1))[0][0])
        raise LipcapError(f"{path}: the normal of vertex {k} is not finite (damaged surface)")
    if faces.min() < 0 or faces.max() >= len(vertices):
        k = int(np.nonzero(((faces < 0) | (faces >= len(vertices))).any(1))[0][0])
        raise LipcapError(f"{path}: face {k} names vertex {int(faces[k].max() if faces[k].max() >= len(vertices) else faces[k].min())}, "
                          f"but the file has {len(vertices)} vertices (damaged surface)")
    return vertices, faces, normals
