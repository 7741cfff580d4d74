r"""An atmosphere in the physical quantities that engines take, and back: written once.

Every engine we export to (Unreal's SkyAtmosphere, Unity HDRP's Physically Based Sky,
Bruneton's ``AtmosphereParameters``, three.js ports of it) describes the same medium as
atmos does, in coefficients rather than O'Neil's constants:

=====================  ====================================================  ======================
quantity               from the schema                                       unit
=====================  ====================================================  ======================
Rayleigh scattering    :math:`\beta_R(\lambda_i) = 4\pi K_R/\lambda_i^4`         km⁻¹ at the ground
Mie scattering         :math:`\beta_M(\lambda_i) = 4\pi K_M s_i`                  km⁻¹ at the ground
Mie absorption         :math:`4\pi K_{MA} s_i`                                 km⁻¹ at the ground
ozone absorption       :math:`\beta_O = 4\pi K_O` per channel                   km⁻¹ at the tent's peak
Mie asymmetry          :math:`g_{eff} = (1 - w)\,g + w\,g_2`                     –
=====================  ====================================================  ======================

with exponential scale heights ``H_R``, ``H_M``, the ozone tent (peak ``ozone_height``,
half-width ``ozone_half_width``), radii and the ground's albedo. The conversion is the
renderer's own (:class:`atmos._integrator._density.Medium`), in float64, at each channel's
wavelength :math:`\lambda_i`:

* the aerosol's Ångström factor :math:`s_i = (\lambda_i/0.55\,\mu m)^{-\alpha}`
  (``angstrom_exponent``; 1 in every channel for the grey aerosol of α = 0) makes the Mie
  coefficients per channel, which every engine takes as per-channel colours (Unreal's Mie
  scattering and absorption, HDRP's aerosol tint, Bruneton's spectra);
* the engines have one Mie lobe, of asymmetry ``mie_g`` (Henyey–Greenstein or Cornette–Shanks):
  atmos's two-lobe phase :math:`(1 - w)F(g) + wF(g_2)` (``g2``, ``g2_weight``) becomes the one
  lobe of the lobes' first moment, :math:`g_{eff} = (1 - w)g + wg_2`, ``g`` itself for one lobe
  (w = 0). The first moment (the mean scattering cosine) sets the balance of forward and
  backward light, and with it how light diffuses through many scatterings; the shape of the
  two peaks is lost. For Henyey–Greenstein lobes, whose mean cosine is their g (Unreal's),
  g_eff is the mixture's mean cosine exactly; for Cornette–Shanks lobes, whose mean cosine is
  :math:`3g(4 + g^2)/(5(2 + g^2))` (0.81 at g = 0.76), it is the same weighted mean of the
  asymmetries, which the mean cosine follows to a few per cent.

Lengths are taken to be kilometres, the unit of every preset but ``oneil`` (whose unit is
its own; its numbers convert all the same).

What no engine holds — the three wavelengths the channels are sampled at, the sun's
radiance scale ``sun_intensity`` and the ground's emission ``surface_color`` — travels in
an ``atmos:`` comment line of each export (:func:`carried_parameters`), so that importing an
export gives back the atmosphere it came from.

Examples
--------
>>> from atmos import preset
>>> p = physical_atmosphere(preset("earth_full"))
>>> [round(1e3 * b, 3) for b in p.rayleigh_scattering]  # Unreal's default, 1e-3 km⁻¹
[5.802, 13.558, 33.1]
>>> round(1e3 * p.mie_scattering[0], 3), round(1e3 * p.mie_absorption[0], 3)
(3.996, 0.444)
>>> back, start = atmosphere_from_physical(p).to_dict(), preset("earth_full").to_dict()
>>> all(np.allclose(back[key], start[key], rtol=1e-14, atol=0) for key in start)
True
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from .._atmosphere import Atmosphere
from .._errors import ParameterError
from .._schema import MIE_REFERENCE_WAVELENGTH, PARAMETERS

__all__ = ["PhysicalAtmosphere", "physical_atmosphere", "atmosphere_from_physical", "rayleigh_constant", "CARRIED",
           "carried_parameters", "parse_carried", "aerosol_spectrum", "effective_g", "mie_notes"]

#: Schema keys that no engine represents: they ride along in an ``atmos:`` comment.
CARRIED = ("wavelengths", "sun_intensity", "surface_color")

_FOUR_PI = 4.0 * math.pi


@dataclasses.dataclass(frozen=True)
class PhysicalAtmosphere:
    """The medium in engine terms (float64; lengths in km, coefficients in km⁻¹; RGB tuples
    are (R, G, B) at ``wavelengths`` [µm])."""

    bottom_radius: float
    top_radius: float
    rayleigh_scattering: tuple[float, float, float]
    rayleigh_scale_height: float
    mie_scattering: tuple[float, float, float]
    mie_absorption: tuple[float, float, float]
    mie_scale_height: float
    mie_g: float
    ozone_absorption: tuple[float, float, float]
    ozone_peak_height: float
    ozone_half_width: float
    ground_albedo: tuple[float, float, float]
    wavelengths: tuple[float, float, float]
    sun_intensity: tuple[float, float, float]
    surface_color: tuple[float, float, float]

    @property
    def atmosphere_height(self) -> float:
        """Thickness of the shell, top − bottom radius [km]."""
        return self.top_radius - self.bottom_radius

    @property
    def mie_extinction(self) -> tuple[float, float, float]:
        """Mie scattering + absorption [km⁻¹]."""
        return tuple(s + a for s, a in zip(self.mie_scattering, self.mie_absorption))


def _rgb(value) -> tuple[float, float, float]:
    array = np.asarray(value, dtype=np.float64)
    return tuple(float(v) for v in np.broadcast_to(array, (3,)))


def aerosol_spectrum(atmosphere: Atmosphere) -> tuple[float, float, float]:
    r"""The Ångström factor :math:`(\lambda_i/0.55\,\mu m)^{-\alpha}` at each channel's
    wavelength (exactly 1 for α = 0), float64, by which K_M and K_MA scale per channel."""
    alpha = float(atmosphere.angstrom_exponent)
    if alpha == 0.0:
        return (1.0, 1.0, 1.0)
    return tuple(float(w / MIE_REFERENCE_WAVELENGTH) ** -alpha for w in _rgb(atmosphere.wavelengths))


def effective_g(atmosphere: Atmosphere) -> float:
    """The one Mie lobe an engine takes for atmos's phase: ``g`` with one lobe, else the two
    lobes' first moment ``(1 − w) g + w g2`` (the module docstring)."""
    w = float(atmosphere.g2_weight)
    if w == 0.0:
        return float(atmosphere.g)
    return (1.0 - w) * float(atmosphere.g) + w * float(atmosphere.g2)


