r"""The phase function :math:`F(d\cdot s, g_c)` of the radiance integral (:mod:`atmos._integrator`)."""

from __future__ import annotations

from jaxtyping import Array, Float


def phase_function(mu: Float[Array, ...], g: Float[Array, ...]) -> Float[Array, ...]:
    r"""Cornette–Shanks phase function as used by O'Neil.

    .. math:: F(\theta, g) = \frac{3(1-g^2)}{2(2+g^2)}
              \frac{1+\cos^2\theta}{(1+g^2-2g\cos\theta)^{3/2}}

    Parameters
    ----------
    mu
        :math:`\cos\theta`, the cosine between the view direction and the direction towards
        the sun, in [-1, 1].
    g
        Asymmetry in (-1, 1); ``g = 0`` gives the Rayleigh phase :math:`\tfrac34(1+\mu^2)`.

    Returns
    -------
    The phase function, normalised so that :math:`\oint F\,d\Omega = 4\pi`.

    Examples
    --------
    >>> float(phase_function(1.0, 0.0))
    1.5
    """
    g2 = g * g
    # 1 + g² − 2gμ ≥ (1 − |g|)² > 0 for |g| < 1: no guard needed.
    return 1.5 * (1.0 - g2) / (2.0 + g2) * (1.0 + mu * mu) / (1.0 + g2 - 2.0 * g * mu) ** 1.5
