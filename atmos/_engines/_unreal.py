r"""Unreal Engine 5's SkyAtmosphere component: an editor Python script that sets it, and back.

The export is a Python script for the Unreal Editor (Python Editor Script Plugin) that finds
a ``unreal.SkyAtmosphereComponent`` in the open level (the first, or the one of an actor
label) and sets its properties with ``set_editor_property``, inside one undoable
transaction. Its header comment is also the plain property table, in the Details panel's
names, for people who set them by hand.

Unreal's units are ours (kilometres, km⁻¹: "All distance here are in kilometer and
scattering/absorptions coefficient in 1/kilometers", USkyAtmosphereComponent's
constructor). Its one split of its own is "scale × colour": a coefficient ``β`` (RGB) is a
colour whose largest channel is 1 times a scale equal to that largest channel, which is how
its defaults are built (Rayleigh ``(0.005802, 0.013558, 0.0331)`` km⁻¹ is the colour
``(0.175287, 0.409607, 1)`` × 0.0331; ozone ``(0.00065, 0.001881, 0.000085)`` is
``(0.345561, 1, 0.045189)`` × 0.001881). The ozone tent
(``FAtmosphereSetup``'s ``TentToCoefficients``, Engine/Source/Runtime/Engine/Private/
Rendering/SkyAtmosphereCommonData.cpp) has density ``TipValue·(1 − |h − TipAltitude|/Width)``
clamped to [0, 1] (Hillaire's ``AbsorptionDensity`` layers): ``Width`` is the half-width,
our ``ozone_half_width``, and its default 15 km with the tip at 25 km is Bruneton's layer,
as in ``earth_full``.

The ground albedo is an ``FColor``: 8-bit sRGB, decoded to linear by ``FLinearColor(FColor)``
(the default 170 is "0.4f linear"). The script keeps the exact linear albedo and encodes it
itself (``_srgb_color``), so the file round-trips where the component rounds to 1/255.

Examples
--------
>>> from atmos import preset
>>> script = export(preset("earth_full"))
>>> compile(script, "sky.py", "exec") is not None
True
>>> p = parse(script)
>>> [round(1e3 * b, 3) for b in p.rayleigh_scattering], round(p.ozone_half_width, 3)
([5.802, 13.558, 33.1], 15.0)
"""

from __future__ import annotations

import ast

from .._errors import ParameterError
from ._literals import number_literal
from ._units import (
    PhysicalAtmosphere,
    carried_defaults,
    carried_parameters_with,
    mie_notes,
    physical_atmosphere,
    schema_value_lines,
    unrepresented_keys,
)

__all__ = ["NAME", "SUFFIX", "DESCRIPTION", "KEEPS", "LOSES", "PROPERTIES", "UNREAL_DEFAULTS", "export", "parse"]

NAME = "unreal"
SUFFIX = ".py"
DESCRIPTION = "Unreal Engine 5 SkyAtmosphere: an editor Python script (set_editor_property) and its property table"
KEEPS = ("Rayleigh (per channel), Mie scattering and absorption (per channel: the Ångström exponent's colour), g, "
         "both scale heights, the ozone tent (per channel), radii, ground albedo")
LOSES = ("wavelengths, sun_intensity, surface_color (carried in the atmos: line); Henyey–Greenstein "
         "instead of Cornette–Shanks at the same g; a second Mie lobe (one lobe of g_eff = (1 − w)g + w·g2 "
         "instead); the albedo is stored as 8-bit sRGB")

