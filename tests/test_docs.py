"""The documentation site's API reference covers the public API, and its docstring
conversion (``docs/griffe_rst.py``) turns reST markup into Markdown.

The site itself is built by ``mkdocs build --strict`` (``.ci/run``); these checks need
neither mkdocs nor a build.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

import occmatch

ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"
DIRECTIVE = re.compile(r"^::: (?P<path>[\w.]+)\s*$", re.MULTILINE)


def _directives() -> set[str]:
    return {m["path"] for page in API.rglob("*.md") for m in DIRECTIVE.finditer(page.read_text())}


def test_every_public_name_of_occmatch_has_an_api_entry():
    documented = _directives()
    missing = []
    for name in occmatch.__all__:
        obj = getattr(occmatch, name)
        canonical = f"{getattr(obj, '__module__', 'occmatch')}.{name}"
        if f"occmatch.{name}" not in documented and canonical not in documented:
            missing.append(name)
    assert not missing, f"not in docs/api/: {missing}"


@pytest.mark.parametrize(
    "module",
    [
        "config",
        "rewards",
        "algos.sil",
        "evaluation",
        "sweep",
        "report",
        "reports",
        "diagnostics",
        "provenance",
        "rollout",
        "trpo",
    ],
)
def test_main_trainer_modules_have_an_api_page(module):
    assert f"occmatch_train.{module}" in _directives()


def test_every_api_page_is_in_the_nav():
    config = (ROOT / "mkdocs.yml").read_text()
    for page in API.rglob("*.md"):
        assert page.relative_to(ROOT / "docs").as_posix() in config, page


@pytest.fixture(scope="module")
def griffe_rst():
    import griffe  # the docs extra, installed by the test command

    spec = importlib.util.spec_from_file_location("griffe_rst", ROOT / "docs" / "griffe_rst.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return griffe, module


def test_rest_markup_becomes_markdown(griffe_rst, tmp_path):
    griffe, rst = griffe_rst
    (tmp_path / "rstdemo").mkdir()
    (tmp_path / "rstdemo" / "__init__.py").write_text(
        "from rstdemo.solve import solve\n__all__ = ['solve']\n"
    )
    (tmp_path / "rstdemo" / "solve.py").write_text(
        "def helper():\n    pass\n\n\n"
        "def solve():\n"
        '    r"""Solve.\n\n'
        "    .. math::\n\n        x^2\n\n"
        "    Calls :func:`helper`, :func:`~rstdemo.solve.helper` and\n"
        "    :func:`rstdemo.solve`, :math:`y`; a layout::\n\n"
        "        a/\n"
        '    """\n'
    )
    loaded = griffe.load(
        "rstdemo", search_paths=[tmp_path], extensions=griffe.load_extensions(rst.RestToMarkdown)
    )
    text = loaded.modules["solve"]["solve"].docstring.value
    assert "\n    x^2\n" in text and ".. math" not in text
    assert '<autoref identifier="rstdemo.solve.helper" optional><code>helper</code>' in text
    assert text.count('<autoref identifier="rstdemo.solve.helper" optional>') == 2
    # rstdemo.solve is the submodule to griffe, the re-exported function at run time
    assert '<autoref identifier="rstdemo.solve.solve" optional><code>rstdemo.solve</code>' in text
    assert "`y`; a layout:\n" in text
