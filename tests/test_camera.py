"""Camera projections (pinhole, equidistant fisheye, equirectangular): closed-form rays, the pixel
mask, validation, JSON and EXR round trips, and renders."""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest

import atmos
from atmos._app._cli import main

R_P = 6360.0
# A camera 1 km above the north pole: zenith +z, looking horizontally along +y, up +z, so that
# right = forward × up = +x: world axes and camera axes are the same, and the closed forms
# below can be written in world coordinates without any of the camera's own algebra.
EYE = [0.0, 0.0, R_P + 1.0]
ALONG_Y = [0.0, 1000.0, R_P + 1.0]


def fisheye(width=33, height=21, fov_deg=150.0, look_at=ALONG_Y, up=(0, 0, 1)):
    return atmos.Camera(EYE, look_at, up=up, fov_deg=fov_deg, width=width, height=height, projection="fisheye")


def equirect(width=18, height=9, look_at=ALONG_Y, up=(0, 0, 1), fov_deg=45.0):
    return atmos.Camera(EYE, look_at, up=up, fov_deg=fov_deg, width=width, height=height, projection="equirectangular")


def directions_of(camera) -> np.ndarray:
    return np.asarray(atmos.camera_rays(camera)[1], dtype=np.float64)


def offsets(camera):
    """(dx, dy, R): each pixel centre's offset from the image centre [px] (x right, y up) and the
    image circle's radius, in float64 from the pixel indices."""
    dx = np.arange(camera.width) + 0.5 - camera.width / 2
    dy = camera.height / 2 - (np.arange(camera.height) + 0.5)
    return np.broadcast_to(dx[None, :], (camera.height, camera.width)), np.broadcast_to(dy[:, None], (camera.height, camera.width)), min(camera.width, camera.height) / 2


# -- closed forms --------------------------------------------------------------------------------


@pytest.mark.parametrize("fov_deg", [90.0, 150.0, 180.0, 360.0])
def test_fisheye_angle_from_forward_is_proportional_to_radius(fov_deg):
    """Every fisheye ray inside the circle is θ = r/R · fov/2 from forward (equidistant) and points along its pixel's
    offset: d = (sin θ · dx/r, cos θ, sin θ · dy/r) in world axes for this camera. A wrong scale, a swapped axis or a
    flipped row order would all fail it."""
    camera = fisheye(fov_deg=fov_deg)
    d = directions_of(camera)
    dx, dy, R = offsets(camera)
    r = np.hypot(dx, dy)
    theta = r / R * math.radians(fov_deg) / 2
    safe = np.where(r == 0, 1.0, r)  # the centre pixel of this odd-sized image has r = 0: forward
    expected = np.stack([np.sin(theta) * dx / safe, np.cos(theta), np.sin(theta) * dy / safe], axis=-1)
    assert (r == 0).sum() == 1
    mask = atmos.pixel_mask(camera)
    assert np.array_equal(mask, r <= R)
    assert np.abs(d[mask] - expected[mask]).max() <= 2e-6
    angle = np.degrees(np.arccos(np.clip(d[..., 1], -1, 1)))
    assert np.abs(angle[mask] - np.degrees(theta[mask])).max() <= 0.02  # arccos near 0 and 180° is ill-conditioned


def test_all_sky_fisheye_rim_is_the_horizon():
    """A 180° fisheye looking at the zenith sees the horizon on its rim: the elevation of each ray is 90° − 90° r/R, so
    the rim ring is horizontal to half a pixel and the centre is the zenith."""
    camera = fisheye(width=64, height=64, fov_deg=180.0, look_at=[0, 0, R_P + 100.0], up=(0, 1, 0))
    d = directions_of(camera)
    dx, dy, R = offsets(camera)
    r = np.hypot(dx, dy)
    mask = atmos.pixel_mask(camera)
    elevation = np.degrees(np.arcsin(np.clip(d[..., 2], -1, 1)))
    assert np.abs(elevation[mask] - (90 - 90 * r[mask] / R)).max() <= 1e-3
    rim = mask & (r > R - 1)
    assert rim.sum() > 100 and np.abs(elevation[rim]).max() <= 90 / R  # within a pixel's angle of the horizon
    assert d[32, 32, 2] > math.cos(math.radians(90 / R * 1.5))  # the centre pixels look straight up