#: The SkyAtmosphereComponent properties the script sets: Python name → (Details panel name, unit).
PROPERTIES: dict[str, tuple[str, str]] = {
    "bottom_radius": ("Planet ▸ Ground Radius", "km"),
    "atmosphere_height": ("Atmosphere ▸ Atmosphere Height", "km"),
    "ground_albedo": ("Planet ▸ Ground Albedo", "sRGB 8-bit colour"),
    "multi_scattering_factor": ("Atmosphere ▸ Multi Scattering", "–"),
    "rayleigh_scattering_scale": ("Atmosphere - Rayleigh ▸ Rayleigh Scattering Scale", "km⁻¹"),
    "rayleigh_scattering": ("Atmosphere - Rayleigh ▸ Rayleigh Scattering", "linear colour"),
    "rayleigh_exponential_distribution": ("Atmosphere - Rayleigh ▸ Rayleigh Exponential Distribution", "km"),
    "mie_scattering_scale": ("Atmosphere - Mie ▸ Mie Scattering Scale", "km⁻¹"),
    "mie_scattering": ("Atmosphere - Mie ▸ Mie Scattering", "linear colour"),
    "mie_absorption_scale": ("Atmosphere - Mie ▸ Mie Absorption Scale", "km⁻¹"),
    "mie_absorption": ("Atmosphere - Mie ▸ Mie Absorption", "linear colour"),
    "mie_anisotropy": ("Atmosphere - Mie ▸ Mie Anisotropy", "–"),
    "mie_exponential_distribution": ("Atmosphere - Mie ▸ Mie Exponential Distribution", "km"),
    "other_absorption_scale": ("Atmosphere - Absorption ▸ Absorption Scale", "km⁻¹"),
    "other_absorption": ("Atmosphere - Absorption ▸ Absorption", "linear colour"),
    "other_tent_distribution": ("Atmosphere - Absorption ▸ Tent Distribution (Tip Altitude km, Tip Value, Width km)",
                                "–"),
}

# USkyAtmosphereComponent's constructor (Engine/Source/Runtime/Engine/Private/Components/
# SkyAtmosphereComponent.cpp, UE 4.26–5.x): what a property the script does not set keeps.
_RAYLEIGH_RAW = (0.005802, 0.013558, 0.033100)
_OZONE_RAW = (0.000650, 0.001881, 0.000085)

#: Unreal's default property values (colours as linear RGB; ``ground_albedo`` as the sRGB bytes).
UNREAL_DEFAULTS: dict[str, object] = {
    "bottom_radius": 6360.0,
    "atmosphere_height": 6420.0 - 6360.0,
    "ground_albedo": (170, 170, 170),  # "170 => 0.4f linear"
    "multi_scattering_factor": 1.0,
    "rayleigh_scattering": tuple(c / _RAYLEIGH_RAW[2] for c in _RAYLEIGH_RAW),
    "rayleigh_scattering_scale": _RAYLEIGH_RAW[2],
    "rayleigh_exponential_distribution": 8.0,
    "mie_scattering": (1.0, 1.0, 1.0),
    "mie_scattering_scale": 0.003996,
    "mie_absorption": (1.0, 1.0, 1.0),
    "mie_absorption_scale": 0.000444,
    "mie_anisotropy": 0.8,
    "mie_exponential_distribution": 1.2,
    "other_absorption": tuple(c / _OZONE_RAW[1] for c in _OZONE_RAW),
    "other_absorption_scale": _OZONE_RAW[1],
    "other_tent_distribution": (25.0, 1.0, 15.0),  # tip altitude [km], tip value, width (half-width) [km]
}


def _colour_and_scale(rgb) -> tuple[tuple[float, float, float], float]:
    """Unreal's split of a coefficient: colour with largest channel 1, scale = that channel."""
    largest = max(rgb)
    if largest <= 0.0:
        return (1.0, 1.0, 1.0), 0.0
    return tuple(c / largest for c in rgb), largest


def srgb_encode(linear: float) -> float:
    """The sRGB transfer function (IEC 61966-2-1) of a linear value in [0, 1]."""
    linear = min(max(linear, 0.0), 1.0)
    return 12.92 * linear if linear <= 0.0031308 else 1.055 * linear ** (1 / 2.4) - 0.055


def srgb_decode(encoded: float) -> float:
    """The inverse of :func:`srgb_encode` (what ``FLinearColor(FColor)`` does to a byte / 255)."""
    return encoded / 12.92 if encoded <= 0.04045 else ((encoded + 0.055) / 1.055) ** 2.4


def _linear_color(rgb) -> str:
    r, g, b = (number_literal(c) for c in rgb)
    return f"unreal.LinearColor(r={r}, g={g}, b={b}, a=1.0)"


