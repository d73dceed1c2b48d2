"""The folders of ``harness/`` are its layers: a module imports only from its own layer or the ones below it,
and no modules import each other in a circle. Every import counts, a function's deferred import too: a deferred
import is still a dependency.

Bottom to top: ``config`` (schema, loader, registries, limits, errors) < ``core`` (what a run is made of) <
``learners`` < ``run`` (one run's lifecycle) < ``engines`` < ``sweep`` < ``reports`` and ``zoo`` < the command
line (``cli``, ``__main__``, and the package's public names in ``__init__``).
"""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

HARNESS = REPO / "harness"
LAYERS = ["config", "core", "learners", "run", "engines", "sweep", "reports", "zoo", "cli"]
#: ``reports`` and ``zoo`` stand side by side: neither imports the other.
RANK = {"config": 0, "core": 1, "learners": 2, "run": 3, "engines": 4, "sweep": 5, "reports": 6, "zoo": 6,
        "cli": 7}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_of(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1 or parts[1] in ("cli", "__main__"):
        return "cli"
    return parts[1]


def imports_of(path: Path) -> set[str]:
    """The ``harness`` modules that ``path`` imports (a ``from X import name`` counts as X, or as X.name when
    that is a module of ours)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "harness")
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "harness":
            for alias in node.names:
                candidate = f"{node.module}.{alias.name}"
                found.add(candidate if candidate in MODULES else node.module)
    return found


MODULES = {module_name(p): p for p in HARNESS.rglob("*.py")}


def test_the_folders_are_the_layers() -> None:
    assert sorted(p.name for p in HARNESS.iterdir() if p.is_dir() and p.name != "__pycache__") == sorted(
        layer for layer in LAYERS if layer != "cli")
    for module in MODULES:
        assert layer_of(module) in RANK, module


def test_no_module_imports_a_layer_above_its_own() -> None:
    upward = []
    for module, path in MODULES.items():
        for target in imports_of(path):
            if target == "harness" and layer_of(module) != "cli":
                upward.append(f"{module} -> harness (the package's public names are the top layer)")
            elif RANK[layer_of(target)] > RANK[layer_of(module)] or (
                    layer_of(target) != layer_of(module) and RANK[layer_of(target)] == RANK[layer_of(module)]):
                upward.append(f"{module} -> {target}")
    assert upward == []


def test_no_import_circle() -> None:
    graph = {m: {t for t in imports_of(p) if t in MODULES and t != m} for m, p in MODULES.items()}
    # a package's __init__ and its own modules: importing harness.sweep.x runs harness/sweep/__init__ first, so
    # only the explicit edges count.
    state: dict[str, int] = {}
    circles: list[list[str]] = []

    def visit(node: str, trail: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                circles.append([*trail[trail.index(nxt):], nxt] if nxt in trail else [node, nxt])
            elif nxt not in state:
                visit(nxt, [*trail, nxt])
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert circles == []


def test_no_module_is_over_450_lines() -> None:
    long = {m: n for m, p in MODULES.items() if (n := len(p.read_text(encoding="utf-8").splitlines())) > 450}
    assert long == {}


def test_no_two_modules_share_a_name_at_different_layers() -> None:
    by_name: dict[str, set[str]] = {}
    for module in MODULES:
        base = module.rsplit(".", 1)[-1]
        if base not in ("harness",):
            by_name.setdefault(base, set()).add(layer_of(module))
    packages = {p.name for p in HARNESS.iterdir() if p.is_dir()}
    shared = {name: layers for name, layers in by_name.items() if len(layers) > 1 and name not in packages}
    clashes = {name for name in by_name if name in packages and any(
        layer_of(m) != name for m in MODULES if m.rsplit(".", 1)[-1] == name)}
    assert shared == {} and clashes == set()
