r"""three.js: an ES module of ``@takram/three-atmosphere`` parameters, and back.

``@takram/three-atmosphere`` (takram-design-engineering/three-geospatial, packages/atmosphere)
is the maintained three.js (and React Three Fiber) implementation of Bruneton's precomputed
atmospheric scattering. Its :class:`AtmosphereParameters` (packages/atmosphere/src/
AtmosphereParameters.ts) holds Bruneton's ``AtmosphereParameters`` block per channel — radii
in m, coefficients in km⁻¹ and :class:`DensityProfileLayer` lengths in km (its length unit,
``METER_TO_LENGTH_UNIT = 1 / 1000``) — and :class:`PrecomputedTexturesGenerator` (since
0.13.0) precomputes its textures at 680, 550 and 440 nm from those parameters at run time.

The export is an ES module that builds the parameters from ours (the conversion of
:mod:`atmos._engines._bruneton_model`, in the package's units) and a helper that generates the
textures; :func:`parse` reads ``new AtmosphereParameters({...})`` back, a key left out taking
the package's default (:data:`PACKAGE_DEFAULTS`).
"""

from __future__ import annotations

import re

import numpy as np

from .._atmosphere import Atmosphere
from .._errors import ParameterError
from .._schema import parameter
from .._version import __version__
from ._bruneton_model import (
    DensityProfileLayer,
    approximations,
    density_profiles,
    exponential_profile,
    ozone_tent,
    solar_irradiance,
    sun_intensity_from_irradiance,
)
from ._literals import balanced, evaluate, number_literal, split_top_level, strip_comments
from ._units import (
    PhysicalAtmosphere,
    carried_parameters_with,
    parse_carried,
    physical_atmosphere,
    schema_value_lines,
    unrepresented_keys,
)

__all__ = ["NAME", "SUFFIX", "DESCRIPTION", "KEEPS", "LOSES", "PACKAGE", "PACKAGE_DEFAULTS", "export", "parse"]

NAME = "three"
SUFFIX = ".mjs"
DESCRIPTION = "three.js ES module: @takram/three-atmosphere AtmosphereParameters + PrecomputedTexturesGenerator"
KEEPS = ("radii, per-channel Rayleigh, Mie scattering and absorption (the Ångström exponent's colour), "
         "Cornette–Shanks g, scale heights, the ozone tent and its per-channel absorption, ground albedo "
         "(Bruneton's model)")
LOSES = ("channel wavelengths (the package renders at 680/550/440 nm; our per-channel values go to its R, G, B as "
         "they are), sun_intensity (becomes solar irradiance), surface_color, a second Mie lobe (one lobe of "
         "g_eff = (1 − w)g + w·g2)")

PACKAGE = "@takram/three-atmosphere"
_M_PER_KM = 1000.0

#: The package's defaults (takram-design-engineering/three-geospatial,
#: packages/atmosphere/src/AtmosphereParameters.ts): Bruneton's demo Earth at 680, 550, 440 nm.
PACKAGE_DEFAULTS = {
    "solarIrradiance": [1.474, 1.8504, 1.91198],
    "bottomRadius": 6360000.0,
    "topRadius": 6420000.0,
    "rayleighDensity": [DensityProfileLayer(0, 0, 0, 0, 0), DensityProfileLayer(0, 1, -0.125, 0, 0)],
    "rayleighScattering": [0.005802, 0.013558, 0.0331],
    "mieDensity": [DensityProfileLayer(0, 0, 0, 0, 0), DensityProfileLayer(0, 1, -0.833333, 0, 0)],
    "mieScattering": [0.003996, 0.003996, 0.003996],
    "mieExtinction": [0.00444, 0.00444, 0.00444],
    "miePhaseFunctionG": 0.8,
    "absorptionDensity": [DensityProfileLayer(25, 0, 0, 1 / 15, -2 / 3), DensityProfileLayer(0, 0, 0, -1 / 15, 8 / 3)],
    "absorptionExtinction": [0.00065, 0.001881, 0.000085],
    "groundAlbedo": [0.1, 0.1, 0.1],
}


def _vector(values, kind: str = "Vector3") -> str:
    return f"new {kind}({', '.join(number_literal(v) for v in values)})"


def _layers(layers) -> str:
    return "[" + ", ".join("new DensityProfileLayer(" + ", ".join(number_literal(v) for v in layer) + ")"
                           for layer in layers) + "]"


