"""The sun from a time and a place (atmos._sun), in scenes, its spectrum, and photo EXIF.

Solar positions are checked against closed forms of spherical astronomy fed by pvlib's
Spencer (1971) Fourier series for the declination and the equation of time (a different,
0.03°-accurate algorithm from NREL's SPA, which atmos uses), and against the worked example
of the SPA paper (Reda & Andreas 2004, table A5.1).
"""

from __future__ import annotations

import datetime as dt
import json
import math

import numpy as np
import OpenImageIO as oiio
import pandas as pd
import pvlib
import pytest
from conftest import fuzz_examples
from hypothesis import given, settings
from hypothesis import strategies as st

import atmos
from atmos import (
    PhotoMetadata,
    SceneError,
    apply_photo_metadata,
    photo_metadata,
    solar_position,
    solar_spectrum,
    sun_direction_at,
    sun_direction_from_angles,
)

GROUND = [0.0, 0.0, 6360.002]  # atmos's example ground camera: x east, y north, z up


def _spencer(time: str) -> tuple[float, float]:
    """Declination [°] and equation of time [min] from Spencer's series (independent of SPA),
    at the fractional day of the year (UTC)."""
    stamp = pd.Timestamp(time).tz_convert("UTC")
    day = stamp.day_of_year + (stamp.hour + stamp.minute / 60) / 24
    return math.degrees(float(pvlib.solarposition.declination_spencer71(day))), float(
        pvlib.solarposition.equation_of_time_spencer71(day))


# -- solar position ------------------------------------------------------------------------


@pytest.mark.parametrize("latitude", [40.0, 0.0, -35.0])
def test_equinox_noon_zenith_is_latitude_minus_declination(latitude):
    """At solar noon the zenith angle is |latitude − declination| and the sun is due south
    (north of the equator) or due north (south of it); fails if the time zone, latitude sign
    or azimuth convention is wrong."""
    # The March equinox of 2024 was at 03:06 UTC on the 20th (USNO); near it the declination
    # grows at sin ε · dλ/dt = 0.3978 × 0.9914°/day (the sun's March ecliptic-longitude rate).
    # Solar noon at longitude 0 is near 12:07 UTC (equation of time −7.5 min): scan around it.
    # (every 15 s: at the equator the zenith angle is first-order in the hour angle.)
    samples = [(solar_position(f"2024-03-20T12:{s // 60:02d}:{s % 60:02d}Z", latitude, 0.0), s)
               for s in range(4 * 60, 11 * 60, 15)]
    (zenith, azimuth), second = min(samples)
    days = (12 + second / 3600 - (3 + 6 / 60)) / 24
    declination = 0.3978 * 0.9914 * days
    assert zenith == pytest.approx(abs(latitude - declination), abs=0.01)
    if latitude > declination + 5:
        assert azimuth == pytest.approx(180.0, abs=1.0)
    elif latitude < declination - 5:
        assert min(azimuth, 360.0 - azimuth) < 1.0


@pytest.mark.parametrize("time", ["2024-06-21T12:00:00Z", "2024-12-21T15:00:00Z", "2025-02-10T03:30:00+05:30"])
def test_sun_is_at_the_zenith_of_the_subsolar_point(time):
    """At the subsolar point (latitude = declination, longitude from the UTC time and the
    equation of time) the zenith angle is 0; fails if the UTC offset or longitude sign is lost."""
    declination, equation_of_time = _spencer(time)
    utc = pd.Timestamp(time).tz_convert("UTC")
    hours = utc.hour + utc.minute / 60 + utc.second / 3600
    longitude = -15.0 * (hours - 12.0 + equation_of_time / 60.0)
    longitude = (longitude + 180.0) % 360.0 - 180.0
    zenith, _ = solar_position(time, declination, longitude)
    assert zenith < 0.3


def test_spa_paper_example_and_geometric_zenith():
    """The SPA paper's example (Golden, Colorado, 17 October 2003 12:30:30 −07:00): azimuth
    194.34024°; its zenith 50.11162° includes refraction, so the geometric zenith atmos uses
    is larger by the refraction at 40° elevation (~0.017°); fails if the apparent zenith is used."""
    zenith, azimuth = solar_position("2003-10-17T12:30:30-07:00", 39.742476, -105.1786, 1830.14)
    assert azimuth == pytest.approx(194.34024, abs=0.02)
    assert 0.008 < zenith - 50.11162 < 0.03


