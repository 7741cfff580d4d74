"""The sun from a time and a place on Earth.

:func:`solar_position` gives the sun's zenith and azimuth angles at a time and a place on
Earth with NREL's Solar Position Algorithm (Reda & Andreas 2004, through pvlib);
:func:`sun_direction_from_angles` turns them into a unit vector of a scene's planet-centred
frame, at the camera; :func:`sun_direction_at` does both. A scene file may give the sun
this way (``"sun": {"time": ..., "latitude": ..., "longitude": ...}``, a :class:`SunSpec`)
instead of a ``sun_direction``.

References
----------
Reda, I. & Andreas, A. (2004). Solar position algorithm for solar radiation applications.
*Solar Energy* 76(5), 577–589 (NREL/TP-560-34302).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from typing import Any

import numpy as np

from .._errors import SceneError

__all__ = [
    "solar_position",
    "sun_direction_from_angles",
    "sun_direction_at",
    "SunSpec",
    "ALTITUDE_RANGE_M",
]

#: Years a time may be in: pandas' nanosecond timestamps (which pvlib takes) span
#: 1677-09-21 to 2262-04-11; NREL's SPA itself is valid for −2000 to 6000.
MIN_YEAR, MAX_YEAR = 1678, 2261
#: Heights above sea level a place may have [m]: from the deepest ocean floor to 100 km (the
#: Kármán line; the time and place give the sun for a camera on or near the ground).
ALTITUDE_RANGE_M = (-11000.0, 100000.0)
_SUN_KEYS = ("time", "latitude", "longitude", "altitude", "north")


# -- time and place ------------------------------------------------------------------------


def _parse_time(time, field: str) -> _dt.datetime:
    """An aware datetime from an ISO-8601 string with a UTC offset or ``Z``, or an aware datetime."""
    if isinstance(time, str):
        try:
            parsed = _dt.datetime.fromisoformat(time.strip())
        except ValueError:
            raise SceneError(field, f"must be an ISO-8601 time such as '2024-06-21T12:30:00+02:00', got {time!r}") from None
    elif isinstance(time, _dt.datetime):
        parsed = time
    else:
        raise SceneError(field, f"must be an ISO-8601 string or a datetime, got {time!r}")
    if parsed.tzinfo is None or parsed.utcoffset() is None:
        raise SceneError(field, f"has no time zone: give a UTC offset (e.g. '+02:00' or 'Z'), got {time!r}")
    if not MIN_YEAR <= parsed.astimezone(_dt.UTC).year <= MAX_YEAR:
        raise SceneError(field, f"must be between the years {MIN_YEAR} and {MAX_YEAR}, got {time!r}")
    return parsed


def _number(value, field: str, lower: float | None = None, upper: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise SceneError(field, f"must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise SceneError(field, f"must be finite, got {value!r}")
    if lower is not None and not lower <= number <= upper:
        raise SceneError(field, f"must be in [{lower:g}, {upper:g}], got {number:g}")
    return number


def _place(latitude, longitude, altitude, prefix: str) -> tuple[float, float, float]:
    return (_number(latitude, f"{prefix}latitude", -90.0, 90.0),
            _number(longitude, f"{prefix}longitude", -180.0, 180.0),
            _number(altitude, f"{prefix}altitude", *ALTITUDE_RANGE_M))


def _solar_position(time: _dt.datetime, latitude: float, longitude: float, altitude: float) -> tuple[float, float]:
    # pvlib and pandas are imported here, not with atmos: they take a second to load.
    import pandas as pd
    import pvlib

    index = pd.DatetimeIndex([pd.Timestamp(time)])
    # delta_t=None: TT − UT from the date (pvlib's polynomial), not a fixed 67 s. The pressure
    # only enters the refraction, which is not used: fixed, rather than pvlib's barometric
    # formula of the altitude (complex above 44 km).
    position = pvlib.solarposition.get_solarposition(index, latitude, longitude, altitude=altitude,
                                                     pressure=101325.0, method="nrel_numpy", delta_t=None)
    return float(position["zenith"].iloc[0]), float(position["azimuth"].iloc[0])


def solar_position(time, latitude, longitude, altitude=0.0) -> tuple[float, float]:
    """The sun's geometric zenith and azimuth angles at a time and a place on Earth.

    NREL's Solar Position Algorithm (through :func:`pvlib.solarposition.get_solarposition`,
    ``method="nrel_numpy"``, ΔT from the date): about 0.0003° from 2000 BC to 6000 AD.

    Parameters
    ----------
    time
        An ISO-8601 string with a UTC offset or ``Z`` (``"2024-06-21T12:30:00+02:00"``), or
        an aware :class:`datetime.datetime`; years 1678 to 2261 (pandas' timestamps).
    latitude
        Geodetic latitude [°], in [−90, 90], north positive.
    longitude
        Longitude [°], in [−180, 180], east positive.
    altitude
        Height above sea level [m] (metres, as in GPS and EXIF), in [−11 000, 100 000]; it
        only moves the sun by parallax, less than 0.003°.

    Returns
    -------
    zenith_deg
        Angle between the local vertical and the sun [°], in [0, 180]: above 90 the sun is
        below the horizon (twilight or night).
    azimuth_deg
        Compass direction of the sun [°], in [0, 360), clockwise from north (east is 90).

    Raises
    ------
    SceneError
        A time without a UTC offset, or a latitude, longitude or altitude out of range.

    Notes
    -----
    The zenith is the *geometric* (topocentric, unrefracted) one, not the apparent one: the
    renderer's light travels in straight lines, so the straight line to the sun is what lights
    its atmosphere. Refraction would lift the sun by up to 0.57° at the horizon (0.02° at 40°
    elevation), so a rendered sunset comes a few minutes before the one seen.

    Examples
    --------
    Greenwich at solar noon on the June solstice (12:02 UTC: the equation of time is −2 min):

    >>> zenith, azimuth = solar_position("2024-06-20T12:02:00Z", 51.48, 0.0)
    >>> round(zenith, 1), round(azimuth)  # 51.48° − 23.44° (the declination), due south
    (28.0, 180)
    """
    time = _parse_time(time, "time")
    latitude, longitude, altitude = _place(latitude, longitude, altitude, "")
    return _solar_position(time, latitude, longitude, altitude)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _position(position, field: str) -> np.ndarray:
    from .._schema import is_real_array

    if not is_real_array(position) or np.shape(position) != (3,):
        raise SceneError(field, f"must be a list of 3 numbers, got {position!r}")
    array = np.asarray(position, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        raise SceneError(field, "must be finite")
    if not np.any(array != 0):
        raise SceneError(field, "must not be the planet's centre (it has no local up)")
    return array / np.max(np.abs(array))  # only the direction matters; never overflows


def _local_frame(position, north, *, position_field: str, north_field: str):
    """Unit east, north and up vectors at ``position`` (see :func:`sun_direction_from_angles`)."""
    up = _unit(_position(position, position_field))
    reference = np.array([0.0, 1.0, 0.0]) if north is None else _unit(_position(north, north_field))
    horizontal = reference - (reference @ up) * up
    if np.linalg.norm(horizontal) < 1e-6:
        if north is None:
            raise SceneError(north_field, f"is needed: {position_field} is on the scene's y axis, where "
                             "the default north (+y) is vertical; give a north direction")
        raise SceneError(north_field, f"must not be parallel to the local vertical at {position_field}")
    north_unit = _unit(horizontal)
    return np.cross(north_unit, up), north_unit, up


def sun_direction_from_angles(zenith_deg, azimuth_deg, *, position=(0.0, 0.0, 1.0), north=None) -> np.ndarray:
    """The unit direction towards the sun, in a scene's frame, from its horizontal angles.

    Parameters
    ----------
    zenith_deg
        Angle from the local vertical [°], in [0, 180].
    azimuth_deg
        Compass direction [°], clockwise from north (east is 90).
    position
        The camera's position [km] (planet-centred): its direction is the local up.
    north
        A direction [scene frame] whose horizontal part is north; default the scene's +y axis.

    Returns
    -------
    numpy.ndarray
        Shape (3,), float64, unit length: ``sin z (sin a·east + cos a·north) + cos z·up``,
        with up = position/|position|, north the horizontal part of ``north`` and
        east = north × up (a right-handed east, north, up frame).

    Raises
    ------
    SceneError
        ``position`` is the planet's centre or, without ``north``, lies on the y axis (north
        is undefined there: give one).

    Examples
    --------
    For a camera on the +z axis (atmos's ground scenes), x is east, y north and z up:

    >>> (sun_direction_from_angles(90, 90, position=[0, 0, 6360.002]).round(12) + 0.0).tolist()  # east, horizon
    [1.0, 0.0, 0.0]
    >>> (sun_direction_from_angles(45, 180, position=[0, 0, 6360.002]).round(3) + 0.0).tolist()  # south, 45° up
    [0.0, -0.707, 0.707]
    """
    zenith = math.radians(_number(zenith_deg, "zenith_deg", 0.0, 180.0))
    azimuth = math.radians(_number(azimuth_deg, "azimuth_deg"))
    east, north_unit, up = _local_frame(position, north, position_field="position", north_field="north")
    return _unit(math.sin(zenith) * (math.sin(azimuth) * east + math.cos(azimuth) * north_unit) + math.cos(zenith) * up)


def sun_direction_at(time, latitude, longitude, altitude=0.0, *, position=(0.0, 0.0, 1.0), north=None) -> np.ndarray:
    """The unit direction towards the sun, in a scene's frame, at a time and a place.

    :func:`solar_position`, then :func:`sun_direction_from_angles` (see both for the
    parameters). The camera stands at ``position`` on the scene's planet, which is taken to
    be at ``latitude``, ``longitude`` on Earth; the frame is only turned, so the sun may be
    below the horizon (twilight: the renderer lights the upper atmosphere).

    Examples
    --------
    Sunrise at the equator on the March equinox (06:07 UTC at longitude 0): due east, on the
    horizon, which is +x for a camera on the +z axis:

    >>> sun = sun_direction_at("2024-03-20T06:07:00Z", 0.0, 0.0, position=[0, 0, 6360.002])
    >>> (sun.round(2) + 0.0).tolist()
    [1.0, 0.0, 0.0]
    """
    zenith, azimuth = solar_position(time, latitude, longitude, altitude)
    return sun_direction_from_angles(zenith, azimuth, position=position, north=north)


@dataclasses.dataclass(frozen=True)
class SunSpec:
    """A scene's sun given by a time and a place (the scene file's ``"sun"`` object).

    Attributes
    ----------
    time
        An aware :class:`datetime.datetime` (an ISO-8601 string with a UTC offset or ``Z``
        is parsed); its offset is kept, so the file reads back as written.
    latitude, longitude
        Where on Earth the camera stands [°]: [−90, 90] north positive, [−180, 180] east positive.
    altitude
        Height above sea level [m] (metres, as in GPS; default 0), in [−11 000, 100 000].
    north
        Optional direction whose horizontal part is north at the camera [scene frame]; default
        the scene's +y axis (it must be given for a camera on the y axis).

    Examples
    --------
    >>> spec = SunSpec.from_dict({"time": "2024-06-21T05:00:00Z", "latitude": 48.85, "longitude": 2.35})
    >>> spec.to_dict()["time"]
    '2024-06-21T05:00:00+00:00'
    >>> (spec.direction([0, 0, 6360.002]).round(2) + 0.0).tolist()  # Paris, 7:00 on midsummer: east-north-east, low
    [0.89, 0.42, 0.16]
    """

    time: _dt.datetime
    latitude: float
    longitude: float
    altitude: float = 0.0
    north: tuple[float, float, float] | None = None
    field: dataclasses.InitVar[str] = "sun"

    def __post_init__(self, field: str):
        object.__setattr__(self, "time", _parse_time(self.time, f"{field}.time"))
        latitude, longitude, altitude = _place(self.latitude, self.longitude, self.altitude, f"{field}.")
        object.__setattr__(self, "latitude", latitude)
        object.__setattr__(self, "longitude", longitude)
        object.__setattr__(self, "altitude", altitude)
        if self.north is not None:
            _position(self.north, f"{field}.north")  # three finite numbers, not all zero
            object.__setattr__(self, "north", tuple(float(v) for v in np.asarray(self.north, dtype=np.float64)))

    @classmethod
    def from_dict(cls, data: Any, field: str = "sun") -> SunSpec:
        """From parsed JSON: ``time``, ``latitude``, ``longitude`` required; ``altitude``, ``north`` optional."""
        if not isinstance(data, dict):
            raise SceneError(field, f"must be an object with time, latitude and longitude, got {data!r}")
        unknown = sorted(set(data) - set(_SUN_KEYS))
        if unknown:
            raise SceneError(f"{field}.{unknown[0]}", f"is not a sun field (known: {', '.join(_SUN_KEYS)})")
        for key in ("time", "latitude", "longitude"):
            if key not in data:
                raise SceneError(f"{field}.{key}", "is required")
        return cls(data["time"], data["latitude"], data["longitude"], data.get("altitude", 0.0), data.get("north"),
                   field=field)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values (``north`` only when given)."""
        out: dict[str, Any] = {"time": self.time.isoformat(), "latitude": self.latitude, "longitude": self.longitude,
                               "altitude": self.altitude}
        if self.north is not None:
            out["north"] = list(self.north)
        return out

    def angles(self) -> tuple[float, float]:
        """:func:`solar_position` at this time and place: (zenith, azimuth) [°]."""
        return _solar_position(self.time, self.latitude, self.longitude, self.altitude)

    def direction(self, position, *, field: str = "sun") -> np.ndarray:
        """The unit sun direction for a camera at ``position`` [km] (see :func:`sun_direction_from_angles`)."""
        zenith, azimuth = self.angles()
        east, north, up = _local_frame(position, self.north, position_field="camera.position", north_field=f"{field}.north")
        z, a = math.radians(zenith), math.radians(azimuth)
        return _unit(math.sin(z) * (math.sin(a) * east + math.cos(a) * north) + math.cos(z) * up)
