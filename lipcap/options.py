"""A stage's options in one frozen dataclass: checked, printed, recorded and settable.

Every stage keeps all of its settings in one options class (the model is
COLMAP's option structs): a frozen :mod:`dataclasses` dataclass derived from
:class:`Options` whose defaults are the production settings. Each field is
declared with :func:`option`, which carries its one-line help and its
allowed values (a range or a set of choices); :class:`Options` checks every
field against them when an object is made (so an object that exists is a
valid one), and subclasses add checks between fields in :meth:`Options.check`.

A field may itself be an :class:`Options` dataclass (the options of a
sub-step); its fields are then addressed by a dotted path, ``match.grow``.
:meth:`Options.to_dict` gives the nested JSON form that artefacts record,
:meth:`Options.from_dict` reads it back (refusing unknown keys), and
:meth:`Options.with_values` sets fields by dotted path.

On the command line, :func:`add_options` gives a verb ``--set KEY=VALUE``
(repeatable) and ``--show-options``; the handler calls
:func:`options_from_args`, which prints the options and exits on
``--show-options`` and turns a bad ``--set`` into a one-line
:class:`lipcap.errors.UsageError`::

    add_options(parser, ReconstructOptions)          # in register()
    options = options_from_args(args, ReconstructOptions)   # in the handler
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import functools
import json
import math
import numbers
import sys
import types
import typing
import numpy as np

from lipcap.errors import UsageError

__all__ = ["Options", "option", "add_options", "options_from_args", "parse_value", "describe", "option_paths",
           "print_options"]

_NONE_WORDS = ("none", "null")
_TRUE_WORDS = ("true", "yes", "on", "1")
_FALSE_WORDS = ("false", "no", "off", "0")


def option(default, help: str, *, min=None, max=None, choices=None, min_open: bool = False, odd: bool = False):
    """A field of an :class:`Options` dataclass.

    Parameters
    ----------
    default
        The production setting (an :class:`Options` subclass for a sub-step:
        its defaults are then used).
    help : str
        One line saying what the option does (printed by ``--show-options``).
    min, max : number, optional
        Allowed range, inclusive (``min_open``: ``min`` itself excluded); for a
        tuple, of each element.
    choices : sequence, optional
        The allowed values.
    odd : bool
        Only odd whole numbers.

    Returns
    -------
    dataclasses.Field
    """
    meta = {"help": help, "min": min, "max": max, "choices": tuple(choices) if choices else None,
            "min_open": min_open, "odd": odd}
    if isinstance(default, type) and issubclass(default, Options):
        return dataclasses.field(default_factory=default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@functools.lru_cache(maxsize=None)
def _hints(cls) -> dict:
    """The resolved annotations of an options class (resolving them is slow: done once per class)."""
    return typing.get_type_hints(cls)


@functools.lru_cache(maxsize=None)
def _optional(tp):
    """(inner type, whether None is allowed) of an annotation such as ``float | None``."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return rest[0], True
    return tp, False


def _type_name(tp) -> str:
    inner, none = _optional(tp)
    if typing.get_origin(inner) is tuple:
        args = typing.get_args(inner)
        name = f"tuple of {len(args)} {args[0].__name__}" if Ellipsis not in args else f"tuple of {args[0].__name__}"
    elif isinstance(inner, type) and issubclass(inner, Options):
        name = inner.__name__
    else:
        name = inner.__name__
    return f"{name} or none" if none else name


def _allowed(f: dataclasses.Field, tp) -> str:
    """The allowed values of a field in words (for error messages and ``--show-options``)."""
    m = f.metadata
    inner, none = _optional(tp)
    if m.get("choices"):
        text = "one of " + ", ".join(str(c) for c in m["choices"])
    else:
        lo, hi = m.get("min"), m.get("max")
        words = {int: "a whole number", float: "a number", bool: "true or false", str: "text"}
        base = "an odd whole number" if m.get("odd") else words.get(inner, _type_name(inner))
        if typing.get_origin(inner) is tuple:
            base = f"{len(typing.get_args(inner))} comma-separated numbers"
        if lo is not None and hi is not None:
            base += f" {'>' if m.get('min_open') else '>='} {lo} and <= {hi}"
        elif lo is not None:
            base += f" {'>' if m.get('min_open') else '>='} {lo}"
        elif hi is not None:
            base += f" <= {hi}"
        text = base
    return f"{text}, or none" if none else text


