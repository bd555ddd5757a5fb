"""The data flow is one way: the math imports no I/O, the simulator never imports the commander."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
# Modules beside the math that may do I/O; the math itself must never import them.
BESIDE_MATH = {"scenario", "runner", "plots", "reproduce", "campaign"}
FORBIDDEN_FOR_MATH = {"sim", "bridge", "pybullet", "pymavlink", "matplotlib", "tqdm", "ray"}


def _imports(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _is_beside(module: str) -> bool:
    # reproduce_* modules are experiment drivers, beside the math like reproduce itself.
    return module in BESIDE_MATH or module.startswith("reproduce")


def _top(name: str) -> str:
    return name.split(".")[0]


def test_math_imports_no_io_and_no_sim_or_bridge():
    for path in (ROOT / "flightvf").rglob("*.py"):
        rel = path.relative_to(ROOT / "flightvf").parts
        if _is_beside(rel[0].removesuffix(".py")):
            continue
        for name in _imports(path):
            assert _top(name) not in FORBIDDEN_FOR_MATH, f"{path} imports {name}"
            parts = name.split(".")
            if parts[0] == "flightvf" and len(parts) > 1:
                assert not _is_beside(parts[1]), f"math module {path} imports {name}"


def test_sim_never_imports_bridge():
    for path in (ROOT / "sim").rglob("*.py"):
        for name in _imports(path):
            assert _top(name) != "bridge", f"{path} imports {name}"


def test_bridge_never_imports_sim():
    for path in (ROOT / "bridge").rglob("*.py"):
        for name in _imports(path):
            assert _top(name) != "sim", f"{path} imports {name}"
