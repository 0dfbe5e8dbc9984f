"""No function of the packages is longer than MAX_CODE_LINES lines of code.

A function's code lines are the lines of its body that hold code: its docstring, blank
lines and comment-only lines do not count (the docstrings of functions defined inside it
neither); a function defined inside another counts in both. Both packages are checked
(:data:`PACKAGES`); ``too_long(package)`` lists the functions over the limit.
"""

from __future__ import annotations

import ast
import io
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The most code lines a function may have.
MAX_CODE_LINES = 80

#: The packages checked.
PACKAGES = ("occmatch", "occmatch_train")


def _docstring_lines(node: ast.AST) -> set[int]:
    """The lines of every docstring inside ``node`` (its own included)."""
    lines = set()
    for n in ast.walk(node):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Module)):
            body = n.body
            if (
                body
                and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)
            ):
                lines.update(range(body[0].lineno, body[0].end_lineno + 1))
    return lines


def _code_lines(source: str) -> set[int]:
    """The lines of ``source`` that hold a token other than a comment or a line break."""
    skip = {tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT,
            tokenize.ENDMARKER}  # fmt: skip
    lines = set()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type not in skip:
            lines.update(range(tok.start[0], tok.end[0] + 1))
    return lines


def function_lengths(source: str) -> dict[str, int]:
    """The code lines of every function in ``source``.

    Returns
    -------
    dict of str to int
        ``"name (line N)"`` -> the number of code lines of the function's body.
    """
    code = _code_lines(source)
    out = {}
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            body = set(range(node.body[0].lineno, node.end_lineno + 1))
            out[f"{node.name} (line {node.lineno})"] = len((body & code) - _docstring_lines(node))
    return out


def too_long(package: str) -> list[str]:
    """The functions of ``package`` over :data:`MAX_CODE_LINES` code lines.

    Returns
    -------
    list of str
        ``"path: name (line N): K code lines"``, longest first.
    """
    found = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for name, n in function_lengths(path.read_text()).items():
            if n > MAX_CODE_LINES:
                found.append((n, f"{path.relative_to(ROOT)}: {name}: {n} code lines"))
    return [text for _, text in sorted(found, reverse=True)]


def test_code_lines_leave_out_docstrings_comments_and_blank_lines():
    source = (
        "def f(x):\n"
        '    """Doc.\n\n    More.\n    """\n'
        "    # a comment\n"
        "\n"
        "    def g():\n"
        '        """Inner doc."""\n'
        "        return (1,\n"
        "                2)\n"
        "    return g\n"
    )
    assert function_lengths(source) == {"f (line 1)": 4, "g (line 8)": 2}


@pytest.mark.parametrize("package", PACKAGES)
def test_no_function_is_longer_than_the_limit(package):
    long = too_long(package)
    assert not long, "split these along their steps:\n" + "\n".join(long)
