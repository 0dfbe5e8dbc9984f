"""The modules of occmatch_train import each other without a circle."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "occmatch_train"


def _modules() -> dict[str, Path]:
    """Module name -> its file, for every module of the package."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imported(name: str, path: Path, modules: dict) -> set[str]:
    """The package's modules that module ``name`` imports, at its top level or in a
    function: ``from X import y`` imports X, and X.y where that is a module. A module's
    own packages are left out (they are initialised before it in any case)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module
            targets.add(module)
            targets.update(f"{module}.{a.name}" for a in node.names)
    ancestors = {".".join(name.split(".")[:k]) for k in range(1, name.count(".") + 1)}
    return {t for t in targets if t in modules and t != name and t not in ancestors}


def import_graph() -> dict[str, set[str]]:
    """Module -> the package's modules it imports.

    Returns
    -------
    dict of str to set of str
    """
    modules = _modules()
    return {name: _imported(name, path, modules) for name, path in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A circle of imports, as the modules along it (the first again at its end).

    Returns
    -------
    list of str or None
        None where the graph has no cycle.
    """
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)) is not None:
                return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)) is not None:
            return found
    return None


def test_the_graph_is_read_from_every_module():
    graph = import_graph()
    assert {"occmatch_train.cli", "occmatch_train.algos.sil", "occmatch_train.rewards"} <= set(
        graph
    )
    # a function-level import counts as an edge, a relative one is resolved
    assert "occmatch_train.run_summary" in graph["occmatch_train.algos.results"]
    assert "occmatch_train.methods" in graph["occmatch_train.cli"]
    assert "occmatch_train.rewards.base" in graph["occmatch_train.rewards"]


def test_a_cycle_is_found():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_module_of_occmatch_train_imports_itself_through_others():
    cycle = find_cycle(import_graph())
    assert cycle is None, " -> ".join(cycle)
