r"""Unity HDRP's Physically Based Sky: a C# editor script that sets it on a Volume Profile, and back.

Why a C# editor script rather than a preset or a ``.asset`` file: a Volume Profile asset is
YAML that names script GUIDs of the user's HDRP install, which we cannot know, and a Preset
is made in the Editor; a script that calls ``VolumeParameter.Override(value)`` on the
profile's ``PhysicallyBasedSky`` and ``VisualEnvironment`` is what Unity users paste (into
``Assets/Editor/``), and the same ``Override`` lines serve as the values table.

HDRP's parameters (Unity-Technologies/Graphics, com.unity.render-pipelines.high-definition/
Runtime/Sky/PhysicallyBasedSky/PhysicallyBasedSky.cs, HDRP 17 / Unity 6), in metres:

* air (Rayleigh): ``airDensityR/G/B`` is the zenith opacity ``1 − exp(−β·H)`` of each channel
  (``ZenithOpacityFromExtinctionAndScaleHeight``), ``airTint`` its single-scattering albedo
  (1: Rayleigh scattering does not absorb), ``airMaximumAltitude`` the "layer depth"
  ``H / 0.144765`` where the density is 0.1 % of the ground's (``LayerDepthFromScaleHeight``);
* aerosols (Mie): ``aerosolDensity`` the zenith opacity of the grey extinction
  ``β_M + β_MA``, ``aerosolTint`` the albedo ``β_M/(β_M + β_MA)`` (with an Ångström exponent,
  the extinction of the largest channel and each channel's scattering over it),
  ``aerosolMaximumAltitude`` as for air, ``aerosolAnisotropy`` = g (HDRP's phase is
  Cornette–Shanks, as atmos's: ``CornetteShanksPhasePartConstant`` in PhysicallyBasedSkyRenderer.cs;
  a second lobe becomes the lobes' first moment ``g_eff = (1 − w) g + w g2``);
* ozone: a fixed spectrum ``(0.00065, 0.00188, 0.00008)`` km⁻¹ times ``ozoneDensityDimmer``
  ∈ [0, 1] (``GetOzoneExtinctionCoefficient``), in a tent from ``ozoneMinimumAltitude`` up
  to that plus ``ozoneLayerWidth`` (``OzoneDensity``: 1 − |2(h − min)/width − 1|): peak
  ``ozone_height`` at its middle, half-width ``ozone_half_width`` = width/2;
* ``groundTint`` the ground albedo (passed to the shader as it is: linear numbers);
* the planet radius is the Visual Environment's ``planetRadius`` (metres in HDRP 17.0, km
  later: the script tells them apart by its Earth default);
* the atmosphere's top is not a parameter: HDRP ends it at the larger layer depth.

What HDRP cannot hold — the top radius, an ozone spectrum other than its own or stronger
than Earth's, an ozone layer reaching below the ground, optical depths past its opacity
clamp 0.999999 — is written as near as HDRP allows and carried in the ``atmos:`` line
(:func:`atmos._engines._units.unrepresented_keys`), so importing the export is the identity.

Examples
--------
>>> from atmos import preset
>>> p = parse(export(preset("earth_full")))
>>> round(p.rayleigh_scale_height, 6), round(p.mie_g, 6)
(8.0, 0.8)
"""

from __future__ import annotations

import math
import re

from .._errors import ParameterError
from ._units import (
    PhysicalAtmosphere,
    carried_defaults,
    carried_parameters_with,
    mie_notes,
    physical_atmosphere,
    schema_value_lines,
    unrepresented_keys,
)

__all__ = ["NAME", "SUFFIX", "DESCRIPTION", "KEEPS", "LOSES", "HDRP_DEFAULTS", "LAYER_DEPTH_PER_SCALE_HEIGHT",
           "OZONE_SPECTRUM", "MAX_OPACITY", "export", "parse"]

