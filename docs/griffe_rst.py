"""Griffe extension for the documentation site: the docstrings' reST markup as Markdown.

The docstrings are numpydoc with Sphinx markup, which mkdocstrings would show verbatim.
After a package is loaded, every docstring is rewritten:

- cross-reference roles (``:func:`~occmatch.sinkhorn```, ``:class:`Evaluation```, ...)
  become optional cross-references: a link where the target is on the site, the name
  as code where it is not (a private helper, a module without a page); a ``~`` shows
  the last part of the name only;
- ``:math:`x``` becomes the inline math ``\\(x\\)``, and a ``.. math::`` directive the
  display math ``\\[ ... \\]`` of its formula, at the directive's indentation (the
  site's ``pymdownx.arithmatex`` marks both up for a math renderer);
- a paragraph ending in ``::`` (a reST literal block follows) ends in ``:``, and
  ``.. code-block::`` directives go (the indented block under them stays code).

Names are resolved in the scope of the object whose docstring holds them, as Sphinx
does for the current module; a name that does not resolve is taken as written.
"""

from __future__ import annotations

import re
import textwrap
from typing import Any

import griffe

_ROLE = re.compile(r":(?P<role>func|class|meth|mod|data|attr|obj|exc|const):`(?P<target>[^`]+)`")
_MATH_ROLE = re.compile(r":math:`(?P<formula>[^`]+)`")
# a directive, blank lines, then the formula: the lines indented deeper (or blank)
_MATH_BLOCK = re.compile(
    r"^(?P<indent>[ \t]*)\.\. math::[ \t]*\n(?:[ \t]*\n)+"
    r"(?P<body>(?:(?P=indent)[ \t]+\S.*(?:\n|$)|[ \t]*\n)+)",
    re.MULTILINE,
)
_MATH_LINE = re.compile(r"^(?P<indent>[ \t]*)\.\. math::[ \t]+(?P<formula>\S.*)$", re.MULTILINE)
_CODE_BLOCK = re.compile(r"^[ \t]*\.\. code-block::.*\n(?:[ \t]*\n)?", re.MULTILINE)
_LITERAL_MARKER = re.compile(r"(?<=\S)::[ \t]*$", re.MULTILINE)


def _resolve(obj: griffe.Object, name: str) -> str:
    """The full path of ``name`` seen from ``obj``'s docstring, or ``name`` itself."""
    head, _, rest = name.partition(".")
    try:
        path = obj.resolve(head)  # the object's members, then its parents'
    except (griffe.NameResolutionError, griffe.AliasResolutionError):
        return name
    return f"{path}.{rest}" if rest else path


def _reexport(obj: griffe.Object, path: str) -> str:
    """The object that ``path`` names at run time where a package re-exports a name that is
    also one of its submodules (``occmatch.sinkhorn``, the function), else ``path``."""
    parent_path, _, name = path.rpartition(".")
    try:
        target = obj.modules_collection[path]
        parent = obj.modules_collection[parent_path]
    except (KeyError, ValueError, griffe.AliasResolutionError):
        return path
    if target.is_module and parent.is_module and name in parent.imports:
        return parent.imports[name]
    return path


def _reference(obj: griffe.Object, match: re.Match[str]) -> str:
    role = match["role"]
    target = match["target"].strip()
    if "<" in target and target.endswith(">"):  # :func:`title <target>`
        title, _, target = target[:-1].partition("<")
        shown = title.strip()
        target = target.strip()
    else:
        shown = None
    short = target.startswith("~")
    target = target.lstrip("~").lstrip(".").removesuffix("()")
    if shown is None:
        shown = target.rsplit(".", 1)[-1] if short else target
    identifier = _resolve(obj, target)
    if role != "mod":
        identifier = _reexport(obj, identifier)
    return f'<autoref identifier="{identifier}" optional><code>{shown}</code></autoref>'


def _display(indent: str, formula: str) -> str:
    """``formula`` (its lines dedented) as a display-math block at ``indent``."""
    lines = textwrap.dedent(formula).strip("\n").splitlines()
    body = "\n".join(f"{indent}{line}".rstrip() for line in lines)
    return f"{indent}\\[\n{body}\n{indent}\\]\n\n"


def convert(obj: griffe.Object, text: str) -> str:
    """``text``, a docstring of ``obj``, with its reST markup as Markdown."""
    text = _MATH_BLOCK.sub(lambda m: _display(m["indent"], m["body"]), text)
    text = _MATH_LINE.sub(lambda m: _display(m["indent"], m["formula"]).rstrip("\n"), text)
    text = _MATH_ROLE.sub(lambda m: f"\\({m['formula']}\\)", text)
    text = _CODE_BLOCK.sub("", text)
    text = _LITERAL_MARKER.sub(":", text)
    return _ROLE.sub(lambda m: _reference(obj, m), text)


class RestToMarkdown(griffe.Extension):
    """Rewrite every docstring of a loaded package (:func:`convert`)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        seen: set[int] = set()
        stack: list[griffe.Object] = [pkg]
        while stack:
            obj = stack.pop()
            if id(obj) in seen:
                continue
            seen.add(id(obj))
            if obj.docstring is not None:
                obj.docstring.value = convert(obj, obj.docstring.value)
            stack.extend(m for m in obj.members.values() if not m.is_alias)
