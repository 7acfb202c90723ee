"""Corruptions of ``.npy`` and JSON files for the property tests of the folder readers.

Each strategy draws a plain tuple that says what to do (so that hypothesis
prints a readable failing case); ``corrupt_npy`` / ``corrupt_json`` apply it
to a file in place.
"""

import json
import warnings
from pathlib import Path

import numpy as np
from hypothesis import strategies as st

DTYPES = ["<f2", "<f4", ">f8", "<i1", "<i4", "<u8", "|b1", "<c8", "<U3", "|V4"]

json_values = st.one_of(
    st.none(), st.booleans(), st.integers(-3, 10**6), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=4), st.lists(st.integers(-2, 5), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)

npy_corruptions = st.one_of(
    st.tuples(st.just("delete")),
    st.tuples(st.just("truncate"), st.floats(0, 0.99)),
    st.tuples(st.just("garbage"), st.binary(max_size=64)),
    st.tuples(st.just("shape"), st.lists(st.integers(0, 5), max_size=3)),
    st.tuples(st.just("dtype"), st.sampled_from(DTYPES)),
    st.tuples(st.just("resize"), st.integers(0, 2), st.integers(-2, 2)),
    st.tuples(st.just("value"), st.integers(0, 10**6), st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True))),
    st.tuples(st.just("header"), st.integers(10**9, 10**15)),
)

json_corruptions = st.one_of(
    st.tuples(st.just("delete"), st.integers(0, 10**6)),
    st.tuples(st.just("retype"), st.integers(0, 10**6), json_values),
    st.tuples(st.just("whole"), json_values),
    st.tuples(st.just("garbage"), st.binary(max_size=40)),
)


def corrupt_npy(path: Path, how) -> None:
    """Apply one of :data:`npy_corruptions` to the ``.npy`` file ``path``."""
    kind = how[0]
    if kind == "delete":
        path.unlink()
        return
    raw = path.read_bytes()
    if kind == "truncate":
        path.write_bytes(raw[: int(len(raw) * how[1])])
        return
    if kind == "garbage":
        path.write_bytes(how[1])
        return
    try:
        a = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError, MemoryError):  # corrupted already: leave it so
        return
    if kind == "shape":
        a = np.resize(a, tuple(how[1])) if a.size else np.zeros(tuple(how[1]), a.dtype)
    elif kind == "dtype":
        dt = np.dtype(how[1])
        try:
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore")  # complex to real, inf to int: the point is a strange file
                a = a.astype(dt)
        except (ValueError, TypeError):  # strings, void: no conversion, an empty value of the type
            a = np.zeros(a.shape, dt)
    elif kind == "resize":
        if a.ndim == 0:
            return
        ax = how[1] % a.ndim
        shape = list(a.shape)
        shape[ax] = max(0, shape[ax] + how[2])
        a = np.resize(a, tuple(shape)) if a.size else np.zeros(tuple(shape), a.dtype)
    elif kind == "value":
        if a.size == 0:
            return
        v = how[2]
        if a.dtype.kind in "iub" and not (isinstance(v, int) and np.iinfo(np.int64).min <= v <= np.iinfo(np.int64).max):
            a = a.astype(np.float64)
        elif a.dtype.kind in "iu" and not np.can_cast(np.min_scalar_type(v), a.dtype):
            a = a.astype(np.int64)
        a = a.copy()
        with np.errstate(over="ignore", invalid="ignore"):  # a huge value in a float32 array becomes inf, as intended
            a.flat[how[1] % a.size] = v
    elif kind == "header":
        hdr = {"descr": np.lib.format.dtype_to_descr(a.dtype), "fortran_order": False, "shape": (how[1],) + a.shape[1:]}
        with open(path, "wb") as f:
            np.lib.format.write_array_header_1_0(f, hdr)
            f.write(np.ascontiguousarray(a).tobytes())
        return
    np.save(path, a, allow_pickle=False)


def _paths(obj, prefix=()):
    """Every key path inside a JSON document (dict keys and list indices)."""
    out = []
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        out.append(prefix + (k,))
        out.extend(_paths(v, prefix + (k,)))
    return out


def corrupt_json(path: Path, how) -> None:
    """Apply one of :data:`json_corruptions` to the JSON file ``path``."""
    kind = how[0]
    if kind == "garbage":
        path.write_bytes(how[1])
        return
    try:
        doc = json.loads(path.read_text())
    except ValueError:  # corrupted already: leave it so
        return
    if kind == "whole":
        doc = how[1]
    else:
        paths = _paths(doc)
        if not paths:
            return
        p = paths[how[1] % len(paths)]
        parent = doc
        for k in p[:-1]:
            parent = parent[k]
        if kind == "delete":
            del parent[p[-1]]
        else:
            parent[p[-1]] = how[2]
    path.write_text(json.dumps(doc))
