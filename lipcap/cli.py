"""The ``lipcap`` command line.

:data:`VERBS` and :data:`BENCH` are the one table of commands: each verb (and
each ``lipcap bench`` stage) names the module whose ``register(subparsers)``
(``register_bench(bench_subparsers)``) adds it. A new command is a line here.
Handlers import their heavy dependencies lazily so that ``--help`` stays fast.

Errors in the user's input (:class:`lipcap.LipcapError`) are printed as one
line, without a traceback. Exit status: 0 done, 1 the data or the work
failed, 2 the command line cannot run as given (argparse's own status).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from lipcap.cli_errors import as_command_line, parser_flags
from lipcap.console import configure
from lipcap.errors import LipcapError, exit_status
from lipcap.executor import EPILOG as EXECUTOR_EPILOG, add_executor_option, executor_from_args

#: verb -> the module whose ``register(subparsers)`` adds it, in ``lipcap --help`` order.
#: A verb ``GROUP NAME`` with GROUP in :data:`GROUPS` is added to that group's
#: sub-commands (a module adds to one group, or to the top level); the other two-word
#: verbs are added whole by their module.
#: ``lipcap synth evaluate MODEL HELDOUT_SEQ`` is a form of ``synth``'s own arguments.
VERBS = {
    "rig boards": "sample_rigs.cli_render",
    "rig render": "sample_rigs.cli_render",
    "rig speech": "sample_rigs.cli_speech",
    "calibrate": "capture.cli_calibrate",
    "reconstruct": "capture.cli_reconstruct",
    "disparity": "capture.cli_reconstruct",
    "register": "registration.cli",
    "template": "registration.cli",
    "manifold build": "manifold.cli",
    "manifold report": "manifold.cli",
    "synth": "synthesis.cli",
    "view": "viewer.cli",
    "batch": "lipcap.batch",
    "demo": "lipcap.pipeline",
    "export": "lipcap.cli_export",
}

#: ``lipcap bench STAGE`` -> the module whose ``register_bench(bench_subparsers)`` adds it.
BENCH = {
    "render": "sample_rigs.cli_render",
    "generator": "sample_rigs.cli_speech",
    "calibrate": "capture.cli_calibrate",
    "reconstruct": "capture.cli_reconstruct",
    "disparity": "capture.cli_disparity_bench",
    "register": "registration.cli",
    "manifold": "manifold.cli",
    "synth": "synthesis.cli",
    "view": "viewer.cli",
    "scale": "lipcap.bench_scale",
    "chain": "lipcap.bench_chain",
}

#: command groups made here, whose sub-commands several modules add: name -> (help, description)
GROUPS = {
    "rig": ("synthetic speech motion, rendered capture rigs and board sessions",
            "Generate synthetic data with exact ground truth."),
}


def _modules(table: dict) -> list:
    """The distinct modules of a table, in its order (a module that adds two verbs is called once)."""
    return list(dict.fromkeys(table.values()))


def _add_group(sub, name: str):
    help_, description = GROUPS[name]
    p = sub.add_parser(name, help=help_, description=description)
    p.set_defaults(func=lambda a: p.print_help() or 2)
    return p.add_subparsers(dest=f"{name}_command", metavar=f"{name.upper()}_COMMAND")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="lipcap",
        description="From 60 Hz multi-camera face capture to a visual speech manifold and synthesised 3D lip motion.",
    )
    from lipcap import __version__

    p.add_argument("--version", action="version", version=f"lipcap {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    bench = sub.add_parser("bench", help="benchmark a stage; prints one JSON object with --json",
                           description="Benchmark a stage against truth and a baseline measured in the same run.")
    bench_sub = bench.add_subparsers(dest="stage", metavar="STAGE")
    bench.set_defaults(func=lambda a: bench.print_help() or 2)
    groups = {}  # group name -> its sub-command parsers, made before the first module that adds to it
    for name in _modules(VERBS):
        first = next(v for v, m in VERBS.items() if m == name).split()[0]
        if first in GROUPS and first not in groups:
            groups[first] = _add_group(sub, first)
        importlib.import_module(name).register(groups.get(first, sub))
    for name in _modules(BENCH):
        importlib.import_module(name).register_bench(bench_sub)
    # --executor only on the verbs with parallel work (lipcap.executor.PARALLEL_VERBS)
    for verb in _leaf_parsers(p):
        add_executor_option(verb)
    p.epilog = EXECUTOR_EPILOG
    for verb in _leaf_parsers(p):
        _add_verbosity(verb)
    return p


def _leaf_parsers(parser):
    """Every parser that runs a command (not one that only chooses a sub-command)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield parser
    for a in subs:
        for sp in a.choices.values():
            yield from _leaf_parsers(sp)


def _add_verbosity(verb) -> None:
    """``-q/--quiet`` and ``-v/--verbose`` on every verb, by one rule."""
    have = {o for a in verb._actions for o in a.option_strings}
    g = verb.add_argument_group("output")
    if "--quiet" not in have:
        g.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only; no progress bars")
    if "--verbose" not in have:
        g.add_argument("-v", "--verbose", action="store_true", help="debug messages too")


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    configure(quiet=getattr(args, "quiet", False), verbose=getattr(args, "verbose", False))
    try:
        # --executor / LIPCAP_EXECUTOR around the verb's work; the library's errors in its flags' words
        with executor_from_args(args), as_command_line(parser_flags(parser, args)):
            rc = args.func(args)
    except LipcapError as e:
        print(f"lipcap: error: {e}", file=sys.stderr)
        return exit_status(e)
    except KeyboardInterrupt:
        print("lipcap: interrupted (finished artefacts are kept; rerun to resume)", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
