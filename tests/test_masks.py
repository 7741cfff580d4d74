"""Automatic masks (fitting._masks.auto_mask) against hand-made geometry: a planted clipped
patch, a sun at a known pixel, the horizon dip of a camera above a sphere, a fisheye's circle;
and the report's mask panel (fitting._report.write_report)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import atmos
from atmos.internal import encode_srgb
from fitting import MASK_REASONS, MaskReport, auto_mask

EARTH = atmos.preset("earth")
R = float(EARTH.planet_radius)


def horizontal_camera(height_km=1.0, fov_deg=60.0, width=48, height=32, projection="pinhole"):
    """A camera height_km above the north pole looking along +x, the zenith up."""
    z = R + height_km
    return atmos.Camera([0, 0, z], [1000, 0, z], up=[0, 0, 1], fov_deg=fov_deg, width=width, height=height,
                        projection=projection)


def pinhole_elevation(camera):
    """Each pixel's ray elevation [rad] for horizontal_camera, by the pinhole formula
    (direction ∝ forward + u·right + v·up, forward horizontal, up the zenith)."""
    t = math.tan(math.radians(float(camera.fov_deg)) / 2)
    u = ((np.arange(camera.width) + 0.5) / camera.width * 2 - 1) * t * camera.width / camera.height
    v = (1 - (np.arange(camera.height) + 0.5) / camera.height * 2) * t
    return np.arctan2(v[:, None], np.sqrt(1 + u[None, :] ** 2))


def sky(camera, level=0.2):
    """A smooth unclipped sky-like image: a gradient across and down, max well below any clip."""
    y, x = np.mgrid[0 : camera.height, 0 : camera.width]
    base = level * (1 + 0.5 * x / camera.width + 0.25 * y / camera.height)
    return np.stack([base, 0.9 * base, 0.8 * base], axis=-1)


def test_a_planted_clipped_patch_is_exactly_the_saturated_mask():
    """A 3×4 patch clipped at the image's max in one channel (a red flare) is flagged, and
    nothing else is, whether found as a fraction of the max or by an absolute clip level:
    a rule that looked at the mean channel or the wrong axis would miss or grow it."""
    camera = horizontal_camera()
    image = sky(camera)
    image[5:8, 10:14, 0] = 1.0
    planted = np.zeros(image.shape[:2], bool)
    planted[5:8, 10:14] = True
    for kwargs in ({}, {"saturated": None, "clip_level": 0.9}):
        report = auto_mask(image, camera, [0, 0, 1], EARTH, horizon=False, sun_disc_deg=None, **kwargs)
        assert np.array_equal(report.saturated, planted)
        assert np.array_equal(report.mask, ~planted)
        assert report.counts["saturated"] == 12
    unclipped = auto_mask(sky(camera), camera, [0, 0, 1], EARTH, horizon=False, sun_disc_deg=None, clip_level=1.0,
                          saturated=None)
    assert unclipped.counts["saturated"] == 0 and unclipped.settings["saturation_level"] == 1.0


def test_non_finite_pixels_are_masked_even_with_the_saturation_rules_off():
    """A NaN or inf channel is no sky value: flagged as saturated though both thresholds are
    off, and it does not poison the image's max for the other pixels."""
    camera = horizontal_camera()
    image = sky(camera)
    image[0, 0, 1] = np.nan
    image[1, 1, 2] = np.inf
    off = auto_mask(image, camera, [0, 0, 1], EARTH, horizon=False, sun_disc_deg=None, saturated=None)
    assert off.counts["saturated"] == 2 and not off.mask[0, 0] and not off.mask[1, 1]
    on = auto_mask(image, camera, [0, 0, 1], EARTH, horizon=False, sun_disc_deg=None)
    assert on.counts["saturated"] == 3  # the two broken ones and the single brightest pixel


