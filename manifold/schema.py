"""What a manifold model folder holds, as tables, and the one check of a folder against them.

:data:`MODEL_JSON` lists every entry of ``model.json`` with its type
(``options``: the :class:`~manifold.options.ManifoldOptions`, which check
themselves; :func:`model_options` reads them), :data:`PARAMS` the keyword
parameters under ``params`` of a model written before the options, and
:data:`ARRAYS` every ``<name>.npy`` with its dtype kind, its shape in
symbols and the range of its values. The symbols (``N`` frames, ``V``
vertices, ``k`` X components, ...) come from ``model.json`` or from the
first array of the table that holds them, so every array is checked
against ``model.json`` and against the others. :func:`check_model_folder`
applies the tables; each problem is a one-line
:class:`~lipcap.errors.LipcapError` naming the file and what is wrong.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from lipcap.atomic import load_json, load_npy
from lipcap.errors import LipcapError
from lipcap.npyfile import read_header

from .options import ManifoldOptions, from_legacy_params

__all__ = ["MODEL_JSON", "PARAMS", "ARRAYS", "MARKOV_ARRAYS", "check_model_folder", "model_options", "OLDER_FORMAT"]

# -- model.json ---------------------------------------------------------------------------
# A type is a string: alternatives joined by "|", each one of _TYPES or a quoted literal;
# "list of T" / "dict of T" for containers of T. A nested table is a dict; a list of
# objects is ("list of", table). Keys ending in "?" may be absent.

MODEL_JSON = {
    "format": "str",
    "version": "int",
    "options?": "dict",  # ManifoldOptions.to_dict(), read by ManifoldOptions.from_dict
    "params?": "dict",  # models written before the options: checked against PARAMS
    "n_vertices": "int>0",
    "n_frames": "int>0",
    "fps?": "fps",
    "n_x": "int>0",
    "alpha": "num>0",
    "beta": "num>0",
    "total_variance": "num",
    "pca_iterations?": "int>=0",
    "pca_converged?": "bool",
    "task_space": {"method": "'pca'|'mds'", "power": "int>0", "total_variance": "num", "n_iter?": "int>=0",
                   "landmarks?": "int>0|null", "route?": "'exact'|'landmarks'"},
    "kmeans?": "'full'|'minibatch'",
    "sentence_ids": "list of str",
    "sources": ("list of", {"path": "str", "start": "int>=0", "stop": "int>=0"}),
    "groups": "dict of list of int>=0",
    "phone_labels": "list of str",
    "training_phone_labels": "list of str",
    "S": "list of num",
    "V": "list of num",
    "zero_velocity_plane": {"normal": "list of num", "offset": "num"},
    "direction_r2?": "dict",
    "timings_seconds?": "dict",
    "files?": "dict",
}

#: ``params`` (models written before ``options``): the estimator's keyword parameters (an absent one took its
#: default).
PARAMS = {
    "n_components?": "int>0", "pca_method?": "'subspace'|'em'", "x_fraction?": "num>0", "n_x?": "int>0|null",
    "n_y?": "int>0", "method?": "'pca'|'mds'", "landmarks?": "int>0|null", "n_states?": "int>0",
    "state_dims?": "int>0", "markov_states?": "int>0|'auto'", "markov_state_dims?": "int>0",
    "tangent_dims?": "int>0|null", "tangent_neighbors?": "int>0", "chunk_size?": "int>0",
    "random_state?": "int|null",
}

# -- arrays ---------------------------------------------------------------------------------
# name: (dtype kinds, shape, values). Kinds "f" float, "iu" integer. Values: "finite" (every
# float array), ("index", n) for 0 <= x < n, ("range", lo, hi) for lo <= x <= hi.
# Shape symbols: N frames, V vertices, n_x X components in G (model.json); S sentences,
# U upper-face vertices, P phone mid-points (lengths of model.json lists); K states (params);
# Km Markov states (params and N); M reference rows of the task space and L landmarks
# (task_space.landmarks); Q stored training phone labels (training_phone_labels); k X components (components.npy), dY task-space dimensions (Y.npy),
# T triangles (faces.npy); d, t, dm the state, tangent and Markov dimensions (params, at most dY).

ARRAYS = {
    "Y": ("f", ("N", "dY"), "finite"),
    "components": ("f", ("k", "3V"), "finite"),
    "mean": ("f", ("3V",), "finite"),
    "explained_variance": ("f", ("k",), "finite"),
    "explained_variance_ratio": ("f", ("k",), "finite"),
    "Fx": ("f", ("N", "k"), "finite"),
    "mu": ("f", ("n_x",), "finite"),
    "mu_vel": ("f", ("n_x",), "finite"),
    "opening_weights": ("f", ("n_x",), "finite"),
    "y_variance_ratio": ("f", ("dY",), "finite"),
    "y_eigenvalues": ("f", ("dY",), "finite"),
    "labels": ("iu", ("N",), ("index", "K")),
    "centers": ("f", ("K", "d"), "finite"),
    "transition_counts": ("iu", ("K", "K"), ("range", 0, None)),
    "adjacency": ("iu", ("K", "K"), ("range", 0, 1)),
    "state_s": ("f", ("K", "d"), "finite"),
    "state_v": ("f", ("K", "d"), "finite"),
    "frame_sentence": ("iu", ("N",), ("index", "S")),
    "faces": ("iu", ("T", 3), ("index", "V")),
    "rigid_R": ("f", ("N", 3, 3), "finite"),
    "rigid_t": ("f", ("N", 3), "finite"),
    "stabilise_residual_mm": ("f", ("N",), "finite"),
    "reference": ("f", ("U", 3), "finite"),
    "s": ("f", ("N", "t"), "finite"),
    "v": ("f", ("N", "t"), "finite"),
    "phases": ("iu", ("N",), ("range", -1, 3)),
    "phone_frames": ("iu", ("P",), ("index", "N")),
    "ts_reference": ("f", ("M", "2n_x"), "finite"),
    "ts_centre": ("f", ("M",), "finite"),
    "ts_basis": ("f", ("M", "dY"), "finite"),
    "ts_landmarks": ("iu", ("L",), ("index", "N")),
    "markov_labels": ("iu", ("N",), ("index", "Km")),
    "markov_centers": ("f", ("Km", "dm"), "finite"),
    "training_phone_sentence": ("iu", ("Q",), ("index", "S")),
    "training_phone_times": ("f", ("Q", 2), "finite"),
}
#: The Markov model's two arrays: a message names the one missing beside the other.
MARKOV_ARRAYS = ("markov_labels", "markov_centers")
#: Symbols taken from the first array that holds them.
_BOUND_BY = {"k": "components", "dY": "Y", "T": "faces"}

MAX_FPS = 10_000  # frames a second accepted in model.json

#: The one line for a model folder of an earlier format version (``{path}``, ``{version}``).
OLDER_FORMAT = "{path}: written by an older lipcap (format {version}); rebuild it with lipcap manifold build"

_TYPES = {
    "int": (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    "int>0": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v > 0, "a positive integer"),
    "int>=0": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0, "a non-negative integer"),
    "num": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v), "a finite number"),
    "num>0": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0,
              "a positive number"),
    # a capture rate; synthesis allocates and loops per frame at fps, so an absurd one would overflow or run for hours
    "fps": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0 < v <= MAX_FPS,
            f"a number of frames a second in (0, {MAX_FPS}]"),
    "str": (lambda v: isinstance(v, str), "a string"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "dict": (lambda v: isinstance(v, dict), "an object"),
    "null": (lambda v: v is None, "null"),
}


def _matches(v, spec: str) -> bool:
    for container, kind in (("list of ", list), ("dict of ", dict)):
        if spec.startswith(container):
            items = v.values() if isinstance(v, dict) else v
            return isinstance(v, kind) and all(_matches(x, spec[len(container):]) for x in items)
    for alt in spec.split("|"):
        if alt.startswith("'"):
            if v == alt.strip("'"):
                return True
        elif _TYPES[alt][0](v):
            return True
    return False


def _words(spec: str, plural: bool = False) -> str:
    for container, word in (("list of ", "list"), ("dict of ", "object")):
        if spec.startswith(container):
            head = f"{word}s" if plural else ("an " if word[0] == "o" else "a ") + word
            return f"{head} of {_words(spec[len(container):], True)}"
    words = [alt if alt.startswith("'") else _TYPES[alt][1] for alt in spec.split("|")]
    if plural:
        words = [w.removeprefix("an ").removeprefix("a ") + "s" for w in words]
    return " or ".join(words)


def _first_bad(v, spec: str, where: str):
    """``(where, value, spec)`` of the innermost entry of ``v`` that does not match ``spec``."""
    for container, kind in (("list of ", list), ("dict of ", dict)):
        if spec.startswith(container) and isinstance(v, kind):
            items = v.items() if kind is dict else enumerate(v)
            for key, x in items:
                if not _matches(x, spec[len(container):]):
                    inner = f"{where}.{key}" if kind is dict else f"{where}[{key}]"
                    return _first_bad(x, spec[len(container):], inner)
    return where, v, spec


def _short(v) -> str:
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def _check_json(obj: dict, table: dict, file: Path, prefix: str = "", *, closed: bool = False) -> None:
    """Check the entries of ``obj`` against ``table``; ``closed`` refuses keys it does not list."""
    known = {k.rstrip("?") for k in table}
    if closed:
        extra = sorted(str(k) for k in obj if k not in known)
        if extra:
            raise LipcapError(f"{file}: unknown entry {prefix + extra[0]!r} (known: {', '.join(sorted(known))})")
    for key, spec in table.items():
        name = key.rstrip("?")
        where = prefix + name
        if name not in obj:
            if key.endswith("?"):
                continue
            raise LipcapError(f"{file}: no {where!r} entry")
        v = obj[name]
        if isinstance(spec, dict):
            if not isinstance(v, dict):
                raise LipcapError(f"{file}: {where!r} is {_short(v)}, expected an object")
            _check_json(v, spec, file, where + ".")
        elif isinstance(spec, tuple):
            if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
                raise LipcapError(f"{file}: {where!r} is {_short(v)}, expected a list of objects")
            for i, x in enumerate(v):
                _check_json(x, spec[1], file, f"{where}[{i}].")
        elif not _matches(v, spec):
            at, bad, want = _first_bad(v, spec, where)
            raise LipcapError(f"{file}: {at!r} is {_short(bad)}, expected {_words(want)}")


def read_model_json(path: Path) -> dict:
    """``model.json`` of the folder ``path``, every entry checked against :data:`MODEL_JSON`."""
    from .model import FORMAT, VERSION  # here, not at the top: manifold.model imports this module

    file = path / "model.json"
    meta = load_json(file)
    if not isinstance(meta, dict):
        raise LipcapError(f"{file}: expected a JSON object, found {type(meta).__name__}")
    if meta.get("format") != FORMAT:
        raise LipcapError(f"{file}: not a lipcap manifold model (format is {_short(meta.get('format'))})")
    version = meta.get("version")
    if isinstance(version, int) and not isinstance(version, bool) and 1 <= version < VERSION:
        # earlier versions read their training sequences back; they are not self-contained
        raise LipcapError(OLDER_FORMAT.format(path=path, version=version))
    if version != VERSION or isinstance(version, bool):
        raise LipcapError(f"{file}: model version {_short(version)} (this lipcap reads {VERSION})")
    _check_json(meta, MODEL_JSON, file)
    model_options(meta, file)
    return meta


def model_options(meta: dict, file) -> ManifoldOptions:
    """The options a checked ``model.json`` records (``options``, or the ``params`` of an older writer).

    Raises
    ------
    LipcapError
        Neither entry, or one that the options refuse (naming the option).
    """
    if "options" in meta:
        try:
            return ManifoldOptions.from_dict(meta["options"])
        except (ValueError, TypeError) as e:  # TypeError: a sub-step's entry that is not an object
            raise LipcapError(f"{file}: 'options': {e}") from None
    if "params" not in meta:
        raise LipcapError(f"{file}: no 'options' entry")
    _check_json(meta["params"], PARAMS, file, "params.", closed=True)
    try:
        return from_legacy_params(meta["params"])
    except ValueError as e:
        raise LipcapError(f"{file}: 'params': {e}") from None


class _Symbols:
    """Shape symbols with the value and the origin of each, for the messages."""

    def __init__(self):
        self.value, self.origin = {}, {}

    def set(self, name, value, origin):
        self.value[name], self.origin[name] = int(value), origin

    def explain(self, names) -> str:
        return ", ".join(f"{n} = {self.value[n]} from {self.origin[n]}" for n in dict.fromkeys(names) if n in self.value)


def _check_array(path: Path, name: str, sym: _Symbols):
    kinds, dims, values = ARRAYS[name]
    file = path / f"{name}.npy"
    shape, _, dtype, _ = read_header(file)
    if dtype.kind not in kinds or dtype.fields is not None:
        want = "float" if kinds == "f" else "integer"
        raise LipcapError(f"{file}: dtype {dtype}, expected {want} values")
    names = [d for d in dims if isinstance(d, str)]
    if len(shape) == len(dims):
        for d, s in zip(dims, shape):
            if isinstance(d, str) and d not in sym.value and _BOUND_BY.get(d) == name:
                sym.set(d, s, f"{name}.npy")
    expected = tuple(sym.value.get(d, -1) if isinstance(d, str) else d for d in dims)
    if shape != expected:
        how = f" with {sym.explain(names)}" if names else ""
        want = f"({dims[0]},)" if len(dims) == 1 else f"({', '.join(map(str, dims))})"
        raise LipcapError(f"{file}: shape {shape}, expected {want}{how}")
    a = load_npy(file)
    if values == "finite":
        bad = ~np.isfinite(a)
        if bad.any():
            raise LipcapError(f"{file}: NaN or infinite value at index {tuple(int(i) for i in np.argwhere(bad)[0])}")
    elif a.size:
        lo, hi = (0, sym.value[values[1]] - 1) if values[0] == "index" else values[1:]
        what = (f"an index below {values[1]} = {sym.value[values[1]]} ({sym.origin[values[1]]})" if values[0] == "index"
                else f"between {lo} and {hi}" if hi is not None else f"at least {lo}")
        bad = (a < lo) | (a > hi) if hi is not None else a < lo
        if bad.any():
            i = tuple(int(j) for j in np.argwhere(bad)[0])
            raise LipcapError(f"{file}: value {a[i]} at index {i}, expected {what}")
    return a


def check_model_folder(path, meta: dict, model) -> dict:
    """Every array of the model folder ``path``, checked against ``model.json`` and each other.

    Parameters
    ----------
    path : Path
        The model folder.
    meta : dict
        Its ``model.json``, as :func:`read_model_json` returns it.
    model : ManifoldModel
        Built from the recorded options (the state counts and dimensions).

    Returns
    -------
    dict of str to ndarray
        Every array of :data:`ARRAYS`.

    Raises
    ------
    LipcapError
        Naming the file and what is wrong with it.
    """
    path = Path(path)
    file = path / "model.json"
    sym = _Symbols()
    N, V, n_x = meta["n_frames"], meta["n_vertices"], meta["n_x"]
    for s, v, o in (("N", N, "n_frames"), ("V", V, "n_vertices"), ("3V", 3 * V, "n_vertices"), ("n_x", n_x, "n_x"),
                    ("2n_x", 2 * n_x, "n_x"), ("S", len(meta["sentence_ids"]), "sentence_ids"),
                    ("P", len(meta["phone_labels"]), "phone_labels"), ("K", model.options.states.n_states, "options.states.n_states"),
                    ("Q", len(meta["training_phone_labels"]), "training_phone_labels")):
        sym.set(s, v, f"model.json {o}")
    if "upper_face" not in meta["groups"] or not meta["groups"]["upper_face"]:
        raise LipcapError(f"{file}: no 'upper_face' vertex group (the stabilisation reference)")
    sym.set("U", len(meta["groups"]["upper_face"]), "model.json groups.upper_face")
    for g, idx in meta["groups"].items():
        if idx and max(idx) >= V:
            raise LipcapError(f"{file}: vertex group {g!r} holds index {max(idx)}, outside the {V} vertices (n_vertices)")
    ts = meta["task_space"]
    if ts["power"] != (1 if ts["method"] == "pca" else 2):
        raise LipcapError(f"{file}: 'task_space.power' is {ts['power']}, expected 1 for 'pca' or 2 for 'mds' "
                          f"(method is {ts['method']!r})")
    lm = ts.get("landmarks")
    sym.set("M", lm or N, "model.json task_space.landmarks" if lm else "model.json n_frames (no landmarks)")
    sym.set("L", lm or 0, "model.json task_space.landmarks")
    sym.set("Km", model.markov_shape(N)[0], "model.json options.markov and n_frames")
    pos = 0
    for i, src in enumerate(meta["sources"]):
        if src["start"] != pos or src["stop"] < src["start"]:
            raise LipcapError(f"{file}: sources[{i}] covers frames {src['start']} to {src['stop']}, expected a start at {pos}")
        pos = src["stop"]
    if pos != N:
        raise LipcapError(f"{file}: the sources cover {pos} frames, n_frames is {N}")

    present = [n for n in MARKOV_ARRAYS if (path / f"{n}.npy").exists()]
    if len(present) == 1:
        other = next(n for n in MARKOV_ARRAYS if n not in present)
        raise LipcapError(f"{path / (present[0] + '.npy')}: present without {other}.npy (the Markov model needs both)")
    arrays = {}
    for name in ARRAYS:
        arrays[name] = _check_array(path, name, sym)
        if name == "Y":
            dY = sym.value["dY"]
            if not 1 <= dY <= model.n_y:
                raise LipcapError(f"{path / 'Y.npy'}: {dY} task-space dimensions, expected 1 to options.task_space.dims = {model.n_y}")
            o = model.options
            for s, p, v in (("d", "states.dims", o.states.dims), ("t", "phases.dims", o.tangent_dims),
                            ("dm", "markov.dims", o.markov.dims)):
                sym.set(s, min(v, dY), f"model.json options.{p} (at most dY = {dY})")
        elif name == "components":
            k = sym.value["k"]
            if not n_x <= k <= model.options.pca.n_components:
                raise LipcapError(f"{path / 'components.npy'}: {k} components, expected n_x = {n_x} to "
                                  f"options.pca.n_components = {model.options.pca.n_components} (model.json)")
    d = sym.value["d"]
    for key in ("S", "V", "zero_velocity_plane.normal"):
        v = meta[key] if "." not in key else meta["zero_velocity_plane"]["normal"]
        if len(v) != d:
            raise LipcapError(f"{file}: {key!r} has {len(v)} entries, expected d = {d} ({sym.origin['d']})")
    return arrays