def mie_notes(atmosphere: Atmosphere) -> list[str]:
    """What an export's header says of the aerosol: its Ångström exponent evaluated per channel,
    and a second lobe's first moment as the engine's one g (nothing for a grey one-lobe aerosol)."""
    notes = []
    alpha = float(atmosphere.angstrom_exponent)
    if alpha != 0.0:
        factors = ", ".join(f"{s:.6g}" for s in aerosol_spectrum(atmosphere))
        notes.append(f"Mie colour: atmos's aerosol has Angstrom exponent {alpha:g}: Mie scattering and absorption "
                     f"are K_M and K_MA (at 550 nm) times (lambda/0.55 um)^-{alpha:g} = {factors} in R, G, B, "
                     "written as per-channel colours.")
    w = float(atmosphere.g2_weight)
    if w != 0.0:
        notes.append(f"Mie lobes: atmos's phase is (1 - w) F(g) + w F(g2) with g = {float(atmosphere.g):g}, "
                     f"g2 = {float(atmosphere.g2):g}, w = {w:g}; the engine's one lobe has the lobes' first moment "
                     f"g_eff = (1 - w) g + w g2 = {effective_g(atmosphere):.6g} (the balance of forward and backward "
                     "light is kept, not the two peaks' shape).")
    return notes