def _values(p: PhysicalAtmosphere) -> dict[str, str]:
    """Each property's Python expression in the script."""
    rayleigh, rayleigh_scale = _colour_and_scale(p.rayleigh_scattering)
    mie, mie_scale = _colour_and_scale(p.mie_scattering)
    mie_absorption, mie_absorption_scale = _colour_and_scale(p.mie_absorption)
    ozone, ozone_scale = _colour_and_scale(p.ozone_absorption)
    albedo = ", ".join(number_literal(c) for c in p.ground_albedo)
    return {
        "bottom_radius": number_literal(p.bottom_radius),
        "atmosphere_height": number_literal(p.top_radius - p.bottom_radius),
        "ground_albedo": f"_srgb_color({albedo})",
        "multi_scattering_factor": "1.0",
        "rayleigh_scattering_scale": number_literal(rayleigh_scale),
        "rayleigh_scattering": _linear_color(rayleigh),
        "rayleigh_exponential_distribution": number_literal(p.rayleigh_scale_height),
        "mie_scattering_scale": number_literal(mie_scale),
        "mie_scattering": _linear_color(mie),
        "mie_absorption_scale": number_literal(mie_absorption_scale),
        "mie_absorption": _linear_color(mie_absorption),
        "mie_anisotropy": number_literal(p.mie_g),
        "mie_exponential_distribution": number_literal(p.mie_scale_height),
        "other_absorption_scale": number_literal(ozone_scale),
        "other_absorption": _linear_color(ozone),
        "other_tent_distribution": (f"unreal.TentDistribution(tip_altitude={number_literal(p.ozone_peak_height)}, "
                                    f"tip_value=1.0, width={number_literal(p.ozone_half_width)})"),
    }


_SCRIPT = '''
import sys

import unreal

#: Label (World Outliner name) of the actor whose SkyAtmosphereComponent to set; None: the first
#: one in the level. ``py "this_file.py" --actor "My Sky"`` overrides it.
ACTOR_LABEL = None


def _srgb_color(red, green, blue):
    """The unreal.Color (8-bit sRGB, as SkyAtmosphere stores Ground Albedo) of a linear RGB albedo."""

    def encode(linear):
        linear = min(max(linear, 0.0), 1.0)
        srgb = 12.92 * linear if linear <= 0.0031308 else 1.055 * linear ** (1 / 2.4) - 0.055
        return int(round(255 * srgb))

    return unreal.Color(r=encode(red), g=encode(green), b=encode(blue), a=255)


def find_sky_atmosphere(actor_label=None):
    """The SkyAtmosphereComponent of the actor labelled ``actor_label`` (or of the first actor
    that has one) in the level open in the editor."""
    actors = unreal.get_editor_subsystem(unreal.EditorActorSubsystem).get_all_level_actors()
    for actor in actors:
        if actor_label is not None and actor.get_actor_label() != actor_label:
            continue
        component = actor.get_component_by_class(unreal.SkyAtmosphereComponent)
        if component is not None:
            return component
    where = "no actor labelled {!r} has one".format(actor_label) if actor_label else "the level has none"
    raise RuntimeError("atmos: no SkyAtmosphereComponent found ({}): add a Sky Atmosphere actor "
                       "(Place Actors > Visual Effects > Sky Atmosphere)".format(where))


def apply(component):
    """Set ``component`` (a unreal.SkyAtmosphereComponent) to the fitted atmosphere, undoably."""
    with unreal.ScopedEditorTransaction("atmos: fitted sky atmosphere"):
        component.modify()
{calls}


if __name__ == "__main__":
    label = sys.argv[sys.argv.index("--actor") + 1] if "--actor" in sys.argv[:-1] else ACTOR_LABEL
    sky = find_sky_atmosphere(label)
    apply(sky)
    unreal.log("atmos: set {} of {}".format(sky.get_name(), sky.get_owner().get_actor_label()))
'''


