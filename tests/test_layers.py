"""The packages' layers and import graph: every import, at module level and inside functions, of
``torchagent`` and ``controllers``. The layers, lowest first:

1. simulation: ``torchagent`` without its command line and its live viewer (agent, water, rollout,
   the C step, run files, playback);
2. ``controllers``: what chooses the strokes, built on the simulation;
3. the command line (``torchagent.cli``), the live viewer (``torchagent.viz.live``) and the
   Gymnasium environments (``torchagent.envs``: an env's observation, reward and belief are the
   controllers' context, penalty and filter), which may import both.

No module imports one of a higher layer, and no two modules import each other, however
indirectly (an import inside a function included: it runs one day; one under ``if TYPE_CHECKING:``
never runs and is left out)."""
from __future__ import annotations

import ast
from pathlib import Path

from .conftest import ROOT

PACKAGES = ("torchagent", "controllers")
TOP = ("torchagent.cli", "torchagent.viz.live", "torchagent.envs")


def modules(root: Path) -> dict[str, Path]:
    """Every module of :data:`PACKAGES` under ``root``, by dotted name (a package by its own)."""
    found = {}
    for pkg in PACKAGES:
        for path in (root / pkg).rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def imports(root: Path) -> dict[str, set[str]]:
    """Module -> the modules of the packages it imports, anywhere in its text."""
    mods = modules(root)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        for node in _run_imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = package[:len(package) - node.level + 1] if node.level else []
                prefix = ".".join(base + ([node.module] if node.module else []))
                targets = [f"{prefix}.{a.name}" if f"{prefix}.{a.name}" in mods else prefix for a in node.names]
            else:
                continue
            for target in targets:
                while target not in mods and "." in target:
                    target = target.rsplit(".", 1)[0]
                if target in mods and target != name:
                    graph[name].add(target)
    return graph


def _run_imports(tree: ast.AST):
    """Every import of ``tree`` that can run: all but those under ``if TYPE_CHECKING:`` (read by
    type checkers only, for annotations)."""
    skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If) and ast.unparse(node.test) in
            ("TYPE_CHECKING", "typing.TYPE_CHECKING") for child in node.body for n in ast.walk(child)}
    return (node for node in ast.walk(tree) if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in skip)


def layer(module: str) -> int:
    if any(module == top or module.startswith(top + ".") for top in TOP):
        return 3
    return 2 if module.split(".")[0] == "controllers" else 1


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                group = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    group.append(w)
                    if w == v:
                        break
                if len(group) > 1:
                    found.append(sorted(group))
    return found


def test_no_module_imports_a_higher_layer():
    graph = imports(ROOT)
    assert len(graph) > 60  # the walk found the packages
    upward = sorted(f"{m} imports {t}" for m, ts in graph.items() for t in ts if layer(t) > layer(m))
    assert upward == []
    # the walk sees imports inside functions: the command line reaches the controllers so
    assert "controllers.planner" in graph["torchagent.cli.swim"] | set().union(
        *(graph[t] for t in graph["torchagent.cli.swim"]))


def test_no_two_modules_import_each_other():
    assert cycles(imports(ROOT)) == []


def test_the_walk_finds_a_cycle_through_a_function_and_an_upward_import(tmp_path):
    """The checks above can fail: a tree whose simulation imports a controller inside a function,
    which imports it back."""
    (tmp_path / "torchagent").mkdir()
    (tmp_path / "controllers").mkdir()
    (tmp_path / "torchagent" / "__init__.py").write_text("")
    (tmp_path / "controllers" / "__init__.py").write_text("")
    (tmp_path / "torchagent" / "water.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from controllers.base import B\n"
        "def f():\n    from controllers.penalty import g\n")
    (tmp_path / "controllers" / "penalty.py").write_text("from torchagent.water import f\n")
    (tmp_path / "controllers" / "base.py").write_text("from torchagent.water import f\n")
    graph = imports(tmp_path)
    assert cycles(graph) == [["controllers.penalty", "torchagent.water"]]  # base: only a type checker's import
    assert graph["torchagent.water"] == {"controllers.penalty"}
    assert layer("torchagent.water") < layer("controllers.penalty") < layer("torchagent.cli.swim")
