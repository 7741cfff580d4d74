"""The Preetham, Shirley & Smits (1999) analytic daylight sky, written here independently of atmos.

This module shares no code with atmos's renderer: it evaluates a published *empirical* fit of
sky luminance and chromaticity (itself fitted to Nishita-style multiple-scattering
simulations, not to atmos), so images made from it are fitting targets that the project did
not render. Only NumPy and colour-science are used.

The model (Preetham et al. 1999, §3 and appendix A.2):

* the Perez et al. (1993) all-weather distribution of a sky quantity over view directions,

  .. math:: F(θ, γ) = \\bigl(1 + A e^{B/\\cos θ}\\bigr)\\bigl(1 + C e^{Dγ} + E \\cos^2 γ\\bigr),

  θ the view's zenith angle, γ the angle between the view and the sun;
* the value at the zenith, then, for each quantity Q ∈ {Y, x, y},

  .. math:: Q(θ, γ) = Q_z \\, F_Q(θ, γ) / F_Q(0, θ_s),

  θ_s the sun's zenith angle (at the zenith θ = 0 and γ = θ_s, so Q = Q_z exactly);
* coefficients A…E linear in the turbidity T (:data:`PEREZ_Y`, :data:`PEREZ_X`,
  :data:`PEREZ_Y_CHROMA`), the zenith luminance
  :math:`Y_z = (4.0453 T − 4.9710) \\tan χ − 0.2155 T + 2.4192` [kcd/m²] with
  :math:`χ = (4/9 − T/120)(π − 2θ_s)`, and the zenith chromaticities
  :math:`x_z = [T^2, T, 1] M_x [θ_s^3, θ_s^2, θ_s, 1]^T` (likewise :math:`y_z`).

The result is CIE xyY per view direction. :func:`xyY_to_rgb` turns it into linear RGB in
:data:`ATMOS_RGB`, a colour space whose primaries are the monochromatic colours at atmos's
``earth`` wavelengths (680, 550, 440 nm) and whose white is the equal-energy white E, so that
an equal-energy spectrum (what atmos's flat ``sun_intensity`` is) has R = G = B. Why not
sRGB: its primaries are broad-band and its white is D65, so even a grey spectrum would come
out unequal in atmos's terms and the fit would have to explain the difference with the
atmosphere.

The mismatch that remains
-------------------------
atmos's three channels are radiances *at* three wavelengths; an RGB triple is a tristimulus
value: the spectrum weighted by the CIE 1931 colour-matching functions (each tens of nm
wide), then mixed into the three monochromatic primaries. The two agree for an
equal-energy spectrum, not in general: for a Rayleigh-like spectrum ∝ λ⁻⁴ the samples at
680 and 440 nm relative to 550 nm are R/G = 0.428 and B/G = 2.441; the tristimulus route
(colour-science, CIE 1931 2°, 360–830 nm) gives R/G = 0.382 and B/G = 2.064, 11% and 15%
lower (:func:`rayleigh_channel_ratios`). A fit's exposure and white-balance nuisances absorb
a per-channel scale; because the ratio depends on the spectrum's shape, which varies over
the sky, part of any residual is this difference (besides Preetham's own fit error to the
simulations it was fitted to).

References
----------
A. J. Preetham, P. Shirley, B. Smits, "A Practical Analytic Model for Daylight",
SIGGRAPH 1999, pp. 91–100 (appendix A.2: the coefficient tables and zenith formulas).
R. Perez, R. Seals, J. Michalsky, "All-weather model for sky luminance distribution —
preliminary configuration and validation", Solar Energy 50(3), 1993, pp. 235–245.
"""

from __future__ import annotations

import colour
import numpy as np

from atmos import InputError

