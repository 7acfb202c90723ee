"""The ``lipcap`` command line.

Each stage package contributes its commands through ``<package>/cli.py``,
which defines ``register(subparsers)`` (top-level commands) and optionally
``register_bench(bench_subparsers)`` (``lipcap bench <stage>``). Handlers
import their heavy dependencies lazily so that ``--help`` stays fast.

Errors in the user's input (:class:`lipcap.LipcapError`) are printed as one
line, without a traceback. Exit status: 0 done, 1 the data or the work
failed, 2 the command line cannot run as given (argparse's own status).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from lipcap.console import configure
from lipcap.errors import LipcapError, exit_status
from lipcap.executor import EPILOG as EXECUTOR_EPILOG, add_executor_option, executor_from_args

STAGE_CLIS = (
    "sample_rigs.cli",
    "capture.cli",
    "registration.cli",
    "manifold.cli",
    "synthesis.cli",
    "viewer.cli",
    "lipcap.pipeline",
    "lipcap.cli_export",
)


def cli_parts(package) -> list:
    """The ``<package>/cli_*.py`` modules of a stage package, in name order.

    A stage with several commands keeps each in its own ``cli_*`` module with
    ``register(subparsers)`` and ``register_bench(bench_subparsers)``.
    """
    import pkgutil

    names = sorted(m.name for m in pkgutil.iter_modules(package.__path__) if m.name.startswith("cli_"))
    return [importlib.import_module(f"{package.__name__}.{n}") for n in names]


def _stage_modules():
    for name in STAGE_CLIS:
        try:
            yield importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name != name:
                raise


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
    for mod in _stage_modules():
        if hasattr(mod, "register"):
            mod.register(sub)
        if hasattr(mod, "register_bench"):
            mod.register_bench(bench_sub)
    # scale-out (lipcap.executor): 'lipcap bench scale', and --executor on the verbs with parallel work
    from lipcap import bench_scale

    bench_scale.register_bench(bench_sub)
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
        with executor_from_args(args):  # --executor / LIPCAP_EXECUTOR around the verb's work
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
