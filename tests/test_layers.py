"""The package's layers, a contract: every import (function-local ones included) goes down the
pipeline or stays inside its own package, and no modules import each other in a circle.

Low to high: the foundations (errors, io, checks, batching, geometry, assets), rig import, the
procedural ragdoll, the kinematic controllers, the env, the stored character, the checkpoint
store, training (with `train.policy.load_policy`), then export and play side by side, the Hydra
app, the command line.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "physanim_jax"

LAYERS = (
    ("physanim_jax", "errors", "io", "checks", "batching", "geometry", "assets"),
    ("rig",),
    ("ragdoll",),
    ("kinematic",),
    ("env",),
    ("character",),
    ("checkpoints",),
    ("train",),
    ("export", "play"),
    ("app", "api"),
    ("cli",),
)
"""Each module's first name below `physanim_jax` (its package, or the module itself), by layer."""

RANK = {part: i for i, layer in enumerate(LAYERS) for part in layer}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def part(module: str) -> str:
    """The layer entry of a module: `physanim_jax.env.drecon` -> "env"; the package itself -> "physanim_jax"."""
    names = module.split(".")
    return names[1] if len(names) > 1 else names[0]


def own_imports(path: Path, modules) -> list[tuple[str, int]]:
    """(module, line) of every import of the package's own `modules` in the file, wherever it
    stands. `from physanim_jax.rig import quat` imports the module quat; `from physanim_jax.rig
    import load` the package's `__init__`."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and node.module.split(".")[0] == "physanim_jax":
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                found.append((sub if sub in modules else node.module, node.lineno))
        elif isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names if a.name.split(".")[0] == "physanim_jax"]
    return found


@pytest.fixture(scope="module")
def graph() -> dict[str, list[tuple[str, int]]]:
    modules = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    out = {}
    for name, path in modules.items():
        out[name] = [(t, line) for t, line in own_imports(path, modules) if t in modules and t != name]
    return out


def test_every_module_has_a_layer(graph):
    assert sorted({part(m) for m in graph} - set(RANK)) == []


def test_imports_only_go_down(graph):
    wrong = []
    for module, edges in graph.items():
        for target, line in edges:
            a, b = part(module), part(target)
            if a != b and (RANK[b] > RANK[a] or (RANK[b] == RANK[a] and b != "physanim_jax")):
                wrong.append(f"{module}:{line} imports {target} ({a} is below or beside {b})")
    assert wrong == []


def test_no_circles(graph):
    """Tarjan's strongly connected components over the module graph: each must be one module."""
    index, low, stack, on, circles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w, _ in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert circles == []
