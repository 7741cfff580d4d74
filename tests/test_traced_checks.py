"""Input rules under ``jax.jit``: traced input cannot be checked when the call is traced, so
:func:`atmos.render_rays` and :func:`atmos.render` check it once per call as the program
runs (``equinox.error_if``), with the ``field: rule`` text of the eager ``SceneError``; valid
input renders, and differentiates, exactly as without the check."""

from __future__ import annotations

import re

import equinox as eqx
import jax
import numpy as np
import pytest

import atmos
from atmos._render import RUN_TIME_RULES, _medium_rays
from atmos.internal import Medium

#: What a failed run-time check raises: equinox's error under ``eqx.filter_jit``, the
#: runtime's (carrying equinox's message) under ``jax.jit``.
RUNTIME_ERRORS = (eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError)

EARTH = atmos.preset("earth")
R_P = float(EARTH.planet_radius)
#: Two rays from 1 km above the ground, to the zenith and to the horizon; the sun at 60°.
ORIGINS = np.array([[0.0, 0.0, R_P + 1.0], [0.0, 0.0, R_P + 1.0]])
DIRECTIONS = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
SUN = np.array([0.0, np.sin(np.pi / 3), 0.5])
STEPS = dict(view_steps=4, sun_steps=2)


@jax.jit
def _jitted(origins, directions, sun):
    return atmos.render_rays(EARTH, origins, directions, sun, return_transmittance=True, **STEPS)


def test_camera_inside_the_planet_is_refused_under_jit():
    # Eagerly a SceneError names the field; traced, the same field: rule text is raised
    # as the program runs.
    inside = ORIGINS.copy()
    inside[1, 2] = R_P - 1.0
    with pytest.raises(atmos.SceneError, match="camera.position: is inside the planet"):
        atmos.render_rays(EARTH, inside, DIRECTIONS, SUN, **STEPS)
    with pytest.raises(RUNTIME_ERRORS, match="camera.position: is inside the planet"):
        jax.block_until_ready(_jitted(inside, DIRECTIONS, SUN))


def test_camera_on_the_surface_is_refused_under_jit():
    # At exactly planet_radius the camera is not above the surface (as eagerly: r <= R_p).
    on_surface = ORIGINS.copy()
    on_surface[0, 2] = R_P
    with pytest.raises(RUNTIME_ERRORS, match="camera.position: is inside the planet"):
        jax.block_until_ready(_jitted(on_surface, DIRECTIONS, SUN))


@pytest.mark.parametrize("case, rule", [
    ("nan_origin", "origins_finite"),
    ("far_origin", "origins_near"),
    ("long_direction", "directions_unit"),
    ("zero_sun", "sun_nonzero"),
    ("infinite_sun", "sun_finite"),
])
def test_other_rules_under_jit(case, rule):
    # Each rule the eager checks skip for traced input is enforced at run time, with its text.
    origins, directions, sun = ORIGINS.copy(), DIRECTIONS.copy(), SUN.copy()
    if case == "nan_origin":
        origins[0, 0] = np.nan
    elif case == "far_origin":
        origins[0, 2] = 2e12
    elif case == "long_direction":
        directions[1] *= 1.01
    elif case == "zero_sun":
        sun[:] = 0.0
    else:
        sun[0] = np.inf
    # The eager message is the rule with the offending value (", got ...") in place of the
    # run-time text's bracket.
    with pytest.raises(atmos.SceneError, match=re.escape(RUN_TIME_RULES[rule].split(" (")[0])):
        atmos.render_rays(EARTH, origins, directions, sun, **STEPS)
    with pytest.raises(RUNTIME_ERRORS, match=re.escape(RUN_TIME_RULES[rule])):
        jax.block_until_ready(_jitted(origins, directions, sun))


