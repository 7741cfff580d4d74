r"""Bruneton's precomputed atmospheric scattering: the C++ ``atmosphere::Model`` that builds it, and back.

Eric Bruneton's model (ebruneton/precomputed_atmospheric_scattering, ``atmosphere/model.h``)
is configured by the 19 arguments of the :class:`atmosphere::Model` constructor: spectra
sampled at a list of wavelengths [nm], radii [m], coefficients [m⁻¹] and
:class:`atmosphere::DensityProfileLayer` density profiles (lengths in m). Its demo
(``atmosphere/demo/demo.cc``, ``Demo::InitModel``) is the Earth that the ``earth_full``
preset copies, sampled there at 48 wavelengths; here the atmosphere's three channels become a
3-wavelength Model (``wavelengths`` = ours in nm, increasing as model.h requires), whose
shaders work in km (``length_unit_in_meters = 1000``, as in the demo and in atmos).

=========================  ==========================================================
Model argument             from :class:`~atmos._engines.PhysicalAtmosphere`
=========================  ==========================================================
rayleigh_density           one layer ``exp(−h/H_R)``: (0, 1, −1/H_R, 0, 0)
mie_density                one layer ``exp(−h/H_M)``
absorption_density         the ozone tent in two layers, below and above its peak
rayleigh_scattering, ...   the per-channel coefficients × 1e-3 (km⁻¹ → m⁻¹)
mie_scattering             4π K_M (λ/0.55 µm)^−α per wavelength (the Ångström exponent α)
mie_extinction             Mie scattering + Mie absorption (4π K_MA (λ/0.55 µm)^−α)
mie_phase_function_g       g, or the two lobes' first moment g_eff = (1 − w) g + w g2
solar_irradiance           the demo's sun at our wavelengths × sun_intensity / 20
=========================  ==========================================================

:func:`parse` reads such a file back: a call ``Model(...)`` with its 19 arguments (literals,
arithmetic, ``{...}`` lists, ``DensityProfileLayer(...)``, or names defined in the file), or,
without a call, variables named as model.h names the arguments (as :func:`export` writes
them). A spectrum at other than three wavelengths is sampled at the Model's own
``kLambdaR, kLambdaG, kLambdaB`` = 680, 550, 440 nm, linearly and clamped, as
``atmosphere/model.cc`` does.
"""

from __future__ import annotations

import math
import re

import numpy as np

