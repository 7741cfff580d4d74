r"""A spectral atmosphere as the three channels that the real-time exports take.

The JAX renderer integrates any number of wavelengths (1 to :data:`atmos.MAX_CHANNELS`); the GLSL
shaders, the viewer and the engine exports hold three, R, G and B. :func:`rgb_atmosphere` gives
them the three-channel atmosphere of a spectral one as Bruneton's (2017) model does in its
three-wavelength mode (``atmosphere/model.cc``, ``num_precomputed_wavelengths = 3``): the channels
sample the spectrum at :data:`RGB_WAVELENGTHS`, 680, 550 and 440 nm (``kLambdaR, kLambdaG,
kLambdaB``), each per-channel value interpolated linearly in λ between the spectrum's samples
and held constant beyond the outermost ones. Everything that varies with wavelength by a law
of the schema is evaluated by the renderer itself at the new wavelengths: Rayleigh's
:math:`K_R/\lambda^4` and the aerosol's Ångström factor :math:`(\lambda/0.55\,\mu m)^{-\alpha}`
come from the scalar rows (``K_R``, ``K_M``, ``K_MA``, ``angstrom_exponent``), which are kept.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from ._errors import InputError
from ._schema import PARAMETERS, parameter

__all__ = ["RGB_WAVELENGTHS", "rgb_atmosphere"]

#: The wavelengths [µm] of the R, G and B channels of a converted spectral atmosphere: Bruneton's
#: ``kLambdaR``, ``kLambdaG``, ``kLambdaB`` (atmosphere/model.h), the schema's default.
RGB_WAVELENGTHS: tuple[float, float, float] = tuple(parameter("wavelengths").default)

#: The per-channel rows that are radiances (of the sun, of the ground's own light): with
#: ``light="colour"`` these become the colour of their spectrum.
LIGHT_ROWS = ("sun_intensity", "surface_color")


def _interpolate(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """``fp`` (given at ``xp``, any order, repeats averaged) linear in between at ``x``, held at
    the ends, and exactly ``fp`` at a node (as Bruneton's ``Interpolate`` in model.cc)."""
    nodes, inverse = np.unique(xp, return_inverse=True)
    values = np.bincount(inverse, weights=fp) / np.bincount(inverse)
    out = np.interp(x, nodes, values)
    for node, value in zip(nodes, values):
        out = np.where(x == node, value, out)
    return out


def rgb_atmosphere(atmosphere, light: Literal["samples", "colour"] = "samples", colourspace: str = "sRGB"):
    r"""The three-channel atmosphere of an N-wavelength one, for the GLSL shaders, the viewer
    and the engine exports (which take three channels).

    A three-channel atmosphere is returned as it is: its channels are the R, G, B that the
    exports take, whatever their wavelengths. Any other is sampled at :data:`RGB_WAVELENGTHS`
    (680, 550, 440 nm) as Bruneton's model does in its three-wavelength mode: every per-channel
    row (``sun_intensity``, ``surface_color``, ``K_O``, ``surface_albedo``) interpolated linearly
    in λ between the spectrum's samples (held beyond the outermost; the mean where a wavelength
    repeats), the scalar rows (radii, ``K_R``, ``K_M``, ``K_MA``, ``angstrom_exponent``, the
    phase lobes ...) unchanged: Rayleigh's λ⁻⁴ and the Ångström factor are the renderer's own at
    the new wavelengths. The module's docstring tabulates the colour error against the spectral
    render.

    Parameters
    ----------
    atmosphere
        An :class:`atmos.Atmosphere` of concrete values, 1 to 64 channels.
    light
        ``"samples"`` (the default): the sun's and the ground's radiance are interpolated like
        every other per-channel row, so that an atmosphere whose sun is the same at every
        wavelength (the presets') keeps that sun. ``"colour"``: they become the linear RGB of
        their spectrum, :func:`atmos.spectrum_to_rgb` in ``colourspace`` (negative channels
        clipped to 0), the RGB that the spectral render's radiance is taken to by the same
        function: a grey atmosphere then leaves the converted render's white balance the
        spectral one's, and its values are in the same units (the spectrum's unit × nm).
    colourspace
        For ``light="colour"``: a name of ``colour.RGB_COLOURSPACES`` (linear, as
        :func:`atmos.spectrum_to_rgb`).

    Returns
    -------
    Atmosphere
        Three channels at :data:`RGB_WAVELENGTHS` (``atmosphere`` itself if it has three).

    Raises
    ------
    InputError
        An unknown ``light`` or ``colourspace`` (the latter as :func:`atmos.spectrum_to_rgb`).

    Notes
    -----
    What the approximation costs. A render of the three channels is the spectral render's
    radiance at three wavelengths, shown as if it were linear RGB. The colour of a spectrum is
    its integral against the colour-matching functions, which three samples only approximate
    (``benchmarks/spectral_colour.py`` measures that alone, on sky-like spectra); and the light
    of each channel is scattered and attenuated at its one wavelength, not over the band that
    its colour stands for, so that a long path (a sunset, the limb) is off by more.
    ``benchmarks/spectral_export.py`` measures the whole: earth_full at 16 wavelengths over
    0.40–0.70 µm lit by :func:`atmos.solar_irradiance`, rendered spectrally and taken to sRGB by
    :func:`atmos.spectrum_to_rgb`, against the render of ``rgb_atmosphere(..., light="colour")``
    (64×36 pixels, 16×8 midpoint steps; CIE ΔE2000 per pixel, both images scaled so that the
    reference's largest Y is 1, white point D65):

    ==============================================  =========  ======  ======
    view                                            median ΔE  p95 ΔE  max ΔE
    ==============================================  =========  ======  ======
    ground, mid-morning                             1.51       2.65    3.04
    sunset                                          6.68       9.77    14.08
    all-sky fisheye, sun 10° up                     1.45       2.64    5.97
    space (21 896 km)                               3.58       7.44    14.28
    ground, mid-morning, α = 1.3                    1.56       2.85    3.28
    sunset, α = 1.3                                 6.67       9.21    12.22
    all-sky fisheye, α = 1.3                        1.43       2.05    4.20
    space, α = 1.3                                  3.59       7.46    14.28
    ground, multiple scattering                     1.40       2.19    2.76
    ground, α = 1.3, multiple scattering            1.41       2.31    3.00
    every pixel of every view                       1.58       8.36    14.28
    ==============================================  =========  ======  ======

    A daylit sky is 1.4–1.6 (median) from its spectral colour, near the threshold of a visible
    difference (ΔE2000 of 1 to 2); a sunset is 6.7 off and the view from space 3.6, its worst
    pixels (the limb, the terminator) 14: for those, render spectrally in JAX.

    Examples
    --------
    >>> import numpy as np, atmos
    >>> spectral = atmos.preset("earth_full", wavelengths=np.linspace(0.40, 0.70, 16), angstrom_exponent=1.3)
    >>> rgb = atmos.rgb_atmosphere(spectral)
    >>> rgb.wavelengths.tolist(), float(rgb.angstrom_exponent), float(rgb.K_M) == float(spectral.K_M)
    ([0.68, 0.55, 0.44], 1.3, True)
    >>> [round(float(1e6 * k), 2) for k in rgb.K_O]  # ozone at 680, 550, 440 nm from the samples [1e-6 km⁻¹]
    [57.35, 145.53, 5.19]
    >>> oneil = atmos.preset("oneil"); atmos.rgb_atmosphere(oneil) is oneil
    True
    """
    if light not in ("samples", "colour"):
        raise InputError("light", f"must be 'samples' or 'colour', got {light!r}")
    wavelengths = np.asarray(atmosphere.wavelengths, dtype=np.float64)
    if wavelengths.shape == (3,):
        return atmosphere
    target = np.asarray(RGB_WAVELENGTHS, dtype=np.float64)
    changes: dict[str, object] = {"wavelengths": target}
    for p in PARAMETERS:
        if p.per_channel and p.key != "wavelengths":
            changes[p.key] = _interpolate(target, wavelengths, np.asarray(getattr(atmosphere, p.key), np.float64))
    if light == "colour":
        from ._spectrum import spectrum_to_rgb

        distinct, inverse = np.unique(wavelengths, return_inverse=True)
        for key in LIGHT_ROWS:
            values = np.asarray(getattr(atmosphere, key), dtype=np.float64)
            mean = np.bincount(inverse, weights=values) / np.bincount(inverse)
            changes[key] = np.maximum(spectrum_to_rgb(mean, distinct, colourspace), 0.0)
    return atmosphere.replace(**changes)