def _by_hand(p: PhysicalAtmosphere) -> dict[str, str]:
    """Each property's value as the Details panel shows it (6 significant digits)."""

    def rgb(values) -> str:
        return "R {:.6g}, G {:.6g}, B {:.6g}".format(*values)

    def colour(coefficient) -> tuple[str, str]:
        value, scale = _colour_and_scale(coefficient)
        return rgb(value), f"{scale:.6g}"

    rayleigh, rayleigh_scale = colour(p.rayleigh_scattering)
    mie, mie_scale = colour(p.mie_scattering)
    mie_absorption, mie_absorption_scale = colour(p.mie_absorption)
    ozone, ozone_scale = colour(p.ozone_absorption)
    albedo = [round(255 * srgb_encode(c)) for c in p.ground_albedo]
    return {
        "bottom_radius": f"{p.bottom_radius:.6g}",
        "atmosphere_height": f"{p.top_radius - p.bottom_radius:.6g}",
        "ground_albedo": "R {}, G {}, B {} (sRGB bytes; linear ".format(*albedo) + rgb(p.ground_albedo) + ")",
        "multi_scattering_factor": "1",
        "rayleigh_scattering_scale": rayleigh_scale,
        "rayleigh_scattering": rayleigh,
        "rayleigh_exponential_distribution": f"{p.rayleigh_scale_height:.6g}",
        "mie_scattering_scale": mie_scale,
        "mie_scattering": mie,
        "mie_absorption_scale": mie_absorption_scale,
        "mie_absorption": mie_absorption,
        "mie_anisotropy": f"{p.mie_g:.6g}",
        "mie_exponential_distribution": f"{p.mie_scale_height:.6g}",
        "other_absorption_scale": ozone_scale,
        "other_absorption": ozone,
        "other_tent_distribution": f"Tip Altitude {p.ozone_peak_height:.6g}, Tip Value 1, Width {p.ozone_half_width:.6g}",
    }


def _body(p: PhysicalAtmosphere) -> str:
    calls = "\n".join(f'        component.set_editor_property("{name}", {value})' for name, value in _values(p).items())
    return _SCRIPT.replace("{calls}", calls)


def _notes(atmosphere, p: PhysicalAtmosphere, carried_keys: tuple[str, ...]) -> list[str]:
    wavelengths_nm = ", ".join(f"{1e3 * w:g}" for w in p.wavelengths)
    lobes = float(atmosphere.g2_weight) != 0.0
    notes = [
        f"Channels: SkyAtmosphere's RGB coefficients are its own channels (its defaults are Bruneton's at "
        f"680, 550, 440 nm); these were evaluated at atmos's wavelengths [{wavelengths_nm}] nm and written "
        f"per channel as they are.",
        "Mie phase: Unreal's is Henyey-Greenstein, atmos's Cornette-Shanks; Mie Anisotropy is atmos's "
        + ("two lobes' g_eff (below)" if lobes else "g unchanged") + " (the forward lobes differ by a few per cent).",
        *(["Mie is grey in atmos: the Mie colours are white and the scales carry the coefficients."]
          if float(atmosphere.angstrom_exponent) == 0.0 else []),
        *mie_notes(atmosphere),
        "Sun: atmos's sun_intensity is a radiance scale; Unreal takes the Directional Light's illuminance (lux) "
        "and colour, set on the light (sun_intensity rides in the atmos: line).",
        "Ground: surface_color (emitted radiance) has no SkyAtmosphere property (in the atmos: line); Ground Albedo "
        "is 8-bit sRGB, rounded to 1/255 by the component (the script keeps the exact linear value).",
        "Lengths: atmos's unit is taken to be the kilometre, Unreal's sky unit.",
        "Multiple scattering: Multi Scattering = 1 (Unreal's default and its approximation); set 0 to compare "
        "with an atmos single-scattering render.",
        "Ozone: Unreal's tent is TipValue*(1 - |h - TipAltitude|/Width) clamped to [0, 1]; Width is atmos's "
        "ozone_half_width, TipValue 1, the coefficients in Absorption x Absorption Scale.",
    ]
    if p.mie_g < 0:
        notes.append(f"g = {p.mie_g:g} < 0: Unreal's Details panel keeps Mie Anisotropy in [0, 0.999] "
                     "(backward Mie lobes are outside its range).")
    if carried_keys:
        notes.append(f"Not held by this script, so carried in the atmos: line: {', '.join(carried_keys)}.")
    return notes


