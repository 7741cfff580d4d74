"""Exports to Bruneton's precomputed model (C++ ``atmosphere::Model``) and to three.js
(``@takram/three-atmosphere``), and their imports.

The conversions are pinned to the engines' published values, not to our own output:

- Bruneton: ``Demo::InitModel`` of ebruneton/precomputed_atmospheric_scattering,
  atmosphere/demo/demo.cc — its formulas (Rayleigh ``kRayleigh·λ⁻⁴``, Mie from the Ångström
  ``kMieAngstromBeta / kMieScaleHeight``, ozone ``kMaxOzoneNumberDensity ×
  kOzoneCrossSection``) evaluated here at 680, 550, 440 nm; the exported C++ is compiled and
  run against a stub Model that prints what it is given.
- three.js: the defaults of ``AtmosphereParameters`` in takram-design-engineering/
  three-geospatial, packages/atmosphere/src/AtmosphereParameters.ts; the exported module is
  run by node against stubs of the package and of three.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import require_tool

import atmos
from atmos import ParameterError
from atmos._engines import _bruneton, _three, atmosphere_from_physical, physical_atmosphere

STUBS = Path(__file__).parent / "engine_stubs"
PRESET_NAMES = tuple(atmos.PRESETS)

# ---- Bruneton's demo (atmosphere/demo/demo.cc, Demo::InitModel), in its units (m, m⁻¹) ----
DEMO_BOTTOM_RADIUS = 6360000.0
DEMO_TOP_RADIUS = 6420000.0
DEMO_RAYLEIGH = 1.24062e-6
DEMO_RAYLEIGH_SCALE_HEIGHT = 8000.0
DEMO_MIE_SCALE_HEIGHT = 1200.0
DEMO_MIE_ANGSTROM_ALPHA = 0.0
DEMO_MIE_ANGSTROM_BETA = 5.328e-3
DEMO_MIE_SINGLE_SCATTERING_ALBEDO = 0.9
DEMO_MIE_PHASE_FUNCTION_G = 0.8
DEMO_GROUND_ALBEDO = 0.1
DEMO_DOBSON_UNIT = 2.687e20
DEMO_MAX_OZONE_NUMBER_DENSITY = 300.0 * DEMO_DOBSON_UNIT / 15000.0
# kOzoneCrossSection[(l - 360) / 10] and kSolarIrradiance[(l - 360) / 10] at l = 680, 550, 440
# (entries 32, 19 and 8 of the demo's 48-entry tables).
DEMO_OZONE_CROSS_SECTION = {680: 1.209e-25, 550: 3.5e-25, 440: 1.582e-26}
DEMO_SOLAR_IRRADIANCE = {680: 1.474, 550: 1.8504, 440: 1.91198}
DEMO_SUN_ANGULAR_RADIUS = 0.00935 / 2.0
DEMO_LENGTH_UNIT_IN_METERS = 1000.0
DEMO_MAX_SUN_ZENITH_ANGLE = 102.0 / 180.0 * math.pi  # with half precision, the demo's default


def demo_model_arguments(wavelengths_nm=(440, 550, 680), angstrom_alpha=DEMO_MIE_ANGSTROM_ALPHA) -> dict:
    """The demo's Model arguments, its loop body evaluated at ``wavelengths_nm`` (with its kMieAngstromAlpha, 0 in the
    demo, or ``angstrom_alpha``)."""
    rayleigh, mie_scattering, mie_extinction, absorption = [], [], [], []
    for wavelength in wavelengths_nm:
        lam = wavelength * 1e-3  # µm, as the demo
        mie = DEMO_MIE_ANGSTROM_BETA / DEMO_MIE_SCALE_HEIGHT * lam ** -angstrom_alpha
        rayleigh.append(DEMO_RAYLEIGH * lam ** -4)
        mie_scattering.append(mie * DEMO_MIE_SINGLE_SCATTERING_ALBEDO)
        mie_extinction.append(mie)
        absorption.append(DEMO_MAX_OZONE_NUMBER_DENSITY * DEMO_OZONE_CROSS_SECTION[wavelength])
    return {
        "wavelengths": [float(w) for w in wavelengths_nm],
        "solar_irradiance": [DEMO_SOLAR_IRRADIANCE[w] for w in wavelengths_nm],
        "sun_angular_radius": DEMO_SUN_ANGULAR_RADIUS,
        "bottom_radius": DEMO_BOTTOM_RADIUS,
        "top_radius": DEMO_TOP_RADIUS,
        "rayleigh_density": [[0.0, 1.0, -1.0 / DEMO_RAYLEIGH_SCALE_HEIGHT, 0.0, 0.0]],
        "rayleigh_scattering": rayleigh,
        "mie_density": [[0.0, 1.0, -1.0 / DEMO_MIE_SCALE_HEIGHT, 0.0, 0.0]],
        "mie_scattering": mie_scattering,
        "mie_extinction": mie_extinction,
        "mie_phase_function_g": DEMO_MIE_PHASE_FUNCTION_G,
        "absorption_density": [[25000.0, 0.0, 0.0, 1.0 / 15000.0, -2.0 / 3.0], [0.0, 0.0, 0.0, -1.0 / 15000.0, 8.0 / 3.0]],
        "absorption_extinction": absorption,
        "ground_albedo": [DEMO_GROUND_ALBEDO] * len(wavelengths_nm),
        "max_sun_zenith_angle": DEMO_MAX_SUN_ZENITH_ANGLE,
        "length_unit_in_meters": DEMO_LENGTH_UNIT_IN_METERS,
        "num_precomputed_wavelengths": 3,  # the demo's radiance mode (15 with precomputed luminance)
        "combine_scattering_textures": True,
        "half_precision": True,
    }


# ---- @takram/three-atmosphere's defaults (packages/atmosphere/src/AtmosphereParameters.ts) ----
TAKRAM_DEFAULTS = {
    "solarIrradiance": [1.474, 1.8504, 1.91198],
    "bottomRadius": 6360000,
    "topRadius": 6420000,
    "rayleighDensity": [[0, 0, 0, 0, 0], [0, 1, -0.125, 0, 0]],
    "rayleighScattering": [0.005802, 0.013558, 0.0331],
    "mieDensity": [[0, 0, 0, 0, 0], [0, 1, -0.833333, 0, 0]],
    "mieScattering": [0.003996, 0.003996, 0.003996],
    "mieExtinction": [0.00444, 0.00444, 0.00444],
    "miePhaseFunctionG": 0.8,
    "absorptionDensity": [[25, 0, 0, 1 / 15, -2 / 3], [0, 0, 0, -1 / 15, 8 / 3]],
    "absorptionExtinction": [0.00065, 0.001881, 0.000085],
    "groundAlbedo": [0.1, 0.1, 0.1],
}


def same_to_significant_digits(actual, expected, digits: int = 3) -> bool:
    """Whether ``actual`` rounds to ``expected`` at its ``digits`` significant digits (nested lists)."""
    actual, expected = np.asarray(actual, dtype=np.float64), np.asarray(expected, dtype=np.float64)
    if actual.shape != expected.shape:
        return False
    magnitude = np.floor(np.log10(np.where(expected == 0, 1.0, np.abs(expected))))
    half_unit = np.where(expected == 0, 1e-12, 0.5 * 10.0 ** (magnitude - (digits - 1)))
    return bool(np.all(np.abs(actual - expected) <= half_unit * (1 + 1e-9)))


def _needs(tool: str) -> str:
    """The path of ``tool`` (g++ or node, Debian packages g++ and nodejs), or a skip (a failure in CI)."""
    return require_tool(tool, "the syntax check of the engine exports (Debian packages g++, nodejs)")


def _stub_include(tmp_path: Path) -> Path:
    include = tmp_path / "include"
    (include / "atmosphere").mkdir(parents=True, exist_ok=True)
    (include / "atmosphere" / "model.h").write_text(f'#include "{STUBS / "atmosphere_model_stub.h"}"\n')
    return include


def run_cpp_export(text: str, tmp_path: Path) -> dict:
    """Compile ``text`` with the printing stub Model, run ``MakeAtmosModel()``, return its arguments."""
    gxx = _needs("g++")
    include = _stub_include(tmp_path)
    (tmp_path / "export.h").write_text(text)
    (tmp_path / "main.cc").write_text('#include "export.h"\nint main() { MakeAtmosModel()->Init(); return 0; }\n')
    binary = tmp_path / "print_model"
    subprocess.run([gxx, "-std=c++11", "-Wall", "-Werror", f"-I{include}", f"-I{tmp_path}", str(tmp_path / "main.cc"),
                    str(STUBS / "atmosphere_model_print.cc"), "-o", str(binary)], check=True, capture_output=True)
    return json.loads(subprocess.run([str(binary)], check=True, capture_output=True, text=True).stdout)


def run_js_export(text: str, tmp_path: Path) -> dict:
    """Run the exported module with node against stub packages; the options it gives AtmosphereParameters."""
    node = _needs("node")
    for package, stub in (("@takram/three-atmosphere", "three_atmosphere_stub.mjs"), ("three", "three_stub.mjs")):
        folder = tmp_path / "node_modules" / package
        folder.mkdir(parents=True, exist_ok=True)
        shutil.copy(STUBS / stub, folder / "index.mjs")
        (folder / "package.json").write_text(json.dumps({"name": package, "type": "module", "exports": "./index.mjs"}))
    (tmp_path / "export.mjs").write_text(text)
    (tmp_path / "run.mjs").write_text(
        "import { atmosphereParameters, generateAtmosphereTextures } from './export.mjs'\n"
        "const textures = await generateAtmosphereTextures({})\n"
        "if (textures.atmosphere !== atmosphereParameters) throw new Error('generator got other parameters')\n"
        "const o = atmosphereParameters.options\n"
        "const plain = v => v instanceof Array ? v.map(plain) : typeof v !== 'object' ? v\n"
        "  : 'x' in v ? [v.x, v.y, v.z] : 'r' in v ? [v.r, v.g, v.b]\n"
        "  : [v.width, v.expTerm, v.expScale, v.linearTerm, v.constantTerm]\n"
        "console.log(JSON.stringify(Object.fromEntries(Object.entries(o).map(([k, v]) => [k, plain(v)]))))\n")
    result = subprocess.run([node, "run.mjs"], cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def assert_same_atmosphere(actual: atmos.Atmosphere, expected: atmos.Atmosphere, rtol: float) -> None:
    got, want = actual.to_dict(), expected.to_dict()
    for key in want:
        np.testing.assert_allclose(got[key], want[key], rtol=rtol, atol=0, err_msg=key)


def assert_same_physical(actual, expected, rtol: float) -> None:
    for field in expected.__dataclass_fields__:
        np.testing.assert_allclose(getattr(actual, field), getattr(expected, field), rtol=rtol, atol=1e-300,
                                   err_msg=field)


# ---- the engines' published defaults ----


def test_bruneton_earth_full_is_the_demo_model(tmp_path):
    """earth_full exported to Bruneton's model gives the Model exactly the arguments of the demo's
    InitModel (atmosphere/demo/demo.cc) at 440, 550, 680 nm: Rayleigh, Mie, ozone absorption and
    its tent, radii, g, ground albedo, solar irradiance, sun size and the demo's settings. Every
    value agrees to float rounding (rtol 1e-12), so also to the 3 significant digits asked."""
    printed = run_cpp_export(_bruneton.export(atmos.preset("earth_full")), tmp_path)
    expected = demo_model_arguments()
    assert list(printed) == list(_bruneton.MODEL_ARGUMENTS) == list(expected)
    for name, value in expected.items():
        np.testing.assert_allclose(printed[name], value, rtol=1e-12, atol=1e-15, err_msg=name)
        assert same_to_significant_digits(printed[name], value), name


def test_bruneton_angstrom_exponent_is_the_demos(tmp_path):
    """The demo's aerosol is kMieAngstromBeta / kMieScaleHeight · λ^−α with λ in µm (β at 1 µm; α = 0 in the demo).
    earth_full with angstrom_exponent = 1.3 and K_M, K_MA times 0.55^−α (atmos gives them at 0.55 µm) exports to the
    Model the Mie spectra of the demo's InitModel with kMieAngstromAlpha = 1.3, to float rounding: per wavelength in
    the ratio (λ_i / λ_j)^−α, the other arguments the demo's own."""
    alpha = 1.3
    base = atmos.preset("earth_full")
    hazy = base.replace(angstrom_exponent=alpha, K_M=float(base.K_M) * 0.55**-alpha,
                        K_MA=float(base.K_MA) * 0.55**-alpha)
    printed = run_cpp_export(_bruneton.export(hazy), tmp_path)
    expected = demo_model_arguments(angstrom_alpha=alpha)
    for name, value in expected.items():
        np.testing.assert_allclose(printed[name], value, rtol=1e-12, atol=1e-15, err_msg=name)
    mie = printed["mie_scattering"]  # at 440, 550, 680 nm
    np.testing.assert_allclose([m / mie[1] for m in mie], [(w / 550) ** -alpha for w in (440, 550, 680)], rtol=1e-12)
    assert "Mie colour: atmos's aerosol has Angstrom exponent 1.3" in _bruneton.export(hazy)


