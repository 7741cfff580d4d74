"""A griffe extension: ``#:`` comments above a module or class attribute are its docstring.

atmos documents its constants the Sphinx way, with ``#:`` comment lines just above the
assignment (``PROJECTIONS``, ``LOSSES``, ``NUISANCE_BOUNDS`` ...). griffe reads only a string
literal *after* an assignment, so without this extension those constants would show no
docstring on the API pages. An attribute with a string literal after it keeps that one.
Used by ``mkdocs.yml`` (the python handler's ``extensions``) and by ``tests/test_docs.py``, so
the test checks the docstrings the site shows.
"""

from __future__ import annotations

import ast
import re
from typing import Any

import griffe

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
            attr.docstring = griffe.Docstring(
                "\n".join(comment),
                lineno=index + 2,
                endlineno=attr.lineno - 1,
                parent=attr,
                parser=agent.docstring_parser,
                parser_options=agent.docstring_options,
            )