def test_sun_disc_is_centred_on_the_sun_pixel_with_the_disc_area():
    """The sun placed on pixel (20, 27)'s ray (from the pinhole formula, not camera_rays) gives
    a disc centred on that pixel, every flagged pixel within sun_disc_deg of the sun and every
    pixel within it flagged, with ≈ π r² pixels (r = disc / pixel pitch); the sun behind the
    camera flags nothing."""
    camera = horizontal_camera(fov_deg=20.0, width=64, height=48)
    row, col = 20, 27
    t = math.tan(math.radians(10.0))
    u = ((col + 0.5) / 64 * 2 - 1) * t * 64 / 48
    v = (1 - (row + 0.5) / 48 * 2) * t
    sun = np.array([1.0, -u, v])  # forward x, right = x × z = −y, up z
    disc = 1.2
    report = auto_mask(sky(camera), camera, sun, EARTH, sun_disc_deg=disc, saturated=None, horizon=False)
    rows, cols = np.nonzero(report.sun_disc)
    assert report.sun_disc[row, col]
    assert abs(rows.mean() - row) < 0.35 and abs(cols.mean() - col) < 0.35
    pitch = math.degrees(2 * t / 48)  # degrees per pixel near the centre
    area = math.pi * (disc / pitch) ** 2
    assert abs(report.counts["sun_disc"] / area - 1) < 0.15
    behind = auto_mask(sky(camera), camera, -sun, EARTH, sun_disc_deg=disc, saturated=None, horizon=False)
    assert behind.counts["sun_disc"] == 0


@pytest.mark.parametrize("height_km, look_down_deg", [(2.0, 0.0), (1.0, 20.0), (5.0, -10.0)])
def test_below_horizon_is_exactly_the_rays_below_the_dip(height_km, look_down_deg):
    """From height h above a sphere a ray meets it iff its elevation is below the horizon dip
    −arccos(R/(R+h)); the mask equals that closed form pixel by pixel for a level, a
    downward and an upward camera (none of whose pixels lies within 0.05° of the dip; the
    level one has rays between the dip and 0°, kept)."""
    z = R + height_km
    a = math.radians(look_down_deg)
    camera = atmos.Camera([0, 0, z], [1000 * math.cos(a), 0, z - 1000 * math.sin(a)], up=[0, 0, 1], fov_deg=60,
                          width=40, height=30)
    # The elevation of each pixel's ray: rotate the level camera's rays down by a about the right axis (−y).
    t = math.tan(math.radians(30))
    u = ((np.arange(40) + 0.5) / 40 * 2 - 1) * t * 40 / 30
    v = (1 - (np.arange(30) + 0.5) / 30 * 2) * t
    forward = np.array([math.cos(a), 0, -math.sin(a)])
    up = np.array([math.sin(a), 0, math.cos(a)])
    right = np.array([0.0, -1.0, 0.0])
    d = forward + u[None, :, None] * right + v[:, None, None] * up
    elevation = np.degrees(np.arcsin(d[..., 2] / np.linalg.norm(d, axis=-1)))
    dip = math.degrees(math.acos(R / z))
    assert np.min(np.abs(elevation + dip)) > 0.05
    if look_down_deg == 0:  # rays between the dip and the level exist: a test of elevation < 0 would fail
        assert np.any((elevation < 0) & (elevation > -dip))
    report = auto_mask(sky(camera), camera, [0, 0, 1], EARTH, saturated=None, sun_disc_deg=None)
    assert np.array_equal(report.below_horizon, elevation < -dip)
    assert 0 < report.counts["below_horizon"] < 40 * 30


def test_a_camera_just_above_the_ground_keeps_its_sky():
    """1 m above the ground every upward ray misses the planet and is kept, though the
    renderer's generous rays_meet_sphere flags them all (which is why the mask does not use
    it); the rays below the 0.032° dip are masked."""
    from atmos.internal import rays_meet_sphere

    camera = horizontal_camera(height_km=1e-3, width=24, height=16)
    report = auto_mask(sky(camera), camera, [0, 0, 1], EARTH, saturated=None, sun_disc_deg=None)
    elevation = pinhole_elevation(camera)
    assert np.array_equal(report.below_horizon, elevation < 0)
    origins, directions = atmos.camera_rays(camera)
    assert bool(np.all(np.asarray(rays_meet_sphere(origins, directions, R))))