@pytest.mark.parametrize("engine", [_bruneton, _three], ids=lambda m: m.NAME)
def test_a_second_lobe_exports_g_eff_and_the_angstrom_colours(engine, tmp_path):
    """Bruneton's Model and three.js have one Mie lobe: with g2 = −0.4 of weight 0.25 beside g = 0.8 they get the lobes'
    first moment (1 − w) g + w g2 = 0.5 (the header says so); with α = −0.7 their per-channel Mie scattering and
    extinction are earth_full's times (λ_c / 0.55 µm)^0.7, run through the engine's stub (the Model's C++, node)."""
    atmosphere = atmos.preset("earth_full", g2=-0.4, g2_weight=0.25, angstrom_exponent=-0.7)
    run = run_cpp_export if engine is _bruneton else run_js_export
    got, grey = run(engine.export(atmosphere), tmp_path), run(engine.export(atmos.preset("earth_full")), tmp_path)
    if engine is _bruneton:  # increasing wavelengths
        keys, g, wavelengths = ("mie_scattering", "mie_extinction"), "mie_phase_function_g", (0.44, 0.55, 0.68)
    else:  # R, G, B
        keys, g, wavelengths = ("mieScattering", "mieExtinction"), "miePhaseFunctionG", (0.68, 0.55, 0.44)
    assert got[g] == pytest.approx(0.75 * 0.8 + 0.25 * -0.4, rel=1e-12) and grey[g] == 0.8
    for key in keys:
        np.testing.assert_allclose(np.divide(got[key], grey[key]), [(w / 0.55) ** 0.7 for w in wavelengths],
                                   rtol=1e-12, err_msg=key)
    assert "g_eff = (1 - w) g + w g2 = 0.5" in engine.export(atmosphere)


