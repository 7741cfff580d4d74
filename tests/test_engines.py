"""Exports to Unreal Engine's SkyAtmosphere and Unity HDRP's Physically Based Sky, their
imports, import ∘ export on every engine, and the ``atmos export --target ENGINE`` /
``atmos import --from ENGINE`` commands.

The conversions are pinned to the engines' published defaults, written out here from their
sources (not from atmos/_engines):

- Unreal: ``USkyAtmosphereComponent``'s constructor, Engine/Source/Runtime/Engine/Private/
  Components/SkyAtmosphereComponent.cpp (UE 4.26–5.x): ``RayleightScatteringRaw =
  FLinearColor(0.005802f, 0.013558f, 0.033100f)`` split into colour ÷ B and scale B,
  ``MieScatteringScale = 0.003996f``, ``MieAbsorptionScale = 0.000444f`` (white colours),
  ``MieAnisotropy = 0.8f``, scale heights 8 and 1.2 km, ``OtherAbsorptionRaw =
  FLinearColor(0.000650f, 0.001881f, 0.000085f)`` split by G, the tent (TipAltitude 25,
  TipValue 1, Width 15), radii 6360 / 6420 km, ``GroundAlbedo = FColor(170, 170, 170)``.
  The exported script is run against a stub ``unreal`` module (tests/engine_stubs/unreal_stub.py).
- Unity HDRP: ``PhysicallyBasedSky``'s Earth defaults, com.unity.render-pipelines.high-definition/
  Runtime/Sky/PhysicallyBasedSky/PhysicallyBasedSky.cs (HDRP 17): ``k_DefaultAirScatteringR/G/B
  = 5.8, 13.5, 33.1 / 1e6`` m⁻¹ "at 680, 550, 440 nm", ``k_DefaultAirScaleHeight = 8000``,
  aerosols ``ZenithOpacityFromExtinctionAndScaleHeight(10 / 1e6, 1200)`` with tint 0.9 and
  anisotropy 0.8, ``LayerDepthFromScaleHeight(H) = H / 0.144765``, ozone
  ``(0.00065, 0.00188, 0.00008) / 1000`` m⁻¹ × ``ozoneDensityDimmer`` 1 from 20 km over 20 km,
  ``groundTint (0.12, 0.10, 0.09)``, ``k_DefaultEarthRadius = 6.3781e6`` m. The exported C# is
  parsed with tree-sitter-c-sharp (no C# compiler here: no mcs, csc or dotnet).
- Bruneton's demo and three.js: tests/test_engines_bruneton_three.py.
"""

from __future__ import annotations

import importlib.util
import json
import math
import py_compile
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import require_module

import atmos
from atmos import ParameterError
from atmos._app._cli import main
from atmos._atmosphere import load_atmosphere
from atmos._engines import (
    ENGINES,
    IMPORTABLE,
    PhysicalAtmosphere,
    _unity,
    _unreal,
    export_engine,
    import_engine,
    physical_atmosphere,
)

STUBS = Path(__file__).parent / "engine_stubs"
PRESET_NAMES = tuple(atmos.PRESETS)


def same_to_significant_digits(actual, expected, digits: int = 3) -> bool:
    """Whether ``actual`` rounds to ``expected`` at its ``digits`` significant digits (nested lists)."""
    actual, expected = np.asarray(actual, dtype=np.float64), np.asarray(expected, dtype=np.float64)
    if actual.shape != expected.shape:
        return False
    magnitude = np.floor(np.log10(np.where(expected == 0, 1.0, np.abs(expected))))
    half_unit = np.where(expected == 0, 1e-12, 0.5 * 10.0 ** (magnitude - (digits - 1)))
    return bool(np.all(np.abs(actual - expected) <= half_unit * (1 + 1e-9)))


def assert_same_atmosphere(actual: atmos.Atmosphere, expected: atmos.Atmosphere, rtol: float) -> None:
    got, want = actual.to_dict(), expected.to_dict()
    for key in want:
        np.testing.assert_allclose(got[key], want[key], rtol=rtol, atol=0, err_msg=key)


def _varied_atmospheres():
    """Every preset, and atmospheres that exercise what the presets leave equal: unsorted
    wavelengths, per-channel sun, ozone and albedo, ground emission, a backward Mie lobe, a
    non-Earth planet without ozone, and an ozone tent reaching below the ground."""
    yield from ((name, atmos.preset(name)) for name in PRESET_NAMES)
    yield "unsorted", atmos.preset("earth_full", wavelengths=(0.45, 0.62, 0.51), sun_intensity=(10.0, 22.0, 31.0),
                                   surface_color=(0.01, 0.02, 0.03), surface_albedo=(0.3, 0.2, 0.1), g=-0.3)
    yield "mars_like", atmos.preset("earth", planet_radius=3390.0, atmosphere_radius=3490.0, H_R=11.1, H_M=3.0,
                                    K_O=(0.0, 0.0, 0.0), K_MA=1e-4, ozone_height=40.0, ozone_half_width=5.0)
    yield "low_ozone", atmos.preset("earth_full", ozone_height=5.0, ozone_half_width=12.0,
                                    K_O=(3e-4, 1e-4, 2e-5))
    yield "angstrom", atmos.preset("earth_full", angstrom_exponent=ANGSTROM)
    yield "two_lobes", atmos.preset("earth_full", g2=G2, g2_weight=G2_WEIGHT)
    yield "hazy_unsorted", atmos.preset("earth", wavelengths=(0.45, 0.62, 0.51), K_MA=2e-5, angstrom_exponent=-0.7,
                                        g2=0.2, g2_weight=0.6)