class Options:
    """Base of the frozen options dataclasses (see the module notes).

    A subclass is declared ``@dataclasses.dataclass(frozen=True)`` with
    fields made by :func:`option`.
    """

    def __post_init__(self):
        hints = _hints(type(self))
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _checked(f, hints[f.name], getattr(self, f.name)))
        self.check()

    def check(self) -> None:
        """Checks between fields; raise ``ValueError`` naming the option. None by default."""

    # -- the recorded form --------------------------------------------------------------
    def to_dict(self) -> dict:
        """Every option as JSON-ready values (sub-steps as nested dicts, tuples as lists)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.to_dict() if isinstance(v, Options) else list(v) if isinstance(v, tuple) else v
        return out

    @classmethod
    def from_dict(cls, data: dict, *, _prefix: str = ""):
        """The options a :meth:`to_dict` dict describes; missing keys take their default.

        Raises
        ------
        ValueError
            An unknown key (named with its dotted path) or a bad value.
        TypeError
            ``data`` is not a dict.
        """
        if not isinstance(data, dict):
            raise TypeError(f"{cls.__name__}.from_dict: expected a dict{f' for {_prefix[:-1]}' if _prefix else ''}, "
                            f"got {type(data).__name__}")
        hints = _hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = [k for k in data if k not in fields]
        if unknown:
            raise ValueError(_unknown(_prefix + unknown[0], [_prefix + k for k in fields]))
        kw = {}
        for k, v in data.items():
            tp = hints[k]
            if isinstance(tp, type) and issubclass(tp, Options):
                kw[k] = tp.from_dict(v, _prefix=f"{_prefix}{k}.")
            else:
                kw[k] = _checked(fields[k], tp, v, prefix=_prefix)
        try:
            return cls(**kw)
        except ValueError as e:  # a check between fields of a sub-step: name it by its path
            if _prefix and str(e).startswith("option "):
                raise ValueError(f"option {_prefix}{str(e)[len('option '):]}") from None
            raise

    def with_values(self, values: dict):
        """A copy with the options at the dotted paths of ``values`` (``{"match.grow": 4}``) set.

        Raises
        ------
        ValueError
            An unknown path or a bad value, named with its path.
        """
        paths = option_paths(type(self))
        d = self.to_dict()
        for path, v in values.items():
            if path not in paths:
                raise ValueError(_unknown(path, paths))
            *heads, last = path.split(".")
            sub = d
            for h in heads:
                sub = sub[h]
            sub[last] = v
        return type(self).from_dict(d)

    def replace(self, **changes):
        """A copy with some fields changed (``dataclasses.replace``, checked again)."""
        return dataclasses.replace(self, **changes)


def _unknown(path: str, known: list) -> str:
    """The message for an unknown option: the nearest known names, or all when there are few."""
    near = [p for p in known if p.split(".")[-1] == path.split(".")[-1]]
    near = near or difflib.get_close_matches(path, known, n=3, cutoff=0.6)
    if near:
        return f"unknown option {path} (did you mean {' or '.join(near)}?)"
    if len(known) <= 8:
        return f"unknown option {path} (options: {', '.join(known)})"
    return f"unknown option {path} (see --show-options for the {len(known)} options)"


class _Bad(Exception):
    """A value outside its option's type or range (turned into the ValueError that names the option)."""


