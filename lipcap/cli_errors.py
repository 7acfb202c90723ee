"""Library errors in the command line's words.

The library names its parameters (``overwrite=True``, ``lower min_views``,
``frames 5:2: empty range``) and never a flag; the command line speaks of
flags. :func:`as_command_line` rewrites the one into the other around a
library call:

* a :class:`~lipcap.errors.LipcapError` (bad data in a file) keeps its class;
  its advice on parameters is reworded for flags (:func:`in_flags`);
* a ``ValueError``/``TypeError`` whose message starts with a parameter of the
  command line (``"k3 must be ..."``) is that parameter misused: a
  :class:`~lipcap.errors.UsageError` naming the flag (exit status 2);
* any other ``ValueError``/``TypeError`` is a bug and keeps its traceback.

:func:`parser_flags` reads the parameter -> flag table of the verb that runs
from its parser, so that ``lipcap`` applies the rewording around every verb.
"""

from __future__ import annotations

import argparse
import contextlib
import re

from lipcap.errors import LipcapError, UsageError

__all__ = ["as_command_line", "in_flags", "parser_flags"]

#: words that introduce advice on a parameter: ``lower min_views`` -> ``lower --min-views``
ADVICE = ("give", "lower", "raise", "choose", "set", "use")


def _patterns(flags: dict):
    names = "|".join(re.escape(n) for n in sorted(flags, key=len, reverse=True))
    end = r"(?=[\s).,;:]|$)"
    advice = re.compile(rf"\b({'|'.join(ADVICE)}) ({names})(?:=(\S+?))?{end}")
    # ``name=VALUE`` anywhere, not inside a path or another word
    setting = re.compile(rf"(?<![\w/.-])({names})=(\S+?){end}")
    return advice, setting


def _flag(flags: dict, name: str, value: str | None) -> str:
    if value is None or value == "True":  # a switch: ``overwrite=True`` is ``--overwrite``
        return flags[name]
    return f"{flags[name]} {value}"


def in_flags(message: str, flags: dict) -> str:
    """A library message with the parameters it speaks of named by their flags.

    Parameters
    ----------
    message : str
        The library's message.
    flags : dict
        Parameter name -> flag (``{"min_views": "--min-views"}``).

    Returns
    -------
    str
        ``lower min_views`` -> ``lower --min-views``; ``give give_up_after=0``
        -> ``give --give-up-after 0``; ``overwrite=True`` -> ``--overwrite``;
        ``tier=NAME`` -> ``--tier NAME``. Other words, including a path that
        holds a parameter's name, stay as they are.
    """
    if not flags:
        return message
    advice, setting = _patterns(flags)
    message = advice.sub(lambda m: f"{m[1]} {_flag(flags, m[2], m[3])}", message)
    return setting.sub(lambda m: _flag(flags, m[1], m[2]), message)


def _leading_parameter(message: str, flags: dict) -> str | None:
    """The parameter a ``ValueError`` message starts with (``"frames 5:2: ..."``, ``"k3 must ..."``), if a flag sets it."""
    m = re.match(r"(\w+)(?==|:|\s|$)", message)
    return m[1] if m and m[1] in flags else None


def _rest(message: str, name: str) -> str:
    """What follows the leading parameter: ``frames=5:2: ...`` -> `` 5:2: ...``."""
    rest = message[len(name):]
    return " " + rest[1:] if rest.startswith("=") else rest


@contextlib.contextmanager
def as_command_line(flags: dict):
    """Reword the library's errors for the command line inside the ``with`` block.

    Parameters
    ----------
    flags : dict
        Parameter name -> the flag that sets it, e.g. ``{"pairs": "--pair"}``.

    Raises
    ------
    UsageError
        For a ``ValueError``/``TypeError`` that names one of ``flags`` first,
        and for a library ``UsageError``: the message in the flags' words.
    LipcapError
        For a library ``LipcapError``: the same message with its advice on
        parameters in the flags' words.
    """
    try:
        yield
    except UsageError as e:  # a library's usage error may start with its parameter, too ("rate must be ...")
        msg = str(e)
        if msg.startswith("-"):
            raise  # already in the command line's words (an options or argument check of the CLI)
        name = _leading_parameter(msg, flags)
        if name is not None:
            msg = flags[name] + _rest(msg, name)
        raise UsageError(in_flags(msg, flags)) from None
    except LipcapError as e:
        raise LipcapError(in_flags(str(e), flags)) from None
    except (ValueError, TypeError) as e:
        msg = str(e)
        name = _leading_parameter(msg, flags)
        if name is None:
            raise  # not a parameter check: a bug, with its traceback
        raise UsageError(flags[name] + in_flags(_rest(msg, name), flags)) from None


def _leaves(parser: argparse.ArgumentParser):
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield parser
    for a in subs:
        for sp in a.choices.values():
            yield from _leaves(sp)


def parser_flags(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict:
    """Parameter -> flag for the verb that ``args`` runs, read from its parser.

    A flag's parameter is its ``dest`` (``--min-views`` sets ``min_views``);
    positional arguments and ``--help`` are left out. A verb is found by its
    handler (``args.func``); none found gives an empty table.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The whole command line's parser.
    args : argparse.Namespace
        What it parsed.
    """
    func = getattr(args, "func", None)
    flags = {}
    for leaf in _leaves(parser):
        if func is None or leaf._defaults.get("func") is not func:
            continue
        for a in leaf._actions:
            long = [o for o in a.option_strings if o.startswith("--")]
            if long and a.dest not in ("help", argparse.SUPPRESS):
                flags.setdefault(a.dest, long[0])  # the first: the current name, before any alias
    return flags
