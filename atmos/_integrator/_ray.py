"""One ray end to end: the view segment, either quadrature's sums combined into radiance and
transmittance, and the midpoint scheme's hand-written forward derivative (``custom_jvp``)."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._gauss import _view_gauss
from ._geometry import norm2_minus_square, ray_sphere
from ._midpoint import _view_midpoint
from ._phase import phase_function

#: Quadrature names accepted by ``quadrature=``; the first is the default.
QUADRATURES = ("midpoint", "gauss")


def integrate_ray(
    params: dict[str, Float[Array, ...]],
    origin: Float[Array, 3],
    direction: Float[Array, 3],
    sun: Float[Array, 3],
    view_steps: int,
    sun_steps: int,
    quadrature: str = "midpoint",
) -> tuple[Float[Array, 3], Float[Array, 3]]:
    """Radiance and background transmittance along one ray (see the :mod:`atmos._integrator` docstring).

    Parameters
    ----------
    params
        Atmosphere fields by schema key, as arrays of the working precision.
    origin, direction, sun
        Ray origin [km], unit view direction, unit direction towards the sun.
    view_steps, sun_steps
        Samples on the view segment and on each sun ray (static).
    quadrature
        ``"midpoint"`` (the reference scheme) or ``"gauss"`` (static).

    Returns
    -------
    radiance
        RGB radiance (same units as ``sun_intensity``).
    transmittance
        RGB transmittance of whatever lies behind the atmosphere along the ray: 1 for a miss,
        :math:`e^{-\\tau}` through the atmosphere, 0 where the opaque planet is hit.
    """
    if quadrature not in QUADRATURES:
        raise ValueError(f"quadrature must be one of {QUADRATURES}, got {quadrature!r}")
    if quadrature == "midpoint":
        return _integrate_midpoint(params, origin, direction, sun, view_steps, sun_steps)
    return _integrate(params, origin, direction, sun, view_steps, sun_steps, quadrature)[:2]


def _ray_setup(params, origin, direction, sun):
    """The view segment, its start x_0 and the per-channel constants (shared by both
    quadratures and by the midpoint scheme's hand-written derivative)."""
    R_p = params["planet_radius"]
    R_a = params["atmosphere_radius"]
    H_R = params["H_R"]
    H_M = params["H_M"]

    # -- the view segment [t_near, t_end] ------------------------------------------------
    b = jnp.dot(origin, direction)
    hit_atmosphere, t_in, t_out = ray_sphere(b, norm2_minus_square(origin, R_a))
    hit_atmosphere = hit_atmosphere & (t_out > 0)
    c_planet = norm2_minus_square(origin, R_p)
    hit_planet, t_ground, _ = ray_sphere(b, c_planet)
    # The camera is outside the planet, so both planet roots have one sign: t_ground > 0
    # means the planet is ahead. A camera on the surface in the working precision
    # (c_planet <= 0: a camera millimetres above an Earth-sized planet is exactly on it in
    # float32, or an ulp below) looking down (b < 0) sees the ground at t = 0: an empty
    # segment, the surface term only (its ray would otherwise run through the planet).
    on_surface = (c_planet <= 0) & (b < 0)
    hit_planet = hit_atmosphere & ((hit_planet & (t_ground > 0)) | on_surface)
    t_ground = jnp.where(on_surface, 0.0, t_ground)
    t_near = jnp.maximum(t_in, 0.0)
    t_end = jnp.where(hit_planet, t_ground, t_out)
    # Misses get an empty segment at a point outside the atmosphere: all sums vanish and
    # every intermediate stays finite.
    length = jnp.where(hit_atmosphere, t_end - t_near, 0.0)

    # Samples are placed relative to the segment start x_0 = o + t_near d rather than the
    # camera, and carry q = |x|² − R_p² rather than |x|²: heights come out accurate to
    # float32 rounding of the height itself, not of the radius (0.5 m at Earth radius).
    x0 = origin + t_near * direction
    b0 = jnp.dot(x0, direction)
    q0 = norm2_minus_square(x0, R_p)
    mu = jnp.dot(direction, sun)
    b_sun0 = jnp.dot(x0, sun)

    inv_lambda4 = params["wavelengths"] ** -4.0  # (3,)
    K_R = params["K_R"] * inv_lambda4  # K_R(λ)
    K_M = params["K_M"]
    beta_R = 4.0 * math.pi * K_R  # (3,)
    beta_M = 4.0 * math.pi * K_M

    geometry = (R_p, R_a, H_R, H_M, b0, q0, b_sun0, mu, hit_atmosphere, beta_R, beta_M)
    return geometry, length, hit_planet, K_R, K_M


def _integrate(params, origin, direction, sun, view_steps, sun_steps, quadrature, partials=False):
    """Radiance, transmittance and (``partials=True``, midpoint only) the partial
    derivatives of both with respect to the parameters that the loop can carry."""
    geometry, length, hit_planet, K_R, K_M = _ray_setup(params, origin, direction, sun)
    mu, beta_R, beta_M = geometry[7], geometry[9], geometry[10]
    if quadrature == "gauss":
        sums = _view_gauss(geometry, length, view_steps, sun_steps, hit_planet)
    else:
        sums = _view_midpoint(geometry, length, view_steps, sun_steps, partials)
    depth_R, depth_M, scattered_R, scattered_M = sums[:4]

    # d·s of two unit vectors in floating point may exceed 1 by an ulp or two, which near
    # |g| = 1 can take 1 + g² − 2gμ through zero: the phase sees a cosine.
    mu_phase = jnp.clip(mu, -1.0, 1.0)
    F_R, F_M = phase_function(mu_phase, 0.0), phase_function(mu_phase, params["g"])
    I_s, I_e = params["sun_intensity"], params["surface_color"]
    in_scattered = I_s * (K_R * F_R * scattered_R + K_M * F_M * scattered_M)
    view_transmittance = jnp.exp(-(beta_R * depth_R + beta_M * depth_M))
    surface = jnp.where(hit_planet, I_e * view_transmittance, 0.0)
    transmittance = jnp.where(hit_planet, 0.0, view_transmittance)
    if not partials:
        return in_scattered + surface, transmittance

    # ∂/∂β of the in-scattering sums is −Σ ω ρ_c att × (density length), so the loop's
    # SA (Rayleigh lengths) and SB (Mie lengths) sums give the K derivatives; its dS sums
    # are the H derivatives (see _view_midpoint).
    (SA_R, SA_M, SB_R, SB_M, dS_R_dHR, dS_M_dHR, dS_R_dHM, dS_M_dHM, d_depth_R, d_depth_M) = sums[4:]
    four_pi = 4.0 * math.pi
    g = params["g"]
    _, dF_M_dg = jax.jvp(lambda x: phase_function(mu_phase, x), (g,), (jnp.ones_like(g),))
    ground = hit_planet.astype(K_R.dtype)
    surface_T = ground * I_e * view_transmittance
    # Derivatives with respect to K_R(λ) (per channel), from which K_R and λ follow.
    d_rad_dKRl = I_s * (F_R * scattered_R - four_pi * (K_R * F_R * SA_R + K_M * F_M * SA_M)) - four_pi * depth_R * surface_T
    d_rad = {
        "K_R": d_rad_dKRl * params["wavelengths"] ** -4.0,
        "wavelengths": d_rad_dKRl * (-4.0 * K_R / params["wavelengths"]),
        "K_M": I_s * (F_M * scattered_M - four_pi * (K_R * F_R * SB_R + K_M * F_M * SB_M)) - four_pi * depth_M * surface_T,
        "g": I_s * K_M * dF_M_dg * scattered_M,
        "H_R": I_s * (K_R * F_R * dS_R_dHR + K_M * F_M * dS_M_dHR) - beta_R * d_depth_R * surface_T,
        "H_M": I_s * (K_R * F_R * dS_R_dHM + K_M * F_M * dS_M_dHM) - beta_M * d_depth_M * surface_T,
        "sun_intensity": K_R * F_R * scattered_R + K_M * F_M * scattered_M,
        "surface_color": ground * view_transmittance,
    }
    T = transmittance
    d_trans = {
        "K_R": -four_pi * params["wavelengths"] ** -4.0 * depth_R * T,
        "wavelengths": -four_pi * depth_R * (-4.0 * K_R / params["wavelengths"]) * T,
        "K_M": -four_pi * depth_M * T,
        "H_R": -beta_R * d_depth_R * T,
        "H_M": -beta_M * d_depth_M * T,
    }
    return in_scattered + surface, transmittance, d_rad, d_trans


#: Parameters whose derivatives the midpoint loop carries; tangents of the others (radii)
#: or of the rays themselves fall back to differentiating the loop.
_CARRIED = ("K_R", "K_M", "g", "H_R", "H_M", "wavelengths", "sun_intensity", "surface_color")


@functools.partial(jax.custom_jvp, nondiff_argnums=(4, 5))
def _integrate_midpoint(params, origin, direction, sun, view_steps, sun_steps):
    return _integrate(params, origin, direction, sun, view_steps, sun_steps, "midpoint")


@functools.partial(_integrate_midpoint.defjvp, symbolic_zeros=True)
def _integrate_midpoint_jvp(view_steps, sun_steps, primals, tangents):
    r"""Forward-mode derivative of the midpoint scheme in one pass: the loop carries, next to
    its sums, the sums whose combinations are the partial derivatives with respect to the
    scattering constants, g, the scale heights, the wavelengths and the two intensities
    (exact derivatives of the discrete sums: the sample positions do not depend on them).
    That costs a few multiply-adds per sample where differentiating the loop generically
    costs several times the forward pass. Any other tangent (radii, rays, sun) takes the
    generic path."""
    params, origin, direction, sun = primals
    t_params, t_origin, t_direction, t_sun = tangents

    def is_zero(t):
        return isinstance(t, jax.custom_derivatives.SymbolicZero)

    generic = not all(is_zero(t) for t in (t_origin, t_direction, t_sun)) or any(
        not is_zero(t) for k, t in t_params.items() if k not in _CARRIED)
    if generic:
        def instantiate(t, x):
            return jnp.zeros_like(x) if is_zero(t) else t

        tangents = jax.tree.map(instantiate, tangents, primals, is_leaf=is_zero)
        return jax.jvp(lambda *a: _integrate(*a, view_steps, sun_steps, "midpoint"), primals, tangents)

    radiance, transmittance, d_rad, d_trans = _integrate(
        params, origin, direction, sun, view_steps, sun_steps, "midpoint", partials=True)
    t_rad = jnp.zeros_like(radiance)
    t_trans = jnp.zeros_like(transmittance)
    for key in _CARRIED:
        t = t_params[key]
        if is_zero(t):
            continue
        # Vector parameters act channel by channel (their derivative is diagonal).
        t_rad = t_rad + d_rad[key] * t
        if key in d_trans:
            t_trans = t_trans + d_trans[key] * t
    return (radiance, transmittance), (t_rad, t_trans)
