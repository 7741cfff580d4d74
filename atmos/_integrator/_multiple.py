r"""Every order of scattering above the first (``scattering="multiple"``): a table of the
light of orders ≥ 2 after Hillaire (2020), extended with its directional moments, the sky's
irradiance of the ground, and their lookup along a view ray.

**Precomputation.** At a point :math:`x` at height :math:`h` with the sun at zenith cosine
:math:`\mu_s`, the light of second order arriving from a direction :math:`\omega` is the
single scattering along the ray from :math:`x` to the ground or the top of the atmosphere,
with the true phase functions, plus the sunlit ground where the ray ends on it (at
:math:`z`; per unit sun irradiance, :math:`T_\odot` the transmittance to the sun, 0 in the
planet's shadow):

.. math::

    L_1(x, \omega) = \int_0^{t_1} T(x, y) \sum_c \sigma_c(y)\,p_c(\omega\cdot s)\,T_\odot(y)\,dt
             + T(x, z)\,\tfrac{a}{\pi}\,\max(n_z\cdot s, 0)\,T_\odot(z).

Hillaire keeps only its mean, :math:`\oint L_1\,d\omega/4\pi`, which treats the last
scattering towards the camera as isotropic; against :mod:`atmos.reference` that misses the
phase functions' shape by 10–20% of the multiple-scattering light (Rayleigh's
:math:`1 + \cos^2` and Mie's forward peak). The table keeps instead its moments on the six
real spherical harmonics of degree ≤ 2 that are even about the plane of the zenith and the
sun (:data:`HARMONICS`), :math:`L_{lm} = \oint L_1 Y_{lm}\,d\omega`, so that by Funk–Hecke
the light scattered towards any direction :math:`\omega` is
:math:`J(\omega) = \sum_c \sigma_c \sum_{lm} \lambda^c_l L_{lm} Y_{lm}(\omega)`,
:math:`\lambda_l = 2\pi\int p(t) P_l(t)\,dt` (Rayleigh 1, 0, 1/10). Higher orders follow
Hillaire's series: with :math:`f_{ms}(x) = \oint \tfrac{1}{4\pi}\big[\int_0^{t_1} T\sigma_s\,dt
+ T(x, z)\,a\big]\,d\omega` the fraction of uniform isotropic light at :math:`x` that comes
back to it after one more scattering (in the air or, here added, on the ground), every order
is assumed to share the second's distribution and
:math:`\Psi_{lm} = L_{lm}/(1 - f_{ms})`.

The table holds :math:`\Psi_{lm}` on :math:`x_h = \sqrt{h/(R_a - R_p)}` (rows denser near
the ground, where Mie air lives) × :math:`x_\mu = \sqrt{(\mu_s - \mu_{min})/(1 - \mu_{min})}`
(columns denser about the terminator; below :math:`\mu_{min} = -2\sqrt{1 - (R_p/R_a)^2}` all
air in sight is in the planet's shadow). Directions are a product rule: Gauss–Legendre in the
zenith cosine, split at the local horizon (the ground below it, the sky above: the integrand
jumps there) × equal azimuths over a half turn (the field is mirror-symmetric). Along each
direction :attr:`TableSizes.steps` midpoint cells in :math:`u`, :math:`t = t_1 u^2`, crowd
the samples near :math:`x`, where the transmittance falls; the sun transmittance comes from
:mod:`._transmittance`'s table.

The ground's irradiance by the sky, :math:`E(\mu_s) = \int_{\mu > 0} L_{sky}(\omega)\,\mu\,d\omega`
at :math:`h = 0`, integrates single scattering with the true phase functions plus :math:`J`
over the upper hemisphere; it lights the ground with :math:`\tfrac{a}{\pi}E`.

**Lookup.** Along a view ray, each of ``view_steps`` midpoint cells adds
:math:`I_s\,T(o, y)\,J(y, d)\,\Delta t` (:func:`multiple_source`), and a ray that ends on the
ground adds :math:`T(o, z)\,\tfrac{a}{\pi}\,I_s\,E(\mu_{s,z})`.

References: S. Hillaire, *A Scalable and Production Ready Sky and Atmosphere Rendering
Technique*, Computer Graphics Forum 39(4), 2020; E. Bruneton, precomputed_atmospheric_scattering
(2017), for the transmittance table's parameterisation.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._density import _height
from ._gauss import gauss_legendre
from ._geometry import _safe_div, _sunlit, ray_sphere, safe_sqrt
from ._phase import phase_function
from ._transmittance import TRANSMITTANCE_SIZE, bilinear, optical_depth_lookup, transmittance_table


class TableSizes(NamedTuple):
    """Resolutions of the multiple-scattering precomputation (static)."""

    transmittance: tuple[int, int] = TRANSMITTANCE_SIZE
    multiple: tuple[int, int] = (32, 32)  # (height, sun zenith cosine)
    ground_directions: int = 4  # zenith-cosine nodes below the horizon
    sky_directions: int = 6  # zenith-cosine nodes above it
    azimuths: int = 4  # over a half turn
    steps: int = 12  # midpoint cells along each direction


DEFAULT_TABLE_SIZES = TableSizes()


class ScatteringTables(eqx.Module):
    r"""The tables of one atmosphere, per unit sun irradiance (a pytree of arrays).

    Attributes
    ----------
    transmittance
        (n_r, n_μ, 3) optical depth to the top of the atmosphere (:mod:`._transmittance`).
    multiple
        (n_h, n_μs, 6, 3) the moments :math:`\Psi_{lm}` of the light of orders ≥ 2 arriving at a
        point, on the real spherical harmonics :data:`HARMONICS` in the point's frame
        (radiance per unit sun irradiance).
    irradiance
        (n_μs, 3) the sky's irradiance of the ground per unit sun irradiance.
    mie_moments
        (3,) :math:`\lambda_l = 2\pi\int_{-1}^{1} p_M(t) P_l(t)\,dt`, l = 0, 1, 2, of the Mie phase.
    """

    transmittance: Float[Array, "n_r n_mu 3"]
    multiple: Float[Array, "n_h n_mus 6 3"]
    irradiance: Float[Array, "n_mus 3"]
    mie_moments: Float[Array, 3]


#: The real spherical harmonics kept, (l, m), each even in the azimuth from the sun: in a
#: frame with z up and x towards the sun's azimuth, Y₀₀ = 1/√(4π), Y₁₀ ∝ z, Y₁₁ ∝ x,
#: Y₂₀ ∝ 3z² − 1, Y₂₁ ∝ xz, Y₂₂ ∝ x² − y².
HARMONICS = ((0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2))
#: Funk–Hecke factors λ_l of the Rayleigh phase 3(1 + t²)/16π: 1, 0, 1/10.
RAYLEIGH_MOMENTS = (1.0, 0.0, 0.1)
_PHASE_NODES = 128


def harmonics(z, x):
    """The six :data:`HARMONICS` of a unit direction with up-component ``z`` and component
    ``x`` towards the sun's azimuth (``x² + y² = 1 − z²``), stacked on the first axis."""
    c0, c1 = 1.0 / math.sqrt(4.0 * math.pi), math.sqrt(3.0 / (4.0 * math.pi))
    c20, c21, c22 = math.sqrt(5.0 / (16.0 * math.pi)), math.sqrt(15.0 / (4.0 * math.pi)), math.sqrt(15.0 / (16.0 * math.pi))
    return jnp.stack([c0 + 0.0 * z, c1 * z, c1 * x, c20 * (3.0 * z * z - 1.0), c21 * x * z,
                      c22 * (2.0 * x * x - (1.0 - z * z))])


