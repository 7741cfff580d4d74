"""Progress lines on stderr that a closing message never runs into.

A progress line is rewritten in place on a terminal (``\\r``, no newline until the end) and
printed whole otherwise. Either way a signal can land while a line is open: between a line and
its newline (``print`` writes them separately, and Python runs signal handlers between the
two), or at any time during an in-place line. :func:`close_open_line` ends such a line, so that
``atmos render: interrupted`` starts a line of its own.
"""

from __future__ import annotations

import sys

__all__ = ["close_open_line", "write_progress"]

# True from just before a write that may leave a line without its newline until it is ended.
_line_open = [False]


def write_progress(line: str, *, in_place: bool, last: bool) -> None:
    """Write one progress ``line`` to stderr in one ``write``: rewriting the current line
    (``in_place``, a terminal; the line is ended only when ``last``) or as a line of its own."""
    _line_open[0] = True
    if in_place:
        sys.stderr.write("\r" + line + "\033[K" + ("\n" if last else ""))
    else:
        sys.stderr.write(line + "\n")
    sys.stderr.flush()
    _line_open[0] = in_place and not last


def close_open_line() -> None:
    """End a progress line left open (by a terminal's in-place line, or a signal mid-write)."""
    if _line_open[0]:
        _line_open[0] = False
        sys.stderr.write("\n")
