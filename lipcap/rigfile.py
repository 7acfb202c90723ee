"""``rig.yaml``: the calibration of a capture rig, as OpenCV FileStorage YAML.

Layout (a public format, also written by other calibration tools)::

    %YAML:1.0
    cameras: [ "ir_left_0", ... ]          # names, in order
    ir_left_0:
       K: !!opencv-matrix 3x3              # intrinsics, pixels
       dist: !!opencv-matrix 1x5           # k1 k2 p1 p2 k3 (OpenCV order; longer only with zeros after)
       R: !!opencv-matrix 3x3              # rig -> camera rotation
       t: !!opencv-matrix 3x1              # rig -> camera translation, mm
       size: [ 1280, 1024 ]                # width, height
       kind: "ir"                          # "ir" or "colour"
    pairs: [ "ir_left_0", "ir_left_1", ... ]   # stereo pairs, flattened two by two

A rig point ``X`` (mm) is ``x_cam = R @ X + t`` in a camera's frame. The
file is written atomically with ``cv2.FileStorage``, so other tools read it.
It is read back with PyYAML's safe parser and checked before any value
reaches OpenCV: OpenCV's own reader hangs or aborts the process on some
malformed files.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from lipcap.atomic import atomic_path
from lipcap.errors import LipcapError

__all__ = ["Camera", "Rig", "load_opencv_yaml", "matrix_values", "read_rig", "write_rig"]


@dataclass
class Camera:
    """One calibrated camera (OpenCV pinhole model with 5-term distortion)."""

    name: str
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]  # (width, height)
    kind: str = "ir"

    def __post_init__(self):
        self.K = np.asarray(self.K, np.float64).reshape(3, 3)
        self.dist = np.asarray(self.dist, np.float64).reshape(-1)
        if self.dist.size < 5:
            self.dist = np.concatenate([self.dist, np.zeros(5 - self.dist.size)])
        self.R = np.asarray(self.R, np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, np.float64).reshape(3)
        self.size = (int(self.size[0]), int(self.size[1]))

    @property
    def centre(self) -> np.ndarray:
        """Optical centre in rig coordinates (mm)."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix (undistorted)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    def project(self, X, *, distort: bool = True) -> np.ndarray:
        """Project rig points [N, 3] (mm) to pixels [N, 2] with OpenCV's model."""
        import cv2  # lazy: rig files are read by commands whose --help must stay fast

        X = np.asarray(X, np.float64).reshape(-1, 3)
        rvec, _ = cv2.Rodrigues(self.R)
        d = self.dist if distort else np.zeros(5)
        uv, _ = cv2.projectPoints(X, rvec, self.t, self.K, d)
        return uv.reshape(-1, 2)

    def undistort(self, uv, R=None, P=None, *, iterations: int = 100, eps: float | None = 1e-12) -> np.ndarray:
        """Undistorted coordinates [N, 2] of distorted pixels ``uv`` [N, 2] (``cv2.undistortPoints``).

        Parameters
        ----------
        uv : array [N, 2]
            Pixels of this camera's (distorted) image.
        R, P : array [3, 3] and [3, 4], optional
            A rectifying rotation and the rectified camera's projection (from
            ``cv2.stereoRectify``). Without them the result is normalised image
            coordinates (``x / z``, ``y / z`` in the camera frame).
        iterations : int
            Most fixed-point iterations of OpenCV's inverse of the distortion.
        eps : float or None
            Stop once the reprojection error is below this (pixels); ``None``:
            run all ``iterations`` (OpenCV's default criteria are 5 iterations).

        Returns
        -------
        ndarray [N, 2] float64
            Normalised coordinates, or rectified pixels with ``R`` and ``P``.
        """
        import cv2  # lazy: as in project

        if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
            raise ValueError(f"iterations must be a whole number of at least 1, not {iterations!r}")
        kind = cv2.TERM_CRITERIA_COUNT if eps is None else cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS
        crit = (kind, int(iterations), 0.0 if eps is None else float(eps))
        uv = np.asarray(uv, np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(uv, self.K, self.dist, R=R, P=P, criteria=crit).reshape(-1, 2)

    def rays(self, uv, *, iterations: int = 100, eps: float | None = 1e-12) -> tuple[np.ndarray, np.ndarray]:
        """Rays through distorted pixels ``uv`` [N, 2], in the rig frame.

        Parameters
        ----------
        uv : array [N, 2]
            Pixels of this camera's image.
        iterations, eps : see :meth:`undistort`.

        Returns
        -------
        origins : ndarray [N, 3]
            The optical centre (mm), once per pixel.
        directions : ndarray [N, 3]
            Unit directions; ``origins + s * directions`` projects to ``uv`` for every ``s > 0``.
        """
        xy = self.undistort(uv, iterations=iterations, eps=eps)
        d = np.c_[xy, np.ones(len(xy))] @ self.R  # R^T applied to camera-frame directions
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.broadcast_to(self.centre, d.shape).copy(), d


@dataclass
class Rig:
    """Cameras by name, and the stereo pairs among them."""

    cameras: dict[str, Camera] = field(default_factory=dict)
    pairs: list[tuple[str, str]] = field(default_factory=list)

    def __getitem__(self, name: str) -> Camera:
        try:
            return self.cameras[name]
        except KeyError:
            raise LipcapError(f"rig has no camera {name!r} (has {', '.join(self.cameras)})") from None

    @property
    def names(self) -> list[str]:
        return list(self.cameras)


def write_rig(path, rig: Rig, *, comment: str | None = None) -> None:
    """Write ``rig`` as ``rig.yaml`` (OpenCV FileStorage YAML), atomically."""
    import cv2  # lazy: as in Camera.project

    with atomic_path(Path(path).with_suffix(".yaml") if Path(path).suffix not in (".yaml", ".yml") else path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        if comment:
            fs.writeComment(comment)
        fs.startWriteStruct("cameras", cv2.FILE_NODE_SEQ)
        for name in rig.cameras:
            fs.write("", name)
        fs.endWriteStruct()
        for name, c in rig.cameras.items():
            fs.startWriteStruct(name, cv2.FILE_NODE_MAP)
            fs.write("K", c.K)
            fs.write("dist", c.dist.reshape(1, -1))
            fs.write("R", c.R)
            fs.write("t", c.t.reshape(3, 1))
            fs.startWriteStruct("size", cv2.FILE_NODE_SEQ | cv2.FILE_NODE_FLOW)
            fs.write("", int(c.size[0]))
            fs.write("", int(c.size[1]))
            fs.endWriteStruct()
            fs.write("kind", c.kind)
            fs.endWriteStruct()
        fs.startWriteStruct("pairs", cv2.FILE_NODE_SEQ)
        for a, b in rig.pairs:
            fs.write("", a)
            fs.write("", b)
        fs.endWriteStruct()
        fs.release()


# ---------------------------------------------------------------------------
# Reading: PyYAML's parser with a schema of OpenCV's own, then checks. No
# byte of a rig file reaches cv2.FileStorage, which hangs or aborts the
# process on some malformed files.

#: Largest rig file read, in bytes, and most YAML values (scalars, sequences,
#: mappings) in it. A camera takes ~0.9 kB and 77 values, so both allow some
#: 260 cameras; they bound the time PyYAML's pure-Python parser (~0.1 ms a
#: value) spends on a huge or generated file to about two seconds.
MAX_RIG_BYTES = 256 * 1024
MAX_RIG_VALUES = 20_000
_MAX_DEPTH = 32  # a rig nests three levels; PyYAML's composer recurses per level
_MAX_SIDE = 1 << 16  # pixels; a larger image size is implausible and would make later stages allocate huge arrays
_DIST_SIZES = (4, 5, 8, 12, 14)  # the distortion models OpenCV knows
#: On max |R^T R - I|: a rotation written with 6 decimals is off by up to ~3e-6 (entries rounded by 5e-7),
#: one written with 5 significant digits by ~3e-5; a 1% scale or shear is off by 1e-2.
_ROTATION_TOL = 5e-5
#: Largest magnitude of a matrix value: far above any pixel, mm or distortion figure, and low enough that
#: products and squares downstream stay finite.
_MAX_ABS = 1e9
#: The header line OpenCV writes (``%YAML:1.0`` before OpenCV 5, ``%YAML 1.2``
#: since); PyYAML rejects the first form and knows only YAML 1.1.
_HEADER = re.compile(r"%YAML[: \t][ \t]*1\.[0-9]+[ \t]*(?:#.*)?")
#: ``dt`` of a matrix: a channel count, then an element type OpenCV writes
#: (OpenCV 4: ucwsifdh; OpenCV 5 adds H b n U I).
_DT = re.compile(r"([1-9][0-9]{0,2})?([ucwsifdhHbnUI])")
_CN_MAX = 512  # OpenCV's CV_CN_MAX
_C_NONFINITE = ("nan", "inf", "infinity")
_ROUNDED = {"f": np.float32, "h": np.float16}  # dt whose values OpenCV keeps in less than double precision
_TAG = "tag:yaml.org,2002:"


class _Map(dict):
    """A YAML mapping that remembers its line, for messages."""

    line = 0


class _Seq(list):
    """A YAML sequence that remembers its line, for messages."""

    line = 0


@dataclass(eq=False)
class _Matrix:
    """An ``!!opencv-matrix`` as written; its layout is checked where its camera and key are known."""

    fields: dict | None  # rows, cols, dt, data; None where the tag was not on a mapping
    line: int


class _Resolver(yaml.resolver.BaseResolver):
    """Plain scalars as OpenCV reads them.

    Decimal integers; floats with a dot or an exponent (``1.``, ``1e-300``,
    ``.Nan``, ``-.Inf``, all of which OpenCV writes); null. Everything else is
    text: none of YAML 1.1's booleans (``yes``, ``off``), octals,
    sexagesimals or timestamps.
    """


_Resolver.add_implicit_resolver(
    _TAG + "float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*\.[0-9_]*|\.[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)?
                  |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
                  |[-+]?\.(?:inf|Inf|INF)
                  |\.(?:nan|NaN|NAN|Nan))$""", re.X),
    list("-+0123456789."))
_Resolver.add_implicit_resolver(_TAG + "int", re.compile(r"^[-+]?[0-9]+$"), list("-+0123456789"))
_Resolver.add_implicit_resolver(_TAG + "null", re.compile(r"^(?:~|null|Null|NULL|)$"), ["~", "n", "N", ""])


def _problem(node, text):
    return yaml.constructor.ConstructorError(None, None, text, node.start_mark)


class _Constructor(yaml.constructor.BaseConstructor):
    """Builds plain Python values; a duplicate key is an error, not last-one-wins."""

    def construct_mapping(self, node, deep=True):
        if not isinstance(node, yaml.MappingNode):
            raise _problem(node, f"expected a mapping, found a {node.id}")
        out = _Map()
        out.line = node.start_mark.line + 1
        for key_node, value_node in node.value:
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, (str, int, float)):
                raise _problem(key_node, "a key must be a plain name")
            if key in out:
                raise _problem(key_node, f"duplicate key {key!r}")
            out[key] = self.construct_object(value_node, deep=True)
        return out

    def construct_sequence(self, node, deep=True):
        if not isinstance(node, yaml.SequenceNode):
            raise _problem(node, f"expected a sequence, found a {node.id}")
        out = _Seq(self.construct_object(child, deep=True) for child in node.value)
        out.line = node.start_mark.line + 1
        return out


def _construct_int(loader, node):
    text = loader.construct_scalar(node)
    try:
        return int(text.replace("_", ""), 10)
    except ValueError:  # also Python's limit of 4300 digits
        raise _problem(node, f"{text[:40]!r} is not an integer") from None


def _construct_float(loader, node):
    text = loader.construct_scalar(node).replace("_", "")
    low = text.lower().lstrip("+-")
    if low == ".nan":
        return math.nan
    if low == ".inf":
        return -math.inf if text.startswith("-") else math.inf
    try:
        return float(text)
    except ValueError:
        raise _problem(node, f"{text[:40]!r} is not a number") from None


def _construct_null(loader, node):
    loader.construct_scalar(node)
    return None


def _construct_undefined(loader, node):
    raise _problem(node, f"unknown tag {node.tag!r}")


def _construct_matrix(loader, node):
    fields = loader.construct_mapping(node) if isinstance(node, yaml.MappingNode) else None
    return _Matrix(fields, node.start_mark.line + 1)


_Constructor.add_constructor(_TAG + "str", yaml.constructor.BaseConstructor.construct_scalar)
_Constructor.add_constructor(_TAG + "int", _construct_int)
_Constructor.add_constructor(_TAG + "float", _construct_float)
_Constructor.add_constructor(_TAG + "null", _construct_null)
_Constructor.add_constructor(_TAG + "seq", _Constructor.construct_sequence)
_Constructor.add_constructor(_TAG + "map", _Constructor.construct_mapping)
_Constructor.add_constructor(_TAG + "opencv-matrix", _construct_matrix)
_Constructor.add_constructor("!opencv-matrix", _construct_matrix)
_Constructor.add_constructor(None, _construct_undefined)


class _Loader(yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser, yaml.composer.Composer,
              _Constructor, _Resolver):
    """PyYAML's pure-Python loader without aliases, with bounded nesting and size.

    The pure-Python parser, not libyaml's: its composer recurses in C, where
    deep nesting would overflow the stack instead of raising.
    """

    def __init__(self, text: str):
        yaml.reader.Reader.__init__(self, text)
        yaml.scanner.Scanner.__init__(self)
        yaml.parser.Parser.__init__(self)
        yaml.composer.Composer.__init__(self)
        _Constructor.__init__(self)
        _Resolver.__init__(self)
        self._depth = 0
        self._values = 0

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):  # aliases are how YAML bombs multiply
            raise yaml.composer.ComposerError(None, None, "aliases (*name) are not accepted in a rig file",
                                              event.start_mark)
        if self._depth >= _MAX_DEPTH:
            raise yaml.composer.ComposerError(None, None, f"nested more than {_MAX_DEPTH} levels deep",
                                              event.start_mark)
        self._values += 1
        if self._values > MAX_RIG_VALUES:
            raise yaml.composer.ComposerError(None, None, f"more than {MAX_RIG_VALUES} values, too many for a "
                                              "rig file (a camera has 77)", event.start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _yaml_message(e: yaml.YAMLError, text: str) -> str:
    if isinstance(e, yaml.reader.ReaderError):
        line = text.count("\n", 0, e.position) + 1
        return f"line {line}: character U+{e.character:04X} is not allowed in YAML"
    if isinstance(e, yaml.MarkedYAMLError):
        mark = e.problem_mark or e.context_mark
        what = e.problem or e.context or "malformed YAML"
        if e.problem and e.context:
            what += f" ({e.context})"
        return f"line {mark.line + 1}, column {mark.column + 1}: {what}" if mark else what
    return str(e)


def _load(path: Path, what: str = "rig file") -> dict:
    """The top-level mapping of an OpenCV YAML file, parsed without OpenCV."""
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_RIG_BYTES + 1)
    except OSError as e:
        raise LipcapError(f"{path}: cannot be read ({e.strerror or e})") from None
    if len(raw) > MAX_RIG_BYTES:
        raise LipcapError(f"{path}: larger than {MAX_RIG_BYTES // 1024} KiB, too large for a {what} "
                          "(a camera takes ~1 kB)")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise LipcapError(f"{path}: not UTF-8 text (byte {e.start})") from None
    first, newline, rest = text.partition("\n")
    if _HEADER.fullmatch(first.rstrip("\r")):
        text = newline + rest  # an empty first line keeps the line numbers of messages
    loader = None
    try:
        loader = _Loader(text)  # checks for characters YAML does not allow
        doc = loader.get_single_data()
    except yaml.YAMLError as e:
        raise LipcapError(f"{path}: not a valid {what}: {_yaml_message(e, text)}") from None
    finally:
        if loader is not None:
            loader.dispose()
    if doc is None:
        raise LipcapError(f"{path}: empty; expected a {what}" +
                          (" (cameras, one node per camera, pairs)" if what == "rig file" else ""))
    if not isinstance(doc, _Map):
        raise LipcapError(f"{path}: not a {what}: the top level is not a mapping of keys")
    return doc


def load_opencv_yaml(path, what: str = "OpenCV YAML file") -> dict:
    """Parse an OpenCV FileStorage YAML file safely, without OpenCV.

    The same parser :func:`read_rig` uses: PyYAML's pure-Python parser with
    OpenCV's scalars, no aliases, bounded size and nesting, and duplicate keys
    refused. ``!!opencv-matrix`` nodes are returned as opaque values; pass
    them to :func:`matrix_values`.

    Parameters
    ----------
    path : str or Path
        The file.
    what : str
        What the file is, for messages ("projector file").

    Returns
    -------
    dict
        The top-level mapping. Mappings and sequences carry a ``line``
        attribute (1-based) for messages.

    Raises
    ------
    LipcapError
        One line naming the file (and the line) when it cannot be read, is
        not UTF-8, not YAML, too large, or not a mapping at its top level.
    """
    path = Path(path)
    if not path.exists():
        raise LipcapError(f"{path}: file not found")
    if not path.is_file():
        raise LipcapError(f"{path}: not a file")
    return _load(path, what)


def matrix_values(node: dict, where: str, key: str, counts: tuple[int, ...]) -> np.ndarray:
    """The values of ``!!opencv-matrix`` ``key`` of a mapping from :func:`load_opencv_yaml`.

    Parameters
    ----------
    node : dict
        The mapping that holds the matrix.
    where : str
        The file and node, for messages ("projectors.yaml: projector 'p0'").
    key : str
        The matrix's key.
    counts : tuple of int
        The numbers of values accepted.

    Returns
    -------
    numpy.ndarray
        The flat float64 values, all finite and of magnitude at most 1e9.

    Raises
    ------
    LipcapError
        One line naming ``where``, the key and the line when the matrix is
        missing, malformed, of another size or holds a value that is not a
        finite number.
    """
    return _matrix(node, where, key, counts)


def _at(obj) -> str:
    line = getattr(obj, "line", 0)
    return f" (line {line})" if line else ""


def _short(v) -> str:
    """``repr(v)``, cut to 20 characters: a value of a user's file in a one-line message."""
    text = repr(v)
    return text if len(text) <= 20 else text[:17] + "..."


def _matrix_values(m: _Matrix, what: str) -> np.ndarray:
    """The flat float64 values of an ``!!opencv-matrix``: rows, cols, dt and data agree."""
    at = _at(m)
    if m.fields is None:
        raise LipcapError(f"{what} is not a mapping of rows, cols, dt and data{at}")
    for key in ("rows", "cols", "dt", "data"):
        if key not in m.fields:
            raise LipcapError(f"{what} has no '{key}:'{at}")
    rows, cols, dt, data = (m.fields[k] for k in ("rows", "cols", "dt", "data"))
    if type(rows) is not int or type(cols) is not int or not (0 <= rows <= _MAX_SIDE and 0 <= cols <= _MAX_SIDE):
        raise LipcapError(f"{what} has rows {_short(rows)} and cols {_short(cols)}{at}; both must be whole numbers "
                          f"from 0 to {_MAX_SIDE}")
    match = _DT.fullmatch(dt) if isinstance(dt, str) else None
    channels = int(match.group(1) or 1) if match else 0
    if not match or channels > _CN_MAX:
        raise LipcapError(f"{what} has dt {dt!r}{at}; expected one of u c w s i f d h H b n U I, "
                          "optionally after a channel count (3d)")
    if not isinstance(data, list):
        raise LipcapError(f"{what} has data that is not a sequence [ ... ]{at}")
    if len(data) != rows * cols * channels:
        raise LipcapError(f"{what} has {len(data)} data values, but rows x cols x channels is "
                          f"{rows} x {cols} x {channels} = {rows * cols * channels}{at}")
    # other writers spell NaN and infinity as C does (nan, -inf); they are numbers, checked for finiteness later
    data = [float(v) if isinstance(v, str) and v.lower().lstrip("+-") in _C_NONFINITE else v for v in data]
    bad = next((v for v in data if type(v) not in (int, float)), None)
    if bad is not None:
        raise LipcapError(f"{what} has data value {str(bad)[:40]!r}{at}, which is not a number")
    try:
        values = np.array(data, np.float64).reshape(-1)
    except OverflowError:  # an integer beyond float range
        raise LipcapError(f"{what} has a data value beyond float range{at}") from None
    if match.group(2) in _ROUNDED:  # the values OpenCV would hold for this dt
        with np.errstate(over="ignore"):  # a value past the type's range becomes inf, refused later
            values = values.astype(_ROUNDED[match.group(2)]).astype(np.float64)
    return values


def _matrix(node: _Map, where: str, key: str, counts: tuple[int, ...]) -> np.ndarray:
    """The values of matrix ``key`` of a camera: present, of a known size, finite."""
    if key not in node:
        raise LipcapError(f"{where} has no {key}{_at(node)}")
    m = node[key]
    if not isinstance(m, _Matrix):
        raise LipcapError(f"{where}: {key} is not an !!opencv-matrix{_at(node)}")
    values = _matrix_values(m, f"{where}: {key}")
    if values.size not in counts:
        expected = " or ".join(map(str, counts))
        raise LipcapError(f"{where}: {key} has {values.size} values, expected {expected}{_at(m)}")
    if not np.isfinite(values).all():
        bad = values[~np.isfinite(values)][0]
        raise LipcapError(f"{where}: {key} holds {bad}{_at(m)}; every value must be a finite number")
    if np.abs(values).max(initial=0) > _MAX_ABS:
        bad = values[np.abs(values) > _MAX_ABS][0]
        raise LipcapError(f"{where}: {key} holds {bad:.3g}{_at(m)}, implausibly large; every value must be "
                          f"within +-{_MAX_ABS:g}")
    return values


def _nearest_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation nearest ``R`` (Frobenius norm), by SVD; ``R`` is within tolerance of one."""
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def _whole(v) -> bool:
    """``v`` is a whole number from 1 to the largest image side, checked without float overflow."""
    if type(v) is int:
        return 1 <= v <= _MAX_SIDE
    return type(v) is float and math.isfinite(v) and v.is_integer() and 1 <= v <= _MAX_SIDE


def _camera(doc: _Map, path: Path, name: str) -> Camera:
    """One camera's node, checked."""
    where = f"{path}: camera {name!r}"
    if name not in doc:
        raise LipcapError(f"{where} is listed but has no node")
    node = doc[name]
    if not isinstance(node, _Map):
        raise LipcapError(f"{where}: its node is not a mapping of K, dist, R, t, size and kind")

    K = _matrix(node, where, "K", (9,)).reshape(3, 3)
    fx, fy = K[0, 0], K[1, 1]
    if not (fx > 0 and fy > 0):
        raise LipcapError(f"{where}: K has focal lengths fx = {fx:g}, fy = {fy:g}{_at(node['K'])}; both must be positive")
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise LipcapError(f"{where}: K is not laid out as [fx, s, cx; 0, fy, cy; 0, 0, 1]{_at(node['K'])}")

    dist = _matrix(node, where, "dist", _DIST_SIZES)
    if np.any(dist[5:] != 0):  # k4 k5 k6 (rational model), s1..s4 (thin prism), tauX tauY (tilt)
        raise LipcapError(f"{where}: dist has {dist.size} terms and the terms after the fifth are not all zero"
                          f"{_at(node['dist'])}; lipcap models k1 k2 p1 p2 k3 only: recalibrate with the "
                          "5-term model")

    R = _matrix(node, where, "R", (9,)).reshape(3, 3)
    off = float(np.abs(R.T @ R - np.eye(3)).max())
    if off > _ROTATION_TOL:
        raise LipcapError(f"{where}: R is not a rotation: R^T R differs from I by {off:.2g} "
                          f"(tolerance {_ROTATION_TOL:g}){_at(node['R'])}")
    det = float(np.linalg.det(R))
    if det < 0:
        raise LipcapError(f"{where}: R has determinant {det:.6g}, a reflection; a rotation has +1 "
                          f"(check the handedness of the calibration){_at(node['R'])}")
    R = _nearest_rotation(R)  # written with a few decimals; projection and triangulation expect an exact one

    t = _matrix(node, where, "t", (3,))

    size = node.get("size")
    if not isinstance(size, list) or len(size) != 2:
        raise LipcapError(f"{where} has no size [width, height]{_at(node)}")
    if not all(_whole(v) for v in size):
        shown = ", ".join(_short(v) for v in size)
        raise LipcapError(f"{where}: size [{shown}] is not [width, height] in whole pixels "
                          f"from 1 to {_MAX_SIDE}{_at(size)}")

    kind = node.get("kind", "ir")
    if kind not in ("ir", "colour"):
        raise LipcapError(f"{where} has kind {_short(kind)}, expected 'ir' or 'colour'{_at(node)}")
    # Camera models five distortion terms; longer models, their higher terms zero, keep the first five
    return Camera(name=name, K=K, dist=dist[:5], R=R, t=t, size=(int(size[0]), int(size[1])), kind=kind)


def read_rig(path) -> Rig:
    """Read and check ``rig.yaml``.

    The file is parsed with a safe YAML parser (never by OpenCV) and every
    camera is checked: matrix shapes, finite values of plausible magnitude,
    a rotation ``R`` (within 5e-5 on ``R^T R``, then replaced by the nearest
    exact rotation), positive focal lengths, image sizes, ``kind`` and the
    stereo pairs. An 8-, 12- or 14-term ``dist`` is accepted only when its
    terms after the fifth are zero: lipcap models k1 k2 p1 p2 k3.

    Parameters
    ----------
    path : str or Path
        The rig file (OpenCV FileStorage YAML, see the module docstring).

    Returns
    -------
    Rig
        The cameras in the order of ``cameras``, and the pairs.

    Raises
    ------
    LipcapError
        One line naming the file (and the camera, key and line) for anything
        missing, malformed or implausible.
    """
    path = Path(path)
    if not path.exists():
        raise LipcapError(f"{path}: file not found")
    if not path.is_file():
        raise LipcapError(f"{path}: not a file")
    doc = _load(path)

    names = doc.get("cameras")
    if not isinstance(names, list):
        raise LipcapError(f"{path}: no 'cameras' sequence{_at(names)}")
    if not names:
        raise LipcapError(f"{path}: 'cameras' lists no camera{_at(names)}")
    for name in names:
        if not isinstance(name, str) or not name:
            raise LipcapError(f"{path}: 'cameras' holds {_short(name)}, which is not a camera name{_at(names)}")
        if names.count(name) > 1:
            raise LipcapError(f"{path}: camera {name!r} is listed twice in 'cameras'{_at(names)}")
    rig = Rig()
    for name in names:
        rig.cameras[name] = _camera(doc, path, name)

    flat = doc.get("pairs")
    if flat is None:  # absent, or `pairs:` with nothing after it
        return rig
    if not isinstance(flat, list) or not all(isinstance(n, str) for n in flat):
        raise LipcapError(f"{path}: 'pairs' is not a sequence of camera names{_at(flat)}")
    if len(flat) % 2:
        raise LipcapError(f"{path}: 'pairs' has an odd number of names{_at(flat)}")
    for a, b in zip(flat[::2], flat[1::2]):
        if a not in rig.cameras or b not in rig.cameras:
            raise LipcapError(f"{path}: pair ({a}, {b}) names a camera that is not in 'cameras'{_at(flat)}")
        if a == b:
            raise LipcapError(f"{path}: pair ({a}, {b}) pairs a camera with itself{_at(flat)}")
        rig.pairs.append((a, b))
    return rig
