"""Spectra at N wavelengths: the sun's irradiance, ozone's cross-section, and their colour.

atmos renders radiance at an atmosphere's ``wavelengths`` [µm]. This module gives the spectral
inputs at such wavelengths — :func:`solar_irradiance` (ASTM G-173's sun above the atmosphere)
and :func:`ozone_cross_section` (a shipped table) — and turns N samples of a spectrum back into
colour: :func:`spectrum_to_rgb_matrix` is the constant (N, 3) matrix of the exact integrals of
the CIE 1931 colour-matching functions (or a camera's sensitivities) against the spectrum
through the samples, and :func:`spectrum_to_rgb` applies it with ``@``, so JAX arrays pass
through ``jit`` and ``grad``. All inputs are plain arrays; wavelengths are in µm, as in
:class:`atmos.Atmosphere`, and converted to nm where a table or an integral is in nm.

References
----------
ASTM G173-03 (2003). Standard tables for reference solar spectral irradiances (the
extraterrestrial column, from Gueymard's 2002 compilation; pvlib ships it).
A. Serdyuchenko et al. (2014), V. Gorshelev et al. (2014), K. Bogumil et al. (2003): the
ozone table's sources, cited in ``atmos/data/ozone_cross_section.csv``.
CIE 015:2018, Colorimetry, 4th ed. (the 1931 2° observer; colour-science ships it at 1 nm).
"""

from __future__ import annotations

import functools
from importlib import resources

import numpy as np

from ._errors import InputError

__all__ = ["ozone_cross_section", "solar_irradiance", "spectrum_to_rgb", "spectrum_to_rgb_matrix"]

#: The observer whose colour-matching functions :func:`spectrum_to_rgb` integrates.
OBSERVER = "CIE 1931 2 Degree Standard Observer"
#: The most samples :func:`spectrum_to_rgb_matrix` takes (a render's last axis).
MAX_SPECTRUM_SAMPLES = 64


# -- wavelengths ----------------------------------------------------------------------------


def _wavelengths_um(wavelengths, field: str = "wavelengths") -> np.ndarray:
    """``wavelengths`` as a float64 array [µm], any shape: finite and positive, or InputError."""
    import jax

    from ._schema import is_real_array

    if isinstance(wavelengths, jax.core.Tracer):
        # The tables and weights are built in NumPy; a traced wavelength has no value yet.
        raise InputError(field, "must be concrete (a list or a NumPy array), not traced under jax.jit: "
                                "compute the spectrum or the matrix outside the traced function")
    if not is_real_array(wavelengths):
        raise InputError(field, f"must be numbers [µm], got {wavelengths!r}")
    um = np.asarray(wavelengths, dtype=np.float64)
    if um.size == 0:
        raise InputError(field, "must hold at least one wavelength [µm], got none")
    if not np.all(np.isfinite(um)) or np.any(um <= 0):
        raise InputError(field, f"must be finite and > 0 [µm], got {_listed(um)}")
    return um


def _listed(values: np.ndarray) -> str:
    return np.array2string(np.asarray(values).ravel(), separator=", ", threshold=8, precision=6)


def _check_within(nm: np.ndarray, low: float, high: float, field: str, what: str) -> None:
    outside = (nm < low) | (nm > high)
    if np.any(outside):
        raise InputError(field, f"must lie within {what}, {low / 1000:g}–{high / 1000:g} µm, "
                                f"got {_listed(nm[outside] / 1000)} µm")


# -- piecewise-linear tables -----------------------------------------------------------------


