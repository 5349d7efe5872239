"""The package's modules import downward only: no import cycle in python/grammar, and each module
imports on its own, in a fresh interpreter, in dependency order.

The graph comes from the source (ast): every `import` and `from ... import` of a module of the
package, at module level or inside a function (a function-level import hides a cycle from Python
until the function runs, so it counts here as much as one at the top). Importing a module also runs
its parent packages' __init__; that edge is not a dependency and is left out (grammar/__init__.py
imports the API on top of everything, and every module is inside it).
"""
from __future__ import annotations

import ast
import graphlib
import os
import pathlib
import subprocess
import sys

import pytest

import grammar

PACKAGE_DIR = pathlib.Path(grammar.__file__).resolve().parent


def modules_of(package_dir: pathlib.Path, package: str) -> dict[str, pathlib.Path]:
    """Module name -> source file for every .py under package_dir (a package is its __init__.py)."""
    out = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(package_dir).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join([package] + parts)] = path
    return out


def _imported(node: ast.AST, module: str, is_package: bool, known: set[str]) -> set[str]:
    """The known modules one import statement of `module` names (extension modules such as
    grammar._native are not .py files and so are not in `known`: they import nothing of ours)."""
    if isinstance(node, ast.Import):
        return {a.name for a in node.names if a.name in known}
    if node.level:
        base = module.split(".") if is_package else module.split(".")[:-1]
        base = base[:len(base) - (node.level - 1)]
        source = ".".join(base + ([node.module] if node.module else []))
    else:
        source = node.module or ""
    found = set()
    for alias in node.names:
        if f"{source}.{alias.name}" in known:  # `from . import limits`: the module itself
            found.add(f"{source}.{alias.name}")
        elif source in known:                   # `from .limits import number`: the module it is in
            found.add(source)
    return found


def import_graph(package_dir: pathlib.Path, package: str) -> dict[str, set[str]]:
    """Module -> the package's modules it imports (anywhere in its source), parents excluded."""
    files = modules_of(package_dir, package)
    known = set(files)
    graph = {}
    for module, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        deps = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                deps |= _imported(node, module, path.name == "__init__.py", known)
        parents = {".".join(module.split(".")[:k]) for k in range(1, module.count(".") + 1)}
        graph[module] = deps - parents - {module}
    return graph


def dependency_order(graph: dict[str, set[str]]) -> list[str]:
    """The modules, each after everything it imports; graphlib.CycleError names a cycle. The same
    order in every process (pytest-xdist's workers must collect the same tests): sorted input,
    as set order changes with each interpreter's string hashing."""
    return list(graphlib.TopologicalSorter({m: sorted(d) for m, d in sorted(graph.items())}).static_order())


GRAPH = import_graph(PACKAGE_DIR, "grammar")


def _import_order() -> list[str]:
    """The dependency order, or (with a cycle, which the test below reports) the names sorted."""
    try:
        return dependency_order(GRAPH)
    except graphlib.CycleError:
        return sorted(GRAPH)


def test_the_package_has_no_import_cycle():
    try:
        dependency_order(GRAPH)
    except graphlib.CycleError as e:
        pytest.fail(f"import cycle in {PACKAGE_DIR}: {' -> '.join(e.args[1])}")


def test_the_graph_sees_the_layers():
    """The graph is read right: the API sits on the readers, the evaluations on the API, and the
    readers import nothing above them."""
    assert {"grammar.io.results", "grammar.io.keypoints", "grammar.limits"} <= GRAPH["grammar.api"]
    assert "grammar.api" in GRAPH["grammar.eval.noisy"] and "grammar.eval.metrics" in GRAPH["grammar.eval.noisy"]
    for module in ("grammar.io.results", "grammar.io.tracks", "grammar.io.keypoints", "grammar.eval.metrics"):
        assert "grammar.api" not in GRAPH[module], module


def test_a_cycle_is_found_even_through_function_level_imports(tmp_path):
    """The check can fail: two modules that import each other inside functions (as api.py and
    tracks.py once did) make a cycle, and a one-way import does not."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from . import a\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from .sub.b import g\n    return g\n")
    (pkg / "sub" / "b.py").write_text("def g():\n    from .. import a\n    return a\n")
    graph = import_graph(pkg, "pkg")
    assert graph["pkg.a"] == {"pkg.sub.b"} and graph["pkg.sub.b"] == {"pkg.a"}
    with pytest.raises(graphlib.CycleError):
        dependency_order(graph)
    (pkg / "sub" / "b.py").write_text("def g():\n    return 1\n")
    assert dependency_order(import_graph(pkg, "pkg")).index("pkg.sub.b") < dependency_order(
        import_graph(pkg, "pkg")).index("pkg.a")


@pytest.mark.parametrize("module", _import_order())
def test_each_module_imports_alone_in_a_fresh_interpreter(module):
    """In dependency order, so that the first module to fail is the lowest broken one."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(PACKAGE_DIR.parent)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    r = subprocess.run([sys.executable, "-c", f"import {module}"], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, f"import {module} failed:\n{r.stderr[-2000:]}"
