"""Spectral atmospheres: N wavelengths, an aerosol that follows Ångström's law, and a second
Mie phase lobe (issue 22).

Each test says in one sentence what it checks and how it could fail. The float64 reference
comparison of these terms is in tests/test_reference.py; the derivatives of the integrators'
own JVP against central differences are here.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import unit

import atmos
from atmos._integrator import gauss_legendre
from atmos.internal import FULL_PHYSICS, Medium

SPECTRUM = (0.40, 0.45, 0.55, 0.65, 0.75)
GROUND = np.array([0.0, 0.0, 6360.5])
SUN = unit([0.3, 0.2, 0.5])
DIRECTIONS = np.array([unit(d) for d in ([1, 0, 0.1], [0, 1, 0.3], [0, 0, 1], [1, 1, -0.02], [0.3, 0.2, 0.52])])


def aerosol(**changes):
    """A 5-wavelength earth with absorption, a lit ground, α = 1.3 and a second lobe."""
    values = dict(wavelengths=SPECTRUM, K_MA=1e-4, K_O=1e-5, surface_albedo=0.1, angstrom_exponent=1.3, g2=-0.3,
                  g2_weight=0.2)
    return atmos.preset("earth", **{**values, **changes})


def test_two_lobe_phase_is_normalised_and_mixes_linearly():
    """(1 − w)F(g) + wF(g2) integrates to 4π over the sphere, like each lobe, and is the weighted sum of the lobes:
    fails if the second lobe's weight or asymmetry enters otherwise."""
    mu, w = (np.asarray(a) for a in gauss_legendre(256))
    with jax.enable_x64(True):
        medium = Medium.of(aerosol(g=0.85, g2=-0.5, g2_weight=0.3), jnp.float64)
        phase = np.asarray(medium.mie_phase(jnp.asarray(mu)))
        assert medium.physics.two_lobes
        assert 2 * math.pi * float(w @ phase) == pytest.approx(4 * math.pi, rel=1e-6)
        lobes = [np.asarray(atmos.phase_function(jnp.asarray(mu), g)) for g in (0.85, -0.5)]
    np.testing.assert_allclose(phase, 0.7 * lobes[0] + 0.3 * lobes[1], rtol=1e-13)


def test_vertical_transmittance_of_an_angstrom_aerosol_is_the_closed_form():
    """Straight up from the ground through pure aerosol, T(λ) = exp(−4π(K_M + K_MA)(λ/0.55)^−α H_M (1 − e^{−Δ/H_M}))
    per wavelength: fails if the extinction's wavelength scaling, or the absorption's share of it, is wrong."""
    atm = aerosol(K_R=0.0, K_O=0.0, K_M=2e-3, K_MA=5e-4, H_M=1.5, angstrom_exponent=1.7)
    ground = np.array([[0.0, 0.0, 6360.0 + 1e-9]])
    with jax.enable_x64(True):
        _, transmittance = atmos.render_rays(atm, ground, np.array([[0.0, 0.0, 1.0]]), SUN, quadrature="gauss",
                                             view_steps=64, return_transmittance=True)
    spectrum = (np.asarray(SPECTRUM) / 0.55) ** -1.7
    depth = 4 * math.pi * 2.5e-3 * spectrum * 1.5 * (1 - math.exp(-60.0 / 1.5))
    np.testing.assert_allclose(np.asarray(transmittance)[0], np.exp(-depth), rtol=1e-9)


