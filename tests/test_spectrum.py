"""Spectra at N wavelengths (atmos._spectrum): the sun's irradiance, ozone, and their colour.

References independent of the module: colour-science's own copy of ASTM G-173 (the module
reads pvlib's) and its ``sd_to_XYZ`` and ``XYZ_to_RGB``; brute-force Riemann sums of the
linear interpolants; Serdyuchenko et al.'s 293 K ozone values, and Bruneton's band means.
"""

from __future__ import annotations

import tomllib
import warnings
from pathlib import Path

import colour
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import atmos
from atmos import InputError, ozone_cross_section, solar_irradiance, spectrum_to_rgb, spectrum_to_rgb_matrix
from atmos._schema import BRUNETON_OZONE_CROSS_SECTION

ROOT = Path(__file__).resolve().parents[1]
CMFS = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
D65 = colour.SDS_ILLUMINANTS["D65"]
TEN_NM = np.arange(360.0, 831.0, 10.0)  # 48 samples over the observer's range [nm]
# The exact inverse of the matrix the module applies (colour's matrix_RGB_to_XYZ is rounded apart from it).
SRGB_TO_XYZ = np.linalg.inv(colour.RGB_COLOURSPACES["sRGB"].matrix_XYZ_to_RGB)


@pytest.fixture(autouse=True)
def _quiet_colour():
    # colour warns when it aligns a spectrum to the observer's 1 nm shape: expected here.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", colour.utilities.ColourRuntimeWarning)
        yield


def _colour_g173() -> tuple[np.ndarray, np.ndarray]:
    from colour.plotting.datasets.astm_g_173 import DATA_ASTMG173_ETR

    nm = np.array(sorted(DATA_ASTMG173_ETR))
    return nm, np.array([DATA_ASTMG173_ETR[w] for w in nm])


def _xyz(spectrum, nm) -> np.ndarray:
    """CIE XYZ of samples at ``nm``, through sRGB and back (the module has no XYZ output)."""
    return spectrum_to_rgb(spectrum, np.asarray(nm) / 1000.0) @ SRGB_TO_XYZ.T


def _reference_xyz(sd) -> np.ndarray:
    """colour's XYZ at 1 nm, Σ S x̄ Δλ: with ``k`` given, colour returns that sum / 100."""
    return colour.sd_to_XYZ(sd, CMFS, illuminant=colour.sd_ones(CMFS.shape), k=1, method="Integration") * 100


# -- the sun --------------------------------------------------------------------------------


def test_solar_table_integrates_to_the_standards_280_to_4000_nm_total():
    """Band means tiling 280–4000 nm integrate to colour's copy of the table, 1347.9 W m⁻²:
    the standard's solar constant, 1366.1 W m⁻², includes the ~18 W m⁻² outside the table;
    fails if a band is lost, doubled or mis-scaled (µm vs nm)."""
    nm, values = _colour_g173()
    total = np.trapezoid(values, nm)
    assert total == pytest.approx(1347.9, abs=0.1)
    centres_um = np.arange(282.5, 4000.0, 5.0) / 1000.0  # 744 adjacent 5 nm bands
    assert np.sum(solar_irradiance(centres_um) * 5.0) == pytest.approx(total, rel=1e-9)


def test_solar_band_means_tile_an_interval_into_its_integral():
    """100 adjacent 3 nm bands over 400–700 nm sum to the table's trapezoid integral over it,
    and an uneven band's mean matches a 0.001 nm Riemann mean of the interpolant."""
    nm, values = _colour_g173()
    inside = (nm >= 400) & (nm <= 700)
    centres_um = (401.5 + 3.0 * np.arange(100)) / 1000.0
    assert np.sum(solar_irradiance(centres_um, bandwidth=0.003) * 3.0) == pytest.approx(
        np.trapezoid(values[inside], nm[inside]), rel=1e-10)
    x = np.arange(431.37, 443.02, 1e-4) + 0.5e-4  # midpoints of 116 500 steps
    assert solar_irradiance(0.437195, bandwidth=0.01165) == pytest.approx(np.interp(x, nm, values).mean(), rel=1e-8)