#: An Ångström exponent and a second Mie lobe, for the exports' per-channel Mie colours and g_eff.
ANGSTROM, G2, G2_WEIGHT = 1.3, -0.4, 0.25
VARIED = dict(_varied_atmospheres())


# ---- Unreal: the script, run against the stub editor module ----


@pytest.fixture
def unreal_stub(monkeypatch):
    """The stub ``unreal`` module, importable as ``unreal`` for the duration of a test."""
    spec = importlib.util.spec_from_file_location("unreal", STUBS / "unreal_stub.py")
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "unreal", module)  # before running it: its dataclasses look it up
    spec.loader.exec_module(module)
    return module


def run_unreal_script(text: str, tmp_path: Path, stub, argv=(), labels=("Sky Atmosphere",)):
    """Run the exported script as the editor's ``py FILE`` does (``__main__``) in a level with one
    SkyAtmosphere per label; the components afterwards."""
    components = stub.new_level(*labels)
    path = tmp_path / "sky.py"
    path.write_text(text, encoding="utf-8")
    old_argv = sys.argv
    sys.argv = [str(path), *argv]
    try:
        runpy.run_path(str(path), run_name="__main__")
    finally:
        sys.argv = old_argv
    return components


def _coefficient(properties, colour: str, scale: str):
    c = properties[colour]
    return [c.r * properties[scale], c.g * properties[scale], c.b * properties[scale]]


#: USkyAtmosphereComponent's constructor values (see the module docstring), in its own terms.
UNREAL_PUBLISHED = {
    "bottom_radius": 6360.0,
    "atmosphere_height": 60.0,
    "rayleigh_scattering": (0.175287, 0.409607, 1.0),  # 0.005802 / 0.0331, 0.013558 / 0.0331, 1
    "rayleigh_scattering_scale": 0.0331,
    "rayleigh_coefficient": (0.005802, 0.013558, 0.033100),
    "rayleigh_exponential_distribution": 8.0,
    "mie_scattering": (1.0, 1.0, 1.0),
    "mie_scattering_scale": 0.003996,
    "mie_absorption": (1.0, 1.0, 1.0),
    "mie_absorption_scale": 0.000444,
    "mie_anisotropy": 0.8,
    "mie_exponential_distribution": 1.2,
    "other_absorption": (0.345561, 1.0, 0.045189),  # 0.00065 / 0.001881, 1, 0.000085 / 0.001881
    "other_absorption_scale": 0.001881,
    "ozone_coefficient": (0.000650, 0.001881, 0.000085),
    "other_tent_distribution": (25.0, 1.0, 15.0),
}


def test_unreal_earth_full_is_the_sky_atmosphere_default(tmp_path, unreal_stub):
    """earth_full's script, run in the (stub) editor, sets every Rayleigh, Mie, absorption and
    ozone-tent property, the radii and the scale heights to SkyAtmosphereComponent's constructor
    values to 3 significant digits (colours, scales and their products). The one property that
    differs is Ground Albedo: earth_full has Bruneton's 0.1, Unreal 0.4 (FColor 170)."""
    (sky,) = run_unreal_script(export_engine(atmos.preset("earth_full"), "unreal"), tmp_path, unreal_stub)
    p = sky.properties
    assert {name for name, _ in sky.calls} == set(_unreal.PROPERTIES)
    got = {
        "bottom_radius": p["bottom_radius"],
        "atmosphere_height": p["atmosphere_height"],
        "rayleigh_scattering": [p["rayleigh_scattering"].r, p["rayleigh_scattering"].g, p["rayleigh_scattering"].b],
        "rayleigh_scattering_scale": p["rayleigh_scattering_scale"],
        "rayleigh_coefficient": _coefficient(p, "rayleigh_scattering", "rayleigh_scattering_scale"),
        "rayleigh_exponential_distribution": p["rayleigh_exponential_distribution"],
        "mie_scattering": [p["mie_scattering"].r, p["mie_scattering"].g, p["mie_scattering"].b],
        "mie_scattering_scale": p["mie_scattering_scale"],
        "mie_absorption": [p["mie_absorption"].r, p["mie_absorption"].g, p["mie_absorption"].b],
        "mie_absorption_scale": p["mie_absorption_scale"],
        "mie_anisotropy": p["mie_anisotropy"],
        "mie_exponential_distribution": p["mie_exponential_distribution"],
        "other_absorption": [p["other_absorption"].r, p["other_absorption"].g, p["other_absorption"].b],
        "other_absorption_scale": p["other_absorption_scale"],
        "ozone_coefficient": _coefficient(p, "other_absorption", "other_absorption_scale"),
        "other_tent_distribution": [p["other_tent_distribution"].tip_altitude, p["other_tent_distribution"].tip_value,
                                    p["other_tent_distribution"].width],
    }
    for name, published in UNREAL_PUBLISHED.items():
        assert same_to_significant_digits(got[name], published), (name, got[name], published)
    # earth_full's albedo 0.1 is sRGB byte 89 (0.0999 linear), not Unreal's 170 (0.402)
    assert (p["ground_albedo"].r, p["ground_albedo"].g, p["ground_albedo"].b) == (89, 89, 89)
    assert p["multi_scattering_factor"] == 1.0
    assert unreal_stub.ScopedEditorTransaction.open_transactions == []  # the transaction was closed
    assert "atmos: set" in unreal_stub.LOG[-1]


