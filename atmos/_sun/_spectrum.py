"""The solar spectrum: the sun's relative spectral irradiance at the RGB channels' wavelengths.

:func:`solar_spectrum` reads the extraterrestrial column of ASTM G173-03, for a scene's
``sun_intensity``.

References
----------
ASTM G173-03 (2003). Standard tables for reference solar spectral irradiances: direct
normal and hemispherical on 37° tilted surface (the extraterrestrial column, from
Gueymard's 2002 compilation).
"""

from __future__ import annotations

import numpy as np

from .._errors import InputError
from ._position import _number

__all__ = ["SOLAR_SPECTRUM_RANGE_NM", "solar_spectrum"]

# -- the solar spectrum ---------------------------------------------------------------------

#: The wavelengths [nm] that :func:`solar_spectrum` covers (the ASTM G-173 table's).
SOLAR_SPECTRUM_RANGE_NM = (280.0, 4000.0)


def _default_wavelengths_nm() -> tuple[float, ...]:
    from .._schema import parameter

    return tuple(1000.0 * w for w in parameter("wavelengths").default)


def solar_spectrum(wavelengths_nm=None, *, bandwidth_nm: float = 0.0) -> np.ndarray:
    """The sun's spectral irradiance above the atmosphere at the RGB channels' wavelengths,
    relative to the middle (green) channel.

    From the extraterrestrial (ETR) column of ASTM G173-03 (Gueymard 2002), the table of
    :func:`atmos.solar_irradiance`: 0.5 nm steps below 400 nm, 1 nm to 1700 nm, linearly
    interpolated between. The sun above the atmosphere is what the renderer
    needs: its atmosphere reddens the light itself.

    Parameters
    ----------
    wavelengths_nm
        The channels' wavelengths [nm], in [280, 4000]; default 680, 550, 440 nm, the
        ``wavelengths`` of the ``earth`` and ``earth_full`` presets (``oneil`` uses 650,
        570, 475: pass ``1000 * atmosphere.wavelengths``).
    bandwidth_nm
        Average over a band this wide [nm] around each wavelength (≥ 0; 0, the default,
        reads the spectrum at the wavelength, as the renderer's channels are monochromatic).
        The spectrum has Fraunhofer lines: at 440 nm, the mean over ±10 nm is 2 % below the
        value at 440 nm.

    Returns
    -------
    numpy.ndarray
        Shape (n,), float64, the middle channel (index n // 2) equal to 1. At the default
        wavelengths: about [0.802, 1, 0.982].

    Examples
    --------
    >>> solar_spectrum().round(3).tolist()
    [0.802, 1.0, 0.982]

    As the sun's colour, at the default intensity of 20:

    >>> import atmos
    >>> earth = atmos.preset("earth").replace(sun_intensity=20 * solar_spectrum())
    >>> np.asarray(earth.sun_intensity).round(2).tolist()
    [16.04, 20.0, 19.65]
    """
    from .._schema import is_real_array

    if wavelengths_nm is None:
        wavelengths_nm = _default_wavelengths_nm()
    if not is_real_array(wavelengths_nm) or np.ndim(wavelengths_nm) != 1 or np.size(wavelengths_nm) == 0:
        raise InputError("wavelengths_nm", f"must be a list of wavelengths [nm], got {wavelengths_nm!r}")
    wavelengths = np.asarray(wavelengths_nm, dtype=np.float64)
    low, high = SOLAR_SPECTRUM_RANGE_NM
    bandwidth = _number(bandwidth_nm, "bandwidth_nm")
    if bandwidth < 0:
        raise InputError("bandwidth_nm", f"must be >= 0, got {bandwidth:g}")
    if not np.all(np.isfinite(wavelengths)) or np.any(wavelengths - bandwidth / 2 < low) or \
            np.any(wavelengths + bandwidth / 2 > high):
        raise InputError("wavelengths_nm", f"must lie within the solar table's {low:g}–{high:g} nm "
                         f"(with the band), got {wavelengths.tolist()}")
    # One table for both: atmos.solar_irradiance's (ASTM G173-03 through pvlib), its band
    # mean exact on the linear interpolant.
    from .._spectrum import _solar_table, solar_irradiance

    if bandwidth == 0:
        table_nm, irradiance, _ = _solar_table()
        values = np.interp(wavelengths, table_nm, irradiance)
    else:
        values = solar_irradiance(wavelengths / 1000.0, bandwidth=bandwidth / 1000.0)
    return values / values[wavelengths.size // 2]