def test_solar_narrow_band_equals_the_table_value():
    """A 1 pm band's mean is the table's value at a tabulated wavelength and the linear
    interpolation between two; the shape of the input is kept."""
    nm, values = _colour_g173()
    picks = [0, 1, 200, 1000, 2001]  # 280 nm, 280.5, 380, 1233, 4000 (ends: band kept inside)
    centres = nm[picks].copy()
    centres[0] += 1e-4
    centres[-1] -= 1e-4
    got = solar_irradiance((centres / 1000.0).reshape(5, 1), bandwidth=1e-9)
    assert got.shape == (5, 1)
    assert got.ravel() == pytest.approx(np.interp(centres, nm, values), rel=1e-6)
    midway = 0.5 * (nm[700:705] + nm[701:706])
    assert solar_irradiance(midway / 1000.0, bandwidth=1e-7) == pytest.approx(np.interp(midway, nm, values), rel=1e-9)


def test_solar_irradiance_relative_to_green_is_solar_spectrum():
    """Over green it is atmos.solar_spectrum's band mean (colour's table, another
    implementation) at the preset wavelengths; fails on a unit or band-width slip."""
    um = np.array([0.68, 0.55, 0.44])
    absolute = solar_irradiance(um, bandwidth=0.005)
    assert absolute / absolute[1] == pytest.approx(atmos.solar_spectrum(1000 * um, bandwidth_nm=5.0), rel=1e-9)
    assert absolute == pytest.approx([1.494, 1.865, 1.770], abs=1e-3)


@pytest.mark.parametrize(("args", "field"), [
    ((0.2799,), "wavelengths"), ((3.999,), "wavelengths"),  # the 5 nm band leaves the table
    (([0.55, np.nan],), "wavelengths"), ((["red"],), "wavelengths"), (([],), "wavelengths"), ((True,), "wavelengths"),
    ((0.55, 0.0), "bandwidth"), ((0.55, -0.001), "bandwidth"), ((0.55, np.inf), "bandwidth"),
    ((0.55, "5nm"), "bandwidth"),
])
def test_solar_irradiance_bad_input_names_the_field(args, field):
    """Out-of-table bands, non-finite or non-numeric wavelengths and bandwidths ≤ 0 are
    InputErrors naming the argument."""
    with pytest.raises(InputError) as error:
        solar_irradiance(*args)
    assert error.value.field == field


# -- ozone ----------------------------------------------------------------------------------


def test_ozone_chappuis_band_peaks_near_600_nm_at_5e_25():
    """The Chappuis band's maximum over 0.50–0.70 µm is 4.5–5.2e-25 m² within 590–615 nm,
    and the cross-section is finite and positive over 0.345–0.995 µm (the measured scans'
    0.35–0.90 inside)."""
    um = np.arange(0.500, 0.7001, 0.001)
    sigma = ozone_cross_section(um)
    assert 4.5e-25 < sigma.max() < 5.2e-25
    assert 0.590 <= um[np.argmax(sigma)] <= 0.615
    everywhere = ozone_cross_section(np.linspace(0.345, 0.995, 651))
    assert np.all(np.isfinite(everywhere)) and np.all(everywhere > 0)


def test_ozone_reproduces_brunetons_band_means_at_their_centres():
    """Bruneton's 680/550/440 nm values (earth_full's) are his means over 680–690,
    550–560, 440–450 nm: the table gives them exactly at the band centres."""
    assert ozone_cross_section([0.685, 0.555, 0.445]) == pytest.approx(BRUNETON_OZONE_CROSS_SECTION, rel=1e-12)


