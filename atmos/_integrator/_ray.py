"""One ray end to end: the view segment, a quadrature's sums (:class:`AbstractQuadrature`)
combined into radiance and transmittance (plus, given tables, multiple scattering), and the
hand-written forward derivative (``custom_jvp``) that combines any scheme's partial sums."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._schema import MIE_REFERENCE_WAVELENGTH
from ._density import Medium
from ._geometry import _sunlit, norm2_minus_square, ray_sphere
from ._multiple import multiple_scattering_view
from ._phase import phase_function
from ._quadrature import AbstractQuadrature
from ._registry import quadrature_scheme
from ._view_table import ViewTable, view_table_lookup


def integrate_ray(
    medium: Medium,
    origin: Float[Array, 3],
    direction: Float[Array, 3],
    sun: Float[Array, 3],
    view_steps: int,
    sun_steps: int,
    quadrature: str = "midpoint",
    tables=None,
) -> tuple[Float[Array, 3], Float[Array, 3]]:
    """Radiance and background transmittance along one ray (see the :mod:`atmos._integrator` docstring).

    Parameters
    ----------
    medium
        The atmosphere (:class:`Medium`, arrays of the working precision); its
        :class:`Physics` says which optional terms to integrate.
    origin, direction, sun
        Ray origin [km], unit view direction, unit direction towards the sun.
    view_steps, sun_steps
        Samples on the view segment and on each sun ray (static).
    quadrature
        A name in :data:`QUADRATURES`: ``"midpoint"`` (the reference scheme) or ``"gauss"``
        (static).
    tables
        ``None`` for single scattering; the atmosphere's :class:`ScatteringTables`
        (:func:`scattering_tables`) to add every order of scattering above the first.

    Returns
    -------
    radiance
        RGB radiance (same units as ``sun_intensity``).
    transmittance
        RGB transmittance of whatever lies behind the atmosphere along the ray: 1 for a miss,
        :math:`e^{-\\tau}` through the atmosphere, 0 where the opaque planet is hit.

    Examples
    --------
    One ray from 2 m above the ground up to the zenith under a high sun, and one from space
    that misses the planet and its atmosphere (no light, everything behind seen unchanged):

    >>> import jax, numpy as np, atmos
    >>> from atmos.internal import Medium, integrate_ray
    >>> medium = Medium.of(atmos.preset("earth"))
    >>> one_ray = jax.jit(integrate_ray, static_argnums=(4, 5))
    >>> sun = np.array([0.0, 0.6, 0.8])
    >>> radiance, transmittance = one_ray(medium, np.array([0.0, 0.0, 6360.002]), np.array([0.0, 0.0, 1.0]), sun, 16, 8)
    >>> bool(radiance[2] > radiance[0] > 0), bool(0.5 < transmittance[2] < transmittance[0] < 1)
    (True, True)
    >>> radiance, transmittance = one_ray(medium, np.array([0.0, 0.0, 9000.0]), np.array([1.0, 0.0, 0.0]), sun, 16, 8)
    >>> radiance.tolist(), transmittance.tolist()
    ([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    """
    scheme = quadrature_scheme(quadrature, view_steps, sun_steps)
    return _integrate_with_jvp(medium, origin, direction, sun, tables, scheme)


def _ray_setup(medium: Medium, origin, direction, sun):
    """The view segment and its start x_0 (shared by every quadrature and by the
    hand-written derivative), with the medium."""
    R_p, R_a = medium.R_p, medium.R_a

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
    geometry = (b0, q0, b_sun0, mu, hit_atmosphere)
    return geometry, medium, length, hit_planet


def _ground_sun(geometry, medium, length, hit_planet, scheme: AbstractQuadrature, partials=False):
    """Where the view ray ends on the planet: the cosine of the sun's zenith angle there
    (0 at night) and the density lengths of the sun ray from it (the ``scheme``'s own; with
    ``partials``, the Rayleigh and Mie ones' H derivatives too)."""
    b0, q0, b_sun0, mu, _ = geometry
    q = q0 + length * (2.0 * b0 + length)
    b_sun = b_sun0 + length * mu  # z·s, and |z| = R_p
    lit = hit_planet & _sunlit(q, b_sun)
    cos_sun = jnp.where(lit, jnp.clip(b_sun / medium.R_p, 0.0, 1.0), 0.0)
    depths = scheme.sun_depths(medium, q, b_sun, lit, partials)
    sun_transmittance = jnp.where(lit, jnp.exp(-medium.optical_depth(*depths[:medium.components])), 0.0)
    return cos_sun, sun_transmittance, depths


def _integrate(medium, origin, direction, sun, view_steps, sun_steps, quadrature, tables=None):
    """Radiance and transmittance of one ray (:func:`integrate_ray` without its custom
    derivative: what JAX differentiates generically)."""
    return _integrate_scheme(medium, origin, direction, sun, quadrature_scheme(quadrature, view_steps, sun_steps),
                             tables)


def _integrate_scheme(medium, origin, direction, sun, scheme: AbstractQuadrature, tables=None):
    """:func:`_integrate` given the quadrature's scheme."""
    setup = _ray_setup(medium, origin, direction, sun)
    radiance, transmittance = _single(setup, scheme)
    if tables is not None:
        radiance = radiance + _multiple(setup, direction, tables, scheme.view_steps)
    return radiance, transmittance


def _multiple(setup, direction, tables, view_steps):
    """Radiance of every order above the first along the ray of ``setup`` (``_ray_setup``):
    marched through the atmosphere's tables, or looked up in a :class:`ViewTable` of the ray's
    origin."""
    geometry, medium, length, hit_planet = setup
    if isinstance(tables, ViewTable):
        return view_table_lookup(tables, medium, direction, length, geometry[4], hit_planet)
    return multiple_scattering_view(medium, tables, geometry, length, hit_planet, view_steps)


def _single(setup, scheme: AbstractQuadrature, partials=False):
    """Single-scattered radiance and transmittance along the ray of ``setup``
    (``_ray_setup``) by the quadrature ``scheme`` and, with ``partials``, their partial
    derivatives with respect to the parameters that the loop carries (:data:`_CARRIED`)."""
    geometry, medium, length, hit_planet = setup
    physics = medium.physics
    mu = geometry[3]
    sums = scheme.view_sums(geometry, medium, length, hit_planet, partials)
    n = medium.components
    depths, (scattered_R, scattered_M) = sums[:n], sums[n:n + 2]
    depth_R, depth_M = depths[:2]

    # d·s of two unit vectors in floating point may exceed 1 by an ulp or two, which near
    # |g| = 1 can take 1 + g² − 2gμ through zero: the phase sees a cosine.
    mu_phase = jnp.clip(mu, -1.0, 1.0)
    F_R, F_M = phase_function(mu_phase, 0.0), medium.mie_phase(mu_phase)
    K_R = medium["K_R"] * medium["wavelengths"] ** -4.0  # K_R(λ)
    K_M = medium.K_M  # K_M(λ), a scalar for a grey aerosol
    I_s, I_e = medium["sun_intensity"], medium["surface_color"]
    in_scattered = I_s * (K_R * F_R * scattered_R + K_M * F_M * scattered_M)
    view_transmittance = jnp.exp(-medium.optical_depth(*depths))
    # The ground: its own radiance I_e, and the sun's light reflected by a Lambertian
    # surface, (a/π) I_s cos θ_s e^{−τ_sun}.
    if physics.lit_ground:
        cos_sun, ground_sun, ground_depths = _ground_sun(geometry, medium, length, hit_planet, scheme, partials)
        reflected = medium["surface_albedo"] / math.pi * cos_sun * ground_sun  # per unit I_s
        surface = jnp.where(hit_planet, (I_e + I_s * reflected) * view_transmittance, 0.0)
    else:
        surface = jnp.where(hit_planet, I_e * view_transmittance, 0.0)
    transmittance = jnp.where(hit_planet, 0.0, view_transmittance)
    if not partials:
        return in_scattered + surface, transmittance

    # ∂/∂β of the in-scattering sums is −Σ ω ρ_c att × (density length), so the loop's
    # SA (Rayleigh lengths) and SB (Mie lengths) sums give the K derivatives; its dS sums
    # are the H derivatives (AbstractQuadrature.view_sums: every scheme carries them). The
    # reflected sunlight adds its sun ray's
    # density lengths to the view ray's.
    (SA_R, SA_M, SB_R, SB_M, dS_R_dHR, dS_M_dHR, dS_R_dHM, dS_M_dHM, d_depth_R, d_depth_M) = sums[n + 2:]
    four_pi = 4.0 * math.pi
    beta_R, beta_M = medium.beta_R, medium.beta_M_extinction
    g = medium["g"]
    _, dF_M_dg = jax.jvp(lambda x: phase_function(mu_phase, x), (g,), (jnp.ones_like(g),))
    if physics.two_lobes:
        # F_M = (1 − w) F(g) + w F(g2): each lobe's asymmetry through its weight.
        g2, w = medium["g2"], medium["g2_weight"]
        F_g2, dF_g2 = jax.jvp(lambda x: phase_function(mu_phase, x), (g2,), (jnp.ones_like(g2),))
        dF_M_dg2, dF_M_dw = w * dF_g2, F_g2 - phase_function(mu_phase, g)
        dF_M_dg = (1.0 - w) * dF_M_dg
    ground = hit_planet.astype(K_R.dtype)
    if physics.lit_ground:
        surface_T = ground * (I_e + I_s * reflected) * view_transmittance
    else:
        surface_T = ground * I_e * view_transmittance
    # Derivatives with respect to K_R(λ) (per channel), from which K_R and λ follow.
    d_rad_dKRl = I_s * (F_R * scattered_R - four_pi * (K_R * F_R * SA_R + K_M * F_M * SA_M)) - four_pi * depth_R * surface_T
    d_rad = {
        "K_R": d_rad_dKRl * medium["wavelengths"] ** -4.0,
        "wavelengths": d_rad_dKRl * (-4.0 * K_R / medium["wavelengths"]),
        "K_M": I_s * (F_M * scattered_M - four_pi * (K_R * F_R * SB_R + K_M * F_M * SB_M)) - four_pi * depth_M * surface_T,
        "g": I_s * K_M * dF_M_dg * scattered_M,
        "H_R": I_s * (K_R * F_R * dS_R_dHR + K_M * F_M * dS_M_dHR) - beta_R * d_depth_R * surface_T,
        "H_M": I_s * (K_R * F_R * dS_R_dHM + K_M * F_M * dS_M_dHM) - beta_M * d_depth_M * surface_T,
        "sun_intensity": K_R * F_R * scattered_R + K_M * F_M * scattered_M,
        "surface_color": ground * view_transmittance,
        "surface_albedo": jnp.zeros_like(view_transmittance),
    }
    if physics.lit_ground:
        # The reflected sunlight's sun ray adds its density lengths to the view ray's.
        reflected_T = ground * I_s * reflected * view_transmittance
        (D_R, D_M), (dD_R, dD_M) = ground_depths[:2], ground_depths[n:]
        dKRl = -four_pi * D_R * reflected_T
        d_rad["K_R"] = d_rad["K_R"] + dKRl * medium["wavelengths"] ** -4.0
        d_rad["wavelengths"] = d_rad["wavelengths"] + dKRl * (-4.0 * K_R / medium["wavelengths"])
        d_rad["K_M"] = d_rad["K_M"] - four_pi * D_M * reflected_T
        d_rad["H_R"] = d_rad["H_R"] - beta_R * dD_R * reflected_T
        d_rad["H_M"] = d_rad["H_M"] - beta_M * dD_M * reflected_T
        d_rad["sun_intensity"] = d_rad["sun_intensity"] + ground * reflected * view_transmittance
        d_rad["surface_albedo"] = ground * I_s * (cos_sun * ground_sun / math.pi) * view_transmittance
    T = transmittance
    d_trans = {
        "K_R": -four_pi * medium["wavelengths"] ** -4.0 * depth_R * T,
        "wavelengths": -four_pi * depth_R * (-4.0 * K_R / medium["wavelengths"]) * T,
        "K_M": -four_pi * depth_M * T,
        "H_R": -beta_R * d_depth_R * T,
        "H_M": -beta_M * d_depth_M * T,
    }
    if physics.two_lobes:
        d_rad["g2"] = I_s * K_M * dF_M_dg2 * scattered_M
        d_rad["g2_weight"] = I_s * K_M * dF_M_dw * scattered_M
    if physics.spectral_aerosol:
        # K_M(λ) = K_M s and the Mie extinction constant K_e(λ) = (K_M + K_MA) s both scale
        # with s = (λ/0.55 µm)^−α: the derivatives with respect to each (scattering and
        # extinction apart, as K_MA takes a share of the second), then by the chain rule
        # ∂/∂K_M = s (∂/∂K_M(λ) + ∂/∂K_e), ∂/∂α = −ln(λ/0.55) (K_M(λ) ∂/∂K_M(λ) + K_e ∂/∂K_e),
        # and ∂/∂λ gains −α/λ times the same bracket.
        d_scattering = I_s * F_M * scattered_M
        d_extinction = -four_pi * (I_s * (K_R * F_R * SB_R + K_M * F_M * SB_M) + depth_M * surface_T)
        if physics.lit_ground:
            d_extinction = d_extinction - four_pi * D_M * reflected_T
        t_extinction = -four_pi * depth_M * T
        s = medium.aerosol_spectrum
        K_e = medium.beta_M_extinction / four_pi
        wavelengths, alpha = medium["wavelengths"], medium["angstrom_exponent"]
        log_ratio = jnp.log(wavelengths / MIE_REFERENCE_WAVELENGTH)
        bracket = K_M * d_scattering + K_e * d_extinction
        d_rad["K_M"] = s * (d_scattering + d_extinction)
        d_rad["angstrom_exponent"] = -log_ratio * bracket
        d_rad["wavelengths"] = d_rad["wavelengths"] - alpha / wavelengths * bracket
        d_trans["K_M"] = s * t_extinction
        d_trans["angstrom_exponent"] = -log_ratio * K_e * t_extinction
        d_trans["wavelengths"] = d_trans["wavelengths"] - alpha / wavelengths * K_e * t_extinction
    return in_scattered + surface, transmittance, d_rad, d_trans


#: Parameters whose derivatives either scheme's loop carries; tangents of the others (radii)
#: or of the rays themselves fall back to differentiating the loop.
_CARRIED = ("K_R", "K_M", "g", "H_R", "H_M", "wavelengths", "sun_intensity", "surface_color", "surface_albedo",
            "angstrom_exponent", "g2", "g2_weight")


@functools.partial(jax.custom_jvp, nondiff_argnums=(5,))
def _integrate_with_jvp(medium, origin, direction, sun, tables, scheme):
    return _integrate_scheme(medium, origin, direction, sun, scheme, tables)


def _is_zero(t):
    return isinstance(t, jax.custom_derivatives.SymbolicZero)


def _instantiate(tangents, primals):
    """Tangents with their symbolic zeros made arrays (for :func:`jax.jvp`)."""
    return jax.tree.map(lambda t, x: jnp.zeros_like(x) if _is_zero(t) else t, tangents, primals, is_leaf=_is_zero)


@functools.partial(_integrate_with_jvp.defjvp, symbolic_zeros=True)
def _integrate_jvp(scheme, primals, tangents):
    r"""Forward-mode derivative of any scheme in one pass: the loop carries, next to
    its sums, the sums whose combinations are the partial derivatives with respect to the
    scattering constants, g, the scale heights, the wavelengths and the two intensities
    (exact derivatives of the discrete sums: the view samples do not move with them, and
    the ``"gauss"`` line depths' nodes, which do, are differentiated on their own).
    That costs a few multiply-adds per sample where differentiating the loop generically
    costs several times the forward pass. Any other tangent (radii, rays, sun) takes the
    generic path; the multiple-scattering lookup (tables and parameters) is differentiated
    generically on the same ray set-up.

    The medium's tangent is a :class:`Medium` of tangents (its physics is static)."""
    medium, origin, direction, sun, tables = primals
    t_medium, t_origin, t_direction, t_sun, t_tables = tangents

    generic = not all(_is_zero(t) for t in (t_origin, t_direction, t_sun)) or any(
        not _is_zero(t) for k, t in t_medium.values.items() if k not in _CARRIED)
    if generic:
        return jax.jvp(lambda *a: _integrate_scheme(*a[:4], scheme, a[4]), primals,
                       _instantiate(tangents, primals))

    # The ray's geometry depends on the parameters only through the radii, which are not
    # carried: on this path it has no tangent, and is set up once for both parts.
    setup = _ray_setup(medium, origin, direction, sun)
    radiance, transmittance, d_rad, d_trans = _single(setup, scheme, partials=True)
    t_rad = jnp.zeros_like(radiance)
    t_trans = jnp.zeros_like(transmittance)
    for key in _CARRIED:
        t = t_medium[key]
        if _is_zero(t) or key not in d_rad:
            # Not in d_rad: a term the medium's physics leaves out (a grey aerosol's α, a
            # second lobe of weight 0), on which the ray does not depend.
            continue
        # Vector parameters act channel by channel (their derivative is diagonal).
        t_rad = t_rad + d_rad[key] * t
        if key in d_trans:
            t_trans = t_trans + d_trans[key] * t
    if tables is not None:
        geometry, _, length, hit_planet = setup

        def multiple(medium, tables):
            return _multiple((geometry, medium, length, hit_planet), direction, tables, scheme.view_steps)

        radiance_ms, t_ms = jax.jvp(multiple, (medium, tables),
                                    _instantiate((t_medium, t_tables), (medium, tables)))
        radiance, t_rad = radiance + radiance_ms, t_rad + t_ms
    return (radiance, transmittance), (t_rad, t_trans)