def mie_moments(medium, dtype):
    """λ_l, l = 0, 1, 2, of the medium's Mie phase function (one lobe or two; Gauss–Legendre
    in the cosine)."""
    t, w = (jnp.asarray(a, dtype) for a in gauss_legendre(_PHASE_NODES))
    p = medium.mie_phase(t) / (4.0 * math.pi)
    legendre = jnp.stack([jnp.ones_like(t), t, 0.5 * (3.0 * t * t - 1.0)])
    return 2.0 * math.pi * legendre @ (w * p)


def multiple_source(tables, medium, rho, h, mu_view, mu_s, nu):
    """In-scattered light of orders ≥ 2, J = Σ_c σ_c Σ_lm λ_l^c Ψ_lm Y_lm(ω) (3,) per unit sun
    irradiance, at height ``h`` with densities ``rho``, towards a view direction with zenith
    cosine ``mu_view`` and cosine ``nu`` to the sun, the sun at zenith cosine ``mu_s``.
    Truncated expansions can dip below zero: J is clipped at 0."""
    psi = bilinear(tables.multiple, safe_sqrt(h / (medium.R_a - medium.R_p)), _sun_coordinate(medium, mu_s))
    # x = sinθ cosφ of the view direction, from ν = d·s = μ_v μ_s + sinθ_v sinθ_s cosφ.
    x = _safe_div(nu - mu_view * mu_s, safe_sqrt(1.0 - mu_s * mu_s))
    basis = harmonics(mu_view, jnp.clip(x, -1.0, 1.0))  # (6,)
    rayleigh = jnp.asarray([RAYLEIGH_MOMENTS[degree] for degree, _ in HARMONICS], h.dtype) * basis
    lam = tables.mie_moments
    mie = jnp.stack([lam[0], lam[1], lam[1], lam[2], lam[2], lam[2]]) * basis
    source = medium.beta_R * rho[0] * (rayleigh @ psi) + medium.beta_M * rho[1] * (mie @ psi)
    return jnp.maximum(source, 0.0)