def physical_atmosphere(atmosphere: Atmosphere) -> PhysicalAtmosphere:
    """The engine-facing coefficients of ``atmosphere`` (see the module's table): per-channel Mie
    coefficients with the Ångström factor at each channel's wavelength (:func:`aerosol_spectrum`),
    and ``mie_g`` the two lobes' first moment (:func:`effective_g`). ``atmosphere`` has three
    channels (:func:`atmos._engines.export_engine` converts a spectral one first)."""
    a = {p.key: np.asarray(getattr(atmosphere, p.key), dtype=np.float64) for p in PARAMETERS}
    wavelengths = _rgb(a["wavelengths"])
    spectrum = np.asarray(aerosol_spectrum(atmosphere))
    return PhysicalAtmosphere(
        bottom_radius=float(a["planet_radius"]),
        top_radius=float(a["atmosphere_radius"]),
        rayleigh_scattering=tuple(_FOUR_PI * float(a["K_R"]) / w**4 for w in wavelengths),
        rayleigh_scale_height=float(a["H_R"]),
        mie_scattering=_rgb(_FOUR_PI * a["K_M"] * spectrum),
        mie_absorption=_rgb(_FOUR_PI * a["K_MA"] * spectrum),
        mie_scale_height=float(a["H_M"]),
        mie_g=effective_g(atmosphere),
        ozone_absorption=_rgb(_FOUR_PI * a["K_O"]),
        ozone_peak_height=float(a["ozone_height"]),
        ozone_half_width=float(a["ozone_half_width"]),
        ground_albedo=_rgb(a["surface_albedo"]),
        wavelengths=wavelengths,
        sun_intensity=_rgb(a["sun_intensity"]),
        surface_color=_rgb(a["surface_color"]),
    )


def rayleigh_constant(scattering, wavelengths) -> float:
    r"""O'Neil's :math:`K_R` from per-channel Rayleigh scattering :math:`\beta_i` [km⁻¹].

    The least-squares :math:`K_R` of :math:`\beta_i \lambda_i^4 = 4\pi K_R` in the log
    (the geometric mean of :math:`\beta_i\lambda_i^4/4\pi`), which is exact when the three
    values follow :math:`\lambda^{-4}` — as every engine's Earth default does at 680, 550 and
    440 nm — and otherwise the λ⁻⁴ curve closest to them in ratio."""
    products = [b * w**4 / _FOUR_PI for b, w in zip(scattering, wavelengths)]
    if min(products) <= 0:  # no ratio to fit: the mean, at least 0
        return max(0.0, float(np.mean(products)))
    return float(np.exp(np.mean(np.log(products))))


def atmosphere_from_physical(p: PhysicalAtmosphere) -> Atmosphere:
    """The :class:`atmos.Atmosphere` of engine coefficients ``p``.

    Channel-dependent Mie coefficients (which atmos holds as one grey value) become their
    mean, Rayleigh scattering its λ⁻⁴ fit (:func:`rayleigh_constant`); out-of-range values
    raise :class:`atmos.ParameterError` naming the schema key."""
    values = {
        "planet_radius": p.bottom_radius,
        "atmosphere_radius": p.top_radius,
        "K_R": rayleigh_constant(p.rayleigh_scattering, p.wavelengths),
        "K_M": float(np.mean(p.mie_scattering)) / _FOUR_PI,
        "K_MA": float(np.mean(p.mie_absorption)) / _FOUR_PI,
        "g": p.mie_g,
        "H_R": p.rayleigh_scale_height,
        "H_M": p.mie_scale_height,
        "wavelengths": list(p.wavelengths),
        "sun_intensity": list(p.sun_intensity),
        "surface_color": list(p.surface_color),
        "K_O": [b / _FOUR_PI for b in p.ozone_absorption],
        "ozone_height": p.ozone_peak_height,
        "ozone_half_width": p.ozone_half_width,
        "surface_albedo": list(p.ground_albedo),
    }
    return Atmosphere(**values)


def carried_parameters(atmosphere: Atmosphere) -> str:
    """The ``atmos: {...}`` comment text holding the :data:`CARRIED` values (no comment marker).

    >>> from atmos import preset
    >>> carried_parameters(preset("earth"))
    'atmos: {"wavelengths": [0.68, 0.55, 0.44], "sun_intensity": [20.0, 20.0, 20.0], "surface_color": [0.0, 0.0, 0.0]}'
    """
    values = atmosphere.to_dict()
    return "atmos: " + json.dumps({key: values[key] for key in CARRIED})


