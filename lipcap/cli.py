"""The ``lipcap`` command line.

Each stage package contributes its commands through ``<package>/cli.py``,
which defines ``register(subparsers)`` (top-level commands) and optionally
``register_bench(bench_subparsers)`` (``lipcap bench <stage>``). Handlers
import their heavy dependencies lazily so that ``--help`` stays fast.

Errors in the user's input (:class:`lipcap.LipcapError`) are printed as one
line, without a traceback, and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from lipcap.errors import LipcapError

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
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except LipcapError as e:
        print(f"lipcap: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lipcap: interrupted (finished artefacts are kept; rerun to resume)", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