def test_aware_datetime_equals_iso_string():
    """An aware datetime and the same instant as a string give the same angles; fails if an
    offset is dropped on one path."""
    tz = dt.timezone(dt.timedelta(hours=-3))
    assert solar_position(dt.datetime(2024, 5, 1, 9, 0, tzinfo=tz), -23.5, -46.6) == pytest.approx(
        solar_position("2024-05-01T12:00:00Z", -23.5, -46.6))


@pytest.mark.parametrize(
    "args, field, words",
    [
        (("2024-06-21T12:00:00", 10, 10), "time", "give a UTC offset"),
        ((dt.datetime(2024, 6, 21, 12), 10, 10), "time", "give a UTC offset"),
        (("noon", 10, 10), "time", "ISO-8601"),
        ((12.0, 10, 10), "time", "ISO-8601"),
        (("1500-01-01T00:00:00Z", 10, 10), "time", "between the years"),
        (("2024-06-21T12:00:00Z", 91, 10), "latitude", "must be in [-90, 90]"),
        (("2024-06-21T12:00:00Z", 10, -181), "longitude", "must be in [-180, 180]"),
        (("2024-06-21T12:00:00Z", True, 10), "latitude", "must be a number"),
        (("2024-06-21T12:00:00Z", 10, 10, math.nan), "altitude", "finite"),
        (("2024-06-21T12:00:00Z", 10, 10, 2e5), "altitude", "must be in [-11000, 100000]"),
    ],
)
def test_solar_position_errors(args, field, words):
    """Bad times and places are SceneErrors naming the field and the rule; fails if one
    slips through to pvlib (a traceback or a silent UTC assumption)."""
    with pytest.raises(SceneError) as error:
        solar_position(*args)
    assert error.value.field == field
    assert words in error.value.rule


# -- the scene frame -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "zenith, azimuth, expected",
    [(90, 90, [1, 0, 0]), (90, 0, [0, 1, 0]), (90, 270, [-1, 0, 0]), (0, 123, [0, 0, 1]), (180, 0, [0, 0, -1]),
     (60, 180, [0, -math.sin(math.radians(60)), 0.5])],
)
def test_ground_camera_frame_is_east_north_up(zenith, azimuth, expected):
    """For a camera on the +z axis, x is east, y north and z up; fails if east and west or
    azimuth's sense (clockwise from north) are swapped."""
    assert sun_direction_from_angles(zenith, azimuth, position=GROUND) == pytest.approx(expected, abs=1e-12)


def test_frame_at_another_camera_position():
    """A camera on the +x axis has up +x, north +y and east north × up = −z; a given north
    replaces +y; fails if the frame is not built from the camera's position."""
    position = [6360.002, 0.0, 0.0]
    assert sun_direction_from_angles(0, 0, position=position) == pytest.approx([1, 0, 0], abs=1e-12)
    assert sun_direction_from_angles(90, 0, position=position) == pytest.approx([0, 1, 0], abs=1e-12)
    assert sun_direction_from_angles(90, 90, position=position) == pytest.approx([0, 0, -1], abs=1e-12)
    # North given as +z (with a vertical part, which is dropped): east is z × x = +y.
    assert sun_direction_from_angles(90, 90, position=position, north=[1, 0, 1]) == pytest.approx([0, 1, 0], abs=1e-12)


@settings(max_examples=fuzz_examples(50))
@given(st.floats(0, 180), st.floats(0, 360),
       st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3).filter(lambda p: np.hypot(p[0], p[2]) > 1e-2 * max(1.0, np.linalg.norm(p))))
def test_frame_keeps_the_zenith_angle(zenith, azimuth, position):
    """The direction is a unit vector at the zenith angle from the camera's up; fails if the
    frame is not orthonormal."""
    sun = sun_direction_from_angles(zenith, azimuth, position=position)
    up = np.asarray(position) / np.linalg.norm(position)
    assert np.linalg.norm(sun) == pytest.approx(1.0, abs=1e-12)
    assert sun @ up == pytest.approx(math.cos(math.radians(zenith)), abs=1e-9)