def _sun_transmittance(tables_T, medium, q, b_sun):
    """Transmittance to the sun from a point (``q = r² − R_p²``, ``b_sun = x·s``): the
    table's, or 0 in the planet's shadow."""
    lit = _sunlit(q, b_sun)
    tau = optical_depth_lookup(tables_T, medium, q, b_sun)
    return jnp.where(lit, jnp.exp(-tau), 0.0)


def _direction_rule(medium, q, r, sizes: TableSizes, hemisphere: bool = False):
    """Zenith cosines and solid-angle weights of the product rule at a point: Gauss–Legendre
    below and above the horizon cosine, times ``sizes.azimuths`` equal azimuths on [0, π].
    With ``hemisphere`` (static), only the upper hemisphere μ ∈ [0, 1], by
    ``sizes.sky_directions`` nodes: the sky seen from the ground."""
    if hemisphere:
        intervals = ((sizes.sky_directions, 0.0, 1.0),)
    else:
        mu_horizon = -safe_sqrt(q) / r  # cos of the horizon's zenith angle: −sqrt(1 − (R_p/r)²)
        intervals = ((sizes.ground_directions, -1.0, mu_horizon), (sizes.sky_directions, mu_horizon, 1.0))
    pieces = []
    for n, lo, hi in intervals:
        x, w = (jnp.asarray(a, r.dtype) for a in gauss_legendre(n))
        half = 0.5 * (hi - lo)
        pieces.append((lo + half * (1.0 + x), half * w))
    mus = jnp.concatenate([p[0] for p in pieces])
    weights = jnp.concatenate([p[1] for p in pieces]) * (2.0 * math.pi / sizes.azimuths)  # 2 × π/n: both halves
    phis = (jnp.arange(sizes.azimuths, dtype=r.dtype) + 0.5) * (math.pi / sizes.azimuths)
    return mus, weights, phis


def _march(medium, q, r, mu, cos_sun_direction, b_sun0, steps, sample, init):
    """Integrate ``sample(t, h, q, b_sun, transmittance, σ_s, densities)`` times dt along the ray from a
    point (``q = r² − R_p²``) with zenith cosine ``mu`` to the ground or the top of the
    atmosphere, in ``steps`` midpoint cells of u, t = t₁u². Returns the integral and, for a
    ray that ends on the ground, (ground hit, transmittance to it, z·s there)."""
    R_p, R_a = medium.R_p, medium.R_a
    b = r * mu
    # Both roots are ahead when the line meets the planet heading down; from a point on the
    # surface (q = 0) the near one is 0: the ground is right there.
    hit_ground, t_ground, _ = ray_sphere(b, q)
    hit_ground = hit_ground & (b < 0)
    t_ground = jnp.maximum(t_ground, 0.0)
    _, _, t_top = ray_sphere(b, q - (R_a - R_p) * (R_a + R_p))
    t_end = jnp.maximum(jnp.where(hit_ground, t_ground, t_top), 0.0)

    def cell(k, carry):
        tau, total = carry
        u = (k + 0.5) / steps
        t, dt = t_end * u * u, t_end * 2.0 * u / steps
        q_t = q + t * (2.0 * b + t)
        h = _height(q_t, R_p)
        rho = medium.densities(h)
        sigma_t = medium.optical_depth(*rho)
        sigma_s = medium.scattering(rho[0], rho[1])
        b_sun = b_sun0 + t * cos_sun_direction
        transmittance = jnp.exp(-(tau + 0.5 * dt * sigma_t))
        return tau + dt * sigma_t, jax.tree.map(lambda a, v: a + v * dt, total,
                                                 sample(t, h, q_t, b_sun, transmittance, sigma_s, rho))

    tau, total = jax.lax.fori_loop(0, steps, cell, (jnp.zeros_like(medium.beta_R), init), unroll=min(steps, 2))
    return total, hit_ground, jnp.exp(-tau), b_sun0 + t_end * cos_sun_direction