def test_each_channel_of_a_spectral_render_is_the_render_at_that_wavelength_alone():
    """A 5-wavelength render (single and multiple scattering) equals, channel by channel, five renders of one
    wavelength each: fails if anything mixes channels or assumes three of them."""
    atm = aerosol()
    for scattering in ("single", "multiple"):
        together = np.asarray(atmos.render_rays(atm, np.tile(GROUND, (5, 1)), DIRECTIONS, SUN, quadrature="gauss",
                                                scattering=scattering))
        alone = [np.asarray(atmos.render_rays(atmos.preset("earth", **{**dict(wavelengths=[lam], K_MA=1e-4, K_O=1e-5,
                                              surface_albedo=0.1, angstrom_exponent=1.3, g2=-0.3, g2_weight=0.2)}),
                                              np.tile(GROUND, (5, 1)), DIRECTIONS, SUN, quadrature="gauss",
                                              scattering=scattering))[:, 0] for lam in SPECTRUM]
        np.testing.assert_allclose(together, np.stack(alone, axis=-1), rtol=2e-5, err_msg=scattering)


def test_a_grey_one_lobe_aerosol_integrates_neither_term_and_they_vanish_when_forced():
    """α = 0 and w = 0 leave the Ångström and second-lobe terms out (today's programs, bit for bit), and forcing
    them in (the physics a fit uses) changes the render only by rounding: fails if either term has an effect at its
    neutral value."""
    atm = atmos.preset("earth_full")
    medium = Medium.of(atm, jnp.float32)
    assert not medium.physics.spectral_aerosol and not medium.physics.two_lobes
    forced = Medium(medium.values, FULL_PHYSICS)
    from atmos._render import _medium_rays

    origins = jnp.tile(jnp.asarray(GROUND, jnp.float32), (5, 1))
    plain = _medium_rays(medium, origins, DIRECTIONS, SUN, 16, 8, "gauss", None)[0]
    full = _medium_rays(forced, origins, DIRECTIONS, SUN, 16, 8, "gauss", None)[0]
    np.testing.assert_allclose(np.asarray(full), np.asarray(plain), rtol=2e-6)


DERIVATIVE_KEYS = ("K_M", "angstrom_exponent", "g", "g2", "g2_weight", "H_M", "surface_albedo")


@pytest.mark.slow
@pytest.mark.parametrize("quadrature", ["midpoint", "gauss"])
def test_spectral_jvp_matches_central_differences(quadrature):
    """The integrators' own forward derivative (the loop's carried sums, with Mie absorption and a lit ground) with
    respect to K_M, α, g, g2, the lobe weight, H_M, the albedo and the wavelengths matches float64 central
    differences to 1e-6: fails if the chain rule through (λ/0.55)^−α or the lobes' mixture is wrong."""
    atm = aerosol()
    origins = np.tile(GROUND, (5, 1))

    with jax.enable_x64(True):
        def radiance(*values):
            changed = atm.replace(**dict(zip(DERIVATIVE_KEYS, values, strict=True)))
            return atmos.render_rays(changed, origins, DIRECTIONS, SUN, quadrature=quadrature)

        x = [np.float64(getattr(atm, k)) if np.ndim(getattr(atm, k)) == 0 else np.float64(0.1) for k in DERIVATIVE_KEYS]
        jacobian = jax.jacfwd(radiance, argnums=tuple(range(len(x))))(*x)
        for k, key in enumerate(DERIVATIVE_KEYS):
            h = 1e-6 * max(abs(float(x[k])), 1e-2)
            up, down = list(x), list(x)
            up[k], down[k] = x[k] + h, x[k] - h
            central = (np.asarray(radiance(*up)) - np.asarray(radiance(*down))) / (2 * h)
            scale = float(np.max(np.abs(central)))
            assert float(np.max(np.abs(np.asarray(jacobian[k]) - central))) <= 1e-6 * scale, key

        medium = Medium.of(atm, jnp.float64)
        from atmos.internal import integrate_ray

        # Compiled: differentiated eagerly, the loops compile each of their scan primitives on
        # their own (about 200 programs, 13 s).
        @jax.jit
        def one_ray(wavelengths):
            return integrate_ray(medium.replace(wavelengths=wavelengths), jnp.asarray(GROUND), jnp.asarray(DIRECTIONS[1]),
                                 jnp.asarray(SUN), 16, 8, quadrature)[0]

        lam = jnp.asarray(SPECTRUM, jnp.float64)
        jacobian = np.asarray(jax.jacfwd(one_ray)(lam))  # one_ray's jit: one compiled JVP
        h = 1e-7
        central = np.stack([(np.asarray(one_ray(lam.at[i].add(h))) - np.asarray(one_ray(lam.at[i].add(-h)))) / (2 * h)
                            for i in range(len(SPECTRUM))], axis=-1)
        np.testing.assert_allclose(jacobian, central, atol=1e-6 * float(np.max(np.abs(central))))


