"""``lipcap calibrate``, ``lipcap reconstruct``, ``lipcap disparity``.

Each ``capture/cli_*.py`` module adds its commands with ``register(subparsers)``
and its benchmarks with ``register_bench(bench_subparsers)``.
"""

from __future__ import annotations

import capture
from lipcap.cli import cli_parts


def register(sub) -> None:
    for mod in cli_parts(capture):
        if hasattr(mod, "register"):
            mod.register(sub)


def register_bench(bench_sub) -> None:
    for mod in cli_parts(capture):
        if hasattr(mod, "register_bench"):
            mod.register_bench(bench_sub)