def test_ozone_band_centres_are_closer_to_point_values_than_band_starts():
    """At 680, 550, 440 nm the table is within 3 %, 2 % and 12 % of Serdyuchenko et al.'s
    293 K point values (1.368e-25, 3.314e-25, 1.360e-26 m²), nearer than Bruneton's
    band-start labels are (12 %, 6 %, 16 %): fails if the table were labelled at band starts."""
    point_293k = np.array([1.36820899679147e-25, 3.31405330400124e-25, 1.36017282525383e-26])
    here = ozone_cross_section([0.68, 0.55, 0.44])
    assert np.all(np.abs(here / point_293k - 1) < [0.03, 0.02, 0.12])
    assert np.all(np.abs(here / point_293k - 1) < np.abs(np.array(BRUNETON_OZONE_CROSS_SECTION) / point_293k - 1))


def test_ozone_is_linear_between_band_centres():
    """Halfway between two band centres the value is the mean of theirs (piecewise linear,
    not stepped or smoothed)."""
    centres = np.array([0.545, 0.555, 0.845, 0.855])
    at = ozone_cross_section(centres)
    halfway = ozone_cross_section([0.550, 0.850])
    assert halfway == pytest.approx([0.5 * (at[0] + at[1]), 0.5 * (at[2] + at[3])], rel=1e-12)


def test_ozone_table_is_packaged_and_cites_its_sources():
    """The CSV is under a package-data glob of pyproject.toml (so a wheel installs it) and
    its header names both measurements it comes from."""
    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["atmos"]
    assert "data/*.csv" in package_data
    header = (ROOT / "atmos" / "data" / "ozone_cross_section.csv").read_text(encoding="utf-8")
    assert all(name in header for name in ("Serdyuchenko", "Gorshelev", "Bogumil", "Bruneton", "Atmos. Meas."))


@pytest.mark.parametrize("bad", [0.3449, 0.9951, [0.55, np.nan], ["blue"], []])
def test_ozone_bad_wavelengths_are_input_errors(bad):
    """Outside the table's 0.345–0.995 µm, non-finite or non-numeric: InputError on wavelengths."""
    with pytest.raises(InputError) as error:
        ozone_cross_section(bad)
    assert error.value.field == "wavelengths"


# -- colour ---------------------------------------------------------------------------------


def test_dense_samples_give_colours_xyz_of_smooth_spectra():
    """48 samples 10 nm apart of D65 and of a 5000 K blackbody give colour's 1 nm XYZ
    (``sd_to_XYZ``, k = 1) within 0.05 % (the brief's bound: 0.5 %)."""
    for sd in (D65.copy().align(CMFS.shape), colour.sd_blackbody(5000, CMFS.shape)):
        assert _xyz(sd[TEN_NM], TEN_NM) == pytest.approx(_reference_xyz(sd), rel=5e-4)


def test_piecewise_linear_spectra_are_integrated_exactly():
    """A spectrum linear between five uneven samples, held beyond them, against a 0.01 nm
    Riemann sum of (interpolated spectrum × interpolated CMFs): agreement to 1e-7, in
    whatever order the samples come."""
    nm = np.array([391.3, 455.0, 512.7, 640.1, 777.7])
    values = np.array([0.3, 2.0, 1.1, 1.7, 0.2])
    x = np.arange(360.0, 830.0, 0.01) + 0.005
    weights = np.interp(x, nm, values)[:, None] * np.stack([np.interp(x, CMFS.wavelengths, CMFS.values[:, c])
                                                           for c in range(3)], axis=1)
    expected = weights.sum(axis=0) * 0.01
    xyz = _xyz(values, nm)
    assert xyz == pytest.approx(expected, rel=1e-7)
    order = [3, 0, 4, 2, 1]
    assert _xyz(values[order], nm[order]) == pytest.approx(xyz, rel=1e-12)