def test_valid_input_renders_identically_under_jit():
    # The check passes the values through: the same program without it (the rays through
    # the atmosphere's Medium, unchecked) gives the same bits, and the eager call the same image.
    @jax.jit
    def unchecked(origins, directions, sun):
        return _medium_rays(Medium.of(EARTH), origins, directions, sun, STEPS["view_steps"], STEPS["sun_steps"],
                            "midpoint", None)

    checked = _jitted(ORIGINS, DIRECTIONS, SUN)
    for a, b in zip(checked, unchecked(ORIGINS, DIRECTIONS, SUN)):
        assert np.all(np.isfinite(a)) and np.array_equal(np.asarray(a), np.asarray(b))
    eager = atmos.render_rays(EARTH, ORIGINS, DIRECTIONS, SUN, return_transmittance=True, **STEPS)
    for a, b in zip(eager, checked):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-6)


def test_render_under_jit_checks_the_camera_once():
    # render traces its tiles through lax.map when the atmosphere is traced; the camera is
    # checked once for the image, against the traced planet radius.
    camera = atmos.Camera(position=(0.0, 0.0, R_P + 1.0), look_at=(0.0, 100.0, R_P + 5.0), width=3, height=2)
    inside = atmos.Camera(position=(0.0, 0.0, R_P - 1.0), look_at=(0.0, 100.0, R_P + 5.0), width=3, height=2)

    def image(camera):
        return jax.jit(lambda atmosphere: atmos.render(atmosphere, camera, SUN, return_transmittance=True,
                                                       tile_size=4, **STEPS))

    eager = atmos.render(EARTH, camera, SUN, return_transmittance=True, **STEPS)
    for a, b in zip(eager, image(camera)(EARTH)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-7)
    with pytest.raises(RUNTIME_ERRORS, match="camera.position: is inside the planet"):
        jax.block_until_ready(image(inside)(EARTH))
    # One check for the image (two tiles), as many callbacks as one render_rays call holds.
    one_call = jax.make_jaxpr(lambda a: atmos.render_rays(a, ORIGINS, DIRECTIONS, SUN, **STEPS))(EARTH)
    per_image = jax.make_jaxpr(lambda a: atmos.render(a, camera, SUN, tile_size=4, **STEPS))(EARTH)
    callbacks = str(one_call).count("pure_callback")
    assert callbacks > 0 and str(per_image).count("pure_callback") == callbacks


def test_jacobians_pass_through_the_check():
    # jacfwd with respect to the atmosphere traces planet_radius, so the camera is checked at
    # run time; the derivative is finite and, like the value, the same under jit.
    def rays(atmosphere):
        return atmos.render_rays(atmosphere, ORIGINS, DIRECTIONS, SUN, **STEPS)

    jacobian = jax.jacfwd(rays)(EARTH)
    jitted = jax.jit(jax.jacfwd(rays))(EARTH)
    for key in ("K_R", "K_M", "H_R", "g", "planet_radius"):
        value, again = np.asarray(getattr(jacobian, key)), np.asarray(getattr(jitted, key))
        assert np.all(np.isfinite(value)) and np.any(value != 0), key
        np.testing.assert_allclose(again, value, rtol=1e-5, atol=1e-12 * np.abs(value).max())
    # With respect to the rays themselves, under jit (their rules checked at run time).
    d_origins = jax.jit(jax.jacfwd(lambda o: atmos.render_rays(EARTH, o, DIRECTIONS, SUN, **STEPS)))(ORIGINS)
    assert np.all(np.isfinite(d_origins)) and np.any(d_origins != 0)


def test_camera_just_above_the_ground_passes_when_the_radius_is_traced():
    # A camera 10 cm above the ground is valid (checked as given, float64) though float32
    # rounds it onto the surface; so it stays when the planet radius is traced (jacfwd).
    origins = np.array([[0.0, 0.0, R_P + 1e-4]])
    assert np.float32(origins[0, 2]) == np.float32(R_P)  # the case: rounded onto the surface
    up = np.array([[0.0, 0.0, 1.0]])
    jacobian = jax.jacfwd(lambda a: atmos.render_rays(a, origins, up, SUN, **STEPS))(EARTH)
    assert np.all(np.isfinite(np.asarray(jacobian.K_R)))
