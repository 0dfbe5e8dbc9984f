"""The layout reader of the packages' tests finds what it is meant to find."""

from __future__ import annotations

import textwrap

import pytest

from tests import package_layout


@pytest.fixture
def planted(tmp_path, monkeypatch):
    """A planted package ``pkg`` under a temporary root, with the given modules."""

    def make(files: dict[str, str]) -> str:
        for rel, text in files.items():
            path = tmp_path / "pkg" / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(textwrap.dedent(text))
        monkeypatch.setattr(package_layout, "ROOT", tmp_path)
        return "pkg"

    return make


def test_private_names_crossing_modules_are_found_in_every_form(planted):
    pkg = planted(
        {
            "__init__.py": "",
            "_inner.py": "_SECRET = 1\nPUBLIC = 2\ndef _helper():\n    return 0\n",
            "a.py": "from pkg._inner import PUBLIC, _SECRET\n",
            "b.py": "from pkg import _inner as k\n\ndef f():\n    return k._helper()\n",
            "c.py": "from . import _inner\nx = _inner.PUBLIC\n",
            "d.py": "_OWN = 1\nclass D:\n    def _m(self):\n        return self._m\n",
        }
    )
    assert package_layout.private_crossings(pkg, roots=(pkg,)) == [
        "pkg.a:1 uses pkg._inner._SECRET",
        "pkg.b:4 uses pkg._inner._helper",
    ]


def test_an_underscore_module_is_a_crossing_from_another_package_only(planted):
    planted(
        {
            "__init__.py": "",
            "_inner.py": "X = 1\n",
            "a.py": "from pkg import _inner\n",
            "../other/__init__.py": "",
            "../other/b.py": "from pkg import _inner\nfrom pkg._inner import X\n",
        }
    )
    assert package_layout.private_crossings("pkg", roots=("pkg",)) == []
    assert package_layout.private_crossings("other", roots=("pkg", "other")) == [
        "other.b:1 uses pkg._inner",
        "other.b:2 uses pkg._inner",
    ]


def test_a_cycle_through_a_function_level_import_is_found(planted):
    pkg = planted(
        {
            "__init__.py": "",
            "a.py": "from pkg import b\n",
            "b.py": "def f():\n    from pkg.a import x\n",
        }
    )
    graph = package_layout.import_graph(pkg)
    assert graph["pkg.a"] == {"pkg.b"} and graph["pkg.b"] == {"pkg.a"}
    assert package_layout.find_cycle(graph) == ["pkg.a", "pkg.b", "pkg.a"]
