"""Exports of an atmosphere to the engines people ship with, and imports back.

``_units`` converts between the schema and the physical coefficients engines take (once, for
all of them); each engine has its own module that writes and reads its format, and defines
``NAME``, ``SUFFIX``, ``DESCRIPTION``, ``KEEPS``, ``LOSES``, ``export(atmosphere) -> str`` and
(where the format can be read back) ``parse(text) -> PhysicalAtmosphere``. :data:`ENGINES`
is the registry the command line (``atmos export --target``, ``atmos import --from``) and
:func:`export_engine` / :func:`import_engine` use.

Examples
--------
>>> from atmos import preset
>>> text = export_engine(preset("earth_full"), "unreal")
>>> back = import_engine("unreal", text)
>>> float(back.H_M), float(back.g)
(1.2, 0.8)
"""

from __future__ import annotations

from types import ModuleType

from .._errors import InputError
from .._rgb import rgb_atmosphere
from . import _bruneton, _three, _unity, _unreal
from ._units import (
    CARRIED,
    PhysicalAtmosphere,
    atmosphere_from_physical,
    atmosphere_with_carried,
    carried_parameters,
    parse_carried,
    parse_carried_values,
    physical_atmosphere,
    rayleigh_constant,
)

__all__ = ["CARRIED", "PhysicalAtmosphere", "atmosphere_from_physical", "carried_parameters", "parse_carried",
           "physical_atmosphere", "rayleigh_constant", "ENGINES", "IMPORTABLE", "engine", "export_engine",
           "import_engine"]

#: Engine name → its module (see the package docstring), in the order help texts list them.
ENGINES: dict[str, ModuleType] = {module.NAME: module for module in (_unreal, _unity, _bruneton, _three)}


def _importable() -> tuple[str, ...]:
    return tuple(name for name, module in ENGINES.items() if hasattr(module, "parse"))


#: The engines whose files :func:`import_engine` reads.
IMPORTABLE: tuple[str, ...] = _importable()


def engine(name: str, field: str = "engine", importing: bool = False) -> ModuleType:
    """The module of engine ``name``; :class:`atmos.InputError` on ``field`` if there is none
    (or, when ``importing``, if its format cannot be read back)."""
    names = _importable() if importing else tuple(ENGINES)
    if name not in names:
        raise InputError(field, f"unknown engine {name!r} (known: {', '.join(names)})")
    return ENGINES[name]


def export_engine(atmosphere, name: str) -> str:
    """The text of ``atmosphere`` in engine ``name``'s format (a script or source file).

    Parameters
    ----------
    atmosphere
        An :class:`atmos.Atmosphere` (lengths in km). The engines take three channels: a
        spectral atmosphere is exported as :func:`atmos.rgb_atmosphere` makes it (sampled at
        680, 550, 440 nm), and that is what :func:`import_engine` gives back.
    name
        A key of :data:`ENGINES`: ``"unreal"``, ``"unity-hdrp"``, ...

    Returns
    -------
    str
        The file text, headed by a comment that says what the engine cannot represent and
        an ``atmos: {...}`` line holding what it does not keep.
    """
    return engine(name).export(rgb_atmosphere(atmosphere))


def import_engine(name: str, text: str):
    """The :class:`atmos.Atmosphere` of engine ``name``'s file ``text``.

    The engine's values give the coefficients; the ``atmos: {...}`` line, where there is one
    (every export has it), gives back what the engine does not hold (wavelengths,
    sun_intensity, surface_color, and what the export could not write exactly), so that
    ``import_engine(name, export_engine(a, name))`` is ``a`` to float rounding. Without it
    (a file the engine wrote), those take the schema defaults.

    Raises
    ------
    atmos.InputError
        An unknown engine, or text the engine's reader rejects (naming the engine's
        property), or values outside the schema's bounds (naming the schema key).
    """
    module = engine(name, importing=True)
    return atmosphere_with_carried(module.parse(text), parse_carried_values(text))


def read_engine_file(path, field: str = "file") -> str:
    """The text of an engine file at ``path`` (UTF-8, at most :data:`atmos._files.MAX_JSON_BYTES`);
    :class:`atmos.InputError` naming ``field`` if it cannot be read."""
    from .._files import read_text

    return read_text(path, field, "an engine file")


__all__ += ["read_engine_file"]