def _multiple_texel(medium, tables_T, albedo, h, mu_s, sizes: TableSizes):
    """The moments Ψ_lm (6, 3) at height h with the sun at zenith cosine mu_s (the module
    docstring): the second order's incoming light on :data:`HARMONICS`, over 1 − f_ms."""
    R_p = medium.R_p
    r = R_p + h
    q = h * (2.0 * R_p + h)
    sin_s = safe_sqrt(1.0 - mu_s * mu_s)
    mus, weights, phis = _direction_rule(medium, q, r, sizes)
    p_u = 1.0 / (4.0 * math.pi)

    def one_direction(mu, phi):
        x = safe_sqrt(1.0 - mu * mu) * jnp.cos(phi)
        cos_sun_direction = sin_s * x + mu_s * mu  # ω·s
        nu = jnp.clip(cos_sun_direction, -1.0, 1.0)
        F_R, F_M = phase_function(nu, 0.0) / (4.0 * math.pi), medium.mie_phase(nu) / (4.0 * math.pi)

        def sample(t, h_t, q_t, b_sun, transmittance, sigma_s, rho):
            sun = _sun_transmittance(tables_T, medium, q_t, b_sun)
            first = (medium.beta_R * rho[0] * F_R + medium.beta_M * rho[1] * F_M) * sun
            return transmittance * first, transmittance * sigma_s

        zero3 = jnp.zeros_like(medium.beta_R)
        (second, f), hit_ground, T_ground, b_sun_ground = _march(
            medium, q, r, mu, cos_sun_direction, r * mu_s, sizes.steps, sample, (zero3, zero3))
        cos_ground = jnp.clip(b_sun_ground / R_p, 0.0, 1.0)
        ground = albedo / math.pi * cos_ground * _sun_transmittance(tables_T, medium, jnp.zeros_like(q), b_sun_ground)
        second = second + jnp.where(hit_ground, T_ground * ground, 0.0)
        # Unit isotropic light everywhere gives the ground an irradiance π, which it
        # reflects as radiance a: the ground's share of the light scattered back to x.
        f = f + jnp.where(hit_ground, T_ground * albedo, 0.0)
        return harmonics(mu, x)[:, None] * second, f

    moments, f = jax.vmap(lambda mu: jax.vmap(lambda phi: one_direction(mu, phi))(phis))(mus)
    moments = jnp.einsum("m,mplc->lc", weights, moments)
    f_ms = p_u * jnp.einsum("m,mpc->c", weights, f)
    # f_ms < 1 (scattering never exceeds extinction); the floor keeps an opaque,
    # non-absorbing atmosphere finite, where the series itself diverges.
    return moments / jnp.maximum(1.0 - f_ms, 1e-3)


def _lowest_sun(medium):
    """The table's smallest sun zenith cosine: twice the depression of the horizon seen from
    the top of the atmosphere, −2·sqrt(1 − (R_p/R_a)²) (−0.27 for Earth), at least −1. With
    the sun lower still, all the air within sight of a point is in the planet's shadow."""
    return jnp.maximum(-2.0 * jnp.sqrt((medium.R_a - medium.R_p) * (medium.R_a + medium.R_p)) / medium.R_a, -1.0)


def _sun_coordinate(medium, mu_s):
    """x_μs = sqrt((μ_s − μ_min)/(1 − μ_min)): texels crowd about the terminator, where the
    light of higher orders falls from day to night."""
    lowest = _lowest_sun(medium)
    return safe_sqrt((mu_s - lowest) / (1.0 - lowest))


def _table_suns(medium, n):
    """The sun zenith cosines of the table's columns (the inverse of :func:`_sun_coordinate`)."""
    lowest = _lowest_sun(medium)
    return lowest + (1.0 - lowest) * jnp.linspace(0.0, 1.0, n, dtype=medium.R_p.dtype) ** 2