def test_flat_spectrum_is_equal_energy_white():
    """A flat spectrum's chromaticity is (1/3, 1/3) and its Y the integral of ȳ (106.86):
    from one sample (held everywhere), three, or 48."""
    for nm in ([550.0], [440.0, 550.0, 680.0], TEN_NM):
        xyz = _xyz(np.full(len(nm), 2.0), nm)
        assert xyz[:2] / xyz.sum() == pytest.approx([1 / 3, 1 / 3], abs=2e-4)
        assert xyz[1] == pytest.approx(2.0 * np.trapezoid(CMFS.values[:, 1], CMFS.wavelengths), rel=1e-9)


def test_d65_is_grey_in_srgb_and_adaptation_free_in_acescg():
    """D65 (sRGB's white) comes out with R = G = B within 0.05 %; in ACEScg (white near D60)
    it is colour's ``XYZ_to_RGB`` with no chromatic adaptation, so not grey."""
    rgb = spectrum_to_rgb(D65[TEN_NM], TEN_NM / 1000)
    assert rgb / rgb[1] == pytest.approx([1.0, 1.0, 1.0], rel=5e-4)
    aces = spectrum_to_rgb(D65[TEN_NM], TEN_NM / 1000, colourspace="ACEScg")
    expected = colour.XYZ_to_RGB(rgb @ SRGB_TO_XYZ.T, "ACEScg", illuminant=None, chromatic_adaptation_transform=None)
    assert aces == pytest.approx(expected, rel=1e-3)
    assert abs(aces[2] / aces[0] - 1) > 0.02


def test_linear_in_the_spectrum_over_any_batch_shape():
    """f(a·s + b·t) = a·f(s) + b·f(t) for (2, 3, 7) batches: no normalisation hides inside."""
    rng = np.random.default_rng(1)
    nm = np.arange(440.0, 681.0, 40.0)
    s, t = rng.uniform(0, 2, (2, 2, 3, 7))
    left = spectrum_to_rgb(0.7 * s - 1.3 * t, nm / 1000)
    assert left.shape == (2, 3, 3)
    assert left == pytest.approx(0.7 * spectrum_to_rgb(s, nm / 1000) - 1.3 * spectrum_to_rgb(t, nm / 1000), rel=1e-12)


@pytest.mark.parametrize("camera", ["Nikon 5100 (NPL)", "Sigma SDMerill (NPL)"])
def test_camera_raw_rgb_of_d65(camera):
    """Through each of colour's camera sensitivities D65 gives finite, positive raw RGB,
    colour's ``sd_to_XYZ`` with the sensitivities as observer within 0.5 %."""
    sensitivities = colour.MSDS_CAMERA_SENSITIVITIES[camera]
    rgb = spectrum_to_rgb(D65[TEN_NM], TEN_NM / 1000, camera=camera)
    assert np.all(np.isfinite(rgb)) and np.all(rgb > 0)
    reference = colour.sd_to_XYZ(D65.copy().align(sensitivities.shape), sensitivities,
                                 illuminant=colour.sd_ones(sensitivities.shape), k=1, method="Integration") * 100
    assert rgb == pytest.approx(reference, rel=5e-3)


def test_jit_grad_and_dtype_pass_through():
    """Under jit a float32 JAX batch gives float32 RGB equal to NumPy's, and the gradient of
    the summed RGB with respect to the spectrum is the matrix's row sums."""
    nm = np.arange(440.0, 681.0, 40.0)
    matrix = spectrum_to_rgb_matrix(nm / 1000)
    spectra = jnp.linspace(0.5, 1.5, 4 * 7, dtype=jnp.float32).reshape(4, 7)
    rgb = jax.jit(lambda s: spectrum_to_rgb(s, nm / 1000))(spectra)
    assert rgb.dtype == jnp.float32
    assert np.asarray(rgb) == pytest.approx(np.asarray(spectra, np.float64) @ matrix, rel=1e-5)
    grad = jax.grad(lambda s: spectrum_to_rgb(s, nm / 1000).sum())(spectra[0])
    assert np.asarray(grad) == pytest.approx(matrix.sum(axis=1), rel=1e-5)