NAME = "unity-hdrp"
SUFFIX = ".cs"
DESCRIPTION = "Unity HDRP 17 Physically Based Sky: a C# editor script that sets a Volume Profile's override"
KEEPS = ("Rayleigh (per channel), Mie extinction and albedo (the Ångström exponent's colour in the tint), g "
         "(Cornette–Shanks, as atmos; g_eff = (1 − w)g + w·g2 for two lobes), both scale heights, the ozone tent's "
         "place and width, planet radius, ground albedo")
LOSES = ("the top radius (HDRP ends the air at 6.9 scale heights), the ozone spectrum (HDRP's own × a dimmer ≤ 1), "
         "wavelengths, sun_intensity, surface_color: all carried in the atmos: line; with an Ångström exponent "
         "the per-channel Mie extinction (one grey extinction, the largest channel's); a second Mie lobe (one lobe "
         "of g_eff)")

#: HDRP's ``LayerDepthFromScaleHeight``: depth = H / 0.144765 (exp(−depth/H) = 0.001).
LAYER_DEPTH_PER_SCALE_HEIGHT = 1.0 / 0.144765
#: HDRP's ozone extinction at full density [km⁻¹] (``GetOzoneExtinctionCoefficient``: m⁻¹ × 1000).
OZONE_SPECTRUM = (0.00065, 0.00188, 0.00008)
#: HDRP's ``ExtinctionFromZenithOpacityAndScaleHeight`` clamps the opacity to this.
MAX_OPACITY = 0.999999


def _opacity(extinction_per_km: float, scale_height_km: float) -> float:
    """HDRP's ``ZenithOpacityFromExtinctionAndScaleHeight`` (in float64, without rounding)."""
    return -math.expm1(-extinction_per_km * scale_height_km)


def _extinction(opacity: float, scale_height_km: float) -> float:
    """HDRP's ``ExtinctionFromZenithOpacityAndScaleHeight`` [km⁻¹]."""
    return -math.log1p(-min(opacity, MAX_OPACITY)) / scale_height_km


#: HDRP 17's defaults (PhysicallyBasedSky.cs; VisualEnvironment.cs ``k_DefaultEarthRadius``), in the
#: units the script writes (metres, km for the planet radius): what a parameter the script does not set keeps.
HDRP_DEFAULTS: dict[str, object] = {
    "PlanetRadiusKm": 6378.1,
    "airDensityR": _opacity(5.8e-3, 8.0),
    "airDensityG": _opacity(13.5e-3, 8.0),
    "airDensityB": _opacity(33.1e-3, 8.0),
    "airTint": (1.0, 1.0, 1.0),
    "airMaximumAltitude": 8000.0 * LAYER_DEPTH_PER_SCALE_HEIGHT,
    "aerosolDensity": _opacity(10e-3, 1.2),
    "aerosolTint": (0.9, 0.9, 0.9),
    "aerosolMaximumAltitude": 1200.0 * LAYER_DEPTH_PER_SCALE_HEIGHT,
    "aerosolAnisotropy": 0.8,
    "ozoneDensityDimmer": 1.0,
    "ozoneMinimumAltitude": 20000.0,
    "ozoneLayerWidth": 20000.0,
    "groundTint": (0.12, 0.10, 0.09),
}


def _number(x: float) -> str:
    """A C# float literal that reads back to the same double here (Unity rounds it to float)."""
    return repr(float(x)) + "f"


def _color(rgb) -> str:
    return "new Color({}, {}, {})".format(*(_number(c) for c in rgb))


def _ozone_dimmer(ozone) -> float:
    """The least-squares multiple of HDRP's ozone spectrum closest to ``ozone``, in [0, 1]."""
    dot = sum(a * b for a, b in zip(ozone, OZONE_SPECTRUM))
    return min(max(dot / sum(b * b for b in OZONE_SPECTRUM), 0.0), 1.0)


