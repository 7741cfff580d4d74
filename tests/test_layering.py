"""The import graph of ``atmos`` and ``fitting`` is one-way: no cycles, and the layers in order.

The layers, lowest first: the core (every ``atmos`` module but the two below), then
``atmos.internal`` (what the sibling library needs of the core), then the ``fitting`` library,
then the application layer ``atmos._app`` (command line, batch, viewer server). A module may
import from its own layer and the ones below it, never above; and no chain of imports, module
level or inside functions, leads back to where it started.

The graph is read from the source by :mod:`ast`, so lazy (function-level) imports count as much
as module-level ones: a cycle of lazy imports works today only because of the order in which
functions happen to run. An edge goes from the importing module to the module imported:
``from pkg import name`` to ``pkg.name`` where that is a module, else to ``pkg``. Importing a
submodule also runs its parent packages' ``__init__``, but those implicit edges are left out:
they would make every ``from .. import x`` inside a package a cycle with the package's own
re-exports, which Python resolves fine.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("atmos", "fitting")


def module_files(root: Path = ROOT, packages=PACKAGES) -> dict[str, Path]:
    """Every module of ``packages`` under ``root`` by dotted name (a package by its ``__init__``)."""
    modules = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


def _absolute(module: str, is_package: bool, level: int, name: str | None) -> str:
    """The absolute name of ``from <level dots><name> import ...`` written in ``module``."""
    if level == 0:
        return name or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def imports_of(module: str, source: str, is_package: bool, known: set[str]) -> set[str]:
    """The modules of ``known`` that ``source`` (the text of ``module``) imports, anywhere in it."""
    edges = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(module, is_package, node.level, node.module)
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        else:
            continue
        edges.update(t for t in targets if t in known and t != module)
    return edges


def import_graph(root: Path = ROOT, packages=PACKAGES) -> dict[str, set[str]]:
    """``{module: modules it imports}`` over every module of ``packages``."""
    files = module_files(root, packages)
    known = set(files)
    return {name: imports_of(name, path.read_text(encoding="utf-8"), path.name == "__init__.py", known)
            for name, path in files.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as ``[a, b, ..., a]``, or None when it has none (depth-first search)."""
    done, path, on_path = set(), [], set()

    def visit(node):
        path.append(node)
        on_path.add(node)
        for target in sorted(graph.get(node, ())):
            if target in on_path:
                return path[path.index(target):] + [target]
            if target not in done:
                cycle = visit(target)
                if cycle is not None:
                    return cycle
        path.pop()
        on_path.discard(node)
        done.add(node)
        return None

    for start in sorted(graph):
        if start not in done:
            cycle = visit(start)
            if cycle is not None:
                return cycle
    return None


def layer(module: str) -> int:
    """0 the core, 1 ``atmos.internal``, 2 the ``fitting`` library, 3 the application layer
    (with ``atmos.__main__``, the program ``python -m atmos``, which nothing imports)."""
    if module in ("atmos._app", "atmos.__main__") or module.startswith("atmos._app."):
        return 3
    if module == "fitting" or module.startswith("fitting."):
        return 2
    if module == "atmos.internal":
        return 1
    return 0


LAYER_NAMES = ("the core", "atmos.internal", "fitting", "atmos._app")


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """Every import of a module of a higher layer than the importer's, as text."""
    return [f"{module} ({LAYER_NAMES[layer(module)]}) imports {target} ({LAYER_NAMES[layer(target)]})"
            for module, targets in sorted(graph.items()) for target in sorted(targets) if layer(target) > layer(module)]


# -- the finder itself -----------------------------------------------------------------------


def test_the_cycle_finder_finds_a_cycle_and_only_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"a2"}, "a2": set(), "b": {"c"}, "c": {"b"}}) == ["b", "c", "b"]
    # A diamond is no cycle.
    assert find_cycle({"a": {"b", "c"}, "b": {"d"}, "c": {"d"}, "d": set()}) is None


def test_the_graph_resolves_relative_and_lazy_imports(tmp_path):
    (tmp_path / "pkg" / "sub").mkdir(parents=True)
    (tmp_path / "pkg" / "__init__.py").write_text("from ._a import f\n")
    (tmp_path / "pkg" / "_a.py").write_text("def f():\n    from .sub import _b\n    from . import _c\n")
    (tmp_path / "pkg" / "_c.py").write_text("from .sub._b import g\n")
    (tmp_path / "pkg" / "sub" / "__init__.py").write_text("")
    (tmp_path / "pkg" / "sub" / "_b.py").write_text("def g():\n    from .. import f\n    import pkg._c\n")
    graph = import_graph(tmp_path, ("pkg",))
    assert graph == {"pkg": {"pkg._a"}, "pkg._a": {"pkg.sub._b", "pkg._c"}, "pkg._c": {"pkg.sub._b"},
                     "pkg.sub": set(), "pkg.sub._b": {"pkg", "pkg._c"}}
    assert find_cycle(graph) == ["pkg", "pkg._a", "pkg._c", "pkg.sub._b", "pkg"]


def test_an_upward_import_is_reported():
    graph = {"atmos._render": {"atmos.internal"}, "fitting._fit": {"atmos.internal", "atmos._app._cli"},
             "atmos._app._cli": {"fitting"}}
    assert upward_imports(graph) == ["atmos._render (the core) imports atmos.internal (atmos.internal)",
                                     "fitting._fit (fitting) imports atmos._app._cli (atmos._app)"]


# -- the packages ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def graph():
    return import_graph()


def test_the_graph_covers_the_packages(graph):
    assert {"atmos", "atmos.internal", "atmos._render", "fitting", "atmos._app._cli"} <= set(graph)
    assert "atmos._render" in graph["atmos"]


def test_atmos_and_fitting_have_no_import_cycle(graph):
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " → ".join(cycle)


def test_no_module_imports_from_a_higher_layer(graph):
    assert upward_imports(graph) == []