def test_all_sky_fisheye_masks_its_corners_and_a_wide_one_its_ground_ring():
    """A 180° zenith fisheye 1 km up: the corners outside the circle are outside_image (the
    count of atmos.pixel_mask), and no ray is below the horizon (the rim is horizontal, the
    dip 1°); at fov 240° the ring beyond 90° + dip from the zenith is ground, by the
    equidistant formula θ = ρ/ρ_max · fov/2."""
    z = R + 1.0
    size = 41
    for fov in (180.0, 240.0):
        camera = atmos.Camera([0, 0, z], [0, 0, z + 10], up=[0, 1, 0], fov_deg=fov, width=size, height=size,
                              projection="fisheye")
        report = auto_mask(sky(camera), camera, [1, 0, 1], EARTH, saturated=None, sun_disc_deg=None)
        inside = atmos.pixel_mask(camera)
        assert np.array_equal(report.outside_image, ~inside)
        dx = 2 * np.arange(size) + 1 - size
        rho = np.hypot(dx[None, :], dx[:, None]) / size  # 1 at the circle's edge
        theta = rho * fov / 2
        dip = math.degrees(math.acos(R / z))
        expected = inside & (theta > 90 + dip)
        assert np.min(np.abs(theta[inside] - 90 - dip)) > 0.01
        assert np.array_equal(report.below_horizon, expected)
        assert (report.counts["below_horizon"] > 0) == (fov > 180)


def test_counts_add_up_and_the_first_reason_partitions_the_removed_pixels():
    """With every rule firing on overlapping pixels (a clipped sun inside a fisheye), kept +
    removed is the pixel count, the first-reason counts sum to removed, each is at most its
    rule's count, and reason_index agrees with the arrays and MASK_REASONS' order."""
    z = R + 1.0
    camera = atmos.Camera([0, 0, z], [10, 0, z], up=[0, 0, 1], fov_deg=200, width=40, height=40, projection="fisheye")
    image = sky(camera)
    sun = np.array([1.0, 0.0, 0.4])
    directions = np.asarray(atmos.camera_rays(camera)[1], dtype=np.float64)
    near_sun = directions @ (sun / np.linalg.norm(sun)) > math.cos(math.radians(6))
    image[near_sun] = 5.0  # a clipped sun and its bloom
    report = auto_mask(image, camera, sun, EARTH, sun_disc_deg=3.0)
    assert isinstance(report, MaskReport)
    assert all(report.counts[name] > 0 for name in MASK_REASONS)
    assert report.kept + report.removed == 40 * 40
    assert sum(report.first_reason_counts.values()) == report.removed
    assert all(report.first_reason_counts[n] <= report.counts[n] for n in MASK_REASONS)
    assert np.any(report.sun_disc & report.saturated)  # the overlap is real, and counted once in removed
    index = report.reason_index()
    assert np.array_equal(index == 0, report.mask)
    assert np.all(index[report.outside_image] == 1)
    assert np.all(index[report.sun_disc & ~report.outside_image & ~report.below_horizon] == 3)
    assert report.to_dict()["kept"] == report.kept
    assert "pixels fitted" in report.summary()


def test_switched_off_rules_flag_nothing():
    """horizon=False, outside_image=False, sun_disc_deg=None and saturated=None leave every
    finite pixel kept, even a fisheye's corners and its ground."""
    camera = atmos.Camera([0, 0, R + 1], [0, 0, R + 2], up=[0, 1, 0], fov_deg=240, width=20, height=20,
                          projection="fisheye")
    report = auto_mask(sky(camera), camera, [0, 0, 1], EARTH, saturated=None, sun_disc_deg=None, horizon=False,
                       outside_image=False)
    assert report.mask.all() and report.removed == 0


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"saturated": 0.0}, "saturated"),
        ({"saturated": 1.5}, "saturated"),
        ({"saturated": "high"}, "saturated"),
        ({"clip_level": -1.0}, "clip_level"),
        ({"clip_level": math.inf}, "clip_level"),
        ({"sun_disc_deg": 180.0}, "sun_disc_deg"),
        ({"sun_disc_deg": 0.0}, "sun_disc_deg"),
        ({"sun_direction": [0, 0, 0]}, "sun_direction"),
        ({"target": np.zeros((5, 5, 3))}, "target"),
    ],
)
def test_bad_settings_raise_input_errors_naming_the_field(kwargs, field):
    """Out-of-range thresholds, a zero sun vector and a target of the wrong size are
    InputErrors naming the argument (the CLI's one-line exit 2), not silent empty masks."""
    camera = horizontal_camera(width=8, height=6)
    args = {"target": sky(camera), "sun_direction": [0, 0, 1]}
    args.update({k: kwargs.pop(k) for k in list(kwargs) if k in args})
    with pytest.raises(atmos.InputError) as info:
        auto_mask(args["target"], camera, args["sun_direction"], EARTH, **kwargs)
    assert info.value.field == field