def _cumulative_integral(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """∫ from x[0] to x[i] of the linear interpolant of (x, y), for each node i."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(x))])


def _integral_between(low: np.ndarray, high: np.ndarray, x: np.ndarray, y: np.ndarray,
                      cumulative: np.ndarray) -> np.ndarray:
    """∫ from low to high of the linear interpolant of (x, y), both within [x[0], x[-1]]:
    exact, as the interpolant is linear between nodes, so its integral is quadratic there."""

    def node_and_rest(t):
        i = np.clip(np.searchsorted(x, t, side="right") - 1, 0, x.size - 2)
        dt = t - x[i]
        slope = (y[i + 1] - y[i]) / (x[i + 1] - x[i])
        return i, y[i] * dt + 0.5 * slope * dt**2

    i_low, rest_low = node_and_rest(low)
    i_high, rest_high = node_and_rest(high)
    # The whole intervals between the two nodes, then the partial ones: a narrow band within
    # one interval is then not the small difference of two large running totals.
    return (cumulative[i_high] - cumulative[i_low]) + (rest_high - rest_low)


def _read_only(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    for a in arrays:
        a.flags.writeable = False  # cached: a caller must not change them for the next one
    return arrays


# -- the sun --------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _solar_table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ASTM G173-03's extraterrestrial column: wavelengths [nm], irradiance [W m⁻² nm⁻¹] and
    its cumulative integral [W m⁻²]."""
    # pvlib is imported on first use, not with atmos: 0.15 s once colour is loaded (as atmos
    # loads it), 1.8 s alone. Reading its table then takes 10 ms.
    from pvlib.spectrum import get_reference_spectra

    table = get_reference_spectra(standard="ASTM G173-03")["extraterrestrial"]
    nm = table.index.to_numpy(dtype=np.float64)
    irradiance = table.to_numpy(dtype=np.float64)
    return _read_only(nm, irradiance, _cumulative_integral(nm, irradiance))


def solar_irradiance(wavelengths, bandwidth: float = 0.005) -> np.ndarray:
    """The sun's spectral irradiance above the atmosphere [W m⁻² nm⁻¹], averaged over a band
    around each wavelength.

    ASTM G173-03's extraterrestrial spectrum (Gueymard 2002; pvlib's copy): 2002 values from
    280 to 4000 nm (0.5 nm steps below 400 nm, 1 nm to 1700 nm, 5 nm above), taken as linear
    between them and integrated exactly over [λ − bandwidth/2, λ + bandwidth/2], then divided
    by the band's width. The table integrates to 1347.9 W m⁻² over 280–4000 nm; the rest of
    the standard's solar constant, 1366.1 W m⁻², lies outside it. The spectrum has Fraunhofer
    lines, so a band mean can differ much from the value at its centre: at 0.3934 µm, in the
    Ca II K line, the 5 nm mean is 1.71 times the table's 0.622. For the spectrum relative to
    green at the three RGB channels, as a scene's ``sun_intensity``, see
    :func:`atmos.solar_spectrum`.

    Parameters
    ----------
    wavelengths
        Band centres [µm], any shape; each band must lie within the table, 0.28–4 µm.
    bandwidth
        The band's full width [µm], > 0. The default, 0.005 µm (5 nm), matches measured sky
        spectra given as 5 nm band means (Kider et al. 2014).

    Returns
    -------
    numpy.ndarray
        float64, the shape of ``wavelengths`` [W m⁻² nm⁻¹]; 0.5–2.2 over the visible.

    Raises
    ------
    InputError
        ``wavelengths`` not finite numbers, or a band outside 0.28–4 µm; ``bandwidth`` not a
        finite number > 0.

    Examples
    --------
    >>> import atmos
    >>> atmos.solar_irradiance([0.68, 0.55, 0.44]).round(3).tolist()
    [1.494, 1.865, 1.77]
    >>> atmos.solar_irradiance(0.55, bandwidth=0.0001).round(3).tolist()  # a 0.1 nm band
    1.863
    """
    um = _wavelengths_um(wavelengths)
    if isinstance(bandwidth, bool) or not isinstance(bandwidth, (int, float, np.integer, np.floating)) \
            or not np.isfinite(bandwidth) or bandwidth <= 0:
        raise InputError("bandwidth", f"must be a finite number > 0 [µm], got {bandwidth!r}")
    nm, irradiance, cumulative = _solar_table()
    half_nm = 500.0 * float(bandwidth)
    low, high = 1000.0 * um - half_nm, 1000.0 * um + half_nm
    outside = (low < nm[0]) | (high > nm[-1])
    if np.any(outside):
        raise InputError("wavelengths", f"must lie within the solar table, {nm[0] / 1000:g}–{nm[-1] / 1000:g} µm, "
                                        f"with the band of {bandwidth:g} µm around them, got "
                                        f"{_listed(um[outside])} µm")
    band = _integral_between(low, high, nm, irradiance, cumulative)
    return band / (high - low)  # the width as rounded, as the integral's ends are


# -- ozone ----------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _ozone_table() -> tuple[np.ndarray, np.ndarray]:
    """The shipped ozone table: band centres [nm] and cross-sections [m²]."""
    text = resources.files("atmos").joinpath("data/ozone_cross_section.csv").read_text(encoding="utf-8")
    lines = [line for line in text.splitlines() if line and not line.startswith("#")]
    rows = [line.split(",") for line in lines[1:]]  # lines[0] names the columns
    nm = np.array([float(r[0]) for r in rows])
    cross_section = np.array([float(r[1]) for r in rows])
    return _read_only(nm, cross_section)


def ozone_cross_section(wavelengths) -> np.ndarray:
    """Ozone's absorption cross-section [m² per molecule] at each wavelength.

    Linear interpolation between the 10 nm band means of ``atmos/data/ozone_cross_section.csv``,
    taken at their band centres, 345 to 995 nm: so features narrower than 10 nm (the Huggins
    bands' structure below 360 nm, the Wulf bands above 900 nm) are smoothed. From 365 to
    835 nm the means are Serdyuchenko et al.'s 233 K spectrum as Bruneton (2017) averaged it;
    at 345, 355 nm and from 845 to 995 nm, Bogumil et al.'s 223 K SCIAMACHY spectrum averaged
    the same way (5–9 % above Serdyuchenko's where they overlap in the red, 11 % below at
    365 nm). The Chappuis band peaks at 5.0e-25 m² at 0.605 µm.

    Bruneton labels each mean with its band's start (his 440 nm value is the mean over
    440–450 nm), and atmos's ``earth_full`` preset uses his values at 0.68, 0.55 and 0.44 µm as
    they are labelled: those are this function's values at 0.685, 0.555 and 0.445 µm. At
    0.68, 0.55 and 0.44 µm this function gives 1.341e-25, 3.296e-25 and 1.214e-26 m²: 11 %
    above, 6 % and 23 % below the preset's, and within 2 %, 1 % and 11 % of Serdyuchenko et
    al.'s 293 K values at those wavelengths (the blue end of the Chappuis band has structure
    narrower than 10 nm).

    Parameters
    ----------
    wavelengths
        [µm], any shape, within 0.345–0.995 µm (the table's band centres).

    Returns
    -------
    numpy.ndarray
        float64, the shape of ``wavelengths`` [m² per molecule]; 1.6e-28 to 5.0e-25.

    Raises
    ------
    InputError
        ``wavelengths`` not finite numbers, or outside 0.345–0.995 µm.

    Examples
    --------
    >>> import atmos
    >>> [f"{c:.4g}" for c in atmos.ozone_cross_section([0.68, 0.55, 0.44])]
    ['1.341e-25', '3.296e-25', '1.214e-26']
    >>> [f"{c:.4g}" for c in atmos.ozone_cross_section([0.685, 0.555, 0.445])]  # Bruneton's 680, 550, 440
    ['1.209e-25', '3.5e-25', '1.582e-26']
    """
    um = _wavelengths_um(wavelengths)
    nm_table, cross_section = _ozone_table()
    nm = 1000.0 * um
    _check_within(nm, nm_table[0], nm_table[-1], "wavelengths", "the ozone table's band centres")
    return np.interp(nm, nm_table, cross_section)


# -- colour ---------------------------------------------------------------------------------


def _sample_wavelengths_nm(wavelengths) -> np.ndarray:
    um = _wavelengths_um(wavelengths)
    if um.ndim != 1:
        raise InputError("wavelengths", f"must be one list of wavelengths [µm], got shape {um.shape}")
    if um.size > MAX_SPECTRUM_SAMPLES:
        raise InputError("wavelengths", f"must be at most {MAX_SPECTRUM_SAMPLES} wavelengths, got {um.size}")
    if np.unique(um).size != um.size:
        raise InputError("wavelengths", f"must be distinct, got {_listed(um)}")
    return 1000.0 * um


def _hat_integrals(samples_nm: np.ndarray, table_nm: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(N, C): ∫ φ_i(λ) s_c(λ) dλ [nm], φ_i the i-th sample's basis function and s_c the
    table's c-th column, linear between its nodes and zero outside them.

    φ_i is the piecewise-linear "hat" through the sorted samples — 1 at sample i, 0 at the
    others — with the first and last held constant beyond the outermost samples, so
    Σ_i v_i φ_i is the spectrum linear between samples and constant beyond them. On each
    interval between consecutive nodes of the union of the samples and the table, both φ_i and
    s_c are linear, so their product is quadratic and the integral below is exact."""
    order = np.argsort(samples_nm)
    sorted_nm = samples_nm[order]
    inside = sorted_nm[(sorted_nm > table_nm[0]) & (sorted_nm < table_nm[-1])]
    nodes = np.union1d(table_nm, inside)
    s = np.stack([np.interp(nodes, table_nm, table[:, c]) for c in range(table.shape[1])], axis=1)
    n = samples_nm.size
    phi = np.stack([np.interp(nodes, sorted_nm, np.eye(n)[k]) for k in range(n)], axis=1)  # (nodes, N)
    width = np.diff(nodes)[:, None, None] / 6.0
    p0, p1 = phi[:-1, :, None], phi[1:, :, None]
    s0, s1 = s[:-1, None, :], s[1:, None, :]
    integrals = np.sum(width * (2 * p0 * s0 + p0 * s1 + p1 * s0 + 2 * p1 * s1), axis=0)  # (N, C)
    weights = np.empty_like(integrals)
    weights[order] = integrals
    return weights


def _camera_names() -> list[str]:
    import colour

    return list(colour.MSDS_CAMERA_SENSITIVITIES)


@functools.lru_cache(maxsize=64)
def _matrix(samples_nm: tuple[float, ...], colourspace: str, camera: str | None) -> np.ndarray:
    import colour

    samples = np.array(samples_nm)
    if camera is None:
        cmfs = colour.MSDS_CMFS[OBSERVER]
        xyz = _hat_integrals(samples, cmfs.wavelengths, cmfs.values)  # (N, 3): X, Y, Z per sample
        # The spectrum's CIE XYZ goes to RGB with the colourspace's own matrix, no chromatic
        # adaptation: a spectrum with the colourspace's white point's chromaticity is grey.
        rgb = xyz @ colour.RGB_COLOURSPACES[colourspace].matrix_XYZ_to_RGB.T
    else:
        sensitivities = colour.MSDS_CAMERA_SENSITIVITIES[camera]
        rgb = _hat_integrals(samples, sensitivities.wavelengths, sensitivities.values)
    (rgb,) = _read_only(rgb)
    return rgb


def _check_name(value, field: str, names: list[str], examples: str) -> str:
    if not isinstance(value, str) or value not in names:
        raise InputError(field, f"must be one of {examples}, got {value!r}")
    return value


def spectrum_to_rgb_matrix(wavelengths, colourspace: str = "sRGB", camera: str | None = None) -> np.ndarray:
    """The (N, 3) weights that turn a spectrum sampled at N wavelengths into linear RGB.

    Row i is the exact integral [nm] of the CIE 1931 2° colour-matching functions x̄, ȳ, z̄
    (colour-science's 1 nm table, 360–830 nm, linear between its values) times the i-th
    sample's basis function, then taken from CIE XYZ to ``colourspace``'s linear RGB with its
    own ``matrix_XYZ_to_RGB``: no chromatic adaptation, so a spectrum whose chromaticity is the
    colourspace's white point comes out grey (R = G = B). The basis functions make the
    spectrum through the samples linear between neighbouring wavelengths and constant beyond
    the outermost two (down to 360 and up to 830 nm): held rather than zero, because three
    samples at 0.44, 0.55 and 0.68 µm would otherwise lose the blue below 0.44 µm, where
    half of z̄ lies (a ΔE2000 of 17 on D65 instead of 4). With one sample the spectrum is flat.
    How many samples a colour needs (``benchmarks/spectral_colour.py``, ΔE2000 against the
    1 nm integral): three at 0.44, 0.55, 0.68 µm put sky-like spectra 1.8–4.2 from their colour
    (16 for a sunset), 16 over 0.4–0.7 µm 0.3–1.6; samples that are band means over their
    spacing rather than values (as :func:`solar_irradiance`'s ``bandwidth`` gives the sun)
    0.1–0.8 at 16 and 0.02–0.24 at 48 (10 nm apart).

    A radiance in W m⁻² sr⁻¹ nm⁻¹ gives RGB in W m⁻² sr⁻¹ (colour-matching-function weighted;
    683 lm/W × Y is the luminance in cd m⁻²; no such factor is applied). A flat spectrum of 1
    has X, Y, Z = 106.87, 106.86, 106.89.

    Parameters
    ----------
    wavelengths
        The N sample wavelengths [µm], 1 ≤ N ≤ 64, distinct, in any order (row i belongs to
        ``wavelengths[i]``), not necessarily evenly spaced; samples outside 0.36–0.83 µm only
        shape the spectrum within it.
    colourspace
        A name of ``colour.RGB_COLOURSPACES``: ``"sRGB"`` (the default, linear: no transfer
        function), ``"ACEScg"``, ``"Adobe RGB (1998)"``, ``"Display P3"``, ``"ITU-R BT.2020"``, …
        Not used when ``camera`` is given.
    camera
        Instead of a colourspace, a camera's raw RGB through its spectral sensitivities, a name
        of ``colour.MSDS_CAMERA_SENSITIVITIES``: ``"Nikon 5100 (NPL)"`` (380–780 nm) or
        ``"Sigma SDMerill (NPL)"`` (400–680 nm). Integrated the same way (sensitivities linear
        between their samples, zero outside), in the tables' relative units.

    Returns
    -------
    numpy.ndarray
        (N, 3) float64 [nm], a new array each call.

    Raises
    ------
    InputError
        ``wavelengths`` not 1–64 distinct finite positive numbers; an unknown ``colourspace``
        or ``camera``.

    Examples
    --------
    >>> import atmos
    >>> atmos.spectrum_to_rgb_matrix([0.68, 0.55, 0.44]).round(1).tolist()
    [[77.6, 2.6, -1.9], [59.5, 89.3, 5.6], [-8.4, 9.4, 93.4]]
    """
    import colour

    samples_nm = _sample_wavelengths_nm(wavelengths)
    if camera is None:
        if not isinstance(colourspace, str) or colourspace not in colour.RGB_COLOURSPACES:
            raise InputError("colourspace", f"must name one of colour.RGB_COLOURSPACES (e.g. 'sRGB', 'ACEScg', "
                                            f"'Adobe RGB (1998)'), got {colourspace!r}")
        colourspace = colour.RGB_COLOURSPACES[colourspace].name
    else:
        names = _camera_names()
        camera = _check_name(camera, "camera", names, ", ".join(repr(n) for n in names))
        colourspace = ""
    return _matrix(tuple(samples_nm.tolist()), colourspace, camera).copy()


def spectrum_to_rgb(radiance, wavelengths, colourspace: str = "sRGB", camera: str | None = None):
    """Linear RGB of spectra sampled at N wavelengths: ``radiance @ spectrum_to_rgb_matrix(...)``.

    Each spectrum is linear between its samples and constant beyond the outermost ones,
    integrated exactly against the CIE 1931 2° observer and taken to ``colourspace``
    (see :func:`spectrum_to_rgb_matrix` for the definition, the units and the choices). The
    matrix is a NumPy constant, cast to ``radiance``'s floating dtype, so a JAX array (traced or
    not) gives a JAX array: ``jax.jit`` and ``jax.grad`` go through; ``wavelengths`` must be
    concrete.

    Parameters
    ----------
    radiance
        (..., N): spectra at ``wavelengths`` along the last axis (e.g. W m⁻² sr⁻¹ nm⁻¹), a NumPy
        or JAX array or nested lists.
    wavelengths
        The N wavelengths [µm], 1 ≤ N ≤ 64, distinct, any order.
    colourspace, camera
        As for :func:`spectrum_to_rgb_matrix`.

    Returns
    -------
    numpy.ndarray or jax.Array
        (..., 3), linear RGB in ``radiance``'s unit × nm, ``radiance``'s dtype where floating
        (float64 otherwise).

    Raises
    ------
    InputError
        ``radiance``'s last axis is not N long; bad ``wavelengths``, ``colourspace`` or
        ``camera`` (as for :func:`spectrum_to_rgb_matrix`).

    Examples
    --------
    A flat spectrum is equal-energy white, which in sRGB (white point D65) is pink:

    >>> import numpy as np, atmos
    >>> wavelengths = np.arange(0.36, 0.8301, 0.01)       # 48 samples, 10 nm apart
    >>> rgb = atmos.spectrum_to_rgb(np.ones(48), wavelengths)
    >>> (rgb / rgb[1]).round(3).tolist()
    [1.271, 1.0, 0.959]

    Under ``jax.jit``, on a batch of float32 spectra:

    >>> import jax, jax.numpy as jnp
    >>> sky = jnp.ones((2, 4, 48), jnp.float32)
    >>> jax.jit(lambda s: atmos.spectrum_to_rgb(s, wavelengths))(sky).shape
    (2, 4, 3)
    """
    matrix = spectrum_to_rgb_matrix(wavelengths, colourspace, camera)
    if not (hasattr(radiance, "shape") and hasattr(radiance, "dtype")):
        from ._schema import is_real_array

        if not is_real_array(radiance):
            raise InputError("radiance", f"must be an array of numbers, got {radiance!r}")
        radiance = np.asarray(radiance, dtype=np.float64)
    n = matrix.shape[0]
    if len(radiance.shape) == 0 or radiance.shape[-1] != n:
        raise InputError("radiance", f"must have the {n} wavelengths on its last axis, shape (..., {n}), "
                                     f"got shape {tuple(radiance.shape)}")
    dtype = radiance.dtype if np.issubdtype(radiance.dtype, np.floating) else np.float64
    return radiance @ matrix.astype(dtype)