def test_unreal_defaults_import_as_earth_full():
    """A script that sets only Mie Anisotropy leaves every other property at Unreal's default,
    which imports as earth_full to 3 significant digits, but for the albedo: FColor 170 is
    0.402 linear (earth_full: 0.1)."""
    imported = import_engine("unreal", 'sky.set_editor_property("mie_anisotropy", 0.8)\n').to_dict()
    for key, value in atmos.preset("earth_full").to_dict().items():
        if key == "surface_albedo":
            assert same_to_significant_digits(imported[key], [0.402] * 3), imported[key]
        else:
            assert same_to_significant_digits(imported[key], value), (key, imported[key], value)


def test_unreal_script_finds_the_labelled_actor(tmp_path, unreal_stub):
    """``--actor LABEL`` sets that actor's component and leaves another SkyAtmosphere alone."""
    text = export_engine(VARIED["mars_like"], "unreal")
    first, second = run_unreal_script(text, tmp_path, unreal_stub, argv=("--actor", "Mars Sky"),
                                      labels=("Earth Sky", "Mars Sky"))
    assert first.calls == [] and second.properties["bottom_radius"] == 3390.0


def test_unreal_script_without_a_sky_says_so(tmp_path, unreal_stub):
    """In a level without a SkyAtmosphere the script stops with a message saying how to add one."""
    with pytest.raises(RuntimeError, match="no SkyAtmosphereComponent found.*Place Actors"):
        run_unreal_script(export_engine(atmos.preset("earth"), "unreal"), tmp_path, unreal_stub, labels=())


@pytest.mark.parametrize("name", list(VARIED))
def test_unreal_script_compiles(name, tmp_path):
    """``python -m py_compile`` of the exported script (its syntax, without the editor)."""
    path = tmp_path / f"sky{_unreal.SUFFIX}"
    path.write_text(export_engine(VARIED[name], "unreal"), encoding="utf-8")
    py_compile.compile(str(path), cfile=str(tmp_path / "sky.pyc"), doraise=True)


# ---- Unity HDRP: the C# snippet, read with tree-sitter ----

#: PhysicallyBasedSky.cs's Earth defaults (see the module docstring), in HDRP's units (m, m⁻¹).
HDRP_AIR_EXTINCTION = (5.8e-6, 13.5e-6, 33.1e-6)
HDRP_AIR_SCALE_HEIGHT = 8000.0
HDRP_AEROSOL_EXTINCTION = 10e-6
HDRP_AEROSOL_SCALE_HEIGHT = 1200.0
HDRP_AEROSOL_TINT = 0.9
HDRP_ANISOTROPY = 0.8
HDRP_OZONE = (0.00065e-3, 0.00188e-3, 0.00008e-3)
HDRP_OZONE_MINIMUM_ALTITUDE = 20000.0
HDRP_OZONE_LAYER_WIDTH = 20000.0
HDRP_GROUND_TINT = (0.12, 0.10, 0.09)
HDRP_EARTH_RADIUS_KM = 6.3781e6 / 1e3


def _zenith_opacity(extinction, scale_height):  # HDRP's ZenithOpacityFromExtinctionAndScaleHeight
    return 1.0 - math.exp(-extinction * scale_height)


#: The Earth preset as the Physically Based Sky inspector shows it (what the export writes).
HDRP_PUBLISHED = {
    "PlanetRadiusKm": HDRP_EARTH_RADIUS_KM,
    **{f"airDensity{c}": _zenith_opacity(b, HDRP_AIR_SCALE_HEIGHT) for c, b in zip("RGB", HDRP_AIR_EXTINCTION)},
    "airTint": (1.0, 1.0, 1.0),
    "airMaximumAltitude": HDRP_AIR_SCALE_HEIGHT / 0.144765,
    "aerosolDensity": _zenith_opacity(HDRP_AEROSOL_EXTINCTION, HDRP_AEROSOL_SCALE_HEIGHT),
    "aerosolTint": (HDRP_AEROSOL_TINT,) * 3,
    "aerosolMaximumAltitude": HDRP_AEROSOL_SCALE_HEIGHT / 0.144765,
    "aerosolAnisotropy": HDRP_ANISOTROPY,
    "ozoneDensityDimmer": 1.0,
    "ozoneMinimumAltitude": HDRP_OZONE_MINIMUM_ALTITUDE,
    "ozoneLayerWidth": HDRP_OZONE_LAYER_WIDTH,
    "groundTint": HDRP_GROUND_TINT,
}


def _csharp_parser():
    why = "parses the exported Unreal/Unity C# (dev extras tree-sitter, tree-sitter-c-sharp)"
    tree_sitter = require_module("tree_sitter", why)
    csharp = require_module("tree_sitter_c_sharp", why)
    return tree_sitter.Parser(tree_sitter.Language(csharp.language()))


def _nodes(node):
    yield node
    for child in node.children:
        yield from _nodes(child)