def _fake_result(prediction, at_bounds=()):
    """The fields of a FitResult that write_report reads, without running a fit (the fit
    itself is tested in test_fit.py; this isolates the report's drawing and counting)."""
    from types import SimpleNamespace

    history = [SimpleNamespace(loss=10.0 / (k + 1), accepted=k % 3 != 1) for k in range(6)]
    return SimpleNamespace(
        atmosphere=EARTH, exposure=1.0, success=True, message="", steps=6, loss=1.0, history=history, restarts=(),
        labels=("K_R", "H_M"), values=np.array([0.0025, 1.2]), uncertainty=np.array([1e-5, 0.01]),
        prediction=prediction, at_bounds=at_bounds)


def _pixels_near(png, colour, tolerance=0.04) -> int:
    import matplotlib.image

    rgb = matplotlib.image.imread(png)[..., :3]
    return int(np.sum(np.all(np.abs(rgb - np.asarray(colour)) < tolerance, axis=-1)))


def test_report_shows_the_mask_by_reason_with_counts(tmp_path):
    """With a MaskReport the report's PNG gains the overlay (the saturated patch's magenta
    blend appears, absent without a mask), report.json carries the per-rule counts and
    at_bounds, and the statistics cover only the fitted pixels (a wrong prediction on the
    masked patch alone leaves ΔE2000 and the RMS at 0)."""
    from fitting._report import MASK_COLOURS, mask_overlay, write_report

    camera = horizontal_camera(height_km=1.0, fov_deg=60.0, width=48, height=32)
    target = sky(camera, level=0.05)
    target[2:12, 30:42] = 3.0  # a clipped cloud in the sky
    report = auto_mask(target, camera, [1, 0, 0.3], EARTH)
    assert report.counts["saturated"] == 120 and report.counts["below_horizon"] > 0
    prediction = np.where(report.mask[..., None], target, 0.0)  # perfect on the fitted pixels only

    overlay = mask_overlay(target, report)
    assert np.array_equal(overlay[report.mask], encode_srgb(target)[report.mask] / 255.0)
    blend = overlay[5, 35]
    assert np.allclose(blend, 0.125 * 1.0 + 0.75 * np.asarray(MASK_COLOURS["saturated"]))  # clipped white, dimmed

    summary = write_report(tmp_path / "masked", _fake_result(prediction, ("H_M",)), None, target, mask=report)
    assert summary["delta_e_2000"]["max"] == 0.0 and summary["rms_residual"] == 0.0
    assert summary["mask"]["counts"] == report.counts and summary["mask"]["kept"] == report.kept
    assert summary["at_bounds"] == ["H_M"]
    written = json.loads((tmp_path / "masked" / "report.json").read_text())
    assert written["mask"]["first_reason_counts"] == report.first_reason_counts
    assert _pixels_near(tmp_path / "masked" / "report.png", blend) > 50

    plain = write_report(tmp_path / "plain", _fake_result(target), None, target)
    assert plain["mask"] == {"kept": 48 * 32, "removed": 0} and plain["at_bounds"] == []
    assert _pixels_near(tmp_path / "plain" / "report.png", blend) == 0


def test_report_with_a_plain_bool_mask_paints_the_masked_pixels_one_colour(tmp_path):
    """A bool mask (what the CLI's --mask gives) is drawn in the single "masked" colour and
    counted; at_bounds given explicitly overrides the result's."""
    from fitting._report import MASK_COLOURS, mask_overlay, write_report

    camera = horizontal_camera(width=24, height=16)
    target = sky(camera)
    keep = np.ones((16, 24), bool)
    keep[:, :6] = False
    overlay = mask_overlay(target, keep)
    expected = 0.125 * encode_srgb(target)[:, :6] / 255.0
    assert np.allclose(overlay[:, :6], expected + 0.75 * np.asarray(MASK_COLOURS["masked"]))
    summary = write_report(tmp_path, _fake_result(target, ("K_R",)), None, target, mask=keep, at_bounds=())
    assert summary["mask"] == {"kept": 16 * 18, "removed": 16 * 6} and summary["at_bounds"] == []
