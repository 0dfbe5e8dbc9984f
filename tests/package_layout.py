"""Reading a package's layout from its source: the import graph and the private names
that cross modules (shared by the layout tests of both packages)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def modules(package: str) -> dict[str, Path]:
    """Module name -> its file, for every module of ``package``."""
    base = ROOT / package
    out = {}
    for path in sorted(base.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _resolve(name: str, path: Path, node: ast.ImportFrom) -> str:
    """The absolute module name of an ``ImportFrom`` in module ``name``."""
    if not node.level:
        return node.module or ""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    parts = package.split(".")
    base = parts[: len(parts) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imported(name: str, path: Path, mods: dict) -> set[str]:
    """The package's modules that module ``name`` imports, at its top level or in a
    function: ``from X import y`` imports X, and X.y where that is a module. A module's
    own packages are left out (they are initialised before it in any case)."""
    targets = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            module = _resolve(name, path, node)
            targets.add(module)
            targets.update(f"{module}.{a.name}" for a in node.names)
    ancestors = {".".join(name.split(".")[:k]) for k in range(1, name.count(".") + 1)}
    return {t for t in targets if t in mods and t != name and t not in ancestors}


def import_graph(package: str) -> dict[str, set[str]]:
    """Module -> the package's modules it imports.

    Returns
    -------
    dict of str to set of str
    """
    mods = modules(package)
    return {name: imported(name, path, mods) for name, path in mods.items()}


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


def _private(attr: str) -> bool:
    return attr.startswith("_") and not attr.startswith("__")


def private_crossings(package: str, roots: tuple[str, ...] = ("occmatch",)) -> list[str]:
    """Underscore names of one module used by another.

    A module of ``package`` uses a private name of a module under ``roots`` when it
    imports it (``from m import _x``, where ``m._x`` is not itself a module) or reads
    it as an attribute of a name bound to that module (``import m as k; k._x``). An
    underscore *module* (``occmatch._online``) may be imported inside its own package:
    the package's internal modules are its layers; from another package it is a
    crossing too.

    Returns
    -------
    list of str
        ``"module:line uses target._name"``, sorted; empty when no name crosses.
    """
    mods = modules(package)
    known = {**mods, **{m: p for r in roots if r != package for m, p in modules(r).items()}}
    out = []
    for name, path in mods.items():
        own_root = name.split(".")[0]
        bound: dict[str, str] = {}  # local name -> module it is bound to
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in known:
                        bound[a.asname or a.name.split(".")[0]] = (
                            a.name if a.asname else a.name.split(".")[0]
                        )
            elif isinstance(node, ast.ImportFrom):
                module = _resolve(name, path, node)
                if (
                    module in known
                    and module.split(".")[0] != own_root
                    and any(_private(part) for part in module.split("."))
                ):
                    out.append(f"{name}:{node.lineno} uses {module}")
                    continue
                for a in node.names:
                    full = f"{module}.{a.name}"
                    if full in known:
                        bound[a.asname or a.name] = full
                        cross_root = full.split(".")[0] != own_root
                        if cross_root and _private(a.name):
                            out.append(f"{name}:{node.lineno} uses {full}")
                    elif module in known and module != name and _private(a.name):
                        out.append(f"{name}:{node.lineno} uses {module}.{a.name}")
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in bound
                and bound[node.value.id] != name
                and _private(node.attr)
                and f"{bound[node.value.id]}.{node.attr}" not in known
            ):
                out.append(f"{name}:{node.lineno} uses {bound[node.value.id]}.{node.attr}")
    return sorted(set(out))