def _csharp_number(node) -> float:
    text = node.text.decode()
    assert node.type == "real_literal" or node.type == "integer_literal", (node.type, text)
    return float(text.rstrip("fFdDmM"))


def read_csharp(text: str) -> dict:
    """Parse ``text`` as C# (tree-sitter-c-sharp); assert no ERROR or MISSING node; return the
    literal argument of each ``sky.NAME.Override(...)`` and the ``PlanetRadiusKm`` constant,
    read from the syntax tree (numbers, or tuples for ``new Color(r, g, b)``)."""
    tree = _csharp_parser().parse(text.encode("utf-8"))
    broken = [n for n in _nodes(tree.root_node) if n.type == "ERROR" or n.is_missing]
    assert not broken and not tree.root_node.has_error, [(n.type, n.start_point, n.text[:60]) for n in broken]
    values: dict[str, object] = {}
    for node in _nodes(tree.root_node):
        if node.type == "invocation_expression":
            function = node.child_by_field_name("function").text.decode()
            parts = function.split(".")
            if len(parts) != 3 or parts[0] != "sky" or parts[2] != "Override":
                continue
            (argument,) = [a for a in node.child_by_field_name("arguments").children if a.type == "argument"]
            (value,) = argument.named_children
            if value.type == "object_creation_expression":
                channels = [a.named_children[0] for a in value.child_by_field_name("arguments").children
                            if a.type == "argument"]
                values[parts[1]] = tuple(_csharp_number(c) for c in channels)
            elif value.type in ("real_literal", "integer_literal"):
                values[parts[1]] = _csharp_number(value)
            else:
                values[parts[1]] = value.text.decode()
        elif node.type == "variable_declarator" and node.named_children[0].text == b"PlanetRadiusKm":
            values["PlanetRadiusKm"] = _csharp_number(node.named_children[-1])
    return values


#: HDRP's Earth preset in engine terms (km, km⁻¹), as PhysicallyBasedSky.cs states it.
HDRP_EARTH = PhysicalAtmosphere(
    bottom_radius=HDRP_EARTH_RADIUS_KM,
    top_radius=HDRP_EARTH_RADIUS_KM + HDRP_AIR_SCALE_HEIGHT / 0.144765 / 1e3,  # HDRP ends the air there
    rayleigh_scattering=tuple(1e3 * b for b in HDRP_AIR_EXTINCTION),
    rayleigh_scale_height=HDRP_AIR_SCALE_HEIGHT / 1e3,
    mie_scattering=(1e3 * HDRP_AEROSOL_EXTINCTION * HDRP_AEROSOL_TINT,) * 3,
    mie_absorption=(1e3 * HDRP_AEROSOL_EXTINCTION * (1 - HDRP_AEROSOL_TINT),) * 3,
    mie_scale_height=HDRP_AEROSOL_SCALE_HEIGHT / 1e3,
    mie_g=HDRP_ANISOTROPY,
    ozone_absorption=tuple(1e3 * b for b in HDRP_OZONE),
    ozone_peak_height=(HDRP_OZONE_MINIMUM_ALTITUDE + HDRP_OZONE_LAYER_WIDTH / 2) / 1e3,
    ozone_half_width=HDRP_OZONE_LAYER_WIDTH / 2 / 1e3,
    ground_albedo=HDRP_GROUND_TINT,
    wavelengths=(0.68, 0.55, 0.44),  # "at 680 nm", "at 550 nm", "at 440 nm"
    sun_intensity=(20.0, 20.0, 20.0),
    surface_color=(0.0, 0.0, 0.0),
)

#: A script that sets no coefficient: every parameter keeps HDRP's default.
HDRP_DEFAULTS_SCRIPT = "sky.type.Override(PhysicallyBasedSkyModel.Custom);\nsky.aerosolAnisotropy.Override(0.8f);\n"


def test_hdrp_earth_preset_reads_as_its_coefficients():
    """HDRP's Earth defaults (a script that changes nothing) read back as the coefficients
    PhysicallyBasedSky.cs states, converted to km: air (5.8, 13.5, 33.1)e-3 km⁻¹ over 8 km,
    aerosol extinction 0.01 km⁻¹ of albedo 0.9 over 1.2 km, ozone (0.65, 1.88, 0.08)e-3 km⁻¹
    peaking at 30 km with half-width 10 km, radius 6378.1 km: to 3 significant digits."""
    p = _unity.parse(HDRP_DEFAULTS_SCRIPT)
    for name in HDRP_EARTH.__dataclass_fields__:
        assert same_to_significant_digits(getattr(p, name), getattr(HDRP_EARTH, name)), (name, getattr(p, name))


def test_hdrp_earth_coefficients_write_the_published_values():
    """HDRP's Earth coefficients written as C# give each Physically Based Sky parameter HDRP's
    published default to 3 significant digits (read from the C# syntax tree): the conversion to
    zenith opacities, layer depths in metres, the aerosol tint, the ozone dimmer and tent."""
    written = read_csharp(_unity._body(HDRP_EARTH))
    assert written["type"] == "PhysicallyBasedSkyModel.Custom"
    for name, published in HDRP_PUBLISHED.items():
        assert same_to_significant_digits(written[name], published), (name, written[name], published)


