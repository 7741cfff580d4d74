"""The :class:`Atmosphere` pytree, built from the schema.

Its fields are generated from :data:`atmos.PARAMETERS`, so adding a row to the schema adds a
field, a JSON key, a JSON-Schema property, a GLSL uniform and a viewer control at once.
"""

from __future__ import annotations

import math
import os
from typing import Any

import equinox as eqx
import jax
import numpy as np

from ._errors import ParameterError
from ._files import dumps_json, read_json, write_text_atomic
from ._schema import PARAMETER_KEYS, PARAMETERS, PRESET_OZONE_DENSITY, PRESETS, parameter

__all__ = ["Atmosphere", "load_atmosphere", "preset"]


def _is_traced(value) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(value))


def _init(self, **fields: Any) -> None:
    unknown = sorted(set(fields) - set(PARAMETER_KEYS))
    if unknown:
        raise ParameterError(unknown[0], f"is not a parameter (known: {', '.join(PARAMETER_KEYS)})")
    traced = False
    # The channel count is the wavelengths' (3 by default, 1 to MAX_CHANNELS for a spectrum):
    # every per-channel row then has that many values.
    wavelengths = fields.get("wavelengths", parameter("wavelengths").default)
    channels = int(np.shape(wavelengths)[0]) if np.ndim(wavelengths) == 1 else None
    for p in PARAMETERS:
        value = fields.get(p.key, p.default)
        if p.per_channel and p.key != "wavelengths" and "wavelengths" in fields and p.key not in fields \
                and channels is not None and channels != p.size:
            # A default per-channel value (one per RGB channel, the same in each) for another count.
            value = p.default[0]
        if _is_traced(value):
            # Inside jit/grad the value is abstract: check its shape, not its bounds.
            traced = True
            value = jax.numpy.broadcast_to(jax.numpy.asarray(value), (channels,) if p.per_channel else ())
        else:
            value = p.check(value, None if p.key == "wavelengths" else channels)
        object.__setattr__(self, p.key, value)
    if not traced and not self.atmosphere_radius > self.planet_radius:
        raise ParameterError(
            "atmosphere_radius",
            f"must be > planet_radius ({float(self.planet_radius):g}), got {float(self.atmosphere_radius):g}",
        )


def _to_dict(self) -> dict[str, float | list[float]]:
    """The parameters as plain JSON values (floats, lists of one float per channel), in schema order."""
    out: dict[str, float | list[float]] = {}
    for p in PARAMETERS:
        value = np.asarray(getattr(self, p.key), dtype=np.float64)
        out[p.key] = float(value) if p.shape == () else [float(v) for v in value]
    return out


def _to_json(self, path: str | os.PathLike | None = None, *, indent: int = 2, field: str = "output") -> str:
    """Serialise to JSON (schema keys, full float precision); also write to ``path`` if given.

    The file is written atomically. Floats are printed with Python's shortest round-trip
    representation, so ``load_atmosphere(path)`` gives back identical values.
    """
    text = dumps_json(self.to_dict(), indent=indent)
    if path is not None:
        write_text_atomic(path, text, field)
    return text


def _replace(self, **changes: Any):
    """A copy with some parameters changed (validated like the constructor)."""
    return type(self)(**{**{k: getattr(self, k) for k in PARAMETER_KEYS}, **changes})


def _from_preset(cls, name: str, **overrides: Any):
    """Construct from a named preset (``"earth"`` or ``"oneil"``) with optional overrides;
    with ``wavelengths`` among them, the preset evaluated at those (:func:`preset`)."""
    if name not in PRESETS:
        raise ParameterError("atmosphere", f"unknown preset {name!r} (known: {', '.join(PRESETS)})")
    base = PRESETS[name] if "wavelengths" not in overrides else _preset_at(name, overrides["wavelengths"])
    return cls(**{**base, **overrides})


def _from_dict(cls, data: Any, field: str = "atmosphere"):
    """Construct from parsed JSON: a preset name, or an object of schema keys.

    An object may name a ``"preset"`` whose values the other keys override.
    """
    if isinstance(data, str):
        return cls.from_preset(data)
    if not isinstance(data, dict):
        raise ParameterError(field, f"must be a preset name or an object of parameters, got {type(data).__name__}")
    data = dict(data)
    base = data.pop("preset", None)
    if base is not None:
        if not isinstance(base, str):
            raise ParameterError(f"{field}.preset", "must be a preset name")
        return cls.from_preset(base, **data)
    return cls(**data)


def _docstring() -> str:
    rows = "\n".join(
        f"    {p.key} : {'float' if p.shape == () else 'array (N,), one value per wavelength (N = 3 by default)'}\n"
        f"        {p.description} [{p.unit}], valid range {p.bounds_text()}, default {p.default}."
        for p in PARAMETERS
    )
    return f"""Atmosphere parameters: an equinox Module whose fields are JAX pytree leaves.

    Construct with keyword arguments named by the schema; missing keys take the schema
    default (the ``earth`` preset), unknown keys and out-of-bounds values raise
    :class:`atmos.ParameterError`. Values are stored as float64 NumPy arrays (converted to
    the working precision, float32 or float64, when used in JAX); inside ``jax.jit`` or
    ``jax.grad`` traced values are accepted without bound checks.

    Parameters
    ----------
{rows}

    Examples
    --------
    >>> import atmos
    >>> atm = atmos.Atmosphere(g=0.8)
    >>> float(atm.g), float(atm.H_R)
    (0.8, 8.0)
    >>> atmos.Atmosphere(g=1.0)
    Traceback (most recent call last):
    ...
    atmos._errors.ParameterError: g: must be < 1, got 1
    """