def export(atmosphere: Atmosphere) -> str:
    """An ES module (``.mjs``) exporting ``atmosphereParameters`` for ``@takram/three-atmosphere``
    and ``generateAtmosphereTextures(renderer)``.

    ``mieScattering`` and ``mieExtinction`` are per channel: they carry the aerosol's Ångström
    exponent, ``4π K_M (λ_i/0.55 µm)^−α`` (and ``4π (K_M + K_MA) (λ_i/0.55 µm)^−α``) at each
    channel's wavelength. ``miePhaseFunctionG`` is g, or with a second lobe the lobes' first moment
    ``g_eff = (1 − w) g + w g2`` (:func:`atmos._engines._units.effective_g`): the package has one
    Cornette–Shanks lobe. ``atmosphere`` has three channels (:func:`atmos._engines.export_engine`
    converts a spectral one).

    Examples
    --------
    >>> from atmos import preset
    >>> [line.strip() for line in export(preset("earth_full")).splitlines() if "bottomRadius" in line]
    ['bottomRadius: 6360000.0,  // m']
    """
    p = physical_atmosphere(atmosphere)
    profiles = density_profiles(p, 1.0)  # the package's layers are in km
    # Like the package's own defaults, a zero layer below the exponential one (its profiles have two).
    zero = DensityProfileLayer(0.0, 0.0, 0.0, 0.0, 0.0)
    fields = [
        ("solarIrradiance", _vector(solar_irradiance(p)), "W m^-2 nm^-1"),
        ("bottomRadius", number_literal(p.bottom_radius * _M_PER_KM), "m"),
        ("topRadius", number_literal(p.top_radius * _M_PER_KM), "m"),
        ("rayleighDensity", _layers([zero, *profiles["rayleigh_density"]]), "km, km^-1"),
        ("rayleighScattering", _vector(p.rayleigh_scattering), "km^-1"),
        ("mieDensity", _layers([zero, *profiles["mie_density"]]), "km, km^-1"),
        ("mieScattering", _vector(p.mie_scattering), "km^-1"),
        ("mieExtinction", _vector(p.mie_extinction), "km^-1"),
        ("miePhaseFunctionG", number_literal(p.mie_g), "Cornette-Shanks, as atmos"),
        ("absorptionDensity", _layers(profiles["absorption_density"]), "km, km^-1: the ozone tent"),
        ("absorptionExtinction", _vector(p.ozone_absorption), "km^-1"),
        ("groundAlbedo", _vector(p.ground_albedo, "Color"), "linear RGB"),
    ]
    lines = [
        f"import {{ AtmosphereParameters, DensityProfileLayer, PrecomputedTexturesGenerator }} from '{PACKAGE}'",
        "import { Color, Vector3 } from 'three'",
        "",
        "// Radii in m; coefficients in km^-1 and density layers in km (the package's length unit).",
        "export const atmosphereParameters = new AtmosphereParameters({",
        *(f"  {key}: {value},  // {unit}" for key, value, unit in fields),
        "})",
        "",
        "// Precomputes the package's textures for atmosphereParameters. Give them to each consumer with",
        "// Object.assign(consumer, textures), and atmosphereParameters to those that take it as their last",
        "// constructor argument: new AerialPerspectiveEffect(camera, options, atmosphereParameters),",
        "// new SunDirectionalLight(params, atmosphereParameters), new SkyLightProbe(params, atmosphereParameters).",
        "// SkyMaterial takes none: skyMaterial.uniforms.ATMOSPHERE.value = atmosphereParameters.toUniform().value",
        "export async function generateAtmosphereTextures(renderer) {",
        "  const generator = new PrecomputedTexturesGenerator(renderer)",
        "  return generator.update(atmosphereParameters)",
        "}",
        "",
    ]
    body = "\n".join(lines)
    carried_keys = unrepresented_keys(atmosphere, parse(body))
    header = [
        f"// atmos {__version__}: an atmosphere for {PACKAGE} (three.js, Bruneton's precomputed atmospheric",
        "// scattering; takram-design-engineering/three-geospatial), generated from the parameter schema.",
        "// Needs @takram/three-atmosphere >= 0.13 (PrecomputedTexturesGenerator) and three; WebGL entry point.",
        "// The atmosphere's values used:",
        *(f"//   {line}" for line in schema_value_lines(atmosphere)),
        "// What the package cannot represent, and how it was approximated:",
        *("// " + line for line in approximations(
            p, "the package precomputes at 680, 550, 440 nm (PrecomputedTexturesGenerator) and takes one value per "
               "channel, so ours go to its R, G, B as they are", carried_keys, atmosphere)),
        "// - Ground: the package puts the ground on an ellipsoid (WGS84 unless `ellipsoid` is set); for another "
        "planet_radius pass `ellipsoid: new Ellipsoid(r, r, r)` (r in m) to the materials and effects.",
        f"// {carried_parameters_with(atmosphere, carried_keys)}",
        "",
    ]
    return "\n".join(header) + "\n" + body


def _js_to_python(expression: str) -> str:
    expression = re.sub(r"\bnew\s+", "", expression)
    expression = re.sub(r"\bColor\s*\(\s*\)\s*\.\s*setScalar\s*\(", "ColorScalar(", expression)
    expression = re.sub(r"\bMath\.PI\b", "PI", expression)
    return re.sub(r"(\d)_(?=\d)", r"\1", expression)  # numeric separators