def _checked(f: dataclasses.Field, tp, v, *, prefix: str = ""):
    """``v`` as the field's type (ints for floats, lists for tuples), or ValueError naming the option."""
    name = prefix + f.name
    inner, none = _optional(tp)
    if isinstance(inner, type) and issubclass(inner, Options):
        if not isinstance(v, inner):
            raise ValueError(f"option {name}: expected {inner.__name__}, got {type(v).__name__}")
        return v
    if v is None:
        if none:
            return None
        raise ValueError(f"option {name}: none is not allowed ({_allowed(f, tp)})")
    try:
        if typing.get_origin(inner) is tuple:
            args = typing.get_args(inner)
            if not isinstance(v, (list, tuple)) or (Ellipsis not in args and len(v) != len(args)):
                raise _Bad
            return tuple(_in_range(f, _scalar(args[0], x)) for x in v)
        return _in_range(f, _scalar(inner, v))
    except _Bad:
        raise ValueError(f"option {name} = {v!r}: must be {_allowed(f, tp)}") from None


def _scalar(tp, v):
    if tp is bool:
        if not isinstance(v, bool):
            raise _Bad
    elif tp is int:  # numpy integers too, as Python ints (what JSON records)
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral):
            raise _Bad
        v = int(v)
    elif tp is float:
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real) or not math.isfinite(v):
            raise _Bad
        v = float(v)
    elif tp is str:
        if not isinstance(v, str):
            raise _Bad
    return v


def _in_range(f, v):
    m = f.metadata
    if m.get("choices") and v not in m["choices"]:
        raise _Bad
    if m.get("min") is not None and (v < m["min"] or (m.get("min_open") and v == m["min"])):
        raise _Bad
    if m.get("max") is not None and v > m["max"]:
        raise _Bad
    if m.get("odd") and v % 2 != 1:
        raise _Bad
    return v


# -- description and parsing ------------------------------------------------------------------
def _leaves(cls, prefix: str = ""):
    """(dotted path, field, type, owning class) of every non-group option, in declaration order."""
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if isinstance(tp, type) and issubclass(tp, Options):
            yield from _leaves(tp, f"{prefix}{f.name}.")
        else:
            yield prefix + f.name, f, tp, cls


def option_paths(cls, prefix: str = "") -> list[str]:
    """The dotted paths of every option of ``cls``."""
    return [p for p, *_ in _leaves(cls, prefix)]


def _get(obj, path: str):
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def describe(options: Options) -> list[dict]:
    """Each option of ``options``: ``name`` (dotted path), ``value``, ``default``, ``type``, ``allowed``, ``help``."""
    default = type(options)()
    out = []
    for path, f, tp, _ in _leaves(type(options)):
        v, d = _get(options, path), _get(default, path)
        out.append({"name": path, "value": list(v) if isinstance(v, tuple) else v,
                    "default": list(d) if isinstance(d, tuple) else d,
                    "type": _type_name(tp), "allowed": _allowed(f, tp), "help": f.metadata.get("help", "")})
    return out


def parse_value(cls, path: str, text: str):
    """The value of option ``path`` of ``cls`` written as ``text`` on the command line.

    ``none``/``null`` for an optional option; ``true``/``false`` (also
    yes/no, on/off, 1/0) for a bool; a tuple as comma-separated values.

    Raises
    ------
    ValueError
        Unknown path or text that is not of the option's type (the message
        names the option and what it allows).
    """
    leaves = {p: (f, tp) for p, f, tp, _ in _leaves(cls)}
    if path not in leaves:
        raise ValueError(_unknown(path, list(leaves)))
    f, tp = leaves[path]
    inner, none = _optional(tp)
    t = text.strip()
    bad = ValueError(f"option {path} = {text!r}: must be {_allowed(f, tp)}")
    if none and t.lower() in _NONE_WORDS:
        return None
    try:
        if typing.get_origin(inner) is tuple:
            item = typing.get_args(inner)[0]
            return tuple(_parse_scalar(item, x.strip(), bad) for x in t.strip("()[]").split(","))
        return _parse_scalar(inner, t, bad)
    except ValueError:
        raise bad from None