def test_equirectangular_matches_longitude_and_polar_angle():
    """Column x has longitude φ = 2π((x+½)/W − ½) from the look azimuth, turning right; row y polar angle θ = π(y+½)/H:
    d = (sin θ sin φ, sin θ cos φ, cos θ) here (forward +y, right +x, zenith +z)."""
    camera = equirect(width=36, height=18)
    d = directions_of(camera)
    phi = 2 * np.pi * ((np.arange(36) + 0.5) / 36 - 0.5)[None, :]
    theta = np.pi * (np.arange(18) + 0.5)[:, None] / 18
    expected = np.stack(np.broadcast_arrays(np.sin(theta) * np.sin(phi), np.sin(theta) * np.cos(phi), np.cos(theta)), axis=-1)
    assert np.abs(d - expected).max() <= 2e-6


def test_equirectangular_landmarks():
    """The centre pixel is forward, the top row is within half a row of the zenith, a quarter turn to the right is
    `right` and to the left `-right`; an inclined look_at gives the same image (only its azimuth counts)."""
    odd = directions_of(equirect(width=9, height=9))
    assert np.allclose(odd[4, 4], [0, 1, 0], atol=1e-6)
    d = directions_of(equirect(width=18, height=9))
    assert np.all(d[0, :, 2] >= math.cos(math.pi / 18) - 1e-6)  # top row: polar angle π/(2H)
    assert np.all(d[-1, :, 2] <= -math.cos(math.pi / 18) + 1e-6)  # bottom row: the nadir
    assert np.allclose(d[4, 13], [1, 0, 0], atol=1e-6)  # (13.5/18 − ½) · 2π = +π/2: right = forward × up = +x
    assert np.allclose(d[4, 4], [-1, 0, 0], atol=1e-6)
    tilted = directions_of(equirect(width=18, height=9, look_at=[0.0, 1000.0, R_P + 300.0]))
    assert np.abs(tilted - d).max() <= 1e-5
    # fov_deg is ignored.
    assert np.array_equal(directions_of(equirect(fov_deg=300.0)), directions_of(equirect()))


def blender_uv(d):
    """Cycles' direction_to_equirectangular (range (−2π, π, −π, π)): u = ½ − atan2(y, x)/2π, v = 1 − acos(z)/π, with
    v = 1 the image's top row."""
    return 0.5 - np.arctan2(d[..., 1], d[..., 0]) / (2 * np.pi), 1 - np.arccos(np.clip(d[..., 2], -1, 1)) / np.pi


def unity_uv(d):
    """Unity's Skybox/Panoramic ToRadialCoords: u = ½ − atan2(z, x)/2π, v = 1 − acos(y)/π (v = 1 the top row)."""
    return 0.5 - np.arctan2(d[..., 2], d[..., 0]) / (2 * np.pi), 1 - np.arccos(np.clip(d[..., 1], -1, 1)) / np.pi


@pytest.mark.parametrize("tool, uv, axes", [
    # Our (forward, right, up) → the tool's axes, as docs/cameras.md states them.
    ("blender", blender_uv, ([1, 0, 0], [0, -1, 0], [0, 0, 1])),
    ("unity", unity_uv, ([1, 0, 0], [0, 0, -1], [0, 1, 0])),
])
def test_environment_map_axes_in_blender_and_unity(tool, uv, axes):
    """With our forward, right and up sent to the axes docs/cameras.md gives, each pixel's ray looks up, by the tool's
    own equirectangular formula, that same pixel's centre (so the map is neither mirrored nor turned there); a mirror or
    a quarter turn would put the rays a whole image width or a quarter of it away."""
    camera = equirect(width=36, height=18, look_at=[300.0, 900.0, R_P + 50.0], up=(0.1, -0.2, 1.0))
    d = directions_of(camera)
    forward = np.array([300.0, 900.0, 49.0])
    zenith = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    right = np.cross(forward, zenith)
    right /= np.linalg.norm(right)
    horizontal = np.cross(zenith, right)
    local = np.stack([d @ horizontal, d @ right, d @ zenith], axis=-1)  # our (forward, right, up) components
    tool_d = local @ np.asarray(axes, dtype=np.float64)
    u, v = uv(tool_d)
    x = (np.arange(36) + 0.5) / 36
    y = 1 - (np.arange(18) + 0.5) / 18
    du = (u - x[None, :] + 0.5) % 1.0 - 0.5  # longitude wraps around
    assert np.abs(du).max() <= 1e-5, tool
    assert np.abs(v - y[:, None]).max() <= 1e-5, tool