def _irradiance_texel(medium, tables, mu_s, sizes: TableSizes):
    """The sky's irradiance (3,) of the ground with the sun at zenith cosine mu_s."""
    q, r = jnp.zeros_like(mu_s), medium.R_p + jnp.zeros_like(mu_s)
    sin_s = safe_sqrt(1.0 - mu_s * mu_s)
    mus, weights, phis = _direction_rule(medium, q, r, sizes, hemisphere=True)

    def one_direction(mu, phi):
        cos_sun_direction = sin_s * safe_sqrt(1.0 - mu * mu) * jnp.cos(phi) + mu_s * mu
        nu = jnp.clip(cos_sun_direction, -1.0, 1.0)
        F_R, F_M = phase_function(nu, 0.0) / (4.0 * math.pi), medium.mie_phase(nu) / (4.0 * math.pi)

        def sample(t, h_t, q_t, b_sun, transmittance, sigma_s, rho):
            single = (medium.beta_R * rho[0] * F_R + medium.beta_M * rho[1] * F_M) * _sun_transmittance(
                tables.transmittance, medium, q_t, b_sun)
            r_t = jnp.sqrt(medium.R_p ** 2 + q_t)
            mu_t = (r * mu + t) / r_t  # the direction's zenith cosine at the sample
            multiple = multiple_source(tables, medium, rho, h_t, mu_t, b_sun / r_t, nu)
            return transmittance * (single + multiple)

        radiance, *_ = _march(medium, q, r, mu, cos_sun_direction, r * mu_s, sizes.steps, sample,
                              jnp.zeros_like(medium.beta_R))
        return radiance * mu

    per_mu = jax.vmap(lambda mu: jax.vmap(lambda phi: one_direction(mu, phi))(phis))(mus)
    return jnp.einsum("m,mpc->c", weights, per_mu)


def scattering_tables(medium, sizes: TableSizes = DEFAULT_TABLE_SIZES) -> ScatteringTables:
    """Build the tables of the atmosphere ``medium`` (:class:`atmos._integrator.Medium`;
    differentiable with respect to every parameter)."""
    tables_T = transmittance_table(medium, sizes.transmittance)
    n_h, n_mus = sizes.multiple
    dtype = medium.R_p.dtype
    heights = (medium.R_a - medium.R_p) * jnp.linspace(0.0, 1.0, n_h, dtype=dtype) ** 2
    mu_s = _table_suns(medium, n_mus)
    albedo = medium["surface_albedo"]
    table_ms = jax.vmap(lambda h: jax.vmap(lambda m: _multiple_texel(medium, tables_T, albedo, h, m, sizes))(mu_s))(
        heights)
    channels = medium.beta_R.shape
    tables = ScatteringTables(tables_T, table_ms, jnp.zeros((n_mus, *channels), dtype), mie_moments(medium, dtype))
    irradiance = jax.vmap(lambda m: _irradiance_texel(medium, tables, m, sizes))(mu_s)
    return ScatteringTables(tables_T, table_ms, irradiance, tables.mie_moments)


def multiple_scattering_view(medium, tables: ScatteringTables, geometry, length, hit_planet, view_steps):
    """Radiance (3,) of every order above the first along one view ray (module docstring);
    the ground's share where ``medium.physics.lit_ground``."""
    b0, q0, b_sun0, mu, hit_atmosphere = geometry
    R_p = medium.R_p
    ds = length / view_steps

    def cell(i, carry):
        tau, total = carry
        t = (i + 0.5) * ds
        q = q0 + t * (2.0 * b0 + t)
        h = _height(q, R_p)
        rho = medium.densities(h)
        sigma_t = medium.optical_depth(*rho)
        r = jnp.sqrt(R_p * R_p + jnp.maximum(q, 0.0))
        # The view direction's zenith cosine and the sun's, at the sample: x·d / r, x·s / r.
        source = multiple_source(tables, medium, rho, h, (b0 + t) / r, (b_sun0 + t * mu) / r, mu)
        transmittance = jnp.exp(-(tau + 0.5 * ds * sigma_t))
        return tau + ds * sigma_t, total + transmittance * source * ds

    zero3 = jnp.zeros_like(medium.beta_R)
    tau, total = jax.lax.fori_loop(0, view_steps, cell, (zero3, zero3), unroll=min(view_steps, 2))
    radiance = jnp.where(hit_atmosphere, total, 0.0)
    if medium.physics.lit_ground:
        q_end = q0 + length * (2.0 * b0 + length)
        cos_sun = jnp.clip((b_sun0 + length * mu) / jnp.sqrt(R_p * R_p + jnp.maximum(q_end, 0.0)), -1.0, 1.0)
        sky = bilinear(tables.irradiance[:, None], _sun_coordinate(medium, cos_sun), 0.0)
        ground = medium["surface_albedo"] / math.pi * sky * jnp.exp(-tau)
        radiance = radiance + jnp.where(hit_planet, ground, 0.0)
    return medium["sun_intensity"] * radiance
