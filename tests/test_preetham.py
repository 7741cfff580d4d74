"""The independent Preetham et al. (1999) sky of data_synthetic/preetham.py and the reference
images made from it.

Numbers quoted from the paper are the entries of its appendix A.2 (the Perez coefficient
tables, the zenith-luminance formula and the zenith-chromaticity matrices); the other checks
are closed forms of the model's structure (a ratio of Perez functions, equal to 1 at the
zenith), geometric symmetry, and colour-science's own colorimetry.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import fuzz_examples
from hypothesis import given, settings
from hypothesis import strategies as st

import atmos

DATA = Path(__file__).resolve().parents[1] / "data_synthetic"
REFERENCE = DATA / "reference_images"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, DATA / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


preetham = _load("preetham")


def direction(zenith_angle, azimuth):
    """Unit vector with the given zenith angle and azimuth (from +y towards +x) [rad]."""
    return np.array([math.sin(zenith_angle) * math.sin(azimuth), math.sin(zenith_angle) * math.cos(azimuth),
                     math.cos(zenith_angle)])


def test_zenith_luminance_at_clear_sky_with_overhead_sun():
    """Y_z(T = 2, θs = 0) is the paper's formula evaluated by hand: χ = (4/9 − 2/120)π,
    (4.0453·2 − 4.9710) tan χ − 0.2155·2 + 2.4192 = 3.1196 tan χ + 1.9882 = 15.50 kcd/m²;
    a wrong coefficient or sign would move it."""
    chi = (4 / 9 - 2 / 120) * math.pi
    assert math.isclose(math.tan(chi), 4.33148, rel_tol=1e-5)
    assert math.isclose(preetham.zenith_luminance(2.0, 0.0), 3.1196 * math.tan(chi) + 1.9882, rel_tol=1e-12)
    assert math.isclose(preetham.zenith_luminance(2.0, 0.0), 15.5007, rel_tol=1e-5)


@pytest.mark.parametrize("turbidity", [2.0, 3.0, 5.0, 10.0])
def test_zenith_luminance_with_the_sun_on_the_horizon(turbidity):
    """At θs = π/2, χ = 0 and tan χ = 0, so Y_z = 2.4192 − 0.2155 T exactly (the formula's
    constant terms, appendix A.2), and Y_z falls as the sun sets."""
    assert math.isclose(preetham.zenith_luminance(turbidity, math.pi / 2), 2.4192 - 0.2155 * turbidity,
                        rel_tol=1e-12, abs_tol=1e-12)
    values = [preetham.zenith_luminance(turbidity, s) for s in np.linspace(0, math.pi / 2, 19)]
    assert all(a > b for a, b in zip(values, values[1:]))


@pytest.mark.parametrize("turbidity", [2.0, 3.0, 5.0])
def test_zenith_chromaticity_with_overhead_sun_is_the_matrices_last_column(turbidity):
    """At θs = 0 only the θs⁰ column of the appendix matrices survives:
    x_z = 0.00394 T + 0.25886, y_z = 0.00516 T + 0.26688 (the paper's entries)."""
    x_z, y_z = preetham.zenith_chromaticity(turbidity, 0.0)
    assert math.isclose(x_z, 0.00394 * turbidity + 0.25886, rel_tol=1e-12)
    assert math.isclose(y_z, 0.00516 * turbidity + 0.26688, rel_tol=1e-12)


def test_zenith_is_bluer_than_white_for_daytime_suns():
    """A clear zenith sky is bluish: x_z and y_z below the equal-energy white's 1/3 for every
    T in [2, 10] and sun up to 60° from the zenith (fails if the matrices are transposed)."""
    for t in np.linspace(2, 10, 9):
        for s in np.radians(np.linspace(0, 60, 7)):
            x_z, y_z = preetham.zenith_chromaticity(t, s)
            assert 0.2 < x_z < 1 / 3 and 0.2 < y_z < 1 / 3, (t, s, x_z, y_z)


def test_perez_coefficients_are_the_appendix_rows():
    """A…E at T = 2 and T = 3 are slope·T + intercept of the appendix tables, e.g.
    A_Y(2) = 0.1787·2 − 1.4630 = −1.1056 and D_y(3) = −0.0441·3 − 1.6537 = −1.7860."""
    c2, c3 = preetham.perez_coefficients(2.0), preetham.perez_coefficients(3.0)
    assert math.isclose(c2["Y"][0], -1.1056, rel_tol=1e-12)
    assert math.isclose(c3["y"][3], -1.7860, rel_tol=1e-12)
    assert math.isclose(c3["x"][2], -0.0004 * 3 + 0.2125, rel_tol=1e-12)


def test_perez_closed_form():
    """F(0, 0) with (A, B, C, D, E) = (1, −1, 1, −1, 1) is (1 + e⁻¹)(1 + 1 + 1); F(θ, π/2)
    with the same is (1 + e^{−1/cos θ})(1 + e^{−π/2}); at the horizon e^{B/cos θ} → 0."""
    coefficients = (1.0, -1.0, 1.0, -1.0, 1.0)
    assert math.isclose(preetham.perez(0.0, 0.0, coefficients), 3 * (1 + math.exp(-1)), rel_tol=1e-12)
    theta = 1.1
    assert math.isclose(preetham.perez(theta, math.pi / 2, coefficients),
                        (1 + math.exp(-1 / math.cos(theta))) * (1 + math.exp(-math.pi / 2)), rel_tol=1e-12)
    assert math.isclose(preetham.perez(math.pi / 2, math.pi / 2, coefficients), 1 + math.exp(-math.pi / 2),
                        rel_tol=1e-12)


@pytest.mark.parametrize(("turbidity", "sun_deg"), [(2.0, 80.0), (3.0, 60.0), (5.0, 30.0)])
def test_luminance_ratio_is_the_perez_ratio(turbidity, sun_deg):
    """Y(θ, γ)/Y_z = F_Y(θ, γ)/F_Y(0, θs) (the model's definition), and the zenith view
    returns the zenith values exactly: fails if the normalisation uses the wrong angle."""
    s = math.radians(sun_deg)
    sun = direction(s, 0.0)
    rng = np.random.default_rng(3)
    views = np.array([direction(rng.uniform(0, 1.5), rng.uniform(-math.pi, math.pi)) for _ in range(50)])
    xyY = preetham.sky_xyY_directions(views, sun, turbidity)
    theta = np.arccos(views[:, 2])
    gamma = np.arccos(np.clip(views @ sun, -1, 1))
    c = preetham.perez_coefficients(turbidity)
    expected = preetham.perez(theta, gamma, c["Y"]) / preetham.perez(0.0, s, c["Y"])
    np.testing.assert_allclose(xyY[:, 2] / preetham.zenith_luminance(turbidity, s), expected, rtol=1e-12)
    zenith = preetham.sky_xyY_directions(np.array([0.0, 0.0, 1.0]), sun, turbidity)
    x_z, y_z = preetham.zenith_chromaticity(turbidity, s)
    np.testing.assert_allclose(zenith, [x_z, y_z, preetham.zenith_luminance(turbidity, s)], rtol=1e-12)


def test_symmetric_about_the_suns_vertical():
    """Views mirrored across the vertical plane through the sun have the same colour (the
    model depends on θ and γ only): fails if the azimuth enters other than through γ."""
    sun = direction(math.radians(50), 0.4)
    rng = np.random.default_rng(5)
    for _ in range(20):
        theta, offset = rng.uniform(0, 1.55), rng.uniform(0, math.pi)
        left = preetham.sky_xyY_directions(direction(theta, 0.4 - offset), sun, 3.0)
        right = preetham.sky_xyY_directions(direction(theta, 0.4 + offset), sun, 3.0)
        np.testing.assert_allclose(left, right, rtol=1e-12)


@pytest.mark.parametrize("turbidity", [2.0, 3.0, 5.0])
@pytest.mark.parametrize("sun_deg", [10.0, 30.0, 60.0])
def test_brighter_near_the_sun(turbidity, sun_deg):
    """Along the sun's almucantar (views at the sun's zenith angle) the luminance falls
    monotonically from 2° to 90° of azimuth away from the sun (circumsolar brightening)."""
    s = math.radians(90 - sun_deg)
    sun = direction(s, 0.0)
    views = np.array([direction(s, math.radians(a)) for a in np.linspace(2, 90, 23)])
    Y = preetham.sky_xyY_directions(views, sun, turbidity)[:, 2]
    assert np.all(np.diff(Y) < 0), Y


@settings(max_examples=fuzz_examples(200))
@given(theta=st.floats(0.0, math.pi / 2, exclude_max=True), azimuth=st.floats(-math.pi, math.pi),
       sun_zenith=st.floats(0.0, math.pi / 2), turbidity=st.floats(2.0, 10.0))
def test_finite_and_positive_above_the_horizon(theta, azimuth, sun_zenith, turbidity):
    """Every direction above the horizon has finite chromaticities in (0, 1), a luminance
    > 0 and finite RGB with every channel ≥ 0 (inside the primaries' gamut), for every
    turbidity and sun in the model's range."""
    sun = direction(sun_zenith, 0.0)
    xyY = preetham.sky_xyY_directions(direction(theta, azimuth), sun, turbidity)
    rgb = preetham.xyY_to_rgb(xyY)
    assert np.all(np.isfinite(xyY)) and np.all(np.isfinite(rgb))
    assert 0 < xyY[0] < 1 and 0 < xyY[1] < 1 and xyY[2] > 0
    assert np.all(rgb >= 0), rgb


def test_rgb_space_primaries_and_white():
    """The equal-energy white (x = y = 1/3) maps to R = G = B = Y, and a monochromatic
    550 nm stimulus (its CIE 1931 chromaticity from colour-science) to pure G: the space's
    primaries are atmos's wavelengths and its white is E, with no chromatic adaptation."""
    np.testing.assert_allclose(preetham.xyY_to_rgb([1 / 3, 1 / 3, 2.0]), [2.0, 2.0, 2.0], rtol=1e-9)
    import colour

    xy = colour.XYZ_to_xy(colour.wavelength_to_XYZ(550))
    rgb = preetham.xyY_to_rgb([xy[0], xy[1], 1.0])
    assert abs(rgb[0]) < 1e-9 and abs(rgb[2]) < 1e-9 and rgb[1] > 0


def test_documented_rayleigh_mismatch():
    """The module docstring's numbers for a λ⁻⁴ spectrum: samples R/G = (680/550)⁻⁴ = 0.428
    and B/G = (440/550)⁻⁴ = 2.441; tristimulus 0.382 and 2.064 (colour-science)."""
    ratios = preetham.rayleigh_channel_ratios()
    np.testing.assert_allclose(ratios["samples"], [(680 / 550) ** -4, (440 / 550) ** -4], rtol=1e-12)
    np.testing.assert_allclose(ratios["tristimulus"], [0.382, 2.064], atol=1e-3)


@pytest.mark.parametrize(("field", "call"), [
    ("turbidity", lambda: preetham.zenith_luminance(1.0, 0.3)),
    ("turbidity", lambda: preetham.perez_coefficients(float("nan"))),
    ("sun_zenith", lambda: preetham.zenith_chromaticity(3.0, 1.7)),
    ("sun_direction", lambda: preetham.sky_xyY_directions([0, 0, 1], [0, 1, -0.1], 3.0)),
])
def test_bad_input_names_the_field(field, call):
    """Out-of-range turbidity or a sun below the horizon raise atmos.InputError naming the
    field (outside its range the model is an extrapolation or undefined)."""
    with pytest.raises(atmos.InputError) as info:
        call()
    assert info.value.field == field


# -- the committed reference images ---------------------------------------------------------

REFERENCE_NAMES = sorted(p.name[: -len(".preetham.json")] for p in REFERENCE.glob("*.preetham.json"))


def test_reference_set_is_small_and_complete():
    """At most 12 images, each ≤ 96×64, under 2 MB in all, each with its scene, model
    parameters and mask: the brief's limits, and what the benchmark reads."""
    assert 8 <= len(REFERENCE_NAMES) <= 12
    assert sum(p.stat().st_size for p in REFERENCE.iterdir()) < 2_000_000
    for name in REFERENCE_NAMES:
        for suffix in (".exr", ".scene.json", ".mask.png"):
            assert (REFERENCE / f"{name}{suffix}").is_file(), name + suffix
        pixels, _ = atmos.read_image(REFERENCE / f"{name}.exr")
        assert pixels.shape[0] * pixels.shape[1] <= 96 * 64 and pixels.shape[2] == 3


@pytest.mark.parametrize("name", REFERENCE_NAMES[:3])
def test_reference_image_is_the_model(name):
    """A committed image equals the Preetham sky evaluated afresh on its scene's camera
    rays with its recorded turbidity (float32 storage), masked pixels are 0, and every
    unmasked pixel looks above the horizon: fails if images and sidecars drift apart."""
    info = json.loads((REFERENCE / f"{name}.preetham.json").read_text(encoding="utf-8"))
    scene = atmos.load_scene(REFERENCE / f"{name}.scene.json")
    pixels, _ = atmos.read_image(REFERENCE / f"{name}.exr")
    mask, _ = atmos.read_image(REFERENCE / f"{name}.mask.png")
    keep = mask[..., 0] > 0.5
    _, directions = atmos.camera_rays(scene.camera)
    directions = np.asarray(directions, np.float64)
    zenith = np.asarray(scene.camera.position, np.float64)
    assert np.all(preetham.above_horizon(directions[keep], zenith))
    expected = preetham.sky_rgb(directions[keep], scene.sun_direction, info["turbidity"], zenith) * info["scale"]
    np.testing.assert_allclose(pixels[keep][:, :3], expected, rtol=1e-5)
    assert np.all(pixels[~keep][:, :3] == 0)
    sun_elevation = math.degrees(math.asin(scene.sun_direction @ zenith / np.linalg.norm(scene.sun_direction)
                                           / np.linalg.norm(zenith)))
    assert math.isclose(sun_elevation, info["sun_elevation_deg"], abs_tol=1e-6)