__all__ = [
    "PEREZ_Y",
    "PEREZ_X",
    "PEREZ_Y_CHROMA",
    "ZENITH_X",
    "ZENITH_Y",
    "TURBIDITY_RANGE",
    "ATMOS_WAVELENGTHS_NM",
    "ATMOS_RGB",
    "perez",
    "perez_coefficients",
    "zenith_luminance",
    "zenith_chromaticity",
    "sky_xyY",
    "sky_xyY_directions",
    "above_horizon",
    "xyY_to_rgb",
    "sky_rgb",
    "rayleigh_channel_ratios",
]

#: Perez coefficients A…E of the luminance Y as rows (slope, intercept) in turbidity:
#: ``A = 0.1787 T − 1.4630`` etc. (Preetham et al. 1999, appendix A.2).
PEREZ_Y = np.array([[0.1787, -1.4630], [-0.3554, 0.4275], [-0.0227, 5.3251], [0.1206, -2.5771], [-0.0670, 0.3703]])
#: The same for the chromaticity x (appendix A.2).
PEREZ_X = np.array([[-0.0193, -0.2592], [-0.0665, 0.0008], [-0.0004, 0.2125], [-0.0641, -0.8989], [-0.0033, 0.0452]])
#: The same for the chromaticity y (appendix A.2).
PEREZ_Y_CHROMA = np.array([[-0.0167, -0.2608], [-0.0950, 0.0092], [-0.0079, 0.2102], [-0.0441, -1.6537],
                           [-0.0109, 0.0529]])
#: Zenith chromaticity x_z = [T², T, 1] · ZENITH_X · [θs³, θs², θs, 1] (θs in radians; appendix A.2).
ZENITH_X = np.array([[0.00166, -0.00375, 0.00209, 0.0], [-0.02903, 0.06377, -0.03202, 0.00394],
                     [0.11693, -0.21196, 0.06052, 0.25886]])
#: Zenith chromaticity y_z, as :data:`ZENITH_X` (appendix A.2).
ZENITH_Y = np.array([[0.00275, -0.00610, 0.00317, 0.0], [-0.04214, 0.08970, -0.04153, 0.00516],
                     [0.15346, -0.26756, 0.06670, 0.26688]])
#: Turbidities accepted: the clear-to-hazy range the paper's fits and figures cover (T = 2
#: is a very clear sky, 10 a hazy one); outside it the linear tables are extrapolations (at
#: T < 1.7 the luminance factor 1 + A e^B goes negative at the zenith).
TURBIDITY_RANGE = (2.0, 10.0)
#: atmos's ``earth`` preset wavelengths [nm], the primaries of :data:`ATMOS_RGB`.
ATMOS_WAVELENGTHS_NM = (680.0, 550.0, 440.0)

# Cosines of the view zenith angle are clamped here: e^{B/cos θ} with B < 0 tends to 0 at
# the horizon, and the clamp keeps B/cos θ finite (and directions below the horizon, which
# the model does not describe, evaluate as the horizon: callers mask them).
_MIN_COS = 1e-6


def _monochromatic_xy(wavelength_nm: float) -> np.ndarray:
    return colour.XYZ_to_xy(colour.wavelength_to_XYZ(wavelength_nm))


#: Linear RGB with monochromatic primaries at :data:`ATMOS_WAVELENGTHS_NM` (CIE 1931 2°
#: chromaticities) and the equal-energy white E (x = y = 1/3): an equal-energy spectrum has
#: R = G = B, like atmos's flat sun.
ATMOS_RGB = colour.RGB_Colourspace(
    "atmos 680/550/440 nm, white E",
    np.array([_monochromatic_xy(w) for w in ATMOS_WAVELENGTHS_NM]),
    np.array([1.0 / 3.0, 1.0 / 3.0]),
    "E",
    use_derived_matrix_RGB_to_XYZ=True,
    use_derived_matrix_XYZ_to_RGB=True,
)


def _check_turbidity(turbidity) -> float:
    t = float(turbidity)
    low, high = TURBIDITY_RANGE
    if not (np.isfinite(t) and low <= t <= high):
        raise InputError("turbidity", f"must be in [{low:g}, {high:g}] (the Preetham fit's range), got {turbidity!r}")
    return t