def test_equinox_sunrise_is_east_on_the_horizon_of_the_example_ground_camera():
    """Sunrise at the equator on the equinox is due east on the horizon: +x for atmos's
    example ground camera; fails if the time, place and frame do not compose."""
    camera = atmos.example_scene("ground", width=4, height=3).camera
    sun = sun_direction_at("2024-03-20T06:07:00Z", 0.0, 0.0, position=camera.position)
    assert sun == pytest.approx([1.0, 0.0, 0.0], abs=0.01)


def test_degenerate_frames_are_errors():
    """A camera at the centre, on the y axis without a north, or with a vertical north has no
    compass frame: clear errors, not NaN directions."""
    with pytest.raises(SceneError, match="planet's centre"):
        sun_direction_from_angles(10, 10, position=[0, 0, 0])
    with pytest.raises(SceneError, match="y axis") as error:
        sun_direction_from_angles(10, 10, position=[0, 6360.002, 0])
    assert error.value.field == "north"
    assert sun_direction_from_angles(90, 90, position=[0, 6360.002, 0], north=[0, 0, -1]) == pytest.approx([1, 0, 0])
    with pytest.raises(SceneError, match="parallel"):
        sun_direction_from_angles(10, 10, position=GROUND, north=[0, 0, 2])


# -- scenes --------------------------------------------------------------------------------

SUN = {"time": "2024-06-21T19:30:00+02:00", "latitude": 48.85, "longitude": 2.35, "altitude": 35.0}


def _scene_dict(**changes):
    scene = {"atmosphere": "earth", "camera": {"position": GROUND, "look_at": [0, 100, 6400], "up": [0, 0, 1],
                                               "width": 4, "height": 3}, "sun": SUN}
    scene.update(changes)
    return {k: v for k, v in scene.items() if v is not None}


def test_scene_sun_spec_gives_the_sun_direction_and_round_trips():
    """A scene's sun spec gives the direction of sun_direction_at at the camera and survives
    to_dict → JSON → from_dict unchanged; fails if the spec or its offset is lost."""
    scene = atmos.Scene.from_dict(_scene_dict())
    expected = sun_direction_at(SUN["time"], SUN["latitude"], SUN["longitude"], SUN["altitude"], position=GROUND)
    assert scene.sun_direction == pytest.approx(expected, abs=1e-12)
    assert scene.sun_direction[0] < -0.8  # 19:30 CEST in Paris: the sun is in the west
    data = scene.to_dict()
    assert data["sun"] == SUN and "sun_direction" not in data
    again = atmos.Scene.from_dict(json.loads(json.dumps(data)))
    assert again.sun == scene.sun and again.sun.time.utcoffset() == dt.timedelta(hours=2)
    assert again.sun_direction == pytest.approx(scene.sun_direction, abs=0)


def test_scene_sun_spec_travels_in_the_exr_header(tmp_path):
    """An EXR written with a sun-spec scene loads back with the same spec; fails if the
    header keeps only a direction, or cannot be read back."""
    scene = atmos.Scene.from_dict(_scene_dict())
    path = atmos.write_image(tmp_path / "sky.exr", np.zeros((3, 4, 3)), scene=scene)
    loaded = atmos.load_scene(path)
    assert loaded.sun == scene.sun
    assert loaded.sun_direction == pytest.approx(scene.sun_direction, abs=0)


def test_scene_replace_with_a_sun_spec():
    """replace derives the direction again for a new camera, and a new sun_direction drops the
    spec; fails if a stale direction or both are kept."""
    scene = atmos.Scene.from_dict(_scene_dict())
    moved = scene.replace(camera=atmos.Camera(position=[6360.002, 0, 0], look_at=[6400, 0, 100], up=[1, 0, 0],
                                              width=4, height=3))
    assert moved.sun_direction == pytest.approx(scene.sun.direction([1, 0, 0]), abs=1e-12)
    assert not np.allclose(moved.sun_direction, scene.sun_direction)
    assert scene.replace(view_steps=4).sun == scene.sun
    direct = scene.replace(sun_direction=[1, 0, 0])
    assert direct.sun is None and direct.to_dict()["sun_direction"] == [1.0, 0.0, 0.0]
    assert direct.replace(sun=SUN).sun_direction == pytest.approx(scene.sun_direction, abs=0)


