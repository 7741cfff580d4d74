"""The literals of C++ and JavaScript engine files: a double written so that it reads back exactly,
and a small evaluator (on Python's :mod:`ast`) for the arithmetic, lists and calls that such files
spell their values with, with the bracket and comment handling it needs."""

from __future__ import annotations

import ast
import re
from collections.abc import Callable

from .._errors import ParameterError

__all__ = ["number_literal", "evaluate", "split_top_level", "balanced", "strip_comments"]


def number_literal(x: float) -> str:
    """A C++/JavaScript double literal that reads back as exactly ``x``.

    Examples
    --------
    >>> number_literal(0.1), number_literal(6360)
    ('0.1', '6360.0')
    """
    return repr(float(x))


_BINARY = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
           ast.Div: lambda a, b: a / b}
_UNARY = {ast.USub: lambda a: -a, ast.UAdd: lambda a: a}


def evaluate(expression: str, field: str, names: Callable[[str], object], functions: dict[str, Callable]):
    """The value of a Python-syntax arithmetic ``expression``: numbers, ``+ - * /``, lists,
    calls of ``functions`` and ``names`` (looked up by the callable; KeyError → unknown).
    Anything else raises ParameterError naming ``field``."""

    def value(node):
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float, bool)):
            return node.value
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            return _BINARY[type(node.op)](value(node.left), value(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
            return _UNARY[type(node.op)](value(node.operand))
        if isinstance(node, (ast.List, ast.Tuple)):
            return [value(item) for item in node.elts]
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in functions \
                and not node.keywords:
            return functions[node.func.id](*[value(arg) for arg in node.args])
        if isinstance(node, ast.Name):
            try:
                return names(node.id)
            except KeyError:
                raise ParameterError(field, f"uses {node.id!r}, which is not defined in the file") from None
        raise ParameterError(field, f"is not a literal, list or arithmetic expression: {ast.unparse(node)!r}")

    try:
        tree = ast.parse(expression.strip(), mode="eval")
    except (SyntaxError, ValueError):  # ValueError: NUL bytes, before Python 3.11.4
        raise ParameterError(field, f"cannot be read: {expression.strip()[:80]!r}") from None
    try:
        return value(tree.body)
    except (ZeroDivisionError, TypeError) as e:
        raise ParameterError(field, f"cannot be evaluated ({e}): {expression.strip()[:80]!r}") from None


def split_top_level(text: str, separator: str = ",") -> list[str]:
    """``text`` split at ``separator`` outside (), [] and {}."""
    parts, depth, start = [], 0, 0
    for i, char in enumerate(text):
        if char in "([{":
            depth += 1
        elif char in ")]}":
            depth -= 1
        elif char == separator and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [part for part in parts if part.strip()]


def balanced(text: str, open_at: int) -> tuple[str, int]:
    """The text inside the bracket opening at ``open_at`` and the index after its closing one."""
    depth = 0
    for i in range(open_at, len(text)):
        if text[i] in "([{":
            depth += 1
        elif text[i] in ")]}":
            depth -= 1
            if depth == 0:
                return text[open_at + 1:i], i + 1
    raise ParameterError("file", "has an unclosed bracket")


def strip_comments(text: str) -> str:
    """C++/JavaScript source without ``//`` and ``/* */`` comments."""
    return re.sub(r"//[^\n]*|/\*.*?\*/", " ", text, flags=re.DOTALL)
