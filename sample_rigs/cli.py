"""``lipcap rig ...``: the synthetic talker and the rendered rigs.

Each ``sample_rigs/cli_*.py`` module adds its subcommands with
``register(rig_subparsers)`` and its benchmarks with ``register_bench``.
"""

from __future__ import annotations

import sample_rigs
from lipcap.cli import cli_parts


def register(sub) -> None:
    p = sub.add_parser("rig", help="synthetic speech motion, rendered capture rigs and board sessions",
                       description="Generate synthetic data with exact ground truth.")
    rig_sub = p.add_subparsers(dest="rig_command", metavar="RIG_COMMAND")
    p.set_defaults(func=lambda a: p.print_help() or 2)
    for mod in cli_parts(sample_rigs):
        if hasattr(mod, "register"):
            mod.register(rig_sub)


def register_bench(bench_sub) -> None:
    for mod in cli_parts(sample_rigs):
        if hasattr(mod, "register_bench"):
            mod.register_bench(bench_sub)
