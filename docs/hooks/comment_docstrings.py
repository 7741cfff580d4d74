"""A griffe extension: ``#:`` comments above a module or class attribute are its docstring.

atmos documents its constants the Sphinx way, with ``#:`` comment lines just above the
assignment (``PROJECTIONS``, ``LOSSES``, ``NUISANCE_BOUNDS`` ...). griffe reads only a string
literal *after* an assignment, so without this extension those constants would show no
docstring on the API pages. An attribute with a string literal after it keeps that one.

One more case, for classes built at import: a module attribute assigned a call's result
(``Atmosphere = _make_atmosphere_class()``), with neither docstring nor comment, that holds at
runtime a class made in that module is replaced by that class as griffe inspects it: its
runtime docstring (what ``help()`` shows; ``Atmosphere``'s lists the schema's fields) and its
methods. This imports that module.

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
            attr.docstring = griffe.Docstring(
                "\n".join(comment),
                lineno=index + 2,
                endlineno=attr.lineno - 1,
                parent=attr,
                parser=agent.docstring_parser,
                parser_options=agent.docstring_options,
            )
        elif isinstance(getattr(node, "value", None), ast.Call) and attr.parent.is_module:
            built = _class_built_at_import(attr.parent.path, attr.name, agent)
            if built is not None:
                attr.parent.set_member(attr.name, built)


def _class_built_at_import(module: str, name: str, agent: Any) -> griffe.Class | None:
    """Class ``module.name`` as griffe inspects it at runtime, if that module made it."""
    if str(_ROOT) not in sys.path:  # this checkout's package, not another installed copy
        sys.path.insert(0, str(_ROOT))
    value = getattr(importlib.import_module(module), name, None)
    if not inspect.isclass(value) or value.__module__ != module:
        return None
    inspected = griffe.inspect(
        module, docstring_parser=agent.docstring_parser, docstring_options=agent.docstring_options
    )
    built = inspected[name]
    if built.docstring is not None and agent.docstring_parser is not None:
        # A generated constructor takes ``**fields``: the documented parameters are the keyword
        # names it accepts, which griffe would report as missing from the signature. Parsed
        # here without that check and kept (``parsed`` is a cached property): mkdocstrings
        # resets a docstring's parser options before rendering it, but not its parsed sections.
        options = {**(agent.docstring_options or {}), "warn_unknown_params": False}
        built.docstring.__dict__["parsed"] = built.docstring.parse(agent.docstring_parser, **options)
    return built