def test_three_earth_full_is_the_package_default(tmp_path):
    """earth_full exported to three.js gives AtmosphereParameters the package's own defaults
    (packages/atmosphere/src/AtmosphereParameters.ts), printed there to 4-6 digits, to 3
    significant digits. Not written (the package's defaults stay): sunAngularRadius 0.004675,
    muSMin cos(120°) and the radiance-to-luminance factors, which atmos has no values for."""
    options = run_js_export(_three.export(atmos.preset("earth_full")), tmp_path)
    assert set(options) == set(TAKRAM_DEFAULTS)
    for key, value in TAKRAM_DEFAULTS.items():
        assert same_to_significant_digits(options[key], value), (key, options[key], value)


def test_three_package_defaults_import_close_to_earth_full():
    """``new AtmosphereParameters()`` — the package's defaults, no atmos comment — imports as
    earth_full to 3 significant digits, the precision the defaults are printed with (0.00065
    km⁻¹ for the ozone's 0.00064972 at 680 nm, −0.833333 km⁻¹ for H_M = 1.2 km)."""
    imported = atmosphere_from_physical(_three.parse("const p = new AtmosphereParameters()\n")).to_dict()
    for key, value in atmos.preset("earth_full").to_dict().items():
        assert same_to_significant_digits(imported[key], value), (key, imported[key], value)