def _aerosol(p: PhysicalAtmosphere) -> tuple[float, tuple[float, float, float]]:
    """HDRP's aerosols, one grey extinction k [km⁻¹] and a tint per channel, of which HDRP makes
    the scattering k·tint (``GetAerosolScatteringCoefficient``) and the absorption k·(1 − tint):
    k the largest channel's Mie extinction and tint = β_M,i / k, so that the scattering of every
    channel is atmos's and no tint exceeds 1. A grey aerosol (α = 0) is exact: k its extinction,
    the tint its single-scattering albedo in every channel; with an Ångström exponent the other
    channels' extinction is k instead of their own (more absorption than atmos's where their
    extinction is smaller)."""
    extinction = max(p.mie_extinction)
    if extinction <= 0:
        return 0.0, (1.0, 1.0, 1.0)
    return extinction, tuple(s / extinction for s in p.mie_scattering)


def _values(p: PhysicalAtmosphere) -> dict[str, str]:
    """Each PhysicallyBasedSky parameter's C# value."""
    mie_extinction, aerosol_tint = _aerosol(p)
    air = {f"airDensity{c}": _number(_opacity(beta, p.rayleigh_scale_height))
           for c, beta in zip("RGB", p.rayleigh_scattering)}
    return {
        **air,
        "airTint": _color((1.0, 1.0, 1.0)),
        "airMaximumAltitude": _number(1e3 * p.rayleigh_scale_height * LAYER_DEPTH_PER_SCALE_HEIGHT),
        "aerosolDensity": _number(_opacity(mie_extinction, p.mie_scale_height)),
        "aerosolTint": _color(aerosol_tint),
        "aerosolMaximumAltitude": _number(1e3 * p.mie_scale_height * LAYER_DEPTH_PER_SCALE_HEIGHT),
        "aerosolAnisotropy": _number(p.mie_g),
        "ozoneDensityDimmer": _number(_ozone_dimmer(p.ozone_absorption)),
        "ozoneMinimumAltitude": _number(1e3 * max(p.ozone_peak_height - p.ozone_half_width, 0.0)),
        "ozoneLayerWidth": _number(2e3 * p.ozone_half_width),
        "groundTint": _color(p.ground_albedo),
    }


_SCRIPT = """
#if UNITY_EDITOR
using System;
using UnityEditor;
using UnityEngine;
using UnityEngine.Rendering;
using UnityEngine.Rendering.HighDefinition;

/// <summary>Sets a Volume Profile's Physically Based Sky, and its Visual Environment's planet,
/// to the atmosphere atmos fitted.</summary>
public static class AtmosFittedSky
{
    /// <summary>Planet radius [km]. HDRP's altitudes below are in metres.</summary>
    const float PlanetRadiusKm = {radius};

    [MenuItem("Tools/atmos/Apply Fitted Sky To Selected Volume Profile")]
    static void ApplyToSelection()
    {
        VolumeProfile profile = Selection.activeObject as VolumeProfile;
        if (profile == null && Selection.activeGameObject != null)
        {
            Volume volume = Selection.activeGameObject.GetComponent<Volume>();
            if (volume != null)
                profile = volume.sharedProfile;
        }
        if (profile == null)
        {
            EditorUtility.DisplayDialog("atmos", "Select a Volume Profile asset, or a GameObject with a Volume.", "OK");
            return;
        }
        Apply(profile);
    }

    static T Component<T>(VolumeProfile profile) where T : VolumeComponent
    {
        if (profile.TryGet(out T component))
            return component;
        component = profile.Add<T>();
        if (EditorUtility.IsPersistent(profile))
            AssetDatabase.AddObjectToAsset(component, profile);
        return component;
    }

    /// <summary>Sets <paramref name="profile"/>'s Physically Based Sky (Custom model) and
    /// Visual Environment (sky type, spherical planet, radius), undoably.</summary>
    public static void Apply(VolumeProfile profile)
    {
        PhysicallyBasedSky sky = Component<PhysicallyBasedSky>(profile);
        VisualEnvironment environment = Component<VisualEnvironment>(profile);
        Undo.RecordObjects(new UnityEngine.Object[] { profile, sky, environment }, "atmos fitted sky");

        sky.type.Override(PhysicallyBasedSkyModel.Custom);
{calls}

        environment.skyType.Override((int)SkyType.PhysicallyBased);
        // The Visual Environment's planetRadius is in metres in HDRP 17.0 and in km later:
        // its default, Earth's radius, says which.
        VisualEnvironment probe = ScriptableObject.CreateInstance<VisualEnvironment>();
        float unitsPerKm = probe.planetRadius.value > 100000.0f ? 1000.0f : 1.0f;
        UnityEngine.Object.DestroyImmediate(probe);
        environment.planetRadius.Override(PlanetRadiusKm * unitsPerKm);
        // Where there is a Planet Type (Earth | Spherical | Flat), Earth ignores the radius.
        var planetType = typeof(VisualEnvironment).GetField("planetType");
        var shapeType = typeof(VisualEnvironment).GetNestedType("ShapeType");
        if (planetType != null && shapeType != null)
        {
            var parameter = (VolumeParameter)planetType.GetValue(environment);
            parameter.overrideState = true;
            parameter.GetType().GetProperty("value").SetValue(parameter, Enum.Parse(shapeType, "Spherical"));
        }

        EditorUtility.SetDirty(sky);
        EditorUtility.SetDirty(environment);
        EditorUtility.SetDirty(profile);
        AssetDatabase.SaveAssets();
        Debug.Log("atmos: set the Physically Based Sky of " + profile.name);
    }
}
#endif
"""


