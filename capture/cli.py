"""``lipcap calibrate``, ``lipcap reconstruct``, ``lipcap disparity``.

Each ``capture/cli_*.py`` module adds its commands with ``register(subparsers)``
and its benchmarks with ``register_bench(bench_subparsers)``.
"""

from __future__ import annotations

import importlib
import pkgutil

import capture


def _parts():
    for m in sorted(pkgutil.iter_modules(capture.__path__), key=lambda m: m.name):
        if m.name.startswith("cli_"):
            yield importlib.import_module(f"capture.{m.name}")


def register(sub) -> None:
    for mod in _parts():
        if hasattr(mod, "register"):
            mod.register(sub)


def register_bench(bench_sub) -> None:
    for mod in _parts():
        if hasattr(mod, "register_bench"):
            mod.register_bench(bench_sub)