def export(atmosphere) -> str:
    """The Unreal Editor Python script that sets a SkyAtmosphereComponent to ``atmosphere``.

    The Mie colours carry the aerosol's Ångström exponent: Mie Scattering and Mie Absorption are
    ``4π K_M (λ_i/0.55 µm)^−α`` and ``4π K_MA (λ_i/0.55 µm)^−α`` at the channels' wavelengths λ_i,
    split into a colour of largest channel 1 and a scale (white for α = 0). Mie Anisotropy is g,
    or with a second lobe the lobes' first moment ``g_eff = (1 − w) g + w g2``
    (:func:`atmos._engines._units.effective_g`): SkyAtmosphere has one Henyey–Greenstein lobe,
    whose mean scattering cosine g_eff is then the mixture's.

    Parameters
    ----------
    atmosphere
        An :class:`atmos.Atmosphere` of three channels (:func:`atmos._engines.export_engine`
        converts a spectral one); its lengths are taken to be km.

    Returns
    -------
    str
        The script: a header (atmos version, the schema values used, what Unreal cannot
        represent, the property table, how to run it), the ``atmos: {...}`` line, then the code.
    """
    from .._version import __version__

    p = physical_atmosphere(atmosphere)
    body = _body(p)
    carried_keys = unrepresented_keys(atmosphere, parse(body))
    values = _by_hand(p)
    lines = [
        f"# atmos {__version__}: an Unreal Engine 5 SkyAtmosphere from a fitted atmosphere, generated from",
        "# the atmos parameter schema (atmos/_schema.py PARAMETERS). Values used:",
        *(f"#   {line}" for line in schema_value_lines(atmosphere)),
        "#",
        "# What SkyAtmosphere cannot represent, and how it was approximated:",
        *(f"#   - {note}" for note in _notes(atmosphere, p, carried_keys)),
        "#",
        "# Run it in the Unreal Editor (Edit > Plugins: Python Editor Script Plugin enabled):",
        "#   Tools > Execute Python Script..., or in the Output Log's Python console:",
        '#   py "path/to/this_file.py" [--actor "Sky Atmosphere label"]',
        "#",
        "# The same values by hand (SkyAtmosphere actor > Details), property: value [unit]:",
        *(f"#   {PROPERTIES[name][0]} ({name}): {value}  [{PROPERTIES[name][1]}]" for name, value in values.items()),
        "#",
        f"# {carried_parameters_with(atmosphere, carried_keys)}",
    ]
    return "\n".join(lines) + "\n" + body


# -- import --------------------------------------------------------------------------------------------


