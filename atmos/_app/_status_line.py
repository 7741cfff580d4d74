"""Progress lines on stderr that a closing message never runs into.

A progress line is rewritten in place on a terminal (``\\r``, no newline until the end) and
printed whole otherwise. Either way a signal can land while a line is open: between a line and
its newline (``print`` writes them separately, and Python runs signal handlers between the
two), or at any time during an in-place line. Every progress line of the command line goes
through :func:`write_line` or :func:`write_progress`, and :func:`close_open_line` ends a line
left open, so that ``atmos render: interrupted`` starts a line of its own.
"""

from __future__ import annotations

import sys

__all__ = ["close_open_line", "write_line", "write_progress"]

# True from just before a write that may leave a line without its newline until it is ended.
_line_open = [False]


def _write(text: str, leaves_open: bool) -> None:
    _line_open[0] = True
    sys.stderr.write(text)
    sys.stderr.flush()
    _line_open[0] = leaves_open


def write_line(line: str) -> None:
    """Write ``line`` and its newline to stderr in one ``write``."""
    _write(line + "\n", False)


def write_progress(line: str, done: int, total: int, *, in_place: bool) -> None:
    """Report ``done`` of ``total`` with ``line``: on a terminal (``in_place``) by rewriting the
    current line every time (ended when ``done == total``), otherwise as a line of its own at
    every tenth of ``total`` and at the end."""
    last = done == total
    if in_place:
        _write("\r" + line + "\033[K" + ("\n" if last else ""), not last)
    elif last or done % max(1, total // 10) == 0:
        write_line(line)


def close_open_line() -> None:
    """End a progress line left open (by a terminal's in-place line, or a signal mid-write)."""
    if _line_open[0]:
        _line_open[0] = False
        sys.stderr.write("\n")