def _check_sun_zenith(sun_zenith) -> float:
    s = float(sun_zenith)
    if not (np.isfinite(s) and 0.0 <= s <= np.pi / 2):
        raise InputError("sun_zenith", f"must be in [0, π/2] rad (the sun above the horizon), got {sun_zenith!r}")
    return s


def perez(theta, gamma, coefficients) -> np.ndarray:
    """The Perez et al. distribution F(θ, γ).

    Parameters
    ----------
    theta
        View zenith angle(s) [rad], [0, π/2]; larger values are evaluated at π/2.
    gamma
        Angle(s) between the view and the sun [rad], [0, π].
    coefficients
        (A, B, C, D, E), e.g. one row set of :func:`perez_coefficients`.

    Returns
    -------
    numpy.ndarray
        F, broadcast over ``theta`` and ``gamma``; positive for the coefficients of
        :data:`TURBIDITY_RANGE`.
    """
    A, B, C, D, E = (float(c) for c in coefficients)
    cos_theta = np.maximum(np.cos(np.asarray(theta, np.float64)), _MIN_COS)
    gamma = np.asarray(gamma, np.float64)
    return (1.0 + A * np.exp(B / cos_theta)) * (1.0 + C * np.exp(D * gamma) + E * np.cos(gamma) ** 2)


def perez_coefficients(turbidity) -> dict[str, np.ndarray]:
    """The Perez coefficients A…E of Y, x and y at a turbidity.

    Parameters
    ----------
    turbidity
        Linke-like turbidity T, in :data:`TURBIDITY_RANGE` ([2, 10]).

    Returns
    -------
    dict
        ``{"Y": (5,), "x": (5,), "y": (5,)}`` arrays (A, B, C, D, E).
    """
    t = _check_turbidity(turbidity)
    row = np.array([t, 1.0])
    return {"Y": PEREZ_Y @ row, "x": PEREZ_X @ row, "y": PEREZ_Y_CHROMA @ row}


def zenith_luminance(turbidity, sun_zenith) -> float:
    """Zenith luminance Y_z [kcd/m²] (Preetham et al. 1999, appendix A.2).

    Parameters
    ----------
    turbidity
        T in [2, 10].
    sun_zenith
        The sun's zenith angle θs [rad], [0, π/2].
    """
    t = _check_turbidity(turbidity)
    s = _check_sun_zenith(sun_zenith)
    chi = (4.0 / 9.0 - t / 120.0) * (np.pi - 2.0 * s)
    return float((4.0453 * t - 4.9710) * np.tan(chi) - 0.2155 * t + 2.4192)


def zenith_chromaticity(turbidity, sun_zenith) -> tuple[float, float]:
    """Zenith chromaticity (x_z, y_z), CIE 1931 (Preetham et al. 1999, appendix A.2).

    Parameters
    ----------
    turbidity
        T in [2, 10].
    sun_zenith
        θs [rad], [0, π/2].
    """
    t = _check_turbidity(turbidity)
    s = _check_sun_zenith(sun_zenith)
    turbidity_row = np.array([t * t, t, 1.0])
    sun_column = np.array([s**3, s**2, s, 1.0])
    return float(turbidity_row @ ZENITH_X @ sun_column), float(turbidity_row @ ZENITH_Y @ sun_column)