from .._atmosphere import Atmosphere
from .._errors import ParameterError
from .._schema import parameter
from .._version import __version__
from ._bruneton_model import (
    MODEL_LAMBDAS_NM,
    DensityProfileLayer,
    approximations,
    density_profiles,
    exponential_profile,
    interpolate,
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

__all__ = ["NAME", "SUFFIX", "DESCRIPTION", "KEEPS", "LOSES", "MODEL_ARGUMENTS", "DensityProfileLayer", "export",
           "parse", "solar_irradiance", "density_profiles"]

NAME = "bruneton"
SUFFIX = ".h"
DESCRIPTION = "C++ atmosphere::Model constructor of Bruneton's precomputed atmospheric scattering (model.h)"
KEEPS = ("radii, per-channel Rayleigh, Mie scattering and absorption (the Ångström exponent's spectrum), "
         "Cornette–Shanks g, exponential scale heights, the ozone tent and its per-channel absorption, ground albedo "
         "(exact: same model)")
LOSES = ("channel wavelengths other than 680/550/440 nm (the Model renders at those, interpolating ours), "
         "sun_intensity (becomes the demo's solar irradiance × sun_intensity/20), surface_color, a second Mie lobe "
         "(one lobe of g_eff = (1 − w)g + w·g2)")

#: The constructor's parameters, in order (ebruneton/precomputed_atmospheric_scattering, atmosphere/model.h).
MODEL_ARGUMENTS = (
    "wavelengths", "solar_irradiance", "sun_angular_radius", "bottom_radius", "top_radius", "rayleigh_density",
    "rayleigh_scattering", "mie_density", "mie_scattering", "mie_extinction", "mie_phase_function_g",
    "absorption_density", "absorption_extinction", "ground_albedo", "max_sun_zenith_angle", "length_unit_in_meters",
    "num_precomputed_wavelengths", "combine_scattering_textures", "half_precision",
)
_SPECTRA = ("solar_irradiance", "rayleigh_scattering", "mie_scattering", "mie_extinction", "absorption_extinction",
            "ground_albedo")

#: demo.cc's kSunAngularRadius [rad].
DEMO_SUN_ANGULAR_RADIUS = 0.00935 / 2.0
#: demo.cc's max_sun_zenith_angle with half precision textures (its default) [rad].
DEMO_MAX_SUN_ZENITH_ANGLE = 102.0 / 180.0 * math.pi
#: The shader length unit written [m]: km, as in the demo and in atmos.
LENGTH_UNIT_IN_METERS = 1000.0
_M_PER_KM = 1000.0


# ---- export ----


def _cpp_list(values) -> str:
    return "{" + ", ".join(number_literal(v) for v in values) + "}"


def _cpp_layer(layer: DensityProfileLayer) -> str:
    return "DensityProfileLayer(" + ", ".join(number_literal(v) for v in layer) + ")"


def export(atmosphere: Atmosphere) -> str:
    """C++ that builds the :class:`atmosphere::Model` of ``atmosphere`` (a header to include
    where the demo's ``InitModel`` creates its Model).

    The Model's Mie spectra are per wavelength: they carry the aerosol's Ångström exponent,
    ``mie_scattering`` ``4π K_M (λ_i/0.55 µm)^−α`` at each channel's wavelength. Its phase has
    one Cornette–Shanks lobe: g, or with a second lobe the lobes' first moment
    ``g_eff = (1 − w) g + w g2`` (:func:`atmos._engines._units.effective_g`). ``atmosphere`` has
    three channels (:func:`atmos._engines.export_engine` converts a spectral one).

    Examples
    --------
    >>> from atmos import preset
    >>> text = export(preset("earth_full"))
    >>> [line.strip() for line in text.splitlines() if line.strip().startswith("const double bottom")]
    ['const double bottom_radius = 6360000.0;  // m']
    """
    p = physical_atmosphere(atmosphere)
    order = sorted(range(3), key=lambda i: p.wavelengths[i])  # model.h: wavelengths increasing
    per_channel = {
        "solar_irradiance": solar_irradiance(p),
        "rayleigh_scattering": [b / _M_PER_KM for b in p.rayleigh_scattering],
        "mie_scattering": [b / _M_PER_KM for b in p.mie_scattering],
        "mie_extinction": [b / _M_PER_KM for b in p.mie_extinction],
        "absorption_extinction": [b / _M_PER_KM for b in p.ozone_absorption],
        "ground_albedo": p.ground_albedo,
    }
    units = {"solar_irradiance": "W m^-2 nm^-1", "ground_albedo": "-"}
    profiles = density_profiles(p, 1.0 / _M_PER_KM)
    lines = [
        "#include <memory>",
        "#include <vector>",
        "",
        '#include "atmosphere/model.h"',
        "",
        "inline std::unique_ptr<atmosphere::Model> MakeAtmosModel() {",
        "  using atmosphere::DensityProfileLayer;",
        "  const std::vector<double> wavelengths = "
        f"{_cpp_list(p.wavelengths[i] * 1e3 for i in order)};  // nm, increasing",
    ]
    for name in MODEL_ARGUMENTS[1:]:
        if name in per_channel:
            values = [per_channel[name][i] for i in order]
            lines.append(f"  const std::vector<double> {name} = {_cpp_list(values)};  // {units.get(name, 'm^-1')}")
        elif name in profiles:
            layers = ", ".join(_cpp_layer(layer) for layer in profiles[name])
            lines.append(f"  const std::vector<DensityProfileLayer> {name} = {{{layers}}};  // m, m^-1")
        else:
            kind, literal, unit = {
                "sun_angular_radius": ("double", number_literal(DEMO_SUN_ANGULAR_RADIUS), "rad (demo.cc)"),
                "bottom_radius": ("double", number_literal(p.bottom_radius * _M_PER_KM), "m"),
                "top_radius": ("double", number_literal(p.top_radius * _M_PER_KM), "m"),
                "mie_phase_function_g": ("double", number_literal(p.mie_g), "Cornette-Shanks, as atmos"),
                "max_sun_zenith_angle": ("double", number_literal(DEMO_MAX_SUN_ZENITH_ANGLE), "rad: 102 deg (demo.cc)"),
                "length_unit_in_meters": ("double", number_literal(LENGTH_UNIT_IN_METERS), "shader lengths in km"),
                "num_precomputed_wavelengths": ("unsigned int", "3", "radiance at 3 wavelengths"),
                "combine_scattering_textures": ("bool", "true", "demo.cc"),
                "half_precision": ("bool", "true", "demo.cc"),
            }[name]
            lines.append(f"  const {kind} {name} = {literal};  // {unit}")
    lines += [
        "  return std::unique_ptr<atmosphere::Model>(new atmosphere::Model(",
        *(f"      {name}{',' if i < len(MODEL_ARGUMENTS) - 1 else '));'}" for i, name in enumerate(MODEL_ARGUMENTS)),
        "}",
        "",
    ]
    body = "\n".join(lines)
    carried_keys = unrepresented_keys(atmosphere, parse(body))
    header = [
        f"// atmos {__version__}: an atmosphere for Eric Bruneton's precomputed atmospheric scattering",
        "// (ebruneton/precomputed_atmospheric_scattering, atmosphere/model.h), generated from the parameter schema.",
        "// Include it where atmosphere/demo/demo.cc's InitModel creates its Model, then call Init() and link",
        "// GetShader() as the demo does. Constructor arguments are in m and m^-1 (model.h); shaders work in km",
        "// (length_unit_in_meters = 1000, as in the demo and in atmos).",
        "// The atmosphere's values used:",
        *(f"//   {line}" for line in schema_value_lines(atmosphere)),
        "// What the Model cannot represent, and how it was approximated:",
        *("// " + line for line in approximations(
            p, "the Model renders at its kLambdaR, G, B = 680, 550, 440 nm and linearly interpolates (clamped) the "
               "spectra given at these wavelengths", carried_keys, atmosphere)),
        f"// {carried_parameters_with(atmosphere, carried_keys)}",
        "",
    ]
    return "\n".join(header) + "\n" + body


# ---- import ----


def _cpp_to_python(expression: str) -> str:
    expression = re.sub(r"\b(?:atmosphere|std)::", "", expression)
    expression = re.sub(r"\bstatic_cast<\s*\w+\s*>", "", expression)
    expression = re.sub(r"(\d\.?\d*(?:[eE][+-]?\d+)?)[fFlLuU]+\b", r"\1", expression)
    expression = re.sub(r"\btrue\b", "True", re.sub(r"\bfalse\b", "False", expression))
    return expression.replace("{", "[").replace("}", "]")


def _definitions(code: str) -> dict[str, str]:
    """Name → C++ expression of each ``name = value;`` and ``DensityProfileLayer name(...);``."""
    found: dict[str, str] = {}
    for statement in code.split(";"):
        layer = re.search(r"\bDensityProfileLayer\s+(\w+)\s*\((.*)\)\s*$", statement, flags=re.DOTALL)
        if layer:
            found[layer.group(1)] = f"DensityProfileLayer({layer.group(2)})"
            continue
        assignment = re.search(r"(\w+)\s*(?<![=!<>+\-*/])=(?!=)(.*)$", statement, flags=re.DOTALL)
        if assignment:
            found[assignment.group(1)] = assignment.group(2)
    return found


def _model_call(code: str) -> list[str] | None:
    """The argument texts of the last ``Model(...)`` call, if any (checked to be 19)."""
    calls = []
    for match in re.finditer(r"\bModel\s*\(", code):
        inside, _ = balanced(code, match.end() - 1)
        calls.append(split_top_level(inside))
    if not calls:
        return None
    if len(calls[-1]) != len(MODEL_ARGUMENTS):
        raise ParameterError("Model", f"takes {len(MODEL_ARGUMENTS)} arguments (atmosphere/model.h), "
                                      f"got {len(calls[-1])}")
    return calls[-1]


def parse(text: str) -> PhysicalAtmosphere:
    """The atmosphere of a C++ file that constructs an :class:`atmosphere::Model` (see the
    module docstring); the ``atmos: {...}`` comment, where there is one, gives back what the
    Model does not hold. Unreadable or unrepresentable input raises
    :class:`atmos.ParameterError` naming the model.h argument."""
    carried = parse_carried(text)
    code = strip_comments(text)
    definitions = _definitions(code)
    call = _model_call(code)
    if call is None:
        missing = [name for name in MODEL_ARGUMENTS if name not in definitions]
        if len(missing) == len(MODEL_ARGUMENTS):
            raise ParameterError("Model", "no atmosphere::Model(...) call or model.h argument names in the file")
        arguments = {name: definitions.get(name) for name in MODEL_ARGUMENTS}
    else:
        arguments = dict(zip(MODEL_ARGUMENTS, call))

    resolving: set[str] = set()

    def name_value(name: str):
        if name in ("True", "False"):
            return name == "True"
        if name not in definitions or name in resolving:
            raise KeyError(name)
        resolving.add(name)
        try:
            return evaluate(_cpp_to_python(definitions[name]), name, name_value, functions)
        finally:
            resolving.discard(name)

    functions = {"DensityProfileLayer": lambda *a: DensityProfileLayer(*(a or (0.0,) * 5)), "pow": math.pow,
                 "vector": lambda *a: list(a)}

    def argument(name: str):
        if arguments[name] is None:
            raise ParameterError(name, "is missing (neither passed to Model(...) nor defined)")
        return evaluate(_cpp_to_python(arguments[name]), name, name_value, functions)

    def layers(name: str) -> list[DensityProfileLayer]:
        value = argument(name)
        value = [value] if isinstance(value, DensityProfileLayer) else value
        if not isinstance(value, list) or not all(isinstance(layer, DensityProfileLayer) for layer in value):
            raise ParameterError(name, "must be a list of DensityProfileLayer")
        return value

    wavelengths_nm = np.asarray(argument("wavelengths"), dtype=np.float64).reshape(-1)
    if wavelengths_nm.size == 0 or np.any(np.diff(wavelengths_nm) < 0):
        raise ParameterError("wavelengths", f"must be a non-empty increasing list [nm], got {wavelengths_nm.tolist()}")
    spectra = {}
    for name in _SPECTRA:
        values = np.asarray(argument(name), dtype=np.float64).reshape(-1)
        if values.shape != wavelengths_nm.shape:
            raise ParameterError(name, f"must have one value per wavelength ({wavelengths_nm.size}), got {values.size}")
        spectra[name] = values
    if "wavelengths" in carried:
        channels_nm = np.asarray(carried["wavelengths"], dtype=np.float64) * 1e3
    elif wavelengths_nm.size == 3:
        channels_nm = wavelengths_nm[::-1]  # R, G, B: longest first
    else:
        channels_nm = np.asarray(MODEL_LAMBDAS_NM)
    channel = {name: [float(v) for v in interpolate(channels_nm, wavelengths_nm, values)]
               for name, values in spectra.items()}
    if any(e < s for s, e in zip(channel["mie_scattering"], channel["mie_extinction"])):
        raise ParameterError("mie_extinction", "must be ≥ mie_scattering (extinction = scattering + absorption)")

    unit_in_km = 1.0 / _M_PER_KM
    rayleigh_height, rayleigh_density = exponential_profile("rayleigh_density", layers("rayleigh_density"), unit_in_km)
    mie_height, mie_density = exponential_profile("mie_density", layers("mie_density"), unit_in_km)
    ozone_peak, ozone_half = ozone_tent("absorption_density", layers("absorption_density"), unit_in_km,
                                        any(channel["absorption_extinction"]))
    wavelengths = tuple(float(w) for w in channels_nm / 1e3)
    if "sun_intensity" in carried:
        sun_intensity = carried["sun_intensity"]
    else:
        sun_intensity = sun_intensity_from_irradiance(channel["solar_irradiance"], wavelengths)
    surface_color = carried.get("surface_color", parameter("surface_color").default)

    def per_km(name: str, density: float = 1.0) -> tuple[float, float, float]:
        return tuple(v * _M_PER_KM * density for v in channel[name])

    mie_scattering = per_km("mie_scattering", mie_density)
    return PhysicalAtmosphere(
        bottom_radius=float(argument("bottom_radius")) / _M_PER_KM,
        top_radius=float(argument("top_radius")) / _M_PER_KM,
        rayleigh_scattering=per_km("rayleigh_scattering", rayleigh_density),
        rayleigh_scale_height=rayleigh_height,
        mie_scattering=mie_scattering,
        mie_absorption=tuple(e - s for e, s in zip(per_km("mie_extinction", mie_density), mie_scattering)),
        mie_scale_height=mie_height,
        mie_g=float(argument("mie_phase_function_g")),
        ozone_absorption=per_km("absorption_extinction"),
        ozone_peak_height=ozone_peak,
        ozone_half_width=ozone_half,
        ground_albedo=tuple(channel["ground_albedo"]),
        wavelengths=wavelengths,
        sun_intensity=tuple(float(v) for v in np.broadcast_to(sun_intensity, (3,))),
        surface_color=tuple(float(v) for v in np.broadcast_to(surface_color, (3,))),
    )
