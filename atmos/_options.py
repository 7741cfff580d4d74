"""Command-line option values shared by the command line and the batch manifests: argparse
types, and a manifest cell parsed as its option's argument would be.

A leaf module (it imports only :mod:`atmos._errors`), so that the ``atmos`` command's
parsers, its fit options and the manifests that take the same options can all use it.
"""

from __future__ import annotations

import argparse

from ._errors import InputError

__all__ = ["option_value", "positive_float"]


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0.

    Examples
    --------
    >>> positive_float("2.5")
    2.5
    """
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def option_value(action, text: str, field: str):
    """``text`` (a manifest cell) parsed as the command line's ``action`` parses its argument;
    :class:`atmos.InputError` naming ``field`` where it would refuse it (the fit and render
    manifests share this).

    Examples
    --------
    >>> import argparse
    >>> from atmos.internal import option_value, positive_float
    >>> action = argparse.ArgumentParser().add_argument("--exposure", type=positive_float)
    >>> option_value(action, "0.5", "exposure")
    0.5
    >>> option_value(action, "-1", "exposure")
    Traceback (most recent call last):
    atmos._errors.InputError: exposure: ...
    """
    if action.type is None:
        return text
    try:
        return action.type(text)
    except argparse.ArgumentTypeError as e:
        raise InputError(field, str(e)) from None
    except ValueError:
        what = {int: "a whole number", float: "a number"}.get(action.type, "a valid value")
        raise InputError(field, f"must be {what}, got {text!r}") from None