def test_hdrp_earth_preset_as_an_atmosphere():
    """As an atmos atmosphere HDRP's Earth keeps everything to 3 significant digits but Rayleigh:
    atmos holds one K_R with λ⁻⁴, and HDRP's (5.8, 13.5, 33.1) per Mm is not λ⁻⁴ at 680, 550,
    440 nm (Bruneton's 5.802, 13.558, 33.1 is), so it becomes the nearest λ⁻⁴ curve (the
    geometric-mean fit, atmos._engines.rayleigh_constant): −0.12 %, +0.27 %, −0.16 % in R, G, B,
    held here to 0.3 %."""
    p = physical_atmosphere(import_engine("unity-hdrp", HDRP_DEFAULTS_SCRIPT))
    for name in HDRP_EARTH.__dataclass_fields__:
        if name != "rayleigh_scattering":
            assert same_to_significant_digits(getattr(p, name), getattr(HDRP_EARTH, name)), (name, getattr(p, name))
    np.testing.assert_allclose(p.rayleigh_scattering, HDRP_EARTH.rayleigh_scattering, rtol=3e-3)


#: Where earth_full (Bruneton's demo, Unreal's defaults) is not HDRP's Earth preset, beyond
#: 3 significant digits of the parameters: the aerosols' density (extinction 4.44 vs 10 per Mm; the
#: albedo 0.9 is the same), the ozone tent's place (10–40 km vs 20–40 km), the planet radius
#: (6360 vs 6378.1 km) and the ground (albedo 0.1 vs the tint 0.12, 0.10, 0.09). Air's G channel
#: (13.558 vs 13.5 per Mm) differs by 0.4 % in β but agrees in opacity to 3 digits (0.103 vs 0.102 is
#: within half a unit: 0.10279 vs 0.10238).
EARTH_FULL_NOT_HDRP_EARTH = {"aerosolDensity", "ozoneMinimumAltitude", "ozoneLayerWidth", "PlanetRadiusKm",
                             "groundTint"}


def test_hdrp_earth_full_agrees_with_the_earth_preset_where_they_share_values():
    """earth_full's C# writes HDRP's Earth default to 3 significant digits for the air's three
    opacities and tint, both layer depths, the aerosol tint and anisotropy and the ozone dimmer
    (earth_full's ozone is HDRP's spectrum to its digits); exactly EARTH_FULL_NOT_HDRP_EARTH differ."""
    written = read_csharp(export_engine(atmos.preset("earth_full"), "unity-hdrp"))
    differ = {name for name, published in HDRP_PUBLISHED.items()
              if not same_to_significant_digits(written[name], published)}
    assert differ == EARTH_FULL_NOT_HDRP_EARTH


@pytest.mark.parametrize("name", list(VARIED))
def test_hdrp_snippet_parses_as_csharp(name):
    """tree-sitter-c-sharp parses the exported script without an ERROR or MISSING node, and the
    syntax tree holds every parameter the import reads (HDRP_PUBLISHED's names)."""
    written = read_csharp(export_engine(VARIED[name], "unity-hdrp"))
    assert set(HDRP_PUBLISHED) <= set(written)


def test_csharp_check_catches_a_syntax_error():
    """The C# check can fail: a missing comma in a Color gives an ERROR node."""
    text = export_engine(atmos.preset("earth_full"), "unity-hdrp").replace("new Color(1.0f, 1.0f, 1.0f)",
                                                                         "new Color(1.0f, 1.0f 1.0f)", 1)
    with pytest.raises(AssertionError):
        read_csharp(text)


# ---- the aerosol: an Ångström exponent's Mie colours, a second lobe's g_eff ----


def _angstrom(wavelength: float, alpha: float = ANGSTROM) -> float:
    """(λ / 0.55 µm)^−α, the closed form of the Ångström factor."""
    return (wavelength / 0.55) ** -alpha


def test_unreal_mie_colours_follow_the_angstrom_exponent(tmp_path, unreal_stub):
    """With α = 1.3 the script (run in the stub editor) sets Mie Scattering and Mie Absorption to colours whose
    channels are in the ratio (λ_c / λ_B)^−α (blue, 440 nm, the largest: 1) and scales 4π K_M and 4π K_MA times
    (0.44/0.55)^−α, so that every channel's coefficient is the grey one's times (λ_c/0.55)^−α; α = 0 is white."""
    grey, hazy = atmos.preset("earth_full"), VARIED["angstrom"]
    (sky,) = run_unreal_script(export_engine(hazy, "unreal"), tmp_path, unreal_stub)
    (grey_sky,) = run_unreal_script(export_engine(grey, "unreal"), tmp_path, unreal_stub)
    for colour, scale, K in (("mie_scattering", "mie_scattering_scale", hazy.K_M),
                             ("mie_absorption", "mie_absorption_scale", hazy.K_MA)):
        c, white = sky.properties[colour], grey_sky.properties[colour]
        assert (white.r, white.g, white.b) == (1.0, 1.0, 1.0)
        expected = [_angstrom(w) / _angstrom(0.44) for w in (0.68, 0.55, 0.44)]
        np.testing.assert_allclose([c.r, c.g, c.b], expected, rtol=1e-12)
        np.testing.assert_allclose(sky.properties[scale], 4 * math.pi * float(K) * _angstrom(0.44), rtol=1e-12)
        got = _coefficient(sky.properties, colour, scale)
        np.testing.assert_allclose(np.divide(got, _coefficient(grey_sky.properties, colour, scale)),
                                   [_angstrom(w) for w in (0.68, 0.55, 0.44)], rtol=1e-12)
    assert "Mie colour: atmos's aerosol has Angstrom exponent 1.3" in export_engine(hazy, "unreal")
    assert "Mie is grey in atmos" in export_engine(grey, "unreal")