def test_bruneton_demo_style_file_imports_as_earth_full():
    """A file written the way demo.cc's InitModel is — named constexpr constants, layers built
    as ``DensityProfileLayer name(...)``, braces around a single layer, an inline ``new Model(...)``
    — at 3 wavelengths and without the atmos comment imports as earth_full (float rounding)."""
    demo = demo_model_arguments()

    def cpp(values):
        return "{" + ", ".join(repr(v) for v in values) + "}"

    text = f"""
    constexpr double kPi = 3.1415926;
    constexpr double kSunAngularRadius = 0.00935 / 2.0;
    constexpr double kLengthUnitInMeters = 1000.0;
    constexpr double kBottomRadius = 6360000.0;
    constexpr double kTopRadius = 6420000.0;
    constexpr double kRayleighScaleHeight = 8000.0;
    constexpr double kMieScaleHeight = 1200.0;
    constexpr double kMiePhaseFunctionG = 0.8;
    const double max_sun_zenith_angle = 102.0 / 180.0 * kPi;
    DensityProfileLayer rayleigh_layer(0.0, 1.0, -1.0 / kRayleighScaleHeight, 0.0, 0.0);
    DensityProfileLayer mie_layer(0.0, 1.0, -1.0 / kMieScaleHeight, 0.0, 0.0);
    std::vector<DensityProfileLayer> ozone_density = {{
        DensityProfileLayer(25000.0, 0.0, 0.0, 1.0 / 15000.0, -2.0 / 3.0),
        DensityProfileLayer(0.0, 0.0, 0.0, -1.0 / 15000.0, 8.0 / 3.0)}};
    std::vector<double> wavelengths = {cpp(demo["wavelengths"])};
    model_.reset(new Model(wavelengths, {cpp(demo["solar_irradiance"])}, kSunAngularRadius,
        kBottomRadius, kTopRadius, {{rayleigh_layer}}, {cpp(demo["rayleigh_scattering"])},
        {{mie_layer}}, {cpp(demo["mie_scattering"])}, {cpp(demo["mie_extinction"])}, kMiePhaseFunctionG,
        ozone_density, {cpp(demo["absorption_extinction"])}, {{0.1, 0.1, 0.1}}, max_sun_zenith_angle,
        kLengthUnitInMeters, 3, true, true));
    """
    imported = atmosphere_from_physical(_bruneton.parse(text))
    assert_same_atmosphere(imported, atmos.preset("earth_full"), rtol=1e-6)