def test_twilight_sun_below_the_horizon_is_allowed():
    """A sun below the horizon is a valid scene (twilight); fails if it is refused."""
    scene = atmos.Scene.from_dict(_scene_dict(sun={**SUN, "time": "2024-06-21T22:45:00+02:00"}))
    assert scene.sun_direction @ np.asarray(GROUND) < 0


@pytest.mark.parametrize(
    "changes, field, words",
    [
        ({"sun_direction": [1, 0, 0]}, "sun", "give either sun or sun_direction"),
        ({"sun": None}, "sun_direction", "is required"),
        ({"sun": {**SUN, "latitude": 91}}, "sun.latitude", "must be in [-90, 90]"),
        ({"sun": {**SUN, "longitude": "east"}}, "sun.longitude", "must be a number"),
        ({"sun": {**SUN, "time": "2024-06-21T19:30:00"}}, "sun.time", "give a UTC offset"),
        ({"sun": {k: v for k, v in SUN.items() if k != "time"}}, "sun.time", "is required"),
        ({"sun": {**SUN, "colour": "yellow"}}, "sun.colour", "is not a sun field"),
        ({"sun": "noon"}, "sun", "must be an object"),
        ({"sun": {**SUN, "north": [0, 0, 0]}}, "sun.north", "must not be"),
        ({"camera": {"position": [0, 6360.002, 0], "look_at": [0, 6400, 100], "up": [0, 1, 0]}}, "sun.north",
         "y axis"),
    ],
)
def test_scene_sun_errors(changes, field, words):
    """Bad sun specs are SceneErrors naming the field (``sun.latitude: must be in [-90, 90]``);
    fails if a message loses its field or rule."""
    data = _scene_dict(**changes)
    if changes.get("sun", "") is None:
        data.pop("sun", None)
    with pytest.raises(SceneError) as error:
        atmos.Scene.from_dict(data)
    assert error.value.field == field
    assert words in error.value.rule


# -- the solar spectrum --------------------------------------------------------------------


def test_solar_spectrum_matches_colour_astm_g173():
    """The default spectrum is ASTM G-173's extraterrestrial irradiance at 680, 550 and 440 nm
    over its value at 550 nm, as colour-science's table and its spectral distribution give;
    fails if the wavelengths, the normalisation or the table are wrong."""
    from colour.plotting.datasets.astm_g_173 import DATA_ASTMG173_ETR, SD_ASTMG173_ETR

    table = [DATA_ASTMG173_ETR[w] / DATA_ASTMG173_ETR[550.0] for w in (680.0, 550.0, 440.0)]
    assert solar_spectrum() == pytest.approx(table, rel=1e-12)
    # The published G173 values [W m⁻² nm⁻¹]: 1.494, 1.863, 1.830.
    assert solar_spectrum() == pytest.approx([1.494 / 1.863, 1.0, 1.830 / 1.863], rel=1e-3)
    wavelengths = [650.0, 570.0, 475.0]  # the oneil preset's
    from_sd = SD_ASTMG173_ETR[wavelengths] / SD_ASTMG173_ETR[570.0]
    assert solar_spectrum(wavelengths) == pytest.approx(from_sd, rel=1e-9)
    assert solar_spectrum(1000 * np.asarray(atmos.preset("earth_full").wavelengths)) == pytest.approx(table)


def test_solar_spectrum_band_mean_against_fine_quadrature():
    """A band's mean equals a 0.001 nm Riemann mean of the linear interpolant, and a tiny
    band gives the point value; fails if the band's ends or trapezoids are wrong."""
    from colour.plotting.datasets.astm_g_173 import DATA_ASTMG173_ETR

    nm = np.array(sorted(DATA_ASTMG173_ETR))
    values = np.array([DATA_ASTMG173_ETR[w] for w in nm])
    centres = np.array([680.3, 550.0, 440.7])

    def mean(centre, width):
        x = np.linspace(centre - width / 2, centre + width / 2, int(width * 1000) + 1)
        return np.interp(x, nm, values).mean()

    expected = np.array([mean(c, 20.0) for c in centres])
    assert solar_spectrum(centres, bandwidth_nm=20.0) == pytest.approx(expected / expected[1], rel=1e-5)
    assert solar_spectrum(centres, bandwidth_nm=1e-6) == pytest.approx(solar_spectrum(centres), rel=1e-6)