def test_hdrp_aerosol_tint_follows_the_angstrom_exponent():
    """With α = 1.3 HDRP's aerosol tint is each channel's Mie scattering over the largest channel's extinction (blue's):
    the tints are in the ratio (λ_c / λ_B)^−α, blue's is the albedo K_M / (K_M + K_MA) and the grey extinction is blue's;
    read back, the scattering of every channel is atmos's, 4π K_M (λ_c/0.55)^−α."""
    hazy = VARIED["angstrom"]
    values = read_csharp(export_engine(hazy, "unity-hdrp"))
    K_M, K_MA = float(hazy.K_M), float(hazy.K_MA)
    tint = values["aerosolTint"]
    np.testing.assert_allclose(tint, [K_M / (K_M + K_MA) * _angstrom(w) / _angstrom(0.44) for w in (0.68, 0.55, 0.44)],
                               rtol=1e-6)  # C# float literals: float32 rounding
    extinction = 4 * math.pi * (K_M + K_MA) * _angstrom(0.44)
    assert values["aerosolDensity"] == pytest.approx(_zenith_opacity(extinction, float(hazy.H_M)), rel=1e-6)
    back = _unity.parse(export_engine(hazy, "unity-hdrp"))
    np.testing.assert_allclose(back.mie_scattering, [4 * math.pi * K_M * _angstrom(w) for w in (0.68, 0.55, 0.44)],
                               rtol=1e-6)
    grey = read_csharp(export_engine(atmos.preset("earth_full"), "unity-hdrp"))["aerosolTint"]
    assert grey[0] == grey[1] == grey[2] == pytest.approx(0.9, rel=1e-6)


@pytest.mark.parametrize("engine", ["unreal", "unity-hdrp"])
def test_a_second_lobe_exports_g_eff(engine):
    """With g2 = −0.4 of weight w = 0.25 beside earth_full's g = 0.8 the engine's one anisotropy is the lobes' first
    moment (1 − w) g + w g2 = 0.5, said in the header; with one lobe it is g."""
    atmosphere = VARIED["two_lobes"]
    g_eff = (1 - G2_WEIGHT) * 0.8 + G2_WEIGHT * G2
    text = export_engine(atmosphere, engine)
    if engine == "unreal":
        assert _unreal.parse(text).mie_g == pytest.approx(g_eff, rel=1e-15)
    else:
        assert read_csharp(text)["aerosolAnisotropy"] == pytest.approx(g_eff, rel=1e-7)
    assert f"g_eff = (1 - w) g + w g2 = {g_eff:.6g}" in text
    assert physical_atmosphere(atmos.preset("earth_full")).mie_g == 0.8


def test_spectral_atmospheres_export_as_their_rgb_atmosphere():
    """A 16-wavelength atmosphere exports to every engine as atmos.rgb_atmosphere makes it (680, 550, 440 nm), and
    imports back as that three-channel atmosphere."""
    spectral = atmos.preset("earth_full", wavelengths=np.linspace(0.40, 0.70, 16), angstrom_exponent=1.3)
    rgb = atmos.rgb_atmosphere(spectral)
    for engine in ENGINES:
        text = export_engine(spectral, engine)
        assert text == export_engine(rgb, engine), engine
        if engine in IMPORTABLE:
            assert_same_atmosphere(import_engine(engine, text), rgb, rtol=1e-6)


# ---- headers: what each engine cannot represent ----


@pytest.mark.parametrize("engine", ["unreal", "unity-hdrp"])
def test_header_says_what_is_approximated(engine):
    """The header names the atmos version, the schema, every schema value, what the engine cannot
    represent (phase, sun, ground emission, wavelengths) and the atmos: line with what it lost."""
    text = export_engine(VARIED["unsorted"], engine)
    marker = "#" if engine == "unreal" else "//"
    head = "\n".join(line for line in text.splitlines()[:80] if line.startswith(marker))
    assert f"atmos {atmos.__version__}" in head and "atmos parameter schema" in head
    assert all(f"{p.key} = " in head for p in atmos.PARAMETERS)
    assert "cannot represent" in head and "how it was approximated" in head
    for topic in ("Channels:", "Sun:", "Ground:", "Lengths:", "Ozone:"):
        assert topic in head, topic
    assert "450, 620, 510" in head  # the wavelengths the coefficients were evaluated at
    assert '"surface_color": [0.01' in head  # carried in the atmos: line


def test_unreal_header_warns_about_a_backward_lobe():
    """g < 0 is outside Unreal's Mie Anisotropy range: the header says so."""
    assert "backward Mie lobes are outside its range" in export_engine(VARIED["unsorted"], "unreal")


def test_hdrp_header_names_what_it_carried():
    """Where HDRP cannot hold the top radius or atmos's ozone, the header says they ride in the
    atmos: line, and that line holds them."""
    text = export_engine(atmos.preset("earth_full"), "unity-hdrp")
    assert "carried in the atmos: line: atmosphere_radius, K_O" in text
    line = next(line for line in text.splitlines() if line.startswith("// atmos: {"))
    carried = json.loads(line[len("// atmos: "):])
    assert carried["atmosphere_radius"] == 6420.0 and len(carried["K_O"]) == 3