def test_bruneton_spectral_file_is_sampled_at_the_model_wavelengths():
    """A spectrum at other than 3 wavelengths is read at the Model's own kLambdaR, G, B = 680,
    550, 440 nm, linearly, as atmosphere/model.cc interpolates: a ground albedo rising 0.1 → 0.4
    over 400 → 700 nm gives 0.38, 0.25, 0.14."""
    text = _bruneton.export(atmos.preset("earth_full"))
    text = "\n".join(line for line in text.splitlines() if "atmos: {" not in line)
    four = {"wavelengths": "{400.0, 500.0, 600.0, 700.0}", "ground_albedo": "{0.1, 0.2, 0.3, 0.4}"}
    lines = []
    for line in text.splitlines():
        name = line.split("=")[0].split()[-1] if line.startswith("  const") else None
        if name in four:
            line = f"  const std::vector<double> {name} = {four[name]};"
        elif name in ("solar_irradiance", "rayleigh_scattering", "mie_scattering", "mie_extinction",
                      "absorption_extinction"):
            line = f"  const std::vector<double> {name} = {{1e-6, 1e-6, 1e-6, 1e-6}};"
        lines.append(line)
    p = _bruneton.parse("\n".join(lines))
    assert p.wavelengths == pytest.approx((0.68, 0.55, 0.44), rel=1e-15)
    assert p.ground_albedo == pytest.approx((0.38, 0.25, 0.14), rel=1e-12)


# ---- import ∘ export ----