def _body(p: PhysicalAtmosphere) -> str:
    calls = "\n".join(f"        sky.{name}.Override({value});" for name, value in _values(p).items())
    return _SCRIPT.replace("{radius}", _number(p.bottom_radius)).replace("{calls}", calls)


def _notes(atmosphere, p: PhysicalAtmosphere, carried_keys: tuple[str, ...]) -> list[str]:
    wavelengths_nm = ", ".join(f"{1e3 * w:g}" for w in p.wavelengths)
    top = max(p.rayleigh_scale_height, p.mie_scale_height) * LAYER_DEPTH_PER_SCALE_HEIGHT
    grey = float(atmosphere.angstrom_exponent) == 0.0
    notes = [
        f"Channels: HDRP's RGB are its own (its air defaults are at 680, 550, 440 nm); these coefficients were "
        f"evaluated at atmos's wavelengths [{wavelengths_nm}] nm and written per channel.",
        "Densities: HDRP takes the zenith opacity 1 - exp(-beta*H) per channel and a layer depth H/0.144765 "
        "(metres) instead of beta and H; Rayleigh does not absorb (airTint 1); Mie is one grey extinction with "
        + ("albedo aerosolTint." if grey else
           "scattering extinction x aerosolTint per channel: the extinction is the largest channel's, the tint "
           "each channel's Mie scattering over it (atmos's scattering in every channel; the other channels absorb "
           "more than atmos's)."),
        *mie_notes(atmosphere),
        f"Top of the atmosphere: HDRP ends it at the larger layer depth, {top:.6g} km above the ground here; "
        f"atmos's is {p.top_radius - p.bottom_radius:.6g} km.",
        "Ozone: HDRP's spectrum (0.00065, 0.00188, 0.00008) km^-1 is fixed; ozoneDensityDimmer is the least-squares "
        "multiple of it closest to atmos's, clamped to [0, 1]; the tent runs from ozone_height - ozone_half_width "
        "(at least 0) over 2 * ozone_half_width.",
        "Sun: atmos's sun_intensity is a radiance scale; HDRP takes the Directional Light's illuminance (lux) "
        "and colour, set on the light (sun_intensity rides in the atmos: line).",
        "Ground: surface_color (emitted radiance) has no parameter here (HDRP's ground emission is a texture); "
        "groundTint is the albedo as linear numbers, which HDRP passes to its shader as they are.",
        "Lengths: atmos's unit is taken to be the kilometre (HDRP: metres, written x 1000).",
        "Phase: HDRP's aerosol phase is Cornette-Shanks, as atmos's: aerosolAnisotropy is g"
        + (" (g_eff of the two lobes, above)." if float(atmosphere.g2_weight) != 0.0 else "."),
    ]
    if carried_keys:
        notes.append(f"Not held by HDRP as written, so carried in the atmos: line: {', '.join(carried_keys)}.")
    return notes


