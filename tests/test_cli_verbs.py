"""The explicit verb table of ``lipcap``: the parser has exactly the verbs the table and this list name."""

import argparse
import ast
import importlib
import subprocess
import sys
from pathlib import Path

from lipcap import cli
from lipcap.cli import BENCH, GROUPS, VERBS, build_parser

ROOT = Path(__file__).resolve().parents[1]

#: every command the user can type, written out by hand (``synth evaluate`` is a form of ``synth``)
EXPECTED = {
    "rig boards", "rig render", "rig speech", "calibrate", "reconstruct", "disparity", "template", "register",
    "manifold build", "manifold report", "synth", "view", "export", "demo", "batch",
    "bench render", "bench generator", "bench calibrate", "bench reconstruct", "bench disparity", "bench register",
    "bench manifold", "bench synth", "bench view", "bench scale", "bench chain",
}


def _runnable(parser, prefix=()):
    """The verbs of a parser that run something (not those that only choose a sub-command)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for a in subs:
        for name, sp in a.choices.items():
            inner = [x for x in sp._actions if isinstance(x, argparse._SubParsersAction)]
            if inner:
                yield from _runnable(sp, prefix + (name,))
            else:
                yield " ".join(prefix + (name,))


def test_parser_has_exactly_the_expected_verbs():
    assert set(_runnable(build_parser())) == EXPECTED


def test_the_table_names_every_verb_and_bench_stage_once():
    assert set(VERBS) | {f"bench {s}" for s in BENCH} == EXPECTED
    groups = {v.split()[0] for v in VERBS if " " in v}
    assert set(GROUPS) <= groups


def test_every_table_module_has_the_registrar_it_is_named_for():
    for module in set(VERBS.values()):
        assert callable(getattr(importlib.import_module(module), "register", None)), module
    for module in set(BENCH.values()):
        assert callable(getattr(importlib.import_module(module), "register_bench", None)), module


def test_the_cli_finds_no_verb_by_scanning_packages():
    tree = ast.parse(Path(cli.__file__).read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert "pkgutil" not in imported
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} | {
        n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert not names & {"iter_modules", "walk_packages", "cli_parts"}


def test_help_lists_every_top_level_verb_in_a_fresh_process():
    r = subprocess.run([sys.executable, "-m", "lipcap.cli", "--help"], capture_output=True, text=True, cwd=ROOT,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=60)
    assert r.returncode == 0, r.stderr
    listed = {line.split()[0] for line in r.stdout.split("positional arguments:")[1].split("options:")[0].splitlines()
              if line.startswith("    ") and not line.startswith("     ")}
    assert listed == {v.split()[0] for v in EXPECTED}