def _varied_atmospheres():
    """Every preset, and atmospheres that exercise what the defaults leave equal: unsorted
    wavelengths, per-channel sun and ozone, ground emission, a non-Earth planet without ozone."""
    yield from ((name, atmos.preset(name)) for name in PRESET_NAMES)
    yield "unsorted", atmos.preset("earth_full", wavelengths=(0.45, 0.62, 0.51), sun_intensity=(10.0, 22.0, 31.0),
                                   surface_color=(0.01, 0.02, 0.03), surface_albedo=(0.3, 0.2, 0.1), g=-0.3)
    yield "mars_like", atmos.preset("earth", planet_radius=3390.0, atmosphere_radius=3490.0, H_R=11.1, H_M=3.0,
                                    K_O=(0.0, 0.0, 0.0), K_MA=1e-4, ozone_height=40.0, ozone_half_width=5.0)


VARIED = dict(_varied_atmospheres())


@pytest.mark.parametrize("engine", [_bruneton, _three], ids=lambda m: m.NAME)
@pytest.mark.parametrize("name", list(VARIED))
def test_import_export_identity(engine, name):
    """parse ∘ export gives back the engine coefficients to float64 rounding (rtol 1e-12), and
    the atmosphere to float32 rounding (rtol 1e-6: atmos stores float32)."""
    atmosphere = VARIED[name]
    physical = engine.parse(engine.export(atmosphere))
    assert_same_physical(physical, physical_atmosphere(atmosphere), rtol=1e-12)
    assert_same_atmosphere(atmosphere_from_physical(physical), atmosphere, rtol=1e-6)


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_bruneton_identity_without_the_comment(name):
    """The Model holds wavelengths and solar irradiance itself, so without the ``atmos:`` comment
    only surface_color (ground emission, zero in every preset) is lost."""
    text = "\n".join(line for line in _bruneton.export(atmos.preset(name)).splitlines() if "atmos: {" not in line)
    assert_same_atmosphere(atmosphere_from_physical(_bruneton.parse(text)), atmos.preset(name), rtol=1e-6)


def test_ozone_free_file_with_any_absorption_profile():
    """Where nothing absorbs the profile does not matter: a non-tent one reads as the schema's
    tent instead of failing; with absorption it must be a tent (see the bad-input catalogue)."""
    text = _replace_line(_bruneton.export(atmos.preset("earth")), "const std::vector<DensityProfileLayer> absorption",
                         "const std::vector<DensityProfileLayer> absorption_density = {DensityProfileLayer()};")
    p = _bruneton.parse(text)
    assert (p.ozone_peak_height, p.ozone_half_width) == (25.0, 15.0)


# ---- the generated text is valid ----


