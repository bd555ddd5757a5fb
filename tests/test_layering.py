"""The floors of the house: every import points down, and no module imports itself back.

    floor 2  flightlab            experiments and apps (campaigns, reproduction, plots,
                                  the in-process quadrotor runner, the demo)
    floor 1  sim      bridge      the simulator and the commander, never each other
    floor 0  flightvf             the mathematics: numpy, scipy, filterpy, numba, the stdlib

No exemption list: a module that needs something from a higher floor belongs there.
"""

from __future__ import annotations

import ast
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
FLOOR = {"flightvf": 0, "sim": 1, "bridge": 1, "flightlab": 2}
MATH_MAY_IMPORT = {"flightvf", "numpy", "scipy", "filterpy", "tomli", "numba"}


def _module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: pathlib.Path) -> set[str]:
    """Every absolute module name imported anywhere in the file (lazy imports too)."""
    tree = ast.parse(path.read_text())
    package = _module_name(path).rsplit(".", 1)[0] if path.name != "__init__.py" else None
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0 and node.module:
                base = node.module
            else:
                pkg = _module_name(path) if path.name == "__init__.py" else package
                base_parts = (pkg or "").split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            names.add(base)
            # ``from pkg import mod`` imports the submodule when it is one.
            for a in node.names:
                names.add(f"{base}.{a.name}")
    return names


def _files(package: str) -> list[pathlib.Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _top(name: str) -> str:
    return name.split(".")[0]


@pytest.mark.parametrize("package", sorted(FLOOR))
def test_every_import_points_down(package):
    floor = FLOOR[package]
    for path in _files(package):
        for name in _imports(path):
            top = _top(name)
            if top in FLOOR and top != package:
                assert FLOOR[top] < floor, f"{path.relative_to(ROOT)} imports {name} (a floor up)"


def test_math_imports_only_math():
    stdlib = set(sys.stdlib_module_names)
    for path in _files("flightvf"):
        for name in _imports(path):
            top = _top(name)
            assert top in MATH_MAY_IMPORT or top in stdlib, (
                f"{path.relative_to(ROOT)} imports {name}: flightvf imports only "
                f"{sorted(MATH_MAY_IMPORT)} and the standard library"
            )


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for pkg in FLOOR for p in _files(pkg)}
    graph: dict[str, set[str]] = {}
    for mod, path in modules.items():
        deps = set()
        for name in _imports(path):
            # Resolve to the longest known module (``pkg.mod.Class`` -> ``pkg.mod``).
            parts = name.split(".")
            while parts and ".".join(parts) not in modules:
                parts.pop()
            dep = ".".join(parts)
            # A package's own __init__ re-exporting its modules is not a circle.
            if dep and dep != mod and not mod.startswith(dep + "."):
                deps.add(dep)
        graph[mod] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circles():
    assert _cycles(_graph()) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