@pytest.mark.parametrize("document, rule", [
    (dict(wavelengths=[0.5, 0.6], sun_intensity=[1, 2, 3]), "sun_intensity: must be a number or a list of 2 numbers"),
    (dict(wavelengths=[0.5] * 65), "wavelengths: must be a number or a list of 1 to 64 numbers"),
    (dict(angstrom_exponent=4.5), "angstrom_exponent: must be <= 4"),
    (dict(g2=1.0), "g2: must be < 0.999"),
    (dict(g2_weight=-0.1), "g2_weight: must be >= 0"),
])
def test_bad_spectral_values_name_the_field_and_rule(document, rule):
    """A per-channel value of the wrong count, too many wavelengths, or α, g2, w out of range are refused with the
    field and the rule."""
    with pytest.raises(atmos.ParameterError) as error:
        atmos.Atmosphere(**document)
    assert str(error.value).startswith(rule)


def test_a_spectral_render_has_one_channel_per_wavelength():
    """A camera render of a 5-wavelength atmosphere is (H, W, 5), finite and positive in the sky."""
    camera = atmos.Camera(position=(0, 0, 6360.5), look_at=(1, 0, 6360.6), fov_deg=90, width=6, height=4)
    image = np.asarray(atmos.render(aerosol(), camera, SUN))
    assert image.shape == (4, 6, 5) and np.all(np.isfinite(image)) and np.all(image > 0)


def test_a_spectral_scene_renders_to_an_exr_named_by_wavelength_and_a_png_of_its_colour(tmp_path):
    """atmos render of a 5-wavelength scene writes a 5-channel EXR whose channels are L400 … L750 and hold the
    radiance exactly, and a PNG of 3 channels, the spectrum's sRGB colour."""
    import json

    from atmos._app._cli import main

    scene = {"atmosphere": {"preset": "earth", "wavelengths": list(SPECTRUM)},
             "camera": {"position": [0, 0, 6360.5], "look_at": [1, 0, 6360.6], "width": 8, "height": 6},
             "sun_direction": [0.0, 0.3, 0.5]}
    (tmp_path / "scene.json").write_text(json.dumps(scene), encoding="utf-8")
    assert main(["render", str(tmp_path / "scene.json"), "-o", str(tmp_path / "sky.exr")]) == 0
    assert main(["render", str(tmp_path / "scene.json"), "-o", str(tmp_path / "sky.png")]) == 0
    import OpenImageIO as oiio

    image = oiio.ImageInput.open(str(tmp_path / "sky.exr"))
    names = list(image.spec().channelnames)
    image.close()
    assert names == ["L400", "L450", "L550", "L650", "L750"]
    pixels, loaded = atmos.read_image(tmp_path / "sky.exr")
    expected = np.asarray(atmos.render(loaded.atmosphere, loaded.camera, loaded.sun_direction))
    np.testing.assert_array_equal(pixels, expected)
    png, _ = atmos.read_image(tmp_path / "sky.png")
    assert png.shape == (6, 8, 3)
    colour = np.clip(np.asarray(atmos.spectrum_to_rgb(expected, SPECTRUM)), 0, 1)
    np.testing.assert_allclose(png, colour, atol=2.5 / 255)


# -- the three channels of the real-time exports (atmos.rgb_atmosphere) ---------------------------------------------


