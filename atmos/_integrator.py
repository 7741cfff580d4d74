r"""Single scattering along one view ray: O'Neil (GPU Gems 2, ch. 16) after Nishita 1993.

The radiance reaching the camera along the ray :math:`x(t) = o + t\,d`, :math:`t\in[t_0,t_1]`, is

.. math::

    I(\lambda) = I_s(\lambda) \sum_{c \in \{R, M\}} K_c(\lambda)\, F(d\cdot s, g_c)
        \int_{t_0}^{t_1} \rho_c(x)\, e^{-\tau(x, x_\odot) - \tau(o_0, x)}\, dt
        \;+\; [\text{ray ends on the planet}]\; I_e\, e^{-\tau(o_0, x(t_1))},

with densities :math:`\rho_c = e^{-h/H_c}` at height :math:`h = |x| - R_p`, optical depth
:math:`\tau(A, B) = \int_A^B \beta_R(\lambda)\rho_R + \beta_M\rho_M\, ds`, extinction
:math:`\beta_R = 4\pi K_R/\lambda^4`, :math:`\beta_M = 4\pi K_M`, scattering constants
:math:`K_R(\lambda) = K_R/\lambda^4`, :math:`K_M(\lambda) = K_M`, :math:`g_R = 0`,
:math:`g_M = g`, and :math:`x_\odot` the point where the sun ray from :math:`x` leaves the
atmosphere. A sample whose sun ray hits the planet is in its shadow and contributes nothing.

Discretisation (the reference scheme): midpoint sums, ``view_steps`` cells on the view
segment and ``sun_steps`` on each sun ray. Optical depth is kept as two *density lengths*
(:math:`\int\rho_R\,ds`, :math:`\int\rho_M\,ds`) and only turned into per-channel extinction
at the end, so the inner loop evaluates two exponentials per sample, not six. The view optical
depth to sample :math:`i` reuses the running sum of the densities already sampled (no inner
loop): :math:`\Delta(\sum_{j<i}\rho_j + \rho_i/2)`, which, like the midpoint rule itself, is
second-order accurate.

Every ``sqrt`` and every quantity that could blow up on a branch that ``jnp.where`` later
discards is computed from safe arguments ("double where"), so values *and* derivatives are
finite on misses, grazing rays and in the planet's shadow.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["phase_function", "integrate_ray", "ray_sphere", "safe_sqrt"]


def safe_sqrt(x: Float[Array, ...]) -> Float[Array, ...]:
    """``sqrt(max(x, 0))`` whose derivative is 0 (not inf or NaN) where ``x <= 0``."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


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


def ray_sphere(b: Float[Array, ""], c: Float[Array, ""]):
    r"""Roots of :math:`t^2 + 2bt + c = 0`: the ray :math:`o + td` against a sphere.

    With :math:`b = o\cdot d` and :math:`c = |o|^2 - R^2`, returns ``(hit, t_near, t_far)``;
    ``hit`` is False when the line misses or is tangent, and the roots are then ``-b``.
    """
    disc = b * b - c
    hit = disc > 0
    root = safe_sqrt(disc)
    return hit, -b - root, -b + root


def _midpoints(n: int, dtype) -> Float[Array, " n"]:
    return (jnp.arange(n, dtype=dtype) + 0.5) / n


