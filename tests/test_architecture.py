"""Which package may import which, read from the source with ``ast`` (docs/architecture.md, "Imports").

Every ``import`` is counted, at module level or inside a function (the lazy
imports that keep ``lipcap --help`` fast are imports all the same).
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["lipcap", "capture", "registration", "manifold", "synthesis", "viewer", "sample_rigs"]

#: package -> the other project packages it may import (sample_rigs in benchmarks: see BENCH_ONLY)
MAY_IMPORT = {
    "lipcap": set(),
    "sample_rigs": {"lipcap", "registration"},  # sample_rigs.template writes the truth template in registration's format
    "capture": {"lipcap"},
    "registration": {"lipcap"},
    "manifold": {"lipcap"},
    "synthesis": {"lipcap", "manifold"},
    "viewer": {"lipcap", "manifold"},  # the manifold panel reads the model through its one reader
}
#: imported by a stage only in its benchmark code
BENCH_ONLY = {"sample_rigs"}
#: benchmark code outside a ``bench.py`` / ``bench_*.py`` module: (file, top-level function); none today
BENCH_FUNCTIONS: set = set()
#: the places outside benchmark code that name a take's truth/: the take module (its paths), and the
#: demo, which shows the registered mesh beside the true one to judge it
TRUTH_READERS = {
    ("lipcap/take.py", None),  # the take workspace names every path of a take, truth/ included (Take.truth)
    ("lipcap/pipeline.py", "demo_steps"),
}


def _walk(node, function, out):
    for child in ast.iter_child_nodes(node):
        fn = function
        if function is None and isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
            fn = child.name
        if isinstance(child, ast.Import):
            out.append(("import", [a.name for a in child.names], fn, child.lineno))
        elif isinstance(child, ast.ImportFrom) and not child.level and child.module:
            out.append(("import", [child.module], fn, child.lineno))
        elif isinstance(child, ast.Constant) and isinstance(child.value, str) and (
                child.value == "truth" or child.value.startswith("truth/")):
            out.append(("truth", [child.value], fn, child.lineno))
        _walk(child, fn, out)


def _facts():
    """(package, file, top-level function or None, kind, names, line) of every import and truth/ path."""
    rows = []
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            found = []
            _walk(ast.parse(f.read_text(), str(f)), None, found)
            rel = f.relative_to(ROOT).as_posix()
            rows += [(pkg, rel, fn, kind, names, line) for kind, names, fn, line in found]
    return rows


FACTS = _facts()


def _is_bench(rel, fn):
    name = Path(rel).name
    return name == "bench.py" or name.startswith("bench_") or (rel, fn) in BENCH_FUNCTIONS


def test_the_scan_sees_the_imports_it_judges():
    # a scan that found nothing would pass every rule below
    imported = {(pkg, n.split(".")[0]) for pkg, _, _, kind, names, _ in FACTS if kind == "import" for n in names}
    assert {("synthesis", "manifold"), ("capture", "lipcap"), ("manifold", "sample_rigs")} <= imported


@pytest.mark.parametrize("package", PACKAGES)
def test_each_package_imports_only_the_packages_it_may(package):
    allowed = MAY_IMPORT[package] | {package}
    wrong = [f"{rel}:{line} imports {n}" for pkg, rel, fn, kind, names, line in FACTS
             if pkg == package and kind == "import" for n in names
             if n.split(".")[0] in PACKAGES and n.split(".")[0] not in allowed
             and not (n.split(".")[0] in BENCH_ONLY and _is_bench(rel, fn))
             and not (package in ("lipcap", "sample_rigs") and _is_bench(rel, fn))]  # cross-stage benchmarks
    assert not wrong


def test_sample_rigs_is_imported_by_stages_only_inside_benchmark_functions():
    # never at a stage module's top level, so a stage installed without the synthetic rigs still
    # imports; a benchmark module (bench.py, bench_*.py) is itself imported only by its bench handler
    for pkg, rel, fn, kind, names, line in FACTS:
        if kind == "import" and pkg != "sample_rigs" and any(n.split(".")[0] == "sample_rigs" for n in names):
            assert _is_bench(rel, fn) and (fn is not None or _is_bench(rel, "")), f"{rel}:{line}"


def test_lipcap_core_names_stages_only_in_the_verb_table():
    # lipcap/cli.py reaches the stages through the module names of VERBS and BENCH, never an import
    # (lipcap's own cross-stage benchmarks, bench_*.py, excepted)
    assert not [f for f in FACTS if f[0] == "lipcap" and f[3] == "import" and not _is_bench(f[1], f[2])
                and any(n.split(".")[0] in PACKAGES[1:] for n in f[4])]


def test_truth_is_read_only_by_benchmarks_and_the_known_places():
    readers = {(rel, fn) for pkg, rel, fn, kind, _, _ in FACTS
               if kind == "truth" and pkg != "sample_rigs" and not _is_bench(rel, fn)}
    assert readers <= TRUTH_READERS, readers - TRUTH_READERS


def test_no_test_module_imports_another():
    # shared data comes from conftest.py fixtures or the plain modules (talkers.py, scenes.py, ...)
    tests = {p.stem for p in (ROOT / "tests").glob("test_*.py")}
    wrong = []
    for f in sorted((ROOT / "tests").glob("*.py")):
        for n in ast.walk(ast.parse(f.read_text(), str(f))):
            names = [a.name for a in n.names] if isinstance(n, ast.Import) else (
                [n.module] if isinstance(n, ast.ImportFrom) and n.module else [])
            wrong += [f"{f.name}:{n.lineno} imports {m}" for m in names if m.split(".")[-1] in tests or m.startswith("tests.")]
    assert not wrong
