"""A griffe extension: ``#:`` comments above a module or class attribute are its docstring.

atmos documents its constants the Sphinx way, with ``#:`` comment lines just above the
assignment (``PROJECTIONS``, ``LOSSES``, ``NUISANCE_BOUNDS`` ...). griffe reads only a string
literal *after* an assignment, so without this extension those constants would show no
docstring on the API pages. An attribute with a string literal after it keeps that one.
One more source, for names built at import: an attribute assigned a call's result (``Atmosphere
= _make_atmosphere_class()``), with neither docstring nor comment, takes the ``__doc__`` of the
class or function it holds at runtime, if that object was made in the same module (what
``help()`` shows; ``Atmosphere``'s lists the schema's fields). This imports that module.
Used by ``mkdocs.yml`` (the python handler's ``extensions``) and by ``tests/test_docs.py``, so
the test checks the docstrings the site shows.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import re
import sys
from pathlib import Path
from typing import Any

import griffe

_ROOT = Path(__file__).resolve().parents[2]
_COMMENT = re.compile(r"^\s*#:\s?(.*)$")


class CommentDocstrings(griffe.Extension):
    """Give a statically visited attribute without a docstring its ``#:`` comment block."""

    def on_attribute_instance(self, *, node: Any, attr: griffe.Attribute, agent: Any, **kwargs: Any) -> None:
        """Attach the contiguous ``#:`` lines ending just above ``attr``'s assignment."""
        if attr.docstring is not None or not isinstance(node, ast.AST) or attr.lineno is None:
            return
        lines = agent.lines_collection[attr.filepath]
        comment: list[str] = []
        index = attr.lineno - 2  # the line above the assignment, 0-based
        while index >= 0 and (match := _COMMENT.match(lines[index])):
            comment.insert(0, match.group(1))
            index -= 1
        if comment:
            text, lineno, endlineno = "\n".join(comment), index + 2, attr.lineno - 1
        elif isinstance(getattr(node, "value", None), ast.Call) and attr.parent.is_module:
            text, lineno, endlineno = _runtime_docstring(attr.parent.path, attr.name), attr.lineno, attr.endlineno
            if text is None:
                return
        else:
            return
        attr.docstring = griffe.Docstring(
            text,
            lineno=lineno,
            endlineno=endlineno,
            parent=attr,
            parser=agent.docstring_parser,
            parser_options=agent.docstring_options,
        )


def _runtime_docstring(module: str, name: str) -> str | None:
    """The docstring of class or function ``module.name`` at runtime, if that module made it."""
    if str(_ROOT) not in sys.path:  # this checkout's package, not another installed copy
        sys.path.insert(0, str(_ROOT))
    value = getattr(importlib.import_module(module), name, None)
    if not (inspect.isclass(value) or inspect.isfunction(value)) or value.__module__ != module:
        return None
    return inspect.getdoc(value)
