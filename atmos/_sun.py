"""The sun from a time and a place, the solar spectrum, and a photo's time, place and lens.

:func:`solar_position` gives the sun's zenith and azimuth angles at a time and a place on
Earth with NREL's Solar Position Algorithm (Reda & Andreas 2004, through pvlib);
:func:`sun_direction_from_angles` turns them into a unit vector of a scene's planet-centred
frame, at the camera; :func:`sun_direction_at` does both. A scene file may give the sun
this way (``"sun": {"time": ..., "latitude": ..., "longitude": ...}``, a :class:`SunSpec`)
instead of a ``sun_direction``.

:func:`solar_spectrum` gives the sun's relative spectral irradiance at the RGB channels'
wavelengths, for ``sun_intensity``; :func:`photo_metadata` reads a photo's time, GPS
position and focal length from its EXIF header, and :func:`apply_photo_metadata` fills a
scene's missing sun and field of view from them.

References
----------
Reda, I. & Andreas, A. (2004). Solar position algorithm for solar radiation applications.
*Solar Energy* 76(5), 577–589 (NREL/TP-560-34302).

ASTM G173-03 (2003). Standard tables for reference solar spectral irradiances: direct
normal and hemispherical on 37° tilted surface (the extraterrestrial column, from
Gueymard's 2002 compilation).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import functools
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ._errors import InputError, SceneError

__all__ = [
    "solar_position",
    "sun_direction_from_angles",
    "sun_direction_at",
    "SunSpec",
    "solar_spectrum",
    "SOLAR_SPECTRUM_RANGE_NM",
    "ALTITUDE_RANGE_M",
    "PhotoMetadata",
    "photo_metadata",
    "apply_photo_metadata",
]

#: Years a time may be in: pandas' nanosecond timestamps (which pvlib takes) span
#: 1677-09-21 to 2262-04-11; NREL's SPA itself is valid for −2000 to 6000.
MIN_YEAR, MAX_YEAR = 1678, 2261
#: Heights above sea level a place may have [m]: from the deepest ocean floor to 100 km (the
#: Kármán line; the time and place give the sun for a camera on or near the ground).
ALTITUDE_RANGE_M = (-11000.0, 100000.0)
_SUN_KEYS = ("time", "latitude", "longitude", "altitude", "north")
#: The width and height of a 35 mm film frame [mm]; a "35 mm equivalent" focal length gives
#: the field of view across the frame's diagonal.
_FILM_35MM = (36.0, 24.0)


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
    from ._schema import is_real_array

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


# -- the solar spectrum ---------------------------------------------------------------------

#: The wavelengths [nm] that :func:`solar_spectrum` covers (the ASTM G-173 table's).
SOLAR_SPECTRUM_RANGE_NM = (280.0, 4000.0)


@functools.lru_cache(maxsize=1)
def _etr_table() -> tuple[np.ndarray, np.ndarray]:
    # colour keeps ASTM G-173 with its plotting data; importing it loads matplotlib (~1 s),
    # so only on first use.
    from colour.plotting.datasets.astm_g_173 import DATA_ASTMG173_ETR

    wavelengths = np.array(sorted(DATA_ASTMG173_ETR), dtype=np.float64)
    return wavelengths, np.array([DATA_ASTMG173_ETR[w] for w in wavelengths], dtype=np.float64)


def _default_wavelengths_nm() -> tuple[float, ...]:
    from ._schema import parameter

    return tuple(1000.0 * w for w in parameter("wavelengths").default)


def solar_spectrum(wavelengths_nm=None, *, bandwidth_nm: float = 0.0) -> np.ndarray:
    """The sun's spectral irradiance above the atmosphere at the RGB channels' wavelengths,
    relative to the middle (green) channel.

    From the extraterrestrial (ETR) column of ASTM G173-03 (Gueymard 2002), as colour-science
    ships it (``colour.plotting.datasets.astm_g_173``): 0.5 nm steps below 400 nm, 1 nm to
    1700 nm, linearly interpolated between. The sun above the atmosphere is what the renderer
    needs: its atmosphere reddens the light itself.

    Parameters
    ----------
    wavelengths_nm
        The channels' wavelengths [nm], in [280, 4000]; default 680, 550, 440 nm, the
        ``wavelengths`` of the ``earth`` and ``earth_full`` presets (``oneil`` uses 650,
        570, 475: pass ``1000 * atmosphere.wavelengths``).
    bandwidth_nm
        Average over a band this wide [nm] around each wavelength (≥ 0; 0, the default,
        reads the spectrum at the wavelength, as the renderer's channels are monochromatic).
        The spectrum has Fraunhofer lines: at 440 nm, the mean over ±10 nm is 2 % below the
        value at 440 nm.

    Returns
    -------
    numpy.ndarray
        Shape (n,), float64, the middle channel (index n // 2) equal to 1. At the default
        wavelengths: about [0.802, 1, 0.982].

    Examples
    --------
    >>> solar_spectrum().round(3).tolist()
    [0.802, 1.0, 0.982]

    As the sun's colour, at the default intensity of 20:

    >>> import atmos
    >>> earth = atmos.preset("earth").replace(sun_intensity=20 * solar_spectrum())
    >>> np.asarray(earth.sun_intensity).round(2).tolist()
    [16.04, 20.0, 19.65]
    """
    from ._schema import is_real_array

    if wavelengths_nm is None:
        wavelengths_nm = _default_wavelengths_nm()
    if not is_real_array(wavelengths_nm) or np.ndim(wavelengths_nm) != 1 or np.size(wavelengths_nm) == 0:
        raise InputError("wavelengths_nm", f"must be a list of wavelengths [nm], got {wavelengths_nm!r}")
    wavelengths = np.asarray(wavelengths_nm, dtype=np.float64)
    low, high = SOLAR_SPECTRUM_RANGE_NM
    bandwidth = _number(bandwidth_nm, "bandwidth_nm")
    if bandwidth < 0:
        raise InputError("bandwidth_nm", f"must be >= 0, got {bandwidth:g}")
    if not np.all(np.isfinite(wavelengths)) or np.any(wavelengths - bandwidth / 2 < low) or \
            np.any(wavelengths + bandwidth / 2 > high):
        raise InputError("wavelengths_nm", f"must lie within the solar table's {low:g}–{high:g} nm "
                         f"(with the band), got {wavelengths.tolist()}")
    table_nm, irradiance = _etr_table()
    if bandwidth == 0:
        values = np.interp(wavelengths, table_nm, irradiance)
    else:
        values = np.empty_like(wavelengths)
        for i, centre in enumerate(wavelengths):
            # The band's mean of the linear interpolant: trapezoids on the table's nodes
            # inside the band plus its two ends.
            a, b = centre - bandwidth / 2, centre + bandwidth / 2
            inside = (table_nm > a) & (table_nm < b)
            x = np.concatenate([[a], table_nm[inside], [b]])
            y = np.interp(x, table_nm, irradiance)
            values[i] = np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)) / bandwidth
    return values / values[wavelengths.size // 2]


# -- photo metadata -----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PhotoMetadata:
    """What a photo's EXIF header says about when, where and how it was taken.

    Attributes
    ----------
    time
        When it was taken, aware: ``Exif:DateTimeOriginal`` with ``Exif:OffsetTimeOriginal``,
        else the GPS UTC date and time stamps; ``None`` when neither is there (see ``notes``).
    latitude, longitude
        GPS position [°] (north, east positive), or ``None``.
    altitude
        GPS height above sea level [m], or ``None``.
    focal_length_mm
        The lens's focal length [mm], or ``None``.
    focal_length_35mm
        The 35 mm film equivalent focal length [mm], or ``None``.
    fov_deg
        Vertical field of view [°] across the stored pixel rows, from the 35 mm equivalent
        (which spans the 43.3 mm diagonal of a 36 × 24 mm frame), or ``None``.
    width, height
        Image size [pixels], as stored (before any EXIF orientation).
    notes
        Why a field is ``None`` or was guessed, one sentence each.
    """

    time: _dt.datetime | None
    latitude: float | None
    longitude: float | None
    altitude: float | None
    focal_length_mm: float | None
    focal_length_35mm: float | None
    fov_deg: float | None
    width: int
    height: int
    notes: tuple[str, ...] = ()


def _attribute(spec, name: str):
    value = spec.getattribute(name)
    if isinstance(value, str):
        value = value.strip()
        return value or None
    return value


def _exif_offset(text: str | None) -> _dt.timezone | None:
    match = re.fullmatch(r"([+-])(\d{2}):(\d{2})", text or "")
    if not match:
        return None
    sign = 1 if match.group(1) == "+" else -1
    offset = _dt.timedelta(hours=int(match.group(2)), minutes=int(match.group(3)))
    return _dt.timezone(sign * offset) if offset < _dt.timedelta(hours=24) else None


def _exif_time(text: str | None) -> _dt.datetime | None:
    try:
        return _dt.datetime.strptime(text or "", "%Y:%m:%d %H:%M:%S")
    except ValueError:
        return None


def _photo_time(spec, notes: list[str]) -> _dt.datetime | None:
    local = _exif_time(_attribute(spec, "Exif:DateTimeOriginal"))
    offset = _exif_offset(_attribute(spec, "Exif:OffsetTimeOriginal"))
    if local is not None and offset is not None:
        return local.replace(tzinfo=offset)
    # GPS receivers stamp UTC (EXIF's GPSDateStamp and GPSTimeStamp: hours, minutes, seconds).
    date, clock = _attribute(spec, "GPS:DateStamp"), spec.getattribute("GPS:TimeStamp")
    try:
        day = _dt.datetime.strptime(date or "", "%Y:%m:%d")
        hours, minutes, seconds = (float(v) for v in clock)
        if all(math.isfinite(v) for v in (hours, minutes, seconds)):
            return (day.replace(tzinfo=_dt.UTC)
                    + _dt.timedelta(hours=hours, minutes=minutes, seconds=seconds))
    except (ValueError, TypeError, OverflowError):
        pass
    if local is not None:
        notes.append("time: Exif:DateTimeOriginal has no UTC offset (no Exif:OffsetTimeOriginal or GPS time "
                     "stamp): give the time with its offset")
    else:
        notes.append("time: the photo has no Exif:DateTimeOriginal or GPS time stamp")
    return None


def _degrees(spec, name: str, negative_ref: str, notes: list[str], bound: float) -> float | None:
    value, ref = spec.getattribute(f"GPS:{name}"), _attribute(spec, f"GPS:{name}Ref")
    if value is None:
        notes.append(f"{name.lower()}: the photo has no GPS:{name}")
        return None
    try:
        parts = [float(v) for v in np.atleast_1d(value)]
        degrees = sum(v / 60.0**i for i, v in enumerate(parts[:3]))  # degrees, minutes, seconds
    except (TypeError, ValueError):
        degrees = math.nan
    if ref is not None and ref.upper().startswith(negative_ref):
        degrees = -degrees
    if not (math.isfinite(degrees) and abs(degrees) <= bound):
        notes.append(f"{name.lower()}: GPS:{name} {value!r} is not a valid angle")
        return None
    return degrees


def _positive(spec, name: str) -> float | None:
    value = spec.getattribute(name)
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) and value > 0 else None


def photo_metadata(path: str | os.PathLike) -> PhotoMetadata:
    """Read when, where and with what lens a photo was taken, from its EXIF header.

    Read with OpenImageIO (``ImageInput.spec()`` attributes ``Exif:DateTimeOriginal``,
    ``Exif:OffsetTimeOriginal``, ``Exif:FocalLength``, ``Exif:FocalLengthIn35mmFilm``,
    ``GPS:Latitude`` …); the pixels are not decoded. Missing or malformed fields become
    ``None`` with a note, never an error.

    Parameters
    ----------
    path
        An image file OpenImageIO reads (JPEG, TIFF, …).

    Returns
    -------
    PhotoMetadata

    Raises
    ------
    ImageFileError
        The file does not exist or is not an image.
    """
    from ._image import _open_image

    path = Path(path)
    image = _open_image(path, str(path))
    try:
        spec = image.spec()
        notes: list[str] = []
        time = _photo_time(spec, notes)
        latitude = _degrees(spec, "Latitude", "S", notes, 90.0)
        longitude = _degrees(spec, "Longitude", "W", notes, 180.0)
        altitude = spec.getattribute("GPS:Altitude")
        try:
            altitude = float(altitude) if altitude is not None else None
        except (TypeError, ValueError):
            altitude = None
        if altitude is not None and spec.getattribute("GPS:AltitudeRef") == 1:  # 1: below sea level
            altitude = -altitude
        if altitude is not None and not ALTITUDE_RANGE_M[0] <= altitude <= ALTITUDE_RANGE_M[1]:
            notes.append(f"altitude: GPS:Altitude {altitude:g} m is outside [{ALTITUDE_RANGE_M[0]:g}, "
                         f"{ALTITUDE_RANGE_M[1]:g}] m")
            altitude = None
        focal = _positive(spec, "Exif:FocalLength")
        focal_35 = _positive(spec, "Exif:FocalLengthIn35mmFilm")
        fov = None
        if focal_35 is not None:
            # The equivalent focal length spans the 35 mm frame's diagonal: the image's
            # height is its share of that diagonal.
            diagonal = math.hypot(*_FILM_35MM)
            side = diagonal * spec.height / math.hypot(spec.width, spec.height)
            fov = math.degrees(2.0 * math.atan(side / (2.0 * focal_35)))
        else:
            notes.append("fov_deg: the photo has no Exif:FocalLengthIn35mmFilm (the sensor size is not read)")
        return PhotoMetadata(time=time, latitude=latitude, longitude=longitude, altitude=altitude,
                             focal_length_mm=focal, focal_length_35mm=focal_35, fov_deg=fov,
                             width=spec.width, height=spec.height, notes=tuple(notes))
    finally:
        image.close()


def apply_photo_metadata(scene: dict, info: PhotoMetadata) -> dict:
    """A copy of a scene dict with its missing sun and camera field of view taken from a photo.

    ``sun`` is filled (from ``info``'s time, latitude, longitude and altitude) only when the
    scene has neither ``sun`` nor ``sun_direction`` and the photo has all of time, latitude
    and longitude; ``camera.fov_deg`` only when the camera has none and the photo gives one.
    What the scene already says wins; ``scene`` itself is not changed.

    Examples
    --------
    >>> import datetime as dt
    >>> info = PhotoMetadata(dt.datetime(2024, 6, 21, 7, tzinfo=dt.timezone.utc), 48.85, 2.35, 35.0,
    ...                      4.2, 26.0, 46.8, 4032, 3024)
    >>> filled = apply_photo_metadata({"atmosphere": "earth", "camera": {"position": [0, 0, 6360.002]}}, info)
    >>> filled["sun"], filled["camera"]["fov_deg"]
    ({'time': '2024-06-21T07:00:00+00:00', 'latitude': 48.85, 'longitude': 2.35, 'altitude': 35.0}, 46.8)
    """
    if not isinstance(scene, dict):
        raise SceneError("scene", "must be a JSON object")
    if not isinstance(info, PhotoMetadata):
        raise InputError("info", f"must be a PhotoMetadata (from photo_metadata), got {type(info).__name__}")
    out = dict(scene)
    if "sun" not in out and "sun_direction" not in out and None not in (info.time, info.latitude, info.longitude):
        out["sun"] = {"time": info.time.isoformat(), "latitude": info.latitude, "longitude": info.longitude,
                      "altitude": 0.0 if info.altitude is None else info.altitude}
    camera = out.get("camera")
    if isinstance(camera, dict) and "fov_deg" not in camera and info.fov_deg is not None:
        out["camera"] = {**camera, "fov_deg": info.fov_deg}
    return out