def export(atmosphere) -> str:
    """The Unity HDRP C# editor script that sets a Volume Profile's Physically Based Sky.

    HDRP's aerosols are one grey extinction and a per-channel tint (:func:`_aerosol`): an
    Ångström exponent's colour goes into the tint, ``tint_i = β_M,i / max_j β_ext,j`` with
    ``β_M,i = 4π K_M (λ_i/0.55 µm)^−α``. ``aerosolAnisotropy`` is g, or with a second lobe the
    lobes' first moment ``g_eff = (1 − w) g + w g2`` (:func:`atmos._engines._units.effective_g`).

    Parameters
    ----------
    atmosphere
        An :class:`atmos.Atmosphere` of three channels (:func:`atmos._engines.export_engine`
        converts a spectral one); its lengths are taken to be km.

    Returns
    -------
    str
        The script: a header (atmos version, the schema values used, what HDRP cannot
        represent, how to run it), the ``atmos: {...}`` line, then the C# code, whose
        ``sky.NAME.Override(VALUE);`` lines are also the values table.
    """
    from .._version import __version__

    p = physical_atmosphere(atmosphere)
    body = _body(p)
    carried_keys = unrepresented_keys(atmosphere, parse(body))
    lines = [
        f"// atmos {__version__}: a Unity HDRP Physically Based Sky from a fitted atmosphere, generated from",
        "// the atmos parameter schema (atmos/_schema.py PARAMETERS). Values used:",
        *(f"//   {line}" for line in schema_value_lines(atmosphere)),
        "//",
        "// What HDRP's Physically Based Sky cannot represent, and how it was approximated:",
        *(f"//   - {note}" for note in _notes(atmosphere, p, carried_keys)),
        "//",
        "// Use: save as Assets/Editor/AtmosFittedSky.cs (HDRP 17, Unity 6; on HDRP versions without ozone",
        "// parameters delete the three ozone lines, and before the Visual Environment held the planet set",
        "// sky.planetaryRadius in metres instead). Select the Volume Profile (or a GameObject with a Volume) and",
        "// run Tools > atmos > Apply Fitted Sky To Selected Volume Profile. The Override lines below are the",
        "// values to set by hand (Physically Based Sky, Model: Custom) as well.",
        "//",
        f"// {carried_parameters_with(atmosphere, carried_keys)}",
    ]
    return "\n".join(lines) + "\n" + body


# -- import --------------------------------------------------------------------------------------------

_FLOAT = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?[fFdDmM]?"
_OVERRIDE = re.compile(r"\bsky\s*\.\s*(\w+)\s*\.\s*Override\s*\((.*?)\)\s*;", re.S)
_ASSIGN = re.compile(r"\bsky\s*\.\s*(\w+)\s*\.\s*value\s*=\s*(.*?);", re.S)
_RADIUS = re.compile(r"\bconst\s+float\s+PlanetRadiusKm\s*=\s*(" + _FLOAT + r")\s*;")
_COLOR = re.compile(r"^new\s+Color\s*\((.*)\)$", re.S)


def _strip_comments(text: str) -> str:
    return re.sub(r"//[^\n]*|/\*.*?\*/", "", text, flags=re.S)


def _float(text: str, name: str) -> float:
    text = text.strip()
    if not re.fullmatch(_FLOAT, text):
        raise ParameterError(name, f"must be a number literal such as 0.5f, got {text[:40]!r}")
    return float(text.rstrip("fFdDmM"))


def _value(text: str, name: str):
    text = text.strip()
    if isinstance(HDRP_DEFAULTS.get(name), tuple):
        match = _COLOR.match(text)
        parts = match.group(1).split(",") if match else []
        if len(parts) not in (3, 4):
            raise ParameterError(name, f"must be new Color(r, g, b), got {text[:40]!r}")
        return tuple(_float(part, name) for part in parts[:3])
    return _float(text, name)