def test_solar_spectrum_as_sun_intensity_and_errors():
    """The documented use as sun_intensity gives a valid atmosphere; out-of-table wavelengths
    and negative bands are InputErrors naming the argument."""
    earth = atmos.preset("earth").replace(sun_intensity=20 * solar_spectrum())
    assert np.asarray(earth.sun_intensity)[1] == pytest.approx(20.0)
    for bad, field in [(([200.0, 550.0, 440.0],), "wavelengths_nm"), ((["red"],), "wavelengths_nm"),
                       (([],), "wavelengths_nm"), (([550.0],), "bandwidth_nm")]:
        kwargs = {"bandwidth_nm": -1.0} if field == "bandwidth_nm" else {}
        with pytest.raises(atmos.InputError) as error:
            solar_spectrum(*bad, **kwargs)
        assert error.value.field == field


# -- photo metadata ------------------------------------------------------------------------


def _photo(path, width=36, height=24, **attributes):
    """Write a small image whose header carries the given OpenImageIO attributes."""
    spec = oiio.ImageSpec(width, height, 3, oiio.UINT8)
    for name, value in attributes.items():
        name = name.replace("__", ":")
        if isinstance(value, tuple):
            spec.attribute(name, f"float[{len(value)}]", value)
        else:
            spec.attribute(name, value)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec), out.geterror()
    assert out.write_image(np.zeros((height, width, 3), np.uint8))
    assert out.close()
    return path


FULL_EXIF = dict(
    Exif__DateTimeOriginal="2024:06:21 19:30:00", Exif__OffsetTimeOriginal="+02:00",
    GPS__Latitude=(33.0, 51.0, 36.0), GPS__LatitudeRef="S", GPS__Longitude=(151.0, 12.0, 36.0),
    GPS__LongitudeRef="E", GPS__Altitude=12.5, Exif__FocalLength=6.0, Exif__FocalLengthIn35mmFilm=50,
)


@pytest.mark.parametrize("suffix", [".jpg", ".tif"])
def test_photo_metadata_reads_back_exif(tmp_path, suffix):
    """Time with its offset, GPS degrees–minutes–seconds with hemisphere, altitude and focal
    lengths read back from a JPEG and a TIFF, and a 3:2 image at 50 mm equivalent has the
    35 mm frame's vertical fov 2·atan(12/50); fails if an attribute name or sign is wrong."""
    info = photo_metadata(_photo(tmp_path / f"photo{suffix}", **FULL_EXIF))
    assert info.time == dt.datetime(2024, 6, 21, 17, 30, tzinfo=dt.UTC)
    assert info.time.utcoffset() == dt.timedelta(hours=2)
    assert info.latitude == pytest.approx(-(33 + 51 / 60 + 36 / 3600))
    assert info.longitude == pytest.approx(151 + 12 / 60 + 36 / 3600)
    assert info.altitude == pytest.approx(12.5)
    assert info.focal_length_mm == pytest.approx(6.0)
    assert info.focal_length_35mm == 50
    assert info.fov_deg == pytest.approx(math.degrees(2 * math.atan(12 / 50)))
    assert (info.width, info.height, info.notes) == (36, 24, ())


def test_photo_metadata_fov_uses_the_diagonal_for_other_aspect_ratios(tmp_path):
    """A 4:3 image's 35 mm equivalent spans the 43.27 mm diagonal, so its height is 0.6 of
    it; fails if the fov is taken from the 24 mm side regardless of shape."""
    info = photo_metadata(_photo(tmp_path / "phone.jpg", width=40, height=30, Exif__FocalLengthIn35mmFilm=26))
    side = 0.6 * math.hypot(36, 24)
    assert info.fov_deg == pytest.approx(math.degrees(2 * math.atan(side / 52)))
    assert info.time is None and info.latitude is None and info.focal_length_mm is None
    assert any(note.startswith("time:") for note in info.notes)


