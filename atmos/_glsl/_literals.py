"""GLSL text: float literals that read back exactly, and the ASCII that WebGL accepts."""

from __future__ import annotations

import numpy as np

# GLSL sources are kept to ASCII (WebGL implementations have rejected anything else, even in
# comments): the schema's units and descriptions are transliterated.
_ASCII = {
    "⁻¹": "^-1", "⁻": "^-", "¹": "1", "²": "^2", "³": "^3", "⁴": "^4", "µ": "u", "·": "*",
    "–": "-", "—": "-", "−": "-", "×": "x", "λ": "lambda", "β": "beta", "π": "pi", "ρ": "rho",
    "τ": "tau", "∞": "inf", "≥": ">=", "≤": "<=", "→": "->", "’": "'", "α": "alpha", "∝": "~", "Å": "A",
    "ö": "o",
}


def _ascii(text: str) -> str:
    for old, new in _ASCII.items():
        text = text.replace(old, new)
    return text.encode("ascii", "replace").decode("ascii")


def float_literal(value: float) -> str:
    """The shortest GLSL float literal that reads back as ``float32(value)``.

    Examples
    --------
    >>> float_literal(6360), float_literal(0.1), float_literal(9.872713256462135e-05)
    ('6360.0', '0.1', '9.8727134e-05')
    """
    x = np.float32(value)
    if not np.isfinite(x):
        raise ValueError(f"cannot write {value!r} as a GLSL float")
    if x == 0:
        return "0.0"
    if 1e-3 <= abs(x) < 1e7:
        return np.format_float_positional(x, unique=True, trim="0")
    return np.format_float_scientific(x, unique=True, trim="0")
