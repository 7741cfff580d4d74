"""Exports of an atmosphere to the engines people ship with, and imports back.

``_units`` converts between the schema and the physical coefficients engines take (once, for
all of them); each engine has its own module that writes and reads its format.
"""

from ._units import (
    CARRIED,
    PhysicalAtmosphere,
    atmosphere_from_physical,
    carried_parameters,
    parse_carried,
    physical_atmosphere,
    rayleigh_constant,
)

__all__ = ["CARRIED", "PhysicalAtmosphere", "atmosphere_from_physical", "carried_parameters", "parse_carried",
           "physical_atmosphere", "rayleigh_constant"]