def test_three_samples_cost_a_few_delta_e_on_a_blue_sky_and_holding_beats_zero():
    """D65·λ⁻⁴ from 680/550/440 nm alone is 1–5 ΔE2000 from its 48-sample colour, 10 nm
    samples 0.1 at most; and holding the ends beats a spectrum cut to zero beyond them
    (two zero samples 0.01 nm outside), the choice the docstring defends."""
    def lab(xyz, scale):
        return colour.XYZ_to_Lab(xyz * scale)

    nm = np.array([680.0, 550.0, 440.0])
    sky = D65.copy().align(CMFS.shape)
    dense_xyz = _xyz(sky[TEN_NM] * (TEN_NM / 550) ** -4, TEN_NM)
    scale = 1 / dense_xyz[1]
    three = _xyz(sky[nm] * (nm / 550) ** -4, nm)
    held = colour.delta_E(lab(dense_xyz, scale), lab(three, scale), method="CIE 2000")
    assert 1.0 < held < 5.0
    cut_nm = np.concatenate([nm, [nm.max() + 0.01, nm.min() - 0.01]])
    cut = _xyz(np.concatenate([sky[nm] * (nm / 550) ** -4, [0.0, 0.0]]), cut_nm)
    assert colour.delta_E(lab(dense_xyz, scale), lab(cut, scale), method="CIE 2000") > 3 * held
    five_nm_apart = np.arange(360.0, 680.0, 5.0)  # 64 samples, 360–675 nm
    assert colour.delta_E(lab(dense_xyz, scale), lab(_xyz(sky[five_nm_apart] * (five_nm_apart / 550) ** -4,
                                                          five_nm_apart), scale), method="CIE 2000") < 0.1


def test_matrix_is_a_fresh_copy():
    """The cached weights cannot be changed through a returned matrix."""
    first = spectrum_to_rgb_matrix([0.44, 0.55])
    first[:] = 0.0
    assert np.all(spectrum_to_rgb_matrix([0.44, 0.55])[:, 1] > 0)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"colourspace": "sRBG"}, "colourspace"), ({"colourspace": 3}, "colourspace"),
    ({"camera": "Canon"}, "camera"), ({"camera": ["Nikon 5100 (NPL)"]}, "camera"),
    ({"wavelengths": np.linspace(0.4, 0.7, 65)}, "wavelengths"), ({"wavelengths": [0.44, 0.44, 0.55]}, "wavelengths"),
    ({"wavelengths": [[0.44, 0.55]]}, "wavelengths"), ({"wavelengths": [0.44, -0.55]}, "wavelengths"),
    ({"wavelengths": []}, "wavelengths"), ({"radiance": np.ones(4)}, "radiance"), ({"radiance": 1.0}, "radiance"),
    ({"radiance": ["a", "b", "c"]}, "radiance"),
])
def test_colour_bad_input_names_the_field(kwargs, field):
    """Unknown colourspace or camera, 0 or > 64 or repeated or 2-D wavelengths, and a radiance
    whose last axis is not N long: InputErrors naming the argument."""
    args = {"radiance": np.ones(3), "wavelengths": [0.68, 0.55, 0.44]} | kwargs
    with pytest.raises(InputError) as error:
        spectrum_to_rgb(**args)
    assert error.value.field == field


def test_traced_wavelengths_are_refused_with_the_fix():
    """Wavelengths traced under jit have no value to build the matrix from: an InputError
    that says to build it outside."""
    with pytest.raises(InputError, match="outside the traced function") as error:
        jax.jit(lambda w: spectrum_to_rgb(jnp.ones(3), w))(jnp.array([0.68, 0.55, 0.44]))
    assert error.value.field == "wavelengths"