@pytest.mark.parametrize("projection", atmos.PROJECTIONS)
@pytest.mark.parametrize("size", [(1, 1), (2, 3), (7, 5), (40, 17)])
def test_every_direction_is_a_finite_unit_vector(projection, size):
    """Every pixel's direction, masked or not, odd or even sizes (an odd fisheye's centre pixel has r = 0), is a finite
    unit vector; masked fisheye pixels look forward."""
    width, height = size
    camera = atmos.Camera(EYE, [0, 900, R_P + 40], up=[0.1, 0.2, 1.0], fov_deg=120, width=width, height=height,
                          projection=projection)
    d = directions_of(camera)
    assert d.shape == (height, width, 3) and np.all(np.isfinite(d))
    assert np.abs(np.linalg.norm(d, axis=-1) - 1).max() <= 1e-6
    mask = atmos.pixel_mask(camera)
    assert mask.shape == (height, width) and mask.dtype == bool
    if projection == "fisheye":
        forward = np.array([0, 900, 39.0]) / np.linalg.norm([0, 900, 39.0])
        assert np.allclose(d[~mask], forward, atol=1e-6)
    else:
        assert mask.all()


@pytest.mark.parametrize("size", [(201, 151), (150, 300), (64, 64)])
def test_fisheye_mask_area_is_the_inscribed_circle(size):
    """The masked pixels number π R² (R = half the shorter side) to within the circle's perimeter, are symmetric under
    both flips, and span the full shorter side."""
    camera = fisheye(*size)
    mask = atmos.pixel_mask(camera)
    R = min(size) / 2
    assert abs(mask.sum() - math.pi * R * R) <= 2 * math.pi * R
    assert np.array_equal(mask, mask[::-1]) and np.array_equal(mask, mask[:, ::-1])
    assert mask.any(axis=1).sum() == min(size[1], size[0]) if size[1] <= size[0] else mask.any(axis=0).sum() == size[0]


def test_pinhole_rays_are_unchanged():
    """The default projection is pinhole and its rays are the perspective formula normalize(f + u r + v up) with
    u, v = (2(x+½)/W − 1) tan(fov/2) aspect, (1 − 2(y+½)/H) tan(fov/2)."""
    camera = atmos.Camera(EYE, ALONG_Y, up=[0, 0, 1], fov_deg=60, width=8, height=6)
    assert camera.projection == "pinhole" and "projection" not in camera.to_dict()
    t = math.tan(math.radians(30))
    u = (2 * (np.arange(8) + 0.5) / 8 - 1) * t * 8 / 6
    v = (1 - 2 * (np.arange(6) + 0.5) / 6) * t
    expected = np.stack(np.broadcast_arrays(u[None, :], 1.0, v[:, None]), axis=-1)
    expected /= np.linalg.norm(expected, axis=-1, keepdims=True)
    assert np.abs(directions_of(camera) - expected).max() <= 1e-6


# -- validation and files ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, field, message",
    [
        (dict(projection="orthographic"), "camera.projection", "must be one of pinhole, fisheye, equirectangular, got 'orthographic'"),
        (dict(projection=3), "camera.projection", "must be one of"),
        (dict(projection="fisheye", fov_deg=0), "camera.fov_deg", r"\(0, 360\] degrees for the fisheye"),
        (dict(projection="fisheye", fov_deg=360.5), "camera.fov_deg", r"\(0, 360\]"),
        (dict(projection="equirectangular", fov_deg=-1), "camera.fov_deg", r"\(0, 360\]"),
        (dict(fov_deg=180), "camera.fov_deg", r"\(0, 180\) degrees, got 180"),
    ],
)
def test_bad_projection_or_fov_is_a_scene_error(kwargs, field, message):
    """An unknown projection names camera.projection and lists the known ones; fisheye and equirectangular fovs must be
    in (0, 360]; pinhole's stays (0, 180)."""
    with pytest.raises(atmos.SceneError, match=message) as info:
        atmos.Camera(EYE, ALONG_Y, **kwargs)
    assert info.value.field == field


def test_fisheye_accepts_360_and_an_unknown_json_projection_is_refused():
    """fov 360 (the full sphere) is a valid fisheye; from_dict refuses an unknown projection name as a SceneError."""
    assert fisheye(fov_deg=360).fov_deg == 360
    data = fisheye().to_dict() | {"projection": "Fisheye"}
    with pytest.raises(atmos.SceneError, match="camera.projection"):
        atmos.Camera.from_dict(data)