def _literal(node: ast.AST, name: str):
    """The value of a property expression: a number, a colour, a tent or an albedo."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return float(node.value)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _literal(node.operand, name)
        if isinstance(value, float):
            return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, ast.Call):
        function = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", None)
        args = [_literal(a, name) for a in node.args]
        kwargs = {k.arg: _literal(k.value, name) for k in node.keywords}
        if not all(isinstance(v, float) for v in [*args, *kwargs.values()]):
            raise ParameterError(name, "must be built from numbers")
        fields = {"LinearColor": ("r", "g", "b", "a"), "TentDistribution": ("tip_altitude", "tip_value", "width"),
                  "_srgb_color": ("red", "green", "blue"), "Color": ("r", "g", "b", "a")}.get(function)
        if fields is None:
            raise ParameterError(name, f"must be a number, unreal.LinearColor, unreal.Color, unreal.TentDistribution "
                                       f"or _srgb_color(...), got a call of {function}")
        if function == "Color" and args:  # unreal.Color's positional order is not r, g, b: ask for keywords
            raise ParameterError(name, "unreal.Color(...) must be given r=, g=, b= keywords")
        values = dict(zip(fields, args)) | kwargs
        if function == "Color":
            return ("srgb8", tuple(values.get(k, 0.0) for k in "rgb"))
        if function == "_srgb_color":
            return ("linear", tuple(values[k] for k in fields))
        if function == "TentDistribution":
            return ("tent", tuple(values.get(k, 0.0) for k in fields))
        return ("colour", tuple(values.get(k, 0.0) for k in "rgb"))
    raise ParameterError(name, f"must be a literal value, got {ast.dump(node)[:60]}")


def _properties(text: str) -> dict[str, object]:
    if "\0" in text:  # ast.parse: SyntaxError from Python 3.11.4 on, ValueError before (Debian's 3.11.2)
        raise ParameterError("unreal script", "is not Python (it holds NUL bytes)")
    try:
        tree = ast.parse(text)
    except SyntaxError as e:
        raise ParameterError("unreal script", f"is not Python (line {e.lineno}: {e.msg})") from None
    found: dict[str, object] = {}
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr == "set_editor_property" and len(node.args) == 2
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            name = node.args[0].value
            if name in UNREAL_DEFAULTS:
                found[name] = _literal(node.args[1], name)
    if not found:
        raise ParameterError("unreal script", "sets no SkyAtmosphereComponent property "
                                              "(no set_editor_property(\"rayleigh_scattering\", ...) and the like)")
    return found


def _expect(value, kind: str, name: str):
    if kind == "number":
        if not isinstance(value, float):
            raise ParameterError(name, "must be a number")
        return value
    if not (isinstance(value, tuple) and len(value) == 2 and value[0] in kind.split("|")):
        raise ParameterError(name, f"must be a {kind.replace('colour', 'unreal.LinearColor').replace('|', ' or ')}")
    return value[1]


def parse(text: str) -> PhysicalAtmosphere:
    """The coefficients an Unreal SkyAtmosphere script sets (the reverse of :func:`export`).

    Reads the literal values of the ``set_editor_property(NAME, VALUE)`` calls in ``text``
    (Python, not run); a property the script does not set keeps Unreal's default
    (:data:`UNREAL_DEFAULTS`). ``TipValue`` scales the ozone coefficients (a tent of peak
    ``t ≤ 1`` and slope ``t/Width`` is ``t`` times one of peak 1 and the same half-width;
    above 1 Unreal's clamp flattens its top, which atmos's tent cannot do: the tent of the same
    ozone column stands in). The ``atmos:``
    line's wavelengths, sun_intensity and surface_color are not applied here (see
    :func:`atmos._engines.import_engine`); the schema defaults stand in.

    Raises
    ------
    atmos.ParameterError
        Text that is not Python, sets no property, or gives one a value of the wrong kind
        (the field is the Unreal property name).
    """
    given = _properties(text)
    tagged = {"ground_albedo": "srgb8", "other_tent_distribution": "tent", "rayleigh_scattering": "colour",
              "mie_scattering": "colour", "mie_absorption": "colour", "other_absorption": "colour"}
    v = {name: (tagged[name], value) if name in tagged else value for name, value in UNREAL_DEFAULTS.items()}
    v.update(given)

    def coefficient(colour: str, scale: str) -> tuple[float, float, float]:
        rgb = _expect(v[colour], "colour", colour)
        return tuple(c * _expect(v[scale], "number", scale) for c in rgb)

    tip_altitude, tip_value, width = _expect(v["other_tent_distribution"], "tent", "other_tent_distribution")
    if not (tip_value > 0.0 and width > 0.0):  # Unreal: no absorption layer at all
        tip_value, width = 0.0, UNREAL_DEFAULTS["other_tent_distribution"][2]
    albedo = v["ground_albedo"]
    kind, values = albedo if isinstance(albedo, tuple) and len(albedo) == 2 else (None, None)
    if kind == "srgb8":
        ground = tuple(srgb_decode(c / 255.0) for c in values)
    elif kind == "linear":
        ground = tuple(values)
    else:
        raise ParameterError("ground_albedo", "must be _srgb_color(r, g, b) (linear) or unreal.Color(r=, g=, b=)")
    bottom = _expect(v["bottom_radius"], "number", "bottom_radius")
    # A peak t above 1 is clamped flat by Unreal: the atmos tent of the same ozone column,
    # 2w(1 - 1/2t), has peak 2 - 1/t (1 at t = 1, where both agree).
    peak = tip_value if tip_value <= 1.0 else 2.0 - 1.0 / tip_value
    return PhysicalAtmosphere(
        bottom_radius=bottom,
        top_radius=bottom + _expect(v["atmosphere_height"], "number", "atmosphere_height"),
        rayleigh_scattering=coefficient("rayleigh_scattering", "rayleigh_scattering_scale"),
        rayleigh_scale_height=_expect(v["rayleigh_exponential_distribution"], "number",
                                      "rayleigh_exponential_distribution"),
        mie_scattering=coefficient("mie_scattering", "mie_scattering_scale"),
        mie_absorption=coefficient("mie_absorption", "mie_absorption_scale"),
        mie_scale_height=_expect(v["mie_exponential_distribution"], "number", "mie_exponential_distribution"),
        mie_g=_expect(v["mie_anisotropy"], "number", "mie_anisotropy"),
        ozone_absorption=tuple(c * peak for c in coefficient("other_absorption", "other_absorption_scale")),
        ozone_peak_height=tip_altitude,
        ozone_half_width=width,
        ground_albedo=ground,
        **{key: tuple(value) for key, value in carried_defaults().items()},
    )