def _make_atmosphere_class() -> type:
    annotations = {p.key: (float if p.shape == () else np.ndarray) for p in PARAMETERS}
    namespace = {
        "__annotations__": annotations,
        "__module__": __name__,
        "__qualname__": "Atmosphere",
        "__doc__": _docstring(),
        "__init__": _init,
        "to_dict": _to_dict,
        "to_json": _to_json,
        "replace": _replace,
        "from_preset": classmethod(_from_preset),
        "from_dict": classmethod(_from_dict),
    }
    return type("Atmosphere", (eqx.Module,), namespace)


Atmosphere = _make_atmosphere_class()


def preset(name: str, wavelengths=None, **overrides: Any) -> Atmosphere:
    """A named preset atmosphere (see :data:`atmos.PRESETS`), at its own wavelengths or at any.

    Parameters
    ----------
    name
        ``"earth"``, ``"earth_full"`` or ``"oneil"``.
    wavelengths
        Optional: 1 to :data:`atmos.MAX_CHANNELS` wavelengths [µm] to evaluate the preset at
        (a spectral atmosphere). Rayleigh follows from K_R (λ⁻⁴), Mie from K_M, K_MA and the
        Ångström exponent, as at any wavelengths; the per-channel values that the preset
        holds the same in every channel (the sun's intensity, the ground's albedo) stay so;
        its ozone is its peak density times :func:`atmos.ozone_cross_section`. At the
        preset's own wavelengths the preset is returned unchanged.
    **overrides
        Schema keys that replace the preset's values.

    Returns
    -------
    Atmosphere

    Examples
    --------
    >>> import atmos
    >>> float(atmos.preset("oneil").planet_radius)
    10.0
    >>> spectral = atmos.preset("earth_full", wavelengths=[0.44, 0.50, 0.55, 0.60, 0.68])
    >>> spectral.sun_intensity.shape, [round(float(a), 3) for a in spectral.surface_albedo]
    ((5,), [0.1, 0.1, 0.1, 0.1, 0.1])
    >>> atmos.preset("earth_full", wavelengths=[0.68, 0.55, 0.44]).to_dict() == atmos.preset("earth_full").to_dict()
    True
    """
    if wavelengths is not None:
        overrides["wavelengths"] = wavelengths
    return Atmosphere.from_preset(name, **overrides)


def _preset_at(name: str, wavelengths) -> dict[str, Any]:
    """The preset's values at other wavelengths (:func:`preset`)."""
    if name not in PRESETS:
        raise ParameterError("atmosphere", f"unknown preset {name!r} (known: {', '.join(PRESETS)})")
    values = dict(PRESETS[name])
    wavelengths = parameter("wavelengths").check(wavelengths)
    if np.array_equal(wavelengths, np.asarray(values["wavelengths"], dtype=np.float64)):
        return values  # the preset as defined: bit for bit
    for p in PARAMETERS:
        if not p.per_channel or p.key == "wavelengths":
            continue
        value = np.asarray(values[p.key], dtype=np.float64)
        if p.key == "K_O" and name in PRESET_OZONE_DENSITY:
            from ._spectrum import ozone_cross_section

            values[p.key] = PRESET_OZONE_DENSITY[name] * ozone_cross_section(wavelengths) / (4.0 * math.pi)
        elif np.all(value == value.flat[0]):
            values[p.key] = float(value.flat[0])
        else:
            raise ParameterError(p.key, f"preset {name!r} has no spectrum for it: give it for the {wavelengths.size} "
                                        "wavelengths")
    values["wavelengths"] = wavelengths
    return values


def load_atmosphere(path: str | os.PathLike) -> Atmosphere:
    """Load an atmosphere from JSON: a bare parameter object, or any file with an
    ``"atmosphere"`` entry (a scene, a fit result).

    Parameters
    ----------
    path
        A JSON file: an object of schema keys (units as in :data:`atmos.PARAMETERS`: km,
        km⁻¹ ...), optionally naming a ``"preset"`` they override, or a preset name alone;
        or such a value under ``"atmosphere"``.

    Returns
    -------
    Atmosphere
        Validated like the constructor; missing keys take the preset's or the schema's
        default.

    Raises
    ------
    InputError
        The file is missing or not strict JSON (:class:`ParameterError` for a bad value).

    Examples
    --------
    >>> import atmos, os, tempfile
    >>> path = os.path.join(tempfile.mkdtemp(), "hazy.json")
    >>> with open(path, "w") as f:
    ...     _ = f.write('{"preset": "earth", "K_M": 0.001, "H_M": 2.0}')
    >>> atm = atmos.load_atmosphere(path)
    >>> float(atm.K_M), float(atm.H_M), float(atm.H_R)
    (0.001, 2.0, 8.0)
    """
    data = read_json(path)
    if isinstance(data, dict) and "atmosphere" in data:
        return Atmosphere.from_dict(data["atmosphere"])
    return Atmosphere.from_dict(data)