def test_rgb_atmosphere_samples_the_spectrum_at_680_550_440_nm():
    """A spectral atmosphere becomes three channels at 680, 550, 440 nm: each per-channel row linear in λ between the
    spectrum's samples (a sample's own value on it, the nearest end's beyond the outermost), every scalar row (K_M, α,
    the lobes) unchanged; fails if a row is sampled at the wrong wavelength or in the wrong channel order."""
    wavelengths = (0.60, 0.40, 0.50, 0.45)  # unsorted, none beyond 0.60: red is held at 0.60's value
    albedo, ozone = (0.4, 0.1, 0.2, 0.3), (6e-5, 1e-6, 3e-5, 2e-5)
    spectral = aerosol(wavelengths=wavelengths, surface_albedo=albedo, K_O=ozone, sun_intensity=(1.0, 2.0, 3.0, 4.0))
    rgb = atmos.rgb_atmosphere(spectral)
    assert rgb.wavelengths.tolist() == [0.68, 0.55, 0.44] == list(atmos.RGB_WAVELENGTHS)
    # 0.55 is halfway between 0.50 and 0.60; 0.44 is 0.8 of the way from 0.40 to 0.45.
    np.testing.assert_allclose(rgb.surface_albedo, [0.4, 0.5 * (0.2 + 0.4), 0.1 + 0.8 * (0.3 - 0.1)], rtol=1e-12)
    np.testing.assert_allclose(rgb.K_O, [6e-5, 0.5 * (3e-5 + 6e-5), 1e-6 + 0.8 * (2e-5 - 1e-6)], rtol=1e-12)
    np.testing.assert_allclose(rgb.sun_intensity, [1.0, 2.0, 2.0 + 0.8 * (4.0 - 2.0)], rtol=1e-12)
    for p in atmos.PARAMETERS:
        if not p.per_channel:
            assert float(getattr(rgb, p.key)) == float(getattr(spectral, p.key)), p.key


def test_rgb_atmosphere_keeps_three_channels_and_averages_repeats():
    """A three-channel atmosphere (any wavelengths: oneil's 650, 570, 475 nm) is returned as it is; a wavelength given
    twice stands for the mean of its values; one wavelength is a flat spectrum."""
    oneil = atmos.preset("oneil")
    assert atmos.rgb_atmosphere(oneil) is oneil and atmos.rgb_atmosphere(oneil, light="colour") is oneil
    repeated = atmos.rgb_atmosphere(aerosol(wavelengths=(0.44, 0.44, 0.68, 0.55), surface_albedo=(0.1, 0.3, 0.5, 0.4)))
    np.testing.assert_allclose(repeated.surface_albedo, [0.5, 0.4, 0.2], rtol=1e-12)
    single = atmos.rgb_atmosphere(aerosol(wavelengths=0.5, surface_albedo=0.25))
    assert single.surface_albedo.tolist() == [0.25, 0.25, 0.25]


def test_rgb_atmosphere_in_colour_gives_the_sun_its_spectrums_rgb():
    """light="colour" makes sun_intensity and surface_color the linear sRGB of their spectra (spectrum_to_rgb), so that
    light the atmosphere leaves unchanged keeps the spectral render's colour; the other rows are sampled as before,
    and an unknown mode is an InputError naming ``light``."""
    wavelengths = np.linspace(0.40, 0.70, 16)
    sun = atmos.solar_irradiance(wavelengths)
    spectral = atmos.preset("earth_full", wavelengths=wavelengths, sun_intensity=sun, surface_color=0.01 * sun)
    rgb = atmos.rgb_atmosphere(spectral, light="colour")
    np.testing.assert_allclose(rgb.sun_intensity, atmos.spectrum_to_rgb(sun, wavelengths), rtol=1e-12)
    np.testing.assert_allclose(rgb.surface_color, 0.01 * np.asarray(rgb.sun_intensity), rtol=1e-12)
    assert np.array_equal(rgb.K_O, atmos.rgb_atmosphere(spectral).K_O)
    with pytest.raises(atmos.InputError, match="light"):
        atmos.rgb_atmosphere(spectral, light="colours")