def _vector3(*values) -> list[float]:
    if len(values) not in (0, 3):
        raise TypeError(f"Vector3 takes 3 numbers, got {len(values)}")
    return [float(v) for v in values] or [0.0, 0.0, 0.0]


def _color(*values) -> list[float]:
    if len(values) not in (1, 3):
        raise TypeError(f"Color takes 1 or 3 numbers here, got {len(values)}")
    return [float(values[0])] * 3 if len(values) == 1 else [float(v) for v in values]


_FUNCTIONS = {
    "Vector3": _vector3,
    "Color": _color,
    "ColorScalar": lambda v: [float(v)] * 3,
    "DensityProfileLayer": lambda *a: DensityProfileLayer(*a),
}


def _options(code: str) -> dict[str, str]:
    match = re.search(r"\bAtmosphereParameters\s*\(", code)
    if match is None:
        raise ParameterError("AtmosphereParameters", "no new AtmosphereParameters(...) in the file")
    inside, _ = balanced(code, match.end() - 1)
    inside = inside.strip()
    if not inside:
        return {}
    if not inside.startswith("{"):
        raise ParameterError("AtmosphereParameters", "must be given an object literal {...} of parameters")
    body, _ = balanced(inside, 0)
    options = {}
    for entry in split_top_level(body):
        key, colon, value = entry.partition(":")
        key = key.strip().strip("'\"")
        if not colon or not re.fullmatch(r"\w+", key):
            raise ParameterError("AtmosphereParameters", f"cannot read the entry {entry.strip()[:60]!r}")
        options[key] = value
    return options


def parse(text: str) -> PhysicalAtmosphere:
    """The atmosphere of an ES module that builds ``new AtmosphereParameters({...})`` (as
    :func:`export` writes); keys left out take :data:`PACKAGE_DEFAULTS`, and the ``atmos:``
    comment gives back what the package does not hold."""
    carried = parse_carried(text)
    options = _options(strip_comments(text))

    def names(name: str):
        if name == "PI":
            return np.pi
        raise KeyError(name)

    values = dict(PACKAGE_DEFAULTS)
    for key, expression in options.items():
        if key not in PACKAGE_DEFAULTS:
            continue  # sunAngularRadius, muSMin, luminance conversions: nothing of atmos's
        values[key] = evaluate(_js_to_python(expression), key, names, _FUNCTIONS)
    for key in ("solarIrradiance", "rayleighScattering", "mieScattering", "mieExtinction", "absorptionExtinction",
                "groundAlbedo"):
        vector = np.asarray(values[key], dtype=np.float64)
        if vector.shape != (3,):
            raise ParameterError(key, f"must be three numbers (R, G, B), got {values[key]!r}")
        values[key] = [float(v) for v in vector]

    rayleigh_height, rayleigh_density = exponential_profile("rayleighDensity", values["rayleighDensity"], 1.0)
    mie_height, mie_density = exponential_profile("mieDensity", values["mieDensity"], 1.0)
    ozone_peak, ozone_half = ozone_tent("absorptionDensity", values["absorptionDensity"], 1.0,
                                        any(values["absorptionExtinction"]))
    mie_scattering = tuple(v * mie_density for v in values["mieScattering"])
    mie_extinction = tuple(v * mie_density for v in values["mieExtinction"])
    if any(e < s for s, e in zip(mie_scattering, mie_extinction)):
        raise ParameterError("mieExtinction", "must be ≥ mieScattering (extinction = scattering + absorption)")
    wavelengths = tuple(float(w) for w in carried.get("wavelengths", parameter("wavelengths").default))
    sun_intensity = carried.get("sun_intensity") or sun_intensity_from_irradiance(values["solarIrradiance"],
                                                                                  wavelengths)
    surface_color = carried.get("surface_color", parameter("surface_color").default)
    return PhysicalAtmosphere(
        bottom_radius=float(values["bottomRadius"]) / _M_PER_KM,
        top_radius=float(values["topRadius"]) / _M_PER_KM,
        rayleigh_scattering=tuple(v * rayleigh_density for v in values["rayleighScattering"]),
        rayleigh_scale_height=rayleigh_height,
        mie_scattering=mie_scattering,
        mie_absorption=tuple(e - s for e, s in zip(mie_extinction, mie_scattering)),
        mie_scale_height=mie_height,
        mie_g=float(values["miePhaseFunctionG"]),
        ozone_absorption=tuple(values["absorptionExtinction"]),
        ozone_peak_height=ozone_peak,
        ozone_half_width=ozone_half,
        ground_albedo=tuple(values["groundAlbedo"]),
        wavelengths=wavelengths,
        sun_intensity=tuple(float(v) for v in np.broadcast_to(sun_intensity, (3,))),
        surface_color=tuple(float(v) for v in np.broadcast_to(surface_color, (3,))),
    )

