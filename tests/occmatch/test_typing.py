"""The public signatures name the aliases of occmatch._typing, not ``Any``."""

from __future__ import annotations

import inspect
import subprocess
import sys
from typing import Any

import pytest

import occmatch
from occmatch import _typing

# The modules whose public functions and classes have been annotated (occmatch._progress
# exports Progress, through occmatch.bounded).
COVERED = (
    "occmatch._arrays",
    "occmatch._progress",
    "occmatch.bounded",
    "occmatch.compare",
    "occmatch.costs",
    "occmatch.mmd",
    "occmatch.protocol",
    "occmatch.sinkhorn",
    "occmatch.solver",
    "occmatch.variants",
    "occmatch.wasserstein",
)


def _callables(obj: object) -> list[tuple[str, object]]:
    """A public function, or a public class with its constructor and public methods."""
    if not inspect.isclass(obj):
        return [(obj.__name__, obj)]
    found = []
    for name, member in vars(obj).items():
        if inspect.isfunction(member) and (not name.startswith("_") or name == "__call__"):
            found.append((f"{obj.__name__}.{name}", member))
    found.append((f"{obj.__name__}.__init__", obj.__init__))
    return found


def _covered() -> list[tuple[str, object]]:
    found = []
    for name in occmatch.__all__:
        obj = getattr(occmatch, name)
        if getattr(obj, "__module__", None) in COVERED and callable(obj):
            found.extend(_callables(obj))
    return found


def _is_any(annotation: object) -> bool:
    return annotation is Any or annotation in ("Any", "typing.Any")


def test_import_occmatch_does_not_import_torch():
    code = "import sys, occmatch, occmatch._typing; print('torch' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_every_covered_module_exports_something():
    modules = {getattr(getattr(occmatch, n), "__module__", None) for n in occmatch.__all__}
    assert set(COVERED) <= modules


@pytest.mark.parametrize(("name", "fn"), _covered(), ids=lambda v: v if isinstance(v, str) else "")
def test_public_signature_has_no_any(name, fn):
    sig = inspect.signature(fn)
    bad = [p.name for p in sig.parameters.values() if _is_any(p.annotation)]
    if _is_any(sig.return_annotation):
        bad.append("return")
    assert not bad, f"{name}: annotated Any: {bad}"


def test_aliases_are_exported():
    for name in _typing.__all__:
        assert getattr(_typing, name) is not None