# ---- import ∘ export ----


@pytest.mark.parametrize("engine", list(ENGINES))
@pytest.mark.parametrize("name", list(VARIED))
def test_import_export_identity(engine, name):
    """import_engine ∘ export_engine is the identity on every preset (and the varied atmospheres),
    for every engine: each schema value comes back to float32 rounding (rtol 1e-6)."""
    atmosphere = VARIED[name]
    assert_same_atmosphere(import_engine(engine, export_engine(atmosphere, engine)), atmosphere, rtol=1e-6)


@pytest.mark.parametrize("name", ["earth", "earth_full", "mars_like"])
def test_unreal_identity_without_the_comment(name):
    """SkyAtmosphere holds everything of these atmospheres (their wavelengths, sun and emission are
    the schema defaults), so a script without the atmos: line imports as the same atmosphere."""
    text = "\n".join(line for line in export_engine(VARIED[name], "unreal").splitlines() if "atmos: {" not in line)
    assert_same_atmosphere(import_engine("unreal", text), VARIED[name], rtol=1e-6)


def test_hdrp_without_the_comment_keeps_what_hdrp_holds():
    """Without the atmos: line HDRP's file gives back everything but the top radius (HDRP's: the
    larger layer depth, 55.26 km for H_R = 8 km) and the ozone (HDRP's spectrum × dimmer)."""
    start = atmos.preset("earth_full")
    text = "\n".join(line for line in export_engine(start, "unity-hdrp").splitlines() if "atmos: {" not in line)
    back, want = import_engine("unity-hdrp", text).to_dict(), start.to_dict()
    for key in want:
        if key == "atmosphere_radius":
            assert back[key] == pytest.approx(6360.0 + 8.0 / 0.144765, rel=1e-6)
        elif key == "K_O":
            np.testing.assert_allclose(back[key], [b / (4 * math.pi) for b in _unity.OZONE_SPECTRUM], rtol=1e-6)
        else:
            np.testing.assert_allclose(back[key], want[key], rtol=1e-6, atol=0, err_msg=key)


# ---- bad engine files: one ParameterError naming the engine's property ----

EARTH_UNREAL = export_engine(atmos.preset("earth_full"), "unreal")
EARTH_HDRP = export_engine(atmos.preset("earth_full"), "unity-hdrp")

BAD_FILES = [
    ("unreal", "unreal script", "def broken(:\n"),
    ("unreal", "unreal script", "print('no sky here')\n"),
    ("unreal", "mie_anisotropy", EARTH_UNREAL.replace('"mie_anisotropy", 0.8)', '"mie_anisotropy", g)')),
    ("unreal", "rayleigh_scattering", EARTH_UNREAL.replace('"rayleigh_scattering", unreal.LinearColor(',
                                                           '"rayleigh_scattering", unreal.Vector(')),
    ("unreal", "bottom_radius", EARTH_UNREAL.replace('"bottom_radius", 6360.0)', '"bottom_radius", "6360")')),
    ("unreal", "other_tent_distribution", EARTH_UNREAL.replace("unreal.TentDistribution(", "unreal.LinearColor(")),
    ("unreal", "g", EARTH_UNREAL.replace('"mie_anisotropy", 0.8)', '"mie_anisotropy", 1.5)')),
    ("unity-hdrp", "unity script", "public class Nothing {}\n"),
    ("unity-hdrp", "airDensityR", EARTH_HDRP.replace("sky.airDensityR.Override(0.", "sky.airDensityR.Override(x0.")),
    ("unity-hdrp", "groundTint", EARTH_HDRP.replace("sky.groundTint.Override(new Color(", "sky.groundTint.Override(Rgb(")),
    ("unity-hdrp", "aerosolMaximumAltitude", EARTH_HDRP.replace("sky.aerosolMaximumAltitude.Override(",
                                                                "sky.aerosolMaximumAltitude.Override(-")),
]


@pytest.mark.parametrize(("engine", "field", "text"), BAD_FILES,
                         ids=[f"{engine}-{field}-{i}" for i, (engine, field, _) in enumerate(BAD_FILES)])
def test_bad_engine_file_names_the_field(engine, field, text):
    """Each bad file raises one atmos.ParameterError whose field is the engine property (or the
    schema key, for a readable value atmos cannot hold)."""
    with pytest.raises(ParameterError) as info:
        import_engine(engine, text)
    assert info.value.field == field, str(info.value)


# ---- the command line ----


def _run(argv) -> int:
    try:
        return main([str(a) for a in argv])
    except SystemExit as e:  # argparse usage errors
        return e.code


@pytest.fixture
def fitted(tmp_path):
    """A fitted-atmosphere JSON (the unsorted atmosphere: every carried value differs from the defaults)."""
    path = tmp_path / "fitted.json"
    VARIED["unsorted"].to_json(path)
    return path


