"""The sun: its position from a time and a place (:mod:`._position`), its spectrum
(:mod:`._spectrum`). A photo's EXIF time and place are read by :mod:`atmos._photo`."""

from ._position import ALTITUDE_RANGE_M, SunSpec, solar_position, sun_direction_at, sun_direction_from_angles
from ._spectrum import SOLAR_SPECTRUM_RANGE_NM, solar_spectrum

__all__ = [
    "ALTITUDE_RANGE_M",
    "SOLAR_SPECTRUM_RANGE_NM",
    "SunSpec",
    "solar_position",
    "solar_spectrum",
    "sun_direction_at",
    "sun_direction_from_angles",
]