def parse_carried(text: str) -> dict:
    """The :data:`CARRIED` values of the first ``atmos: {...}`` line in ``text`` (after any
    comment marker), or ``{}`` where there is none (a file the engine wrote itself: the
    schema defaults then apply)."""
    values = parse_carried_values(text)
    return {key: values[key] for key in CARRIED if key in values}


# -- what one engine cannot hold, carried for that engine (added for the engine exports) ----------------

def carried_defaults() -> dict:
    """The schema defaults of the :data:`CARRIED` keys: what an engine's own file, which has no
    ``atmos:`` line, stands for (its lights and channels are its own)."""
    return {p.key: list(np.broadcast_to(np.asarray(p.default, dtype=np.float64), p.shape).tolist())
            for p in PARAMETERS if p.key in CARRIED}


def parse_carried_values(text: str) -> dict:
    """Every schema value in the first ``atmos: {...}`` line of ``text`` (the :data:`CARRIED`
    keys and whatever else an export carried because its engine cannot hold it), or ``{}``."""
    for line in text.splitlines():
        _, marker, rest = line.partition("atmos: {")
        if marker:
            try:
                values = json.loads("{" + rest)
            except json.JSONDecodeError as e:
                raise ParameterError("atmos", f"the 'atmos: {{...}}' comment is not JSON ({e.msg})") from None
            if not isinstance(values, dict):
                raise ParameterError("atmos", "the 'atmos: {...}' comment must be a JSON object")
            return {p.key: values[p.key] for p in PARAMETERS if p.key in values}
    return {}


def atmosphere_with_carried(p: PhysicalAtmosphere, carried: dict) -> Atmosphere:
    """The :class:`atmos.Atmosphere` of engine coefficients ``p`` with carried schema values
    applied: the :data:`CARRIED` ones before the conversion (``K_R`` follows from the
    wavelengths), every other one in place of what the engine's file gave."""
    channels = {key: tuple(np.broadcast_to(np.asarray(carried[key], dtype=np.float64), (3,)).tolist())
                for key in CARRIED if key in carried}
    atmosphere = atmosphere_from_physical(dataclasses.replace(p, **channels) if channels else p)
    rest = {key: value for key, value in carried.items() if key not in CARRIED}
    return atmosphere.replace(**rest) if rest else atmosphere


def unrepresented_keys(atmosphere: Atmosphere, back: PhysicalAtmosphere, rtol: float = 1e-9) -> tuple[str, ...]:
    """Schema keys (beyond :data:`CARRIED`) whose value in ``atmosphere`` does not come back
    from an engine's file, whose coefficients read back are ``back``: those an export carries
    in its ``atmos:`` line so that importing it is the identity. ``rtol`` is the rounding an
    engine's text may add (its numbers are written with 17 significant digits)."""
    start = atmosphere.to_dict()
    try:
        again = atmosphere_with_carried(back, {key: start[key] for key in CARRIED}).to_dict()
    except ParameterError:  # nothing valid comes back: carry everything
        return tuple(key for key in start if key not in CARRIED)
    return tuple(key for key in start if key not in CARRIED
                 and not np.allclose(again[key], start[key], rtol=rtol, atol=0.0))


def carried_parameters_with(atmosphere: Atmosphere, keys) -> str:
    """Like :func:`carried_parameters`, with the schema ``keys`` an engine cannot hold as well."""
    values = atmosphere.to_dict()
    return "atmos: " + json.dumps({key: values[key] for key in (*CARRIED, *(k for k in keys if k not in CARRIED))})


__all__ += ["carried_defaults", "parse_carried_values", "atmosphere_with_carried", "unrepresented_keys",
            "carried_parameters_with"]


def schema_value_lines(atmosphere: Atmosphere) -> list[str]:
    """One ``key = value unit`` line per schema parameter of ``atmosphere`` (no comment
    marker), in schema order: the values an export was made from, for its header."""
    values = atmosphere.to_dict()
    lines = []
    for p in PARAMETERS:
        value = values[p.key]
        text = ", ".join(f"{v:.6g}" for v in value) if isinstance(value, list) else f"{value:.6g}"
        unit = "" if p.unit == "–" else f" {p.unit}"
        lines.append(f"{p.key} = {'[' + text + ']' if isinstance(value, list) else text}{unit}")
    return lines


__all__ += ["schema_value_lines"]
