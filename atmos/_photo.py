"""A photo's time, place and lens from its EXIF header, and a scene's missing sun and field of
view filled from them.

:func:`photo_metadata` reads a photo's time, GPS position and focal length from its EXIF
header (through OpenImageIO); :func:`apply_photo_metadata` fills a scene's missing ``sun`` (a
time and a place, :class:`atmos.SunSpec`) and ``camera.fov_deg`` from them.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import os
import re
from pathlib import Path

import numpy as np

from ._errors import InputError, SceneError
from ._image_file import open_image
from ._sun import ALTITUDE_RANGE_M

__all__ = ["PhotoMetadata", "apply_photo_metadata", "photo_metadata"]

#: The width and height of a 35 mm film frame [mm]; a "35 mm equivalent" focal length gives
#: the field of view across the frame's diagonal.
_FILM_35MM = (36.0, 24.0)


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

    Examples
    --------
    A 6 × 4 JPEG whose header says when it was taken and its lens (50 mm in 35 mm terms: a
    vertical field of view of 2 atan(12/50) across a 3 : 2 frame), but not where:

    >>> import os, tempfile
    >>> import numpy as np, OpenImageIO as oiio
    >>> path = os.path.join(tempfile.mkdtemp(), "photo.jpg")
    >>> spec = oiio.ImageSpec(6, 4, 3, "uint8")
    >>> spec.attribute("Exif:DateTimeOriginal", "2024:06:21 12:30:00")
    >>> spec.attribute("Exif:OffsetTimeOriginal", "+02:00")
    >>> spec.attribute("Exif:FocalLengthIn35mmFilm", 50)
    >>> out = oiio.ImageOutput.create(path)
    >>> out.open(path, spec) and out.write_image(np.zeros((4, 6, 3), np.uint8)) and out.close()
    True
    >>> info = photo_metadata(path)
    >>> info.time.isoformat(), round(info.fov_deg, 1), (info.width, info.height)
    ('2024-06-21T12:30:00+02:00', 27.0, (6, 4))
    >>> info.latitude is None, info.notes[0]
    (True, 'latitude: the photo has no GPS:Latitude')
    """
    path = Path(path)
    image = open_image(path, str(path))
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
