"""Readers of the resume machinery against arbitrary input: a result or a LipcapError, nothing else.

The PLY reader, ``--frames``, the surfaces folder listing, and the recorded
keys of reconstruct (``surfaces/<frame>.json``) and register
(``registered.work/<frame>.json``) are fed generated files and values.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings, strategies as st
from fuzzing import examples  # noqa: E402

from capture.reconstruct import _frame_state
from lipcap.errors import LipcapError
from lipcap.ply import read_ply_mesh
from lipcap.resume import parse_frames
from registration.take import _frames_with_surfaces, _work_state

FUZZ = settings(max_examples=examples(200), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _mesh():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], np.float64)
    F = np.array([[0, 1, 2], [0, 1, 3], [1, 2, 3], [2, 3, 4]], np.int64)
    N = V / np.maximum(np.linalg.norm(V, axis=1, keepdims=True), 1e-9)
    return V, F, N


def _binary_ply(V, F, N, order="<"):
    fmt = {"<": "binary_little_endian", ">": "binary_big_endian"}[order]
    head = (f"ply\nformat {fmt} 1.0\ncomment Created by Open3D\nelement vertex {len(V)}\n"
            "property double x\nproperty double y\nproperty double z\n"
            "property double nx\nproperty double ny\nproperty double nz\n"
            f"element face {len(F)}\nproperty list uchar uint vertex_indices\nend_header\n").encode()
    body = b"".join(struct.pack(order + "6d", *v, *n) for v, n in zip(V, N))
    body += b"".join(struct.pack(order + "B3I", 3, *f) for f in F)
    return head + body


def _ascii_ply(V, F):
    head = (f"ply\nformat ascii 1.0\nelement vertex {len(V)}\nproperty float x\nproperty float y\nproperty float z\n"
            f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
    return (head + "".join(f"{x} {y} {z}\n" for x, y, z in V) + "".join(f"3 {a} {b} {c}\n" for a, b, c in F)).encode()


V0, F0, N0 = _mesh()
BINARY = _binary_ply(V0, F0, N0)
ASCII = _ascii_ply(V0, F0)


def _read(tmp_path, data):
    p = tmp_path / "000000.ply"
    p.write_bytes(data)
    try:
        v, f, n = read_ply_mesh(p)
    except LipcapError as e:
        msg = str(e)
        assert str(p) in msg and "\n" not in msg
        return None
    assert np.isfinite(v).all() and f.min() >= 0 and f.max() < len(v) and f.shape[1] == 3
    return v, f, n


def test_the_files_lipcap_and_open3d_write_are_read_exactly(tmp_path):
    import open3d as o3d

    for order in "<>":
        v, f, n = _read(tmp_path, _binary_ply(V0, F0, N0, order))
        assert np.array_equal(v, V0) and np.array_equal(f, F0) and np.array_equal(n, N0)
    v, f, n = _read(tmp_path, ASCII)
    assert np.allclose(v, V0) and np.array_equal(f, F0) and n is None
    m = o3d.geometry.TriangleMesh.create_sphere(radius=5.0, resolution=8)
    m.compute_vertex_normals()
    o3d.io.write_triangle_mesh(str(tmp_path / "o.ply"), m, write_ascii=False)
    v, f, n = read_ply_mesh(tmp_path / "o.ply")
    assert np.array_equal(v, np.asarray(m.vertices)) and np.array_equal(f, np.asarray(m.triangles))
    quad = _ascii_ply(V0, F0).replace(b"element face 4", b"element face 5") + b"4 0 1 4 2\n"
    assert len(_read(tmp_path, quad)[1]) == 6  # a quad is two triangles


def test_non_finite_vertices_and_faces_outside_the_vertices_are_refused(tmp_path):
    p = tmp_path / "000000.ply"
    V = V0.copy()
    V[2, 1] = np.nan
    p.write_bytes(_binary_ply(V, F0, N0))
    with pytest.raises(LipcapError, match=r"000000.ply: vertex 2 is not finite"):
        read_ply_mesh(p)
    N = N0.copy()
    N[3, 0] = np.inf
    p.write_bytes(_binary_ply(V0, F0, N))
    with pytest.raises(LipcapError, match=r"000000.ply: the normal of vertex 3 is not finite"):
        read_ply_mesh(p)
    F = F0.copy()
    F[1, 2] = 5
    p.write_bytes(_binary_ply(V0, F, N0))
    with pytest.raises(LipcapError, match=r"000000.ply: face 1 names vertex 5, but the file has 5 vertices"):
        read_ply_mesh(p)
    p.write_bytes(_binary_ply(V0, F0[:0], N0))
    with pytest.raises(LipcapError, match=r"000000.ply: empty surface \(5 vertices, 0 faces\)"):
        read_ply_mesh(p)


@pytest.mark.parametrize("ascii_", [True, False])
def test_a_ply_with_two_vertex_elements_is_refused_naming_the_line(tmp_path, ascii_):
    data = ASCII if ascii_ else BINARY
    head, body = data.split(b"end_header\n")
    extra = b"element vertex 2\nproperty float q\n"
    head = head.replace(b"element face", extra + b"element face")
    body = body + (b"1\n2\n" if ascii_ else struct.pack("<2f", 1, 2))
    p = tmp_path / "000000.ply"
    p.write_bytes(head + b"end_header\n" + body)
    with pytest.raises(LipcapError) as e:
        read_ply_mesh(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg and "repeats element 'vertex'" in msg and "line" in msg, msg


@pytest.mark.parametrize("value", ["100000000000000000000000", "-100000000000000000000000", "9" * 400])
@pytest.mark.parametrize("where", ["index", "count"])
def test_an_ascii_ply_integer_beyond_int64_is_refused(tmp_path, value, where):
    lines = ASCII.decode().split("\n")
    k = next(i for i, ln in enumerate(lines) if ln.startswith("3 ")) + 1  # the second face
    lines[k] = f"3 0 {value} 2" if where == "index" else f"{value} 0 1 2"
    p = tmp_path / "000000.ply"
    p.write_text("\n".join(lines))
    with pytest.raises(LipcapError) as e:
        read_ply_mesh(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg and "face" in msg and len(msg) < 300, msg


def test_a_binary_ply_longer_than_its_header_says_is_refused(tmp_path):
    p = tmp_path / "000000.ply"
    p.write_bytes(BINARY + b"\0" * 10)
    with pytest.raises(LipcapError, match=r"000000.ply: PLY file has 10 bytes more than its header describes"):
        read_ply_mesh(p)
    p.write_bytes(BINARY.replace(b"element face 4", b"element face 3"))  # a face the header does not count
    with pytest.raises(LipcapError, match=r"000000.ply: PLY file has 13 bytes more"):
        read_ply_mesh(p)


@FUZZ
@given(cut=st.integers(0, len(BINARY) - 1), order=st.sampled_from("<>"))
def test_every_truncated_binary_ply_is_refused(tmp_path, cut, order):
    data = _binary_ply(V0, F0, N0, order)
    assert _read(tmp_path, data[: min(cut, len(data) - 1)]) is None


@FUZZ
@given(flips=st.lists(st.tuples(st.integers(0, len(BINARY) - 1), st.integers(0, 255)), min_size=1, max_size=8),
       ascii_=st.booleans(), cut=st.integers(0, 8))
def test_damaged_ply_gives_a_mesh_or_a_one_line_error(tmp_path, flips, ascii_, cut):
    data = bytearray(ASCII if ascii_ else BINARY)
    for pos, b in flips:
        data[pos % len(data)] = b
    _read(tmp_path, bytes(data[: len(data) - cut]))


_TYPE = st.sampled_from(["char", "uchar", "short", "ushort", "int", "uint", "float", "double", "int8", "uint32", "bogus"])


@FUZZ
@given(fmt=st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian", "binary"]),
       nv=st.integers(0, 2**40), nf=st.integers(0, 2**33), vt=_TYPE, ct=_TYPE, it=_TYPE,
       extra=st.lists(st.sampled_from(["property float x", "element edge 3", "property list int int e",
                                       "comment x", "bogus line", "property double nx", "element vertex 2",
                                       "element face 1", "property float y"]), max_size=3),
       body=st.binary(max_size=300))
def test_arbitrary_headers_and_bodies_give_a_mesh_or_a_one_line_error(tmp_path, fmt, nv, nf, vt, ct, it, extra, body):
    head = (f"ply\nformat {fmt} 1.0\nelement vertex {nv}\nproperty {vt} x\nproperty {vt} y\nproperty {vt} z\n"
            + "".join(e + "\n" for e in extra)
            + f"element face {nf}\nproperty list {ct} {it} vertex_indices\nend_header\n")
    _read(tmp_path, head.encode() + body)


@FUZZ
@given(data=st.binary(max_size=400), prefix=st.sampled_from([b"", b"ply\n", b"ply\nformat ascii 1.0\n"]))
def test_arbitrary_bytes_give_a_mesh_or_a_one_line_error(tmp_path, data, prefix):
    _read(tmp_path, prefix + data)


_ASCII_TOKEN = st.one_of(st.integers(-2**80, 2**80).map(str), st.sampled_from(
    ["1e23", "1e400", "-1e400", "nan", "inf", "0.5", "3", "4", "9" * 400, "-", ""]))


@FUZZ
@given(rows=st.lists(st.lists(_ASCII_TOKEN, max_size=6), min_size=1, max_size=6), at=st.integers(0, 8))
def test_ascii_ply_bodies_of_any_numbers_give_a_mesh_or_a_one_line_error(tmp_path, rows, at):
    lines = ASCII.decode().rstrip("\n").split("\n")
    k = next(i for i, ln in enumerate(lines) if ln == "end_header") + 1 + at % (len(lines) - 8)
    lines[k:k + len(rows)] = [" ".join(r) for r in rows]
    _read(tmp_path, ("\n".join(lines) + "\n").encode())


# -- --frames ------------------------------------------------------------------------------------
@FUZZ
@given(spec=st.one_of(st.text(max_size=12), st.from_regex(r"\A\s*-?\d{0,3}\s*:\s*-?\d{0,3}\s*\Z")),
       frames=st.lists(st.integers(0, 200), max_size=30, unique=True).map(sorted))
def test_frames_range_gives_a_subset_or_a_one_line_value_error_naming_it(spec, frames):
    try:
        got = parse_frames(spec, frames)
    except ValueError as e:
        assert str(e).startswith(f"frames {' '.join(spec.split())}:") and "\n" not in str(e)
        return
    assert got and set(got) <= set(frames) and got == sorted(got)


# -- the surfaces folder and the recorded keys -------------------------------------------------------
_NAME = st.text(st.characters(blacklist_characters="/\x00", blacklist_categories=("Cs",)), min_size=1, max_size=12)


@FUZZ
@given(names=st.lists(st.one_of(_NAME.map(lambda s: s + ".ply"), _NAME, st.from_regex(r"\A\d{5,8}\.(ply|json)\Z")),
                      max_size=8, unique=True))
def test_any_file_names_in_surfaces_give_frames_or_a_one_line_error(tmp_path_factory, names):
    take = tmp_path_factory.mktemp("names")
    d = take / "surfaces"
    d.mkdir()
    for n in names:
        if n in (".", ".."):
            continue
        try:
            (d / n).write_text("x")
        except OSError:
            assume(False)
    warnings = []
    try:
        frames = _frames_with_surfaces(take, warnings)
    except LipcapError:
        return
    for f in frames:
        assert (d / f"{f:06d}.ply").is_file() and (d / f"{f:06d}.json").is_file()


_JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=5),
                     lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=8), kids, max_size=4),
                     max_leaves=12)
KEY = {"inputs": {"images": {"a": [1, 2]}, "rig": "x"}, "settings": {"matcher": "sgbm"}}


def _record(rec, with_key):
    if with_key and isinstance(rec, dict):
        rec = dict(rec, key=KEY)
    return json.dumps(rec)


@FUZZ
@given(rec=st.one_of(_JSON, st.fixed_dictionaries({"ply_size": st.integers(0, 3), "depth": _JSON,
                                                     "reference_cameras": _JSON})),
       with_key=st.booleans(), depth=st.sampled_from([None, ["depth", "confidence"]]), raw=st.binary(max_size=20))
def test_any_recorded_reconstruct_frame_is_reused_or_redone(tmp_path_factory, rec, with_key, depth, raw):
    take = tmp_path_factory.mktemp("state")
    out = take / "surfaces"
    out.mkdir()
    (out / "000000.ply").write_bytes(b"abc")
    (out / "000000.json").write_text(_record(rec, with_key)) if raw[:1] != b"!" else (out / "000000.json").write_bytes(raw)
    why = _frame_state(out, take, 0, KEY, depth)
    assert why in (None, "settings", "inputs", "missing", "no_key", "new", "previous")
    if why is None:
        assert json.loads((out / "000000.json").read_text())["ply_size"] == 3


@FUZZ
@given(rec=_JSON, with_key=st.booleans(), arr=st.sampled_from(["good", "shape", "nan", "junk"]))
def test_any_recorded_register_frame_is_reused_or_redone(tmp_path_factory, rec, with_key, arr):
    work = tmp_path_factory.mktemp("work")
    X = {"good": np.zeros((4, 3)), "shape": np.zeros((3, 3)), "nan": np.full((4, 3), np.nan)}.get(arr)
    if X is None:
        (work / "000000.npy").write_bytes(b"\x93NUMPY junk")
    else:
        np.save(work / "000000.npy", X)
    (work / "000000.json").write_text(_record(rec, with_key))
    why, got = _work_state(work, 0, KEY, (4, 3))
    if why is None:
        assert arr == "good" and with_key and isinstance(rec, dict) and got[0].shape == (4, 3)
    else:
        assert got is None