def _parse_scalar(tp, t: str, bad):
    if tp is bool:
        if t.lower() in _TRUE_WORDS:
            return True
        if t.lower() in _FALSE_WORDS:
            return False
        raise bad
    if tp is int:
        return int(t)
    if tp is float:
        return float(t)
    return t


# -- the command-line adapter ---------------------------------------------------------------------
def add_options(parser: argparse.ArgumentParser, cls) -> None:
    """Give a verb ``--set KEY=VALUE`` (repeatable) and ``--show-options`` for the options class ``cls``."""
    if not (isinstance(cls, type) and issubclass(cls, Options)):
        raise TypeError(f"add_options: cls must be an Options dataclass, got {cls!r}")
    g = parser.add_argument_group("options", f"every setting of this step ({cls.__name__}); see --show-options")
    g.add_argument("--set", dest="set_options", action="append", default=[], metavar="KEY=VALUE",
                   help="set one option (repeatable), e.g. --set " + option_paths(cls)[0] + "=...; "
                        "none for an unset optional value, comma-separated values for a tuple")
    g.add_argument("--show-options", action=_ShowOptions, nargs=0, default=False,
                   help="print every option with its value, type and help, then exit (one JSON object with --json)")


class _ShowOptions(argparse.Action):
    """``--show-options``: the verb's other required arguments become optional, so that it
    runs alone; the handler prints the options (:func:`options_from_args`)."""

    def __call__(self, parser, namespace, values, option_string=None):
        for action in parser._actions:
            action.required = False
        setattr(namespace, self.dest, True)


def options_from_args(args, cls, *, base: Options | None = None, values: dict | None = None):
    """The options of a verb's command line (see :func:`add_options`).

    Parameters
    ----------
    args : argparse.Namespace
    cls : type
        The options class given to :func:`add_options`.
    base : Options, optional
        Start from these instead of the defaults.
    values : dict, optional
        Dotted path -> value set by the verb's own shorthand flags (e.g.
        ``--method``); a ``--set`` of the same option is refused.

    Returns
    -------
    Options
        On ``--show-options`` the options are printed and ``SystemExit(0)`` raised.

    Raises
    ------
    UsageError
        One line naming the key and what it allows.
    """
    opts = cls() if base is None else base
    values = dict(values or {})
    given = {}
    for item in getattr(args, "set_options", None) or []:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise UsageError(f"--set {item!r}: expected KEY=VALUE, e.g. --set {option_paths(cls)[0]}=...")
        try:
            given[key] = parse_value(cls, key, text)
        except ValueError as e:
            raise UsageError(f"--set {item}: {e}") from None
    clash = sorted(set(given) & set(values))
    if clash:
        raise UsageError(f"--set {clash[0]}=... and the verb's own flag for it both given: use one")
    try:
        opts = opts.with_values({**values, **given})
    except ValueError as e:
        raise UsageError(str(e)) from None
    if getattr(args, "show_options", False):
        print_options(opts, as_json=bool(getattr(args, "json", False)))
        raise SystemExit(0)
    return opts


def print_options(options: Options, *, as_json: bool = False, file=None) -> None:
    """Print every option: one JSON object (``{"options": ..., "fields": [...]}``) or a table."""
    file = sys.stdout if file is None else file
    rows = describe(options)
    if as_json:
        print(json.dumps({"options": options.to_dict(), "fields": rows}), file=file)
        return
    fmt = lambda v: "none" if v is None else ",".join(map(str, v)) if isinstance(v, list) else str(v).lower() \
        if isinstance(v, bool) else str(v)  # noqa: E731
    width = max(len(r["name"]) for r in rows)
    print(f"{type(options).__name__} (set with --set KEY=VALUE):", file=file)
    for r in rows:
        mark = "" if r["value"] == r["default"] else f" (default {fmt(r['default'])})"
        print(f"  {r['name']:<{width}} = {fmt(r['value'])}{mark}  [{r['type']}: {r['allowed']}]  {r['help']}",
              file=file)