def parse(text: str) -> PhysicalAtmosphere:
    """The coefficients an HDRP Physically Based Sky script sets (the reverse of :func:`export`).

    Reads the ``sky.NAME.Override(VALUE);`` (or ``sky.NAME.value = VALUE;``) statements and
    the ``PlanetRadiusKm`` constant of ``text`` (C#, not run), taken as the Custom model's
    values; a parameter the script does not set keeps HDRP 17's default
    (:data:`HDRP_DEFAULTS`). Air's absorption (``airTint`` < 1) has no atmos counterpart and
    is dropped; the atmosphere's top is HDRP's, the larger layer depth. The ``atmos:`` line
    is not applied here (see :func:`atmos._engines.import_engine`): the schema defaults of
    wavelengths, sun_intensity and surface_color stand in.

    Raises
    ------
    atmos.ParameterError
        Text that sets no Physically Based Sky parameter, or a value that is not a number
        (or ``new Color(r, g, b)``) literal (the field is the HDRP parameter name).
    """
    code = _strip_comments(text)
    given: dict[str, object] = {}
    for pattern in (_ASSIGN, _OVERRIDE):
        for name, value in pattern.findall(code):
            if name in HDRP_DEFAULTS:
                given[name] = _value(value, name)
    radius = _RADIUS.search(code)
    if radius:
        given["PlanetRadiusKm"] = _float(radius.group(1), "PlanetRadiusKm")
    if not given:
        raise ParameterError("unity script", "sets no Physically Based Sky parameter "
                                             "(no sky.airDensityR.Override(...) and the like)")
    v = {**HDRP_DEFAULTS, **given}
    for name, value in v.items():
        if name not in ("PlanetRadiusKm", "aerosolAnisotropy") and not isinstance(value, tuple) and value < 0:
            raise ParameterError(name, f"must be >= 0, got {value:g}")
    if not -1.0 <= v["aerosolAnisotropy"] <= 1.0:  # HDRP's ClampedFloatParameter(0.8f, -1, 1)
        raise ParameterError("aerosolAnisotropy", f"must be in [-1, 1], got {v['aerosolAnisotropy']:g}")
    air_height = v["airMaximumAltitude"] / LAYER_DEPTH_PER_SCALE_HEIGHT / 1e3
    aerosol_height = v["aerosolMaximumAltitude"] / LAYER_DEPTH_PER_SCALE_HEIGHT / 1e3
    if not (air_height > 0 and aerosol_height > 0):
        raise ParameterError("airMaximumAltitude" if air_height <= 0 else "aerosolMaximumAltitude", "must be > 0")
    air = [_extinction(v[f"airDensity{c}"], air_height) * tint for c, tint in zip("RGB", v["airTint"])]
    aerosol = _extinction(v["aerosolDensity"], aerosol_height)
    width = v["ozoneLayerWidth"] / 1e3
    bottom = v["PlanetRadiusKm"]
    return PhysicalAtmosphere(
        bottom_radius=bottom,
        top_radius=bottom + max(v["airMaximumAltitude"], v["aerosolMaximumAltitude"]) / 1e3,
        rayleigh_scattering=tuple(air),
        rayleigh_scale_height=air_height,
        mie_scattering=tuple(aerosol * t for t in v["aerosolTint"]),
        mie_absorption=tuple(aerosol * (1.0 - min(t, 1.0)) for t in v["aerosolTint"]),
        mie_scale_height=aerosol_height,
        mie_g=v["aerosolAnisotropy"],
        ozone_absorption=tuple(b * min(v["ozoneDensityDimmer"], 1.0) for b in OZONE_SPECTRUM),
        ozone_peak_height=v["ozoneMinimumAltitude"] / 1e3 + width / 2,
        ozone_half_width=width / 2,
        ground_albedo=tuple(v["groundTint"]),
        **{key: tuple(value) for key, value in carried_defaults().items()},
    )