@pytest.mark.parametrize("engine", list(ENGINES))
def test_cli_export_then_import_gives_the_same_parameters(engine, fitted, tmp_path, capsys):
    """``atmos export --target ENGINE`` writes the engine's file (the same text as export_engine),
    says so on stdout, and ``atmos import --from ENGINE`` of it writes the same parameter file."""
    exported = tmp_path / f"sky{ENGINES[engine].SUFFIX}"
    assert _run(["export", fitted, "--target", engine, "-o", exported]) == 0
    assert exported.read_text(encoding="utf-8") == export_engine(VARIED["unsorted"], engine)
    assert f"wrote {exported} ({engine}:" in capsys.readouterr().out
    if engine not in IMPORTABLE:
        return
    back = tmp_path / "back.json"
    assert _run(["import", "--from", engine, exported, "-o", back]) == 0
    assert_same_atmosphere(load_atmosphere(back), VARIED["unsorted"], rtol=1e-6)
    assert f"wrote {back}" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["fitted.json", exported.name, "back.json"])


def test_every_engine_is_importable():
    """Each engine's file can be read back (the issue asks it of unreal, unity-hdrp and bruneton)."""
    assert set(IMPORTABLE) == set(ENGINES) >= {"unreal", "unity-hdrp", "bruneton"}


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


CLI_ERRORS = [
    # (id, argv after the command, files to make, the field the message starts with, command)
    ("export-unknown-target", ["export", "fitted.json", "--target", "blender", "-o", "out.py"], {}, "--target",
     "export"),
    ("export-bad-json", ["export", "bad.json", "--target", "unreal", "-o", "out.py"], {"bad.json": "{"}, "bad.json",
     "export"),
    ("export-out-of-bounds", ["export", "g.json", "--target", "unity-hdrp", "-o", "out.py"], {"g.json": '{"g": 2}'},
     "g", "export"),
    ("export-no-output-folder", ["export", "fitted.json", "--target", "bruneton", "-o", "nowhere/out.h"], {},
     "--output", "export"),
    ("import-unknown-from", ["import", "--from", "blender", "sky.py", "-o", "out.json"], {"sky.py": "x = 1\n"},
     "--from", "import"),
    ("import-missing-file", ["import", "--from", "unreal", "missing.py", "-o", "out.json"], {}, "missing.py",
     "import"),
    ("import-garbage-unreal", ["import", "--from", "unreal", "junk.py", "-o", "out.json"],
     {"junk.py": "\x00\x01 ]]] not python"}, "unreal script", "import"),
    ("import-garbage-hdrp", ["import", "--from", "unity-hdrp", "junk.cs", "-o", "out.json"],
     {"junk.cs": "garbage garbage\n"}, "unity script", "import"),
    ("import-garbage-bruneton", ["import", "--from", "bruneton", "junk.h", "-o", "out.json"],
     {"junk.h": "garbage\n"}, "Model", "import"),
    ("import-garbage-three", ["import", "--from", "three", "junk.mjs", "-o", "out.json"],
     {"junk.mjs": "garbage\n"}, "AtmosphereParameters", "import"),
    ("import-binary-file", ["import", "--from", "unreal", "sky.bin", "-o", "out.json"],
     {"sky.bin": b"\xff\xfe\x00garbage"}, "sky.bin", "import"),
    ("import-empty-file", ["import", "--from", "unity-hdrp", "empty.cs", "-o", "out.json"], {"empty.cs": " \n"},
     "empty.cs", "import"),
    ("import-a-folder", ["import", "--from", "unreal", "folder", "-o", "out.json"], {"folder/x": "x"}, "folder",
     "import"),
    ("import-out-of-bounds", ["import", "--from", "unreal", "g.py", "-o", "out.json"],
     {"g.py": 'sky.set_editor_property("mie_anisotropy", 1.5)\n'}, "g", "import"),
    ("import-bad-atmos-line", ["import", "--from", "unreal", "c.py", "-o", "out.json"],
     {"c.py": '# atmos: {"wavelengths": [0.68,\nsky.set_editor_property("mie_anisotropy", 0.8)\n'}, "atmos", "import"),
    ("import-no-output-folder", ["import", "--from", "unreal", "g.py", "-o", "nowhere/out.json"],
     {"g.py": 'sky.set_editor_property("mie_anisotropy", 0.8)\n'}, "--output", "import"),
]


@pytest.mark.parametrize(("argv", "files", "field", "command"), [c[1:] for c in CLI_ERRORS],
                         ids=[c[0] for c in CLI_ERRORS])
def test_cli_bad_input_is_one_line_exit_2_and_nothing_written(argv, files, field, command, fitted, tmp_path,
                                                              monkeypatch, capsys):
    """Each bad invocation exits 2 with one stderr line "atmos COMMAND: error: FIELD: ..." and no
    traceback, creates no file, and leaves an output already in place as it was."""
    monkeypatch.chdir(tmp_path)
    for name, content in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
    output = tmp_path / argv[argv.index("-o") + 1]
    for existing in (None, b"already here"):
        if existing is not None:
            if not output.parent.is_dir():
                return
            output.write_bytes(existing)
        before = _files(tmp_path)
        rc = _run(argv)
        out, err = capsys.readouterr()
        assert rc == 2, err
        assert out == "" and "Traceback" not in err
        assert err.count("\n") == 1 and err.endswith("\n"), err
        prefix = f"atmos {command}: error: "
        assert err.startswith(prefix + field), err
        assert _files(tmp_path) == before, "a file was written or changed"
