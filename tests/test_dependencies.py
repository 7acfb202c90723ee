"""pyproject's dependency lists against what the code imports.

Every module of the packages is parsed (not imported) and each top-level
import of a third-party module is mapped to its distribution with
``importlib.metadata.packages_distributions()``. Imports inside a ``try``
that catches ``ImportError`` are optional and belong to an extra; all
others belong to ``dependencies``. Test files may also use the ``test``
extra. A declared distribution that nothing imports fails as well.
"""

import ast
import functools
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("capture", "registration", "manifold", "synthesis", "viewer", "sample_rigs", "lipcap")

# declared on purpose though no module imports them
NOT_IMPORTED = {
    "dependencies": {},
    "test": {"pytest-xdist": "the plugin behind make test's -n 2"},
    "dask": {"distributed": "the executor a user passes in (distributed.Client(...).get_executor())"},
}


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _catches_import_error(handler: ast.ExceptHandler) -> bool:
    t = handler.type
    names = t.elts if isinstance(t, ast.Tuple) else [t]
    return any(isinstance(n, ast.Name) and n.id in ("ImportError", "ModuleNotFoundError") for n in names)


def imports(source: str, filename: str = "<source>"):
    """Yield (top-level module, line, optional) for every absolute import in ``source``.

    ``optional`` is true for an import inside the body of a ``try`` that
    catches ``ImportError``; ``pytest.importorskip("m")`` counts as optional too.
    """
    tree = ast.parse(source, filename)
    guarded = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Try) and any(_catches_import_error(h) for h in node.handlers):
            for stmt in node.body:
                guarded.update(id(n) for n in ast.walk(stmt))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "importorskip"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            yield node.args[0].value.split(".")[0], node.lineno, True
            continue
        else:
            continue
        for name in names:
            yield name.split(".")[0], node.lineno, id(node) in guarded


def third_party(files, local=()):
    """{module: [(file:line, optional), ...]} for the modules neither stdlib nor ours."""
    found = {}
    for f in files:
        for mod, line, optional in imports(f.read_text(encoding="utf-8"), str(f)):
            if mod in sys.stdlib_module_names or mod in PACKAGES or mod in local:
                continue
            found.setdefault(mod, []).append((f"{f.relative_to(ROOT)}:{line}", optional))
    return found


def declared():
    """(runtime requirements, {extra: requirements}) from pyproject.toml."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    runtime = [Requirement(r) for r in project["dependencies"]]
    extras = {k: [Requirement(r) for r in v] for k, v in project.get("optional-dependencies", {}).items()}
    return runtime, extras


@functools.cache
def _installed() -> dict:
    return importlib.metadata.packages_distributions()  # scans every installed distribution: once


def distributions(module: str) -> set[str]:
    """The distributions that provide ``module`` here, or its own name where none is installed."""
    return {canonical(d) for d in _installed().get(module, [module])}


def provides(requirement: Requirement, modules) -> bool:
    """Whether ``requirement`` supplies one of ``modules``; by name where it is for another platform."""
    name = canonical(requirement.name)
    if any(name in distributions(m) for m in modules):
        return True
    return requirement.marker is not None and not requirement.marker.evaluate() and name in {canonical(m) for m in modules}


def package_files():
    return [f for p in PACKAGES for f in sorted((ROOT / p).rglob("*.py"))]


def audit(runtime, extras, package_imports, test_imports):
    """Every mismatch between the declared lists and the imports, one line each."""
    problems = []
    names = lambda reqs: {canonical(r.name) for r in reqs}  # noqa: E731
    optional_names = set().union(*(names(v) for k, v in extras.items() if k != "test"))
    for mod, uses in sorted(package_imports.items()):
        dists = distributions(mod)
        required = [where for where, optional in uses if not optional]
        if required and not dists & names(runtime):
            problems.append(f"{required[0]}: imports {mod} ({', '.join(sorted(dists))}), not in dependencies")
        elif not required and not dists & (names(runtime) | optional_names):
            problems.append(f"{uses[0][0]}: optional import of {mod} ({', '.join(sorted(dists))}) is in no extra")
    allowed = {canonical(n) for n in NOT_IMPORTED["dependencies"]}
    for r in runtime:
        if canonical(r.name) not in allowed and not provides(r, package_imports):
            problems.append(f"dependencies: {r.name} is imported by no module of {', '.join(PACKAGES)}")
    for extra, reqs in extras.items():
        allowed = {canonical(n) for n in NOT_IMPORTED.get(extra, {})}
        used = {**package_imports, **test_imports} if extra == "test" else {
            m: u for m, u in package_imports.items() if any(opt for _, opt in u)}
        for r in reqs:
            if canonical(r.name) not in allowed and not provides(r, used):
                problems.append(f"optional-dependencies.{extra}: {r.name} is imported by no "
                                + ("test" if extra == "test" else "optional import of the packages"))
    everything = names(runtime) | set().union(*(names(v) for v in extras.values()))
    for mod, uses in sorted(test_imports.items()):
        if not distributions(mod) & everything:
            problems.append(f"{uses[0][0]}: imports {mod} ({', '.join(sorted(distributions(mod)))}), "
                            "declared nowhere (add it to the test extra)")
    return problems


@pytest.fixture(scope="module")
def lists():
    runtime, extras = declared()
    tests = sorted((ROOT / "tests").glob("*.py"))
    return runtime, extras, third_party(package_files()), third_party(tests, {f.stem for f in tests})


def test_imports_match_the_declared_dependencies(lists):
    problems = audit(*lists)
    assert not problems, "\n".join(problems)


def test_runtime_dependencies_hold_no_test_only_package():
    runtime, _ = declared()
    names = {canonical(r.name) for r in runtime}
    assert not names & {"scikit-image", "pytest", "hypothesis", "trimesh", "pygltflib"}


def test_an_unused_runtime_dependency_is_reported(lists):
    runtime, extras, pkg, tst = lists
    problems = audit(runtime + [Requirement("hmmlearn>=0.3")], extras, pkg, tst)
    assert "dependencies: hmmlearn is imported by no module of " + ", ".join(PACKAGES) in problems


def test_a_missing_runtime_dependency_names_the_importing_file(lists):
    runtime, extras, pkg, tst = lists
    problems = audit([r for r in runtime if canonical(r.name) != "pyyaml"], extras, pkg, tst)
    assert any(p.startswith("lipcap/") and p.endswith(": imports yaml (pyyaml), not in dependencies")
               for p in problems)


def test_a_guarded_import_needs_an_extra_and_an_unguarded_one_a_dependency():
    src = "try:\n    import yaml\nexcept ImportError:\n    yaml = None\nimport scipy\n"
    assert sorted(imports(src)) == [("scipy", 5, False), ("yaml", 2, True)]
    guarded = {"yaml": [("m.py:2", True)]}
    assert audit([], {}, guarded, {}) == ["m.py:2: optional import of yaml (pyyaml) is in no extra"]
    assert audit([], {"rig": [Requirement("pyyaml")]}, guarded, {}) == []
    assert audit([], {"rig": [Requirement("pyyaml")]}, {"yaml": [("m.py:2", False)]}, {}) == [
        "m.py:2: imports yaml (pyyaml), not in dependencies",
        "optional-dependencies.rig: pyyaml is imported by no optional import of the packages"]