@pytest.mark.parametrize("projection", atmos.PROJECTIONS)
def test_json_round_trip_and_resize_keep_the_projection(projection):
    """to_dict/from_dict (through JSON text) and resized give the same camera and projection; pinhole is written
    without the key (old scene files and image headers stay byte-identical), the others with it."""
    camera = atmos.Camera(EYE, ALONG_Y, fov_deg=170, width=12, height=6, projection=projection)
    data = json.loads(json.dumps(camera.to_dict()))
    assert ("projection" in data) == (projection != "pinhole")
    again = atmos.Camera.from_dict(data)
    assert again.projection == projection and again.to_dict() == camera.to_dict()
    resized = camera.resized(24, 12)
    assert resized.projection == projection and (resized.width, resized.height) == (24, 12)


def test_exr_header_carries_an_equirectangular_scene(tmp_path, capsys):
    """`atmos render` of an equirectangular scene writes a 2:1 EXR environment map whose header's scene has the
    projection, and re-rendering from that EXR (at another size) keeps it."""
    scene = atmos.example_scene("ground", width=16, height=8)
    scene = scene.replace(camera=atmos.Camera(**scene.camera.to_dict() | {"projection": "equirectangular"}),
                          view_steps=4, sun_steps=2)
    path, out, again = tmp_path / "env.scene.json", tmp_path / "env.exr", tmp_path / "again.exr"
    path.write_text(json.dumps(scene.to_dict()), encoding="utf-8")
    assert main(["render", str(path), "-o", str(out)]) == 0
    image, written = atmos.read_image(out)
    assert image.shape == (8, 16, 3) and np.all(np.isfinite(image)) and image.max() > 0
    assert written.camera.projection == "equirectangular" and written.to_dict() == scene.to_dict()
    assert main(["render", str(out), "-o", str(again), "--width", "8", "--height", "4"]) == 0
    assert atmos.read_image(again)[1].camera.projection == "equirectangular"
    capsys.readouterr()


# -- renders -----------------------------------------------------------------------------------------


def all_sky_scene(size=24):
    camera = atmos.Camera([0, 0, R_P + 0.01], [0, 0, R_P + 10.0], up=[0, 1, 0], fov_deg=180, width=size, height=size,
                          projection="fisheye")
    return atmos.Scene(atmosphere=atmos.preset("earth"), camera=camera, sun_direction=[0.3, 0.2, 0.9], view_steps=6,
                       sun_steps=3)


def test_all_sky_fisheye_render_is_finite_and_black_outside_the_circle():
    """An all-sky camera on the ground renders a finite image that is bright sky inside the circle and radiance 0 with
    transmittance 0 outside it; inside, the sky (transmittance > 0 upwards) is bluer than red."""
    scene = all_sky_scene()
    radiance, transmittance = (np.asarray(x) for x in scene.render(return_transmittance=True))
    mask = atmos.pixel_mask(scene.camera)
    assert 0 < (~mask).sum() < mask.sum()
    assert np.all(np.isfinite(radiance)) and np.all(np.isfinite(transmittance))
    assert np.all(radiance[~mask] == 0) and np.all(transmittance[~mask] == 0)
    assert np.all(radiance[mask].max(axis=-1) > 0)
    assert np.all(transmittance[mask] > 0)  # every ray is above the horizon, none hits the ground
    assert radiance[mask][:, 2].mean() > radiance[mask][:, 0].mean()


def test_traced_fisheye_render_masks_too_and_has_finite_gradients():
    """Under jax.grad (every ray integrated, masked ones along forward) the masked pixels are still 0 and the gradient
    of the image's sum with respect to H_R is finite and nonzero."""
    scene = all_sky_scene(size=8)
    mask = atmos.pixel_mask(scene.camera)

    def image(h_r):
        return atmos.render(atmos.preset("earth", H_R=h_r), scene.camera, scene.sun_direction, view_steps=4, sun_steps=2)

    traced = np.asarray(jax.jit(image)(8.0))
    assert np.all(traced[~mask] == 0) and np.all(traced[mask].max(axis=-1) > 0)
    assert np.allclose(traced, np.asarray(image(8.0)), rtol=1e-5, atol=0)
    gradient = float(jax.grad(lambda h: image(h).sum())(8.0))
    assert np.isfinite(gradient) and gradient != 0