def test_photo_metadata_time_fallbacks(tmp_path):
    """Without OffsetTimeOriginal the GPS UTC stamps give the time; with neither, the time is
    None and a note says to give an offset; fails if a local time is taken as UTC."""
    gps = photo_metadata(_photo(tmp_path / "gps.jpg", Exif__DateTimeOriginal="2024:06:21 19:30:00",
                                GPS__DateStamp="2024:06:21", GPS__TimeStamp=(17.0, 30.0, 15.0)))
    assert gps.time == dt.datetime(2024, 6, 21, 17, 30, 15, tzinfo=dt.UTC)
    local = photo_metadata(_photo(tmp_path / "local.jpg", Exif__DateTimeOriginal="2024:06:21 19:30:00"))
    assert local.time is None
    assert any("UTC offset" in note for note in local.notes)
    west = photo_metadata(_photo(tmp_path / "west.jpg", GPS__Longitude=(70.0, 30.0, 0.0), GPS__LongitudeRef="W",
                                 GPS__Latitude=(95.0, 0.0, 0.0), GPS__LatitudeRef="N"))
    assert west.longitude == pytest.approx(-70.5)
    assert west.latitude is None and any("latitude" in note for note in west.notes)  # 95° is no latitude
    high = photo_metadata(_photo(tmp_path / "high.jpg", GPS__Altitude=4e5))
    assert high.altitude is None and any("altitude" in note for note in high.notes)  # not a place on Earth


def test_photo_metadata_missing_file(tmp_path):
    """A missing file is an ImageFileError naming it; fails if OpenImageIO's None leaks out."""
    with pytest.raises(atmos.ImageFileError, match="does not exist"):
        photo_metadata(tmp_path / "nothing.jpg")


def test_apply_photo_metadata_fills_only_what_is_missing(tmp_path):
    """The sun and fov come from the photo when the scene lacks them, the scene's own values
    win otherwise, the input is not changed, and the filled scene's sun is sun_direction_at
    at the photo's time and place; fails if the fill overrides or breaks the scene."""
    info = photo_metadata(_photo(tmp_path / "photo.jpg", **FULL_EXIF))
    bare = {"atmosphere": "earth", "camera": {"position": GROUND, "look_at": [0, 100, 6400], "up": [0, 0, 1],
                                              "width": 4, "height": 3}}
    filled = apply_photo_metadata(bare, info)
    assert "sun" not in bare and "fov_deg" not in bare["camera"]
    assert filled["camera"]["fov_deg"] == pytest.approx(info.fov_deg)
    scene = atmos.Scene.from_dict(filled)
    expected = sun_direction_at(info.time, info.latitude, info.longitude, info.altitude, position=GROUND)
    assert scene.sun_direction == pytest.approx(expected, abs=1e-12)
    assert scene.sun.time == info.time
    given_scene = {**bare, "sun_direction": [1, 0, 0], "camera": {**bare["camera"], "fov_deg": 30}}
    kept = apply_photo_metadata(given_scene, info)
    assert "sun" not in kept and kept["camera"]["fov_deg"] == 30
    no_time = PhotoMetadata(None, 1.0, 2.0, None, None, None, None, 4, 3)
    assert apply_photo_metadata(bare, no_time) == bare


def test_cli_fit_takes_the_sun_and_fov_of_a_photo_from_its_exif(tmp_path, capsys):
    """`atmos fit PHOTO.jpg --scene S.json` with a scene that gives neither sun nor fov fits
    with the sun from the photo's EXIF time and GPS position and the fov from its 35 mm
    focal length, and says so on stderr (a wrong wiring would fail on the missing sun)."""
    from atmos._app._cli import main

    photo = _photo(tmp_path / "sky.jpg", width=12, height=8, **FULL_EXIF)
    scene = {"atmosphere": "earth", "camera": {"position": [0, 0, 6360.002], "look_at": [0, 1000, 6360.002],
                                               "up": [0, 0, 1], "width": 12, "height": 8}}
    (tmp_path / "scene.json").write_text(json.dumps(scene))
    code = main(["fit", str(photo), "--scene", str(tmp_path / "scene.json"), "--free", "K_R", "--max-steps", "1",
                 "--quiet", "-o", str(tmp_path / "fitted.json")])
    err = capsys.readouterr().err
    assert code in (0, 1), err
    assert "the sun from its time and GPS position and the fov from its 35 mm focal length (EXIF)" in err
    assert (tmp_path / "fitted.json").is_file()