def sky_xyY(theta, gamma, sun_zenith, turbidity) -> np.ndarray:
    """Sky colour per view direction given by its angles.

    Parameters
    ----------
    theta
        View zenith angle(s) [rad], [0, π/2).
    gamma
        Angle(s) between the view and the sun [rad], [0, π].
    sun_zenith
        θs [rad], [0, π/2].
    turbidity
        T in [2, 10].

    Returns
    -------
    numpy.ndarray
        (..., 3): chromaticities x, y and luminance Y [kcd/m²].
    """
    s = _check_sun_zenith(sun_zenith)
    coefficients = perez_coefficients(turbidity)
    x_z, y_z = zenith_chromaticity(turbidity, s)
    Y_z = zenith_luminance(turbidity, s)
    zenith = {"x": x_z, "y": y_z, "Y": Y_z}
    values = [zenith[q] * perez(theta, gamma, coefficients[q]) / perez(0.0, s, coefficients[q]) for q in "xyY"]
    return np.stack(np.broadcast_arrays(*values), axis=-1)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def sky_xyY_directions(directions, sun_direction, turbidity, zenith=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Sky colour for view direction vectors.

    Parameters
    ----------
    directions
        (..., 3) view directions (any length > 0).
    sun_direction
        (3,) direction towards the sun, at or above the horizon.
    turbidity
        T in [2, 10].
    zenith
        (3,) the local vertical (for an atmos ground camera: its position's direction).

    Returns
    -------
    numpy.ndarray
        (..., 3) x, y, Y [kcd/m²]; directions at or below the horizon are evaluated at the
        horizon (the model does not describe them: mask them, see :func:`above_horizon`).
    """
    up = _unit(zenith)
    d = _unit(directions)
    sun = _unit(sun_direction)
    sun_zenith = float(np.arccos(np.clip(sun @ up, -1.0, 1.0)))
    if sun_zenith > np.pi / 2:
        raise InputError("sun_direction", "must be at or above the horizon (the Preetham model is a daytime sky)")
    theta = np.arccos(np.clip(d @ up, -1.0, 1.0))
    gamma = np.arccos(np.clip(d @ sun, -1.0, 1.0))
    return sky_xyY(theta, gamma, sun_zenith, turbidity)


def above_horizon(directions, zenith=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(...,) booleans: the direction points above the local horizon (elevation > 0)."""
    return _unit(directions) @ _unit(zenith) > 0.0


def xyY_to_rgb(xyY) -> np.ndarray:
    """CIE xyY → linear RGB in :data:`ATMOS_RGB` (no chromatic adaptation: white E stays E).

    Parameters
    ----------
    xyY
        (..., 3) chromaticities and luminance.

    Returns
    -------
    numpy.ndarray
        (..., 3) linear R, G, B in the luminance's unit (G carries most of Y).
    """
    XYZ = colour.xyY_to_XYZ(np.asarray(xyY, np.float64))
    return colour.XYZ_to_RGB(XYZ, ATMOS_RGB, illuminant=ATMOS_RGB.whitepoint, chromatic_adaptation_transform=None)


def sky_rgb(directions, sun_direction, turbidity, zenith=(0.0, 0.0, 1.0)) -> np.ndarray:
    """:func:`sky_xyY_directions` converted by :func:`xyY_to_rgb`: (..., 3) linear RGB."""
    return xyY_to_rgb(sky_xyY_directions(directions, sun_direction, turbidity, zenith))


def rayleigh_channel_ratios() -> dict[str, tuple[float, float]]:
    """How far a tristimulus RGB is from atmos's spectral samples, for a λ⁻⁴ spectrum.

    Returns
    -------
    dict
        ``{"samples": (R/G, B/G), "tristimulus": (R/G, B/G)}``: the spectrum sampled at
        680/550/440 nm, and its CIE 1931 2° XYZ (360–830 nm, 1 nm) in :data:`ATMOS_RGB`.
    """
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    wavelengths = cmfs.wavelengths  # 360–830 nm at 1 nm
    # A Riemann sum on the tables' own 1 nm grid: the overall scale cancels in the ratios.
    XYZ = ((wavelengths / 550.0) ** -4) @ cmfs.values
    r, g, b = colour.XYZ_to_RGB(XYZ, ATMOS_RGB, illuminant=ATMOS_RGB.whitepoint, chromatic_adaptation_transform=None)
    red, green, blue = ((np.array(ATMOS_WAVELENGTHS_NM) / 550.0) ** -4)
    return {"samples": (red / green, blue / green), "tristimulus": (r / g, b / g)}
