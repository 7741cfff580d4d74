"""Exception types for bad input.

Every error that a user's input can cause is an :class:`InputError` naming the field and the
rule it broke, so the CLI can print one line and exit 2 instead of a traceback.
"""

from __future__ import annotations

__all__ = ["InputError", "ParameterError", "SceneError", "ImageFileError"]


class InputError(ValueError):
    """Bad user input: ``field`` names what was wrong, ``rule`` what it must be.

    The message is ``"FIELD: RULE"``, one line, as the command line prints it (exit code 2).

    Examples
    --------
    >>> import atmos
    >>> try:
    ...     atmos.Atmosphere(H_R=-1.0)
    ... except atmos.InputError as error:
    ...     print(error.field, "|", error.rule)
    H_R | must be >= 1e-06, got -1
    """

    def __init__(self, field: str, rule: str):
        self.field = field
        self.rule = rule
        super().__init__(f"{field}: {rule}")


class ParameterError(InputError):
    """An atmosphere parameter is unknown, has the wrong type or shape, or is out of bounds."""


class SceneError(InputError):
    """A camera, sun direction, step count or scene file is invalid."""


class ImageFileError(InputError):
    """An image cannot be read or written (missing, not an image, wrong size, bad path)."""
