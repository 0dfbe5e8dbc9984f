"""The documentation site's API reference covers the public API once, its docstring
conversion (``docs/griffe_rst.py``) turns reST markup into Markdown, and the examples of
the user pages run.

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
        "sweep_report",
        "run_summary",
        "diagnostics",
        "provenance",
        "rollout",
        "policy_files",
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
    # display math for pymdownx.arithmatex at the directive's indentation, inline math
    assert "\n\\[\nx^2\n\\]\n" in text and ".. math" not in text
    assert "\\(y\\)" in text and ":math:" not in text
    assert '<autoref identifier="rstdemo.solve.helper" optional><code>helper</code>' in text
    assert text.count('<autoref identifier="rstdemo.solve.helper" optional>') == 2
    # rstdemo.solve is the submodule to griffe, the re-exported function at run time
    assert '<autoref identifier="rstdemo.solve.solve" optional><code>rstdemo.solve</code>' in text
    assert "\\(y\\); a layout:\n" in text


def test_math_keeps_its_lines_and_the_indentation_of_its_section(griffe_rst):
    _, rst = griffe_rst
    text = (
        "Solve.\n\n"
        "Parameters\n----------\n"
        "x : float\n"
        "    The weight.\n\n"
        "    .. math::\n\n"
        "        a^\\top K b\n"
        "            - 2 c,\n\n"
        "    with :math:`a \\ge 0`, and\n\n"
        "    .. math:: d = 1\n\n"
        "    after.\n"
    )
    out = rst.convert(None, text)  # no cross-references: no object needed
    assert "    \\[\n    a^\\top K b\n        - 2 c,\n    \\]\n\n    with \\(a \\ge 0\\)" in out
    assert "    \\[\n    d = 1\n    \\]\n\n    after." in out


def _directive_pages() -> dict[str, list[str]]:
    pages: dict[str, list[str]] = {}
    for page in sorted(API.rglob("*.md")):
        for m in DIRECTIVE.finditer(page.read_text()):
            pages.setdefault(m["path"], []).append(page.relative_to(ROOT).as_posix())
    return pages


def test_no_api_entry_is_a_module_that_shares_its_name_with_a_function():
    # griffe reads ``occmatch.mmd`` as the submodule occmatch/mmd.py, not the function
    # the package re-exports under that name: the page then lists the module's members
    # (mmd, median_bandwidth) besides their own entries, each twice in its contents
    ambiguous = [
        path
        for path in _directive_pages()
        if path.startswith("occmatch.")
        and path.count(".") == 1
        and (ROOT / "occmatch" / f"{path.split('.')[1]}.py").is_file()
        and path.split(".")[1] in occmatch.__all__
    ]
    assert not ambiguous, f"name the function by its module (occmatch.mmd.mmd): {ambiguous}"


def test_no_object_has_two_api_entries():
    def canonical(path: str) -> str:
        head, _, name = path.rpartition(".")
        if head == "occmatch" and name in occmatch.__all__:
            obj = getattr(occmatch, name)
            return f"{getattr(obj, '__module__', 'occmatch')}.{name}"
        return path

    seen: dict[str, list[str]] = {}
    for path, pages in _directive_pages().items():
        seen.setdefault(canonical(path), []).extend(f"{page}: {path}" for page in pages)
    twice = {name: where for name, where in seen.items() if len(where) > 1}
    assert not twice, twice


#: The user pages whose ``python`` code blocks are examples that must run as shown (a
#: block whose first line is a ``# not run`` comment is a fragment, not an example).
USER_PAGES = (
    "README.md",
    "docs/index.md",
    "docs/metrics.md",
    "docs/training.md",
    "docs/sweeps.md",
    "docs/benchmarks.md",
)
_PYTHON_BLOCK = re.compile(r"^```python[ \t]*\n(?P<code>.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)


def _examples():
    for page in USER_PAGES:
        for k, m in enumerate(_PYTHON_BLOCK.finditer((ROOT / page).read_text())):
            code = m["code"]
            if not code.lstrip().startswith("# not run"):
                yield pytest.param(code, id=f"{page}#{k + 1}")


def test_the_user_pages_have_examples_to_run():
    assert len(list(_examples())) >= 2  # README's and the home page's


@pytest.mark.parametrize("code", list(_examples()))
def test_a_user_page_example_runs_and_prints_what_it_shows(code, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # an example that writes files writes them here
    exec(compile(code, "<docs example>", "exec"), {"__name__": "__docs_example__"})
    # trailing "# ..." comment lines after the last statement: the output it prints
    lines = code.rstrip().splitlines()
    shown = []
    while lines and lines[-1].startswith("# "):
        shown.insert(0, lines.pop()[2:])
    if shown:
        assert capsys.readouterr().out.splitlines() == shown