def integrate_ray(
    params: dict[str, Float[Array, ...]],
    origin: Float[Array, 3],
    direction: Float[Array, 3],
    sun: Float[Array, 3],
    view_steps: int,
    sun_steps: int,
) -> tuple[Float[Array, 3], Float[Array, 3]]:
    """Radiance and background transmittance along one ray (see the module docstring).

    Parameters
    ----------
    params
        Atmosphere fields by schema key, as arrays of the working precision.
    origin, direction, sun
        Ray origin [km], unit view direction, unit direction towards the sun.
    view_steps, sun_steps
        Midpoint cells on the view segment and on each sun ray (static).

    Returns
    -------
    radiance
        RGB radiance (same units as ``sun_intensity``).
    transmittance
        RGB transmittance of whatever lies behind the atmosphere along the ray: 1 for a miss,
        :math:`e^{-\\tau}` through the atmosphere, 0 where the opaque planet is hit.
    """
    R_p = params["planet_radius"]
    R_a = params["atmosphere_radius"]
    H_R = params["H_R"]
    H_M = params["H_M"]
    dtype = origin.dtype

    # -- the view segment [t_near, t_end] ------------------------------------------------
    b = jnp.dot(origin, direction)
    r2 = jnp.dot(origin, origin)
    hit_atmosphere, t_in, t_out = ray_sphere(b, r2 - R_a * R_a)
    hit_atmosphere = hit_atmosphere & (t_out > 0)
    hit_planet, t_ground, _ = ray_sphere(b, r2 - R_p * R_p)
    # The camera is outside the planet, so both planet roots have one sign: t_ground > 0
    # means the planet is ahead.
    hit_planet = hit_atmosphere & hit_planet & (t_ground > 0)
    t_near = jnp.maximum(t_in, 0.0)
    t_end = jnp.where(hit_planet, t_ground, t_out)
    # Misses get an empty segment at a point outside the atmosphere: all sums vanish and
    # every intermediate stays finite.
    length = jnp.where(hit_atmosphere, t_end - t_near, 0.0)
    ds = length / view_steps

    # Samples are placed relative to the segment start x_0 = o + t_near d rather than the
    # camera: |x_0|² ≈ R_a² instead of |o|², which keeps float32 heights to a few metres
    # for cameras far out in space.
    x0 = origin + t_near * direction
    b0 = jnp.dot(x0, direction)
    r2_x0 = jnp.dot(x0, x0)
    t = length * _midpoints(view_steps, dtype)  # (V,) distances from x_0
    # |x|² = |x_0 + t d|² = |x_0|² + t(2 x_0·d + t): no vector arithmetic per sample.
    r2_view = r2_x0 + t * (2.0 * b0 + t)
    r_view = jnp.sqrt(r2_view)
    h_view = r_view - R_p
    rho_R = jnp.exp(-h_view / H_R)
    rho_M = jnp.exp(-h_view / H_M)

    # Density lengths from the segment start o_0 to each sample: the running midpoint sum,
    # taking half of the sample's own cell (second-order accurate, no inner loop).
    view_depth_R = ds * (jnp.cumsum(rho_R) - 0.5 * rho_R)
    view_depth_M = ds * (jnp.cumsum(rho_M) - 0.5 * rho_M)

    # -- the sun ray from each sample -----------------------------------------------------
    # x·s from o·s and d·s, again without forming x.
    mu = jnp.dot(direction, sun)
    b_sun = jnp.dot(x0, sun) + t * mu  # (V,)
    # In shadow when the sun ray heads down (x·s < 0) and passes within R_p of the centre.
    in_shadow = (b_sun < 0) & (b_sun * b_sun > r2_view - R_p * R_p)
    lit = hit_atmosphere & ~in_shadow
    _, _, t_exit = ray_sphere(b_sun, r2_view - R_a * R_a)
    # Shadowed or missing samples get a zero-length sun ray, which keeps its samples
    # outside the planet (where exp(−h/H) would overflow) for the discarded branch too.
    sun_length = jnp.where(lit, jnp.maximum(t_exit, 0.0), 0.0)
    t_sun = sun_length[:, None] * _midpoints(sun_steps, dtype)  # (V, S)
    r2_sun = r2_view[:, None] + t_sun * (2.0 * b_sun[:, None] + t_sun)
    h_sun = jnp.sqrt(r2_sun) - R_p
    sun_ds = sun_length / sun_steps
    sun_depth_R = sun_ds * jnp.sum(jnp.exp(-h_sun / H_R), axis=-1)
    sun_depth_M = sun_ds * jnp.sum(jnp.exp(-h_sun / H_M), axis=-1)

    # -- per-channel extinction and the in-scattering sums --------------------------------
    inv_lambda4 = params["wavelengths"] ** -4.0  # (3,)
    K_R = params["K_R"] * inv_lambda4  # K_R(λ)
    K_M = params["K_M"]
    beta_R = 4.0 * math.pi * K_R  # (3,)
    beta_M = 4.0 * math.pi * K_M
    tau = beta_R * (view_depth_R + sun_depth_R)[:, None] + beta_M * (view_depth_M + sun_depth_M)[:, None]
    attenuation = jnp.where(lit[:, None], jnp.exp(-tau), 0.0)  # (V, 3)
    scattered_R = ds * jnp.sum(rho_R[:, None] * attenuation, axis=0)
    scattered_M = ds * jnp.sum(rho_M[:, None] * attenuation, axis=0)

    in_scattered = params["sun_intensity"] * (
        K_R * phase_function(mu, 0.0) * scattered_R + K_M * phase_function(mu, params["g"]) * scattered_M
    )
    # Whole-segment view transmittance: the plain midpoint sum of the densities.
    total_depth = beta_R * (ds * jnp.sum(rho_R)) + beta_M * (ds * jnp.sum(rho_M))
    view_transmittance = jnp.exp(-total_depth)
    surface = jnp.where(hit_planet, params["surface_color"] * view_transmittance, 0.0)
    transmittance = jnp.where(hit_planet, 0.0, view_transmittance)
    return in_scattered + surface, transmittance