@pytest.mark.parametrize("name", list(VARIED))
def test_cpp_export_compiles(name, tmp_path):
    """``g++ -fsyntax-only -Wall -Wextra -Werror`` against the stub of atmosphere/model.h."""
    gxx = _needs("g++")
    include = _stub_include(tmp_path)
    source = tmp_path / "export.cc"
    source.write_text(_bruneton.export(VARIED[name]) + "int main() { MakeAtmosModel()->Init(); return 0; }\n")
    result = subprocess.run([gxx, "-std=c++11", "-fsyntax-only", "-Wall", "-Wextra", "-Werror", f"-I{include}",
                             str(source)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("name", list(VARIED))
def test_js_export_passes_node_check(name, tmp_path):
    """``node --check`` on the .mjs (ES module syntax)."""
    node = _needs("node")
    path = tmp_path / f"atmosphere{_three.SUFFIX}"
    path.write_text(_three.export(VARIED[name]))
    result = subprocess.run([node, "--check", str(path)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("engine", [_bruneton, _three], ids=lambda m: m.NAME)
def test_header_says_what_is_approximated(engine):
    """The header names the version, the schema origin, every schema value and what is lost."""
    atmosphere = VARIED["unsorted"]
    text = engine.export(atmosphere)
    head = text.split("\n\n")[0]
    assert f"atmos {atmos.__version__}" in head and "generated from the parameter schema" in head
    assert all(f"{p.key} = " in head for p in atmos.PARAMETERS)
    assert "cannot represent" in head and "surface_color" in head and "sun_intensity" in head
    assert "(not ours" in head  # 450/620/510 nm are not 680/550/440
    assert '"surface_color": [0.01' in head  # the atmos: comment carries it


def test_module_interface():
    """Each engine module has the registry's interface (atmos/_engines: NAME, SUFFIX, ...)."""
    for engine, name, suffix in ((_bruneton, "bruneton", ".h"), (_three, "three", ".mjs")):
        assert (engine.NAME, engine.SUFFIX) == (name, suffix)
        assert engine.DESCRIPTION and engine.KEEPS and engine.LOSES
        assert callable(engine.export) and callable(engine.parse)


def test_registered():
    """Both are in the registry the CLI's --target and --from derive from."""
    from atmos._engines import ENGINES

    assert ENGINES["bruneton"] is _bruneton and ENGINES["three"] is _three


# ---- bad input: one ParameterError naming the field ----

EARTH_CPP = _bruneton.export(atmos.preset("earth_full"))
EARTH_JS = _three.export(atmos.preset("earth_full"))


def _replace_line(text: str, startswith: str, new: str) -> str:
    lines = text.splitlines()
    index = next(i for i, line in enumerate(lines) if line.strip().startswith(startswith))
    lines[index] = new
    return "\n".join(lines)


BAD_CPP = {
    "Model": EARTH_CPP.replace("      half_precision));", "      half_precision, 1));"),
    "wavelengths": _replace_line(EARTH_CPP, "const std::vector<double> wavelengths",
                                 "const std::vector<double> wavelengths = {680.0, 550.0, 440.0};"),
    "ground_albedo": _replace_line(EARTH_CPP, "const std::vector<double> ground_albedo",
                                   "const std::vector<double> ground_albedo = {0.1, 0.1};"),
    "rayleigh_density": _replace_line(EARTH_CPP, "const std::vector<DensityProfileLayer> rayleigh_density",
                                      "const std::vector<DensityProfileLayer> rayleigh_density = "
                                      "{DensityProfileLayer(0.0, 1.0, -1.25e-4, 1e-5, 0.0)};"),
    "absorption_density": _replace_line(EARTH_CPP, "const std::vector<DensityProfileLayer> absorption_density",
                                        "const std::vector<DensityProfileLayer> absorption_density = "
                                        "{DensityProfileLayer(0.0, 1.0, -1e-4, 0.0, 0.0)};"),
    "mie_extinction": _replace_line(EARTH_CPP, "const std::vector<double> mie_extinction",
                                    "const std::vector<double> mie_extinction = {1e-6, 1e-6, 1e-6};"),
    "top_radius": _replace_line(EARTH_CPP, "const double top_radius", "const double top_radius = kTop;"),
    "mie_phase_function_g": _replace_line(EARTH_CPP, "const double mie_phase_function_g",
                                          "const double mie_phase_function_g = sin(0.8);"),
}
BAD_JS = {
    "AtmosphereParameters": EARTH_JS.replace("new AtmosphereParameters(", "new Atmosphere("),
    "rayleighScattering": _replace_line(EARTH_JS, "rayleighScattering",
                                        "  rayleighScattering: new Vector3(0.0058, 0.0135),"),
    "mieDensity": _replace_line(EARTH_JS, "mieDensity",
                                "  mieDensity: [new DensityProfileLayer(0, 0, 0, 0, 1)],"),
}


@pytest.mark.parametrize(("engine", "field", "text"),
                         [(_bruneton, field, text) for field, text in BAD_CPP.items()]
                         + [(_three, field, text) for field, text in BAD_JS.items()],
                         ids=[f"bruneton-{f}" for f in BAD_CPP] + [f"three-{f}" for f in BAD_JS])
def test_bad_input_names_the_field(engine, field, text):
    with pytest.raises(ParameterError) as info:
        engine.parse(text)
    assert info.value.field == field, str(info.value)


def test_out_of_range_value_names_the_schema_key():
    """A readable file with a value atmos cannot hold fails in the schema, naming its key."""
    text = _replace_line(EARTH_CPP, "const double mie_phase_function_g", "const double mie_phase_function_g = 1.5;")
    with pytest.raises(ParameterError) as info:
        atmosphere_from_physical(_bruneton.parse(text))
    assert info.value.field == "g"
