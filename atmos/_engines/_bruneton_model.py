"""Bruneton's model as atmos converts to and from it, shared by the C++ export of
:mod:`atmos._engines._bruneton` and the three.js port of :mod:`atmos._engines._three`: the density
profile layers, the demo's sun at our wavelengths, and the list of what the model cannot represent."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .._errors import ParameterError
from .._schema import parameter
from ._units import PhysicalAtmosphere, mie_notes

__all__ = ["MODEL_LAMBDAS_NM", "DEMO_SOLAR_IRRADIANCE", "DensityProfileLayer", "interpolate", "solar_irradiance",
           "sun_intensity_from_irradiance", "density_profiles", "exponential_profile", "tent_profile", "ozone_tent",
           "approximations"]

#: The Model's own rendering wavelengths kLambdaR, kLambdaG, kLambdaB [nm] (atmosphere/model.h).
MODEL_LAMBDAS_NM = (680.0, 550.0, 440.0)
#: The demo's solar irradiance at 680, 550, 440 nm [W m⁻² nm⁻¹]: ASTM G-173 (ETR) in 10 nm bins,
#: kSolarIrradiance of atmosphere/demo/demo.cc (also @takram/three-atmosphere's default).
DEMO_SOLAR_IRRADIANCE = (1.474, 1.8504, 1.91198)


class DensityProfileLayer(NamedTuple):
    """A layer of Bruneton's density profile: ``exp_term·exp(exp_scale·h) + linear_term·h +
    constant_term`` clamped to [0, 1] below ``width`` (lengths in the profile's unit)."""

    width: float
    exp_term: float
    exp_scale: float
    linear_term: float
    constant_term: float


def interpolate(x, xp, fp) -> np.ndarray:
    """Linear interpolation of ``fp`` (at increasing ``xp``) at ``x``, clamped at the ends as
    atmosphere/model.cc's ``Interpolate``, and exact at the nodes."""
    x, xp, fp = (np.asarray(v, dtype=np.float64) for v in (x, xp, fp))
    out = np.interp(x, xp, fp)
    for i, node in enumerate(xp):
        out = np.where(x == node, fp[i], out)
    return out


def _reference_sun_intensity() -> np.ndarray:
    return np.asarray(parameter("sun_intensity").default, dtype=np.float64)


def solar_irradiance(p: PhysicalAtmosphere) -> tuple[float, float, float]:
    """Solar irradiance per channel [W m⁻² nm⁻¹]: the demo's sun, linearly interpolated (and
    clamped) at the channel wavelengths, scaled by ``sun_intensity`` relative to the schema
    default (20 ↔ the demo's sun)."""
    wavelengths_nm = np.asarray(p.wavelengths) * 1e3
    demo = interpolate(wavelengths_nm, MODEL_LAMBDAS_NM[::-1], DEMO_SOLAR_IRRADIANCE[::-1])
    return tuple(float(v) for v in demo * np.asarray(p.sun_intensity) / _reference_sun_intensity())


def sun_intensity_from_irradiance(irradiance, wavelengths) -> list[float]:
    """The inverse of :func:`solar_irradiance`: ``sun_intensity`` from irradiance [W m⁻² nm⁻¹]
    at ``wavelengths`` [µm]."""
    demo = interpolate(np.asarray(wavelengths) * 1e3, MODEL_LAMBDAS_NM[::-1], DEMO_SOLAR_IRRADIANCE[::-1])
    return [float(v) for v in np.asarray(irradiance) / demo * _reference_sun_intensity()]


def density_profiles(p: PhysicalAtmosphere, unit_in_km: float) -> dict[str, list[DensityProfileLayer]]:
    """Rayleigh, Mie and absorption (ozone tent) density profiles in a length unit of
    ``unit_in_km`` km (1e-3 for metres), one exponential layer each for Rayleigh and Mie
    and two linear layers meeting at the ozone peak."""
    peak, half = p.ozone_peak_height / unit_in_km, p.ozone_half_width / unit_in_km
    return {
        "rayleigh_density": [DensityProfileLayer(0.0, 1.0, -1.0 / (p.rayleigh_scale_height / unit_in_km), 0.0, 0.0)],
        "mie_density": [DensityProfileLayer(0.0, 1.0, -1.0 / (p.mie_scale_height / unit_in_km), 0.0, 0.0)],
        "absorption_density": [DensityProfileLayer(peak, 0.0, 0.0, 1.0 / half, 1.0 - peak / half),
                               DensityProfileLayer(0.0, 0.0, 0.0, -1.0 / half, 1.0 + peak / half)],
    }


def exponential_profile(field: str, layers, unit_in_km: float) -> tuple[float, float]:
    """(scale height [km], density at the ground) of a profile that is one exponential layer
    (a zero-width layer below it, as three.js ports write, is skipped); else ParameterError."""
    layers = [DensityProfileLayer(*layer) for layer in layers]
    active = [layer for i, layer in enumerate(layers) if i == len(layers) - 1 or layer.width > 0]
    if len(active) == 2 and active[0][1:] == active[1][1:]:
        active = active[1:]
    if len(active) != 1:
        raise ParameterError(field, f"must be one exponential layer exp(-h/H), got {len(active)} layers")
    layer = active[0]
    if layer.exp_term <= 0 or layer.exp_scale >= 0 or layer.linear_term != 0 or layer.constant_term != 0:
        raise ParameterError(field, f"must be one layer exp_term·exp(-h/H) with exp_term > 0 and no linear or "
                                    f"constant term, got {tuple(layer)}")
    return -1.0 / layer.exp_scale * unit_in_km, layer.exp_term


def tent_profile(field: str, layers, unit_in_km: float) -> tuple[float, float]:
    """(peak height [km], half-width [km]) of a two-layer ozone tent as :func:`density_profiles`
    writes it (and demo.cc does); else ParameterError."""
    layers = [DensityProfileLayer(*layer) for layer in layers]
    if len(layers) != 2:
        raise ParameterError(field, f"must be the two-layer ozone tent, got {len(layers)} layers")
    below, above = layers
    if below.exp_term != 0 or above.exp_term != 0 or below.linear_term <= 0:
        raise ParameterError(field, "must be two linear layers rising to 1 at the first layer's width and falling "
                                    f"after it, got {tuple(below)}, {tuple(above)}")
    peak, half = below.width, 1.0 / below.linear_term
    rises = math.isclose(below.linear_term * peak + below.constant_term, 1.0, abs_tol=1e-9)
    falls = (math.isclose(above.linear_term, -below.linear_term, rel_tol=1e-9)
             and math.isclose(above.linear_term * peak + above.constant_term, 1.0, abs_tol=1e-9))
    if not (rises and falls):
        raise ParameterError(field, "must be a symmetric tent peaking (density 1) at the first layer's width, got "
                                    f"{tuple(below)}, {tuple(above)}")
    return peak * unit_in_km, half * unit_in_km


def approximations(p: PhysicalAtmosphere, engine_lambdas: str, carried_keys=(), atmosphere=None) -> list[str]:
    """The header's list of what Bruneton's model (and its ports) cannot represent; with the
    ``atmosphere`` exported, also what became of its aerosol (:func:`atmos._engines._units.mie_notes`:
    the Ångström exponent in the per-wavelength Mie spectra, a second lobe's g_eff as the one g)."""
    own = tuple(round(w * 1e3, 6) for w in p.wavelengths) == MODEL_LAMBDAS_NM
    lobes = atmosphere is not None and float(atmosphere.g2_weight) != 0.0
    return [
        f"- Channel wavelengths: atmos samples R, G, B at {', '.join(f'{w * 1e3:g}' for w in p.wavelengths)} nm; "
        f"{engine_lambdas}" + (" (the same: exact)." if own else " (not ours: the sky's colour shifts)."),
        "- sun_intensity is a radiance scale in atmos; the model takes solar irradiance [W m^-2 nm^-1]: written as "
        "the demo's sun (ASTM G-173 at 680/550/440 nm: 1.474, 1.8504, 1.91198, interpolated at our wavelengths) "
        "times sun_intensity/20, so radiances differ from atmos's by one constant scale.",
        "- surface_color (light emitted by the ground) has no counterpart: dropped.",
        ("- Mie phase: Cornette-Shanks in both, the model's one lobe of g_eff (below)." if lobes else
         "- Mie phase: Cornette-Shanks with g in both (kept).")
        + " The model always adds multiple scattering (4 orders by default); atmos renders single scattering "
        "unless told otherwise.",
        *("- " + note for note in (mie_notes(atmosphere) if atmosphere is not None else [])),
        "- Lengths: atmos's are taken as km (the oneil preset's unit is its own); the sun's angular radius and "
        "the precomputation settings are the demo's, atmos has none.",
        *([f"- Not read back exactly, so carried in the atmos: line: {', '.join(carried_keys)}."] if carried_keys
          else []),
    ]


def ozone_tent(field: str, layers, unit_in_km: float, absorbing: bool) -> tuple[float, float]:
    """:func:`tent_profile`, or — where nothing absorbs, so that the profile does not matter —
    the schema's tent when the layers are not one."""
    try:
        return tent_profile(field, layers, unit_in_km)
    except ParameterError:
        if absorbing:
            raise
        return parameter("ozone_height").default, parameter("ozone_half_width").default
