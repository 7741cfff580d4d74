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
:math:`1 + \cos^2` and Mie's forward peak). The table keeps instead its moments on the real
spherical harmonics of degree ≤ :attr:`TableSizes.degree` that are even about the plane of
the zenith and the sun (:func:`harmonic_indices`; 28 at degree 6),
:math:`L_{lm} = \oint L_1 Y_{lm}\,d\omega`, so that by Funk–Hecke the light scattered towards
any direction :math:`\omega` is
:math:`J(\omega) = \sum_c \sigma_c \sum_{lm} \lambda^c_l L_{lm} Y_{lm}(\omega)`,
:math:`\lambda_l = 2\pi\int p(t) P_l(t)\,dt` (Rayleigh 1, 0, 1/10, then 0). Degree 6 rather
than 2: :math:`L_1` peaks about the sun (the aureole of single scattering) and a Mie phase
with g ≥ 0.6 scatters it on forwards (λ_l ≈ g^l), so at degree 2 the second order came out
too dark near the sun, too bright 40–70° from it and clipped to 0 behind it in a thick haze;
and in the planet's shadow :math:`L_1` comes from a narrow band of sunlit air near the
horizon, which at degree 4 a dusty Mars-like atmosphere's g = 0.6 scattered towards a
camera in space 50–90% too dimly
(``benchmarks/multiple_scattering_tables.py`` measures the degrees and orders).

**Orders above the second.** Order n + 1's incoming light is order n's scattered once more:
:math:`L_{n+1}(x, \omega) = \int_0^{t_1} T\,J_n(y, \omega)\,dt + T(x, z)\,\tfrac{a}{\pi}E_n(z)`,
:math:`J_n` from order n's moments by the same Funk–Hecke sum and :math:`E_n` the ground's
irradiance by order n's sky (:func:`_next_order_texel`, :func:`_irradiance_texel`). The orders
3 … :attr:`TableSizes.orders` + 1 are computed one by one this way, on the coarser grid and
lower degree of :class:`HigherOrders` (their light is smooth; the third is scattered from the
second's light resampled onto that grid and degree), and the last one stands for
all above it through Hillaire's series: with :math:`f_{ms}(x) = \oint \tfrac{1}{4\pi}\big[\int_0^{t_1}
T\sigma_s\,dt + T(x, z)\,a\big]\,d\omega` the fraction of uniform isotropic light at :math:`x`
that comes back to it after one more scattering (in the air or, here added, on the ground),
every order above is assumed to share the last one's distribution, so
:math:`\Psi = L_1 + \dots + L_{N-1} + L_N/(1 - f_{ms})`. With ``orders = 1`` (the real-time
shaders' :data:`REALTIME_TABLE_SIZES`) that is Hillaire's :math:`\Psi = L_1/(1 - f_{ms})`, whose
assumption — every order distributed like the second — left a dusty Mars-like ground 8.8%
off at the median and an optically thick haze 58% (the sweep's first row).

The table holds :math:`\Psi_{lm}` on :math:`x_h = \sqrt{h/(R_a - R_p)}` (rows denser near
the ground, where Mie air lives) × :math:`x_\mu = \sqrt{(\mu_s - \mu_{min})/(1 - \mu_{min})}`
(columns denser about the terminator; below :math:`\mu_{min} = -2\sqrt{1 - (R_p/R_a)^2}` all
air in sight is in the planet's shadow). Directions are a product rule: Gauss–Legendre in the
zenith cosine, split at the local horizon (the ground below it, the sky above: the integrand
jumps there) × equal azimuths over a half turn (the field is mirror-symmetric). Along each
direction :attr:`TableSizes.steps` cells in :math:`u`, :math:`t = t_1 u^2`, crowd the
samples near :math:`x`, where the transmittance falls, each weighted by its mean
transmittance (:func:`cell_transmittance`: exact for a cell of constant extinction however
thick); the sun transmittance comes from :mod:`._transmittance`'s table.

The ground's irradiance by the sky, :math:`E(\mu_s) = \int_{\mu > 0} L_{sky}(\omega)\,\mu\,d\omega`
at :math:`h = 0`, integrates single scattering with the true phase functions plus :math:`J`
over the upper hemisphere; it lights the ground with :math:`\tfrac{a}{\pi}E`.

**Lookup.** Along a view ray, each of ``view_steps`` equal cells adds
:math:`I_s\,\bar T\,J(y, d)\,\Delta t` (:func:`multiple_source`, :math:`\bar T` the cell's
mean transmittance from the camera), and a ray that ends on the ground adds :math:`T(o, z)\,\tfrac{a}{\pi}\,I_s\,E(\mu_{s,z})`.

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


class HigherOrders(NamedTuple):
    """Resolutions of the orders ≥ 3 (static): their light is smoother than the second's in
    direction and in height, so it is computed on fewer texels, directions and cells, at a lower
    degree. The sun columns stay as dense as the second's: below the horizon the light of these
    orders falls by orders of magnitude between columns (16 columns left a dusty planet's
    terminator 30% off; ``benchmarks/multiple_scattering_tables.py``)."""

    texels: tuple[int, int] = (12, 32)  # (height, sun zenith cosine)
    #: Degree 4, not 2: in a dusty or hazy atmosphere these orders are a third to half of the
    #: light, and at degree 2 their shape (brighter towards the horizon) left a dusty planet
    #: seen from space 3% off at the median.
    degree: int = 4
    ground_directions: int = 4
    sky_directions: int = 6
    azimuths: int = 4
    steps: int = 8
    #: The third order is scattered from the second order's light resampled onto this grid
    #: at this degree (its lookups cost a fraction of those at the second's degree, at the same
    #: accuracy: ``benchmarks/multiple_scattering_tables.py``), not from the second order's own table.
    resampled_second: bool = True


class TableSizes(NamedTuple):
    """Resolutions of the multiple-scattering precomputation (static)."""

    transmittance: tuple[int, int] = TRANSMITTANCE_SIZE
    multiple: tuple[int, int] = (24, 32)  # (height, sun zenith cosine)
    ground_directions: int = 6  # zenith-cosine nodes below the horizon
    sky_directions: int = 8  # zenith-cosine nodes above it
    azimuths: int = 6  # over a half turn
    steps: int = 8  # cells along each direction
    #: The highest spherical-harmonic degree kept of the second order's light: 6, as a Mie phase
    #: of g ≥ 0.6 scattering a narrow band of sunlit air into the planet's shadow needs
    #: (λ_l ≈ g^l; at degree 4 the second order there came out 50–90% low).
    degree: int = 6
    orders: int = 4  # orders ≥ 2 computed one by one (1: the second alone); Hillaire's series covers the rest
    higher: HigherOrders = HigherOrders()  # the resolutions of the orders ≥ 3

    def of_higher_orders(self) -> TableSizes:
        """These sizes with :attr:`higher`'s in place of the second order's (their degree at most
        the second's: the third order is scattered from the second's moments)."""
        h = self.higher
        return self._replace(multiple=h.texels, degree=min(h.degree, self.degree), ground_directions=h.ground_directions,
                             sky_directions=h.sky_directions, azimuths=h.azimuths, steps=h.steps)


#: ``scattering="multiple"``'s tables (chosen by ``benchmarks/multiple_scattering_tables.py``).
DEFAULT_TABLE_SIZES = TableSizes()
#: The real-time shaders' tables (:mod:`atmos._glsl`): degree 2 (six moments a texel) and the
#: second order alone under Hillaire's series, on fewer directions — one GLSL pass each.
REALTIME_TABLE_SIZES = TableSizes(multiple=(32, 32), ground_directions=4, sky_directions=6, azimuths=4, steps=12, degree=2,
                                  orders=1)


class ScatteringTables(eqx.Module):
    r"""The tables of one atmosphere, per unit sun irradiance (a pytree of arrays).

    Attributes
    ----------
    transmittance
        (n_r, n_μ, 3) optical depth to the top of the atmosphere (:mod:`._transmittance`).
    multiple
        (n_h, n_μs, n_Y, 3) the moments :math:`\Psi_{lm}` of the light of orders ≥ 2 arriving at
        a point, on the real spherical harmonics :func:`harmonic_indices` of degree ≤
        :attr:`TableSizes.degree` in the point's frame (radiance per unit sun irradiance).
    irradiance
        (n_μs, 3) the sky's irradiance of the ground per unit sun irradiance.
    mie_moments
        (degree + 1,) :math:`\lambda_l = 2\pi\int_{-1}^{1} p_M(t) P_l(t)\,dt` of the Mie phase.
    """

    transmittance: Float[Array, "n_r n_mu 3"]
    multiple: Float[Array, "n_h n_mus n_Y 3"]
    irradiance: Float[Array, "n_mus 3"]
    mie_moments: Float[Array, " degree_plus_1"]


class _SecondOrder(ScatteringTables):
    """The second order's tables (its light alone, and the ground's irradiance by the sky's
    single scattering) with f_ms (n_h, n_μs, 3), from which the higher orders are built."""

    f_ms: Float[Array, "n_h n_mus 3"]


def harmonic_indices(degree: int) -> tuple[tuple[int, int], ...]:
    """The real spherical harmonics (l, m) of degree l ≤ ``degree`` that are even in the
    azimuth from the sun, m = 0 … l: (degree + 1)(degree + 2)/2 of them."""
    return tuple((ell, m) for ell in range(degree + 1) for m in range(ell + 1))


#: The real-time tables' harmonics (degree 2), each even in the azimuth from the sun: in a
#: frame with z up and x towards the sun's azimuth, Y₀₀ = 1/√(4π), Y₁₀ ∝ z, Y₁₁ ∝ x,
#: Y₂₀ ∝ 3z² − 1, Y₂₁ ∝ xz, Y₂₂ ∝ x² − y².
HARMONICS = harmonic_indices(2)
#: Funk–Hecke factors λ_l of the Rayleigh phase 3(1 + t²)/16π: 1, 0, 1/10 (0 beyond).
RAYLEIGH_MOMENTS = (1.0, 0.0, 0.1)
_PHASE_NODES = 128


def harmonics(z, x, degree: int = 2):
    r"""The real spherical harmonics :func:`harmonic_indices` of a unit direction with
    up-component ``z`` and component ``x`` towards the sun's azimuth (``x² + y² = 1 − z²``),
    stacked on the first axis: :math:`Y_{lm} = N_{lm}\,Q_{lm}(z)\,\mathrm{Re}(x + iy)^m`, with
    :math:`\sin^m\theta\,Q_{lm}(z)` the associated Legendre function (its recurrence in l)
    and :math:`\mathrm{Re}(x + iy)^m = \sin^m\theta\cos m\varphi`, a polynomial in x and y²
    (so no azimuth, and no sign of y, is needed).

    Examples
    --------
    Orthonormal on the sphere (Gauss–Legendre in z × equal azimuths):

    >>> import numpy as np
    >>> z, w = np.polynomial.legendre.leggauss(12)
    >>> phi = (np.arange(24) + 0.5) * np.pi / 24
    >>> Z, P = np.meshgrid(z, phi, indexing="ij")
    >>> Y = np.asarray(harmonics(Z, np.sqrt(1 - Z**2) * np.cos(P), 4))
    >>> gram = np.einsum("aij,bij,i->ab", Y, Y, w) * 2 * np.pi / 24
    >>> Y.shape[0], bool(np.abs(gram - np.eye(15)).max() < 1e-5)
    (15, True)
    """
    y2 = jnp.maximum(1.0 - z * z - x * x, 0.0)
    # Re and Im/y of (x + iy)^m: (x + iy)^{m+1} = x A − y² B + iy (A + x B).
    re, im = [jnp.ones_like(z)], [jnp.zeros_like(z)]
    for m in range(degree):
        re.append(x * re[m] - y2 * im[m])
        im.append(re[m] + x * im[m])
    q = {}
    for m in range(degree + 1):
        q[m, m] = float(math.prod(range(1, 2 * m, 2))) + 0.0 * z  # (2m − 1)!!
        if m < degree:
            q[m + 1, m] = (2 * m + 1) * z * q[m, m]
        for ell in range(m + 2, degree + 1):
            q[ell, m] = ((2 * ell - 1) * z * q[ell - 1, m] - (ell + m - 1) * q[ell - 2, m]) / (ell - m)
    rows = []
    for ell, m in harmonic_indices(degree):
        norm = math.sqrt((2 * ell + 1) / (4.0 * math.pi) * math.factorial(ell - m) / math.factorial(ell + m))
        rows.append((norm * (math.sqrt(2.0) if m else 1.0)) * q[ell, m] * re[m])
    return jnp.stack(rows)


def mie_moments(medium, dtype, degree: int = 2):
    """λ_l, l = 0 … ``degree``, of the medium's Mie phase function (one lobe or two;
    Gauss–Legendre in the cosine)."""
    t, w = (jnp.asarray(a, dtype) for a in gauss_legendre(_PHASE_NODES))
    p = medium.mie_phase(t) / (4.0 * math.pi)
    legendre = [jnp.ones_like(t), t]
    for ell in range(1, degree):  # Bonnet's recurrence
        legendre.append(((2 * ell + 1) * t * legendre[ell] - ell * legendre[ell - 1]) / (ell + 1))
    return 2.0 * math.pi * jnp.stack(legendre[:degree + 1]) @ (w * p)


def multiple_source(tables, medium, rho, h, mu_view, mu_s, nu):
    """In-scattered light of orders ≥ 2, J = Σ_c σ_c Σ_lm λ_l^c Ψ_lm Y_lm(ω) (3,) per unit sun
    irradiance, at height ``h`` with densities ``rho``, towards a view direction with zenith
    cosine ``mu_view`` and cosine ``nu`` to the sun, the sun at zenith cosine ``mu_s``.
    Truncated expansions can dip below zero: J is clipped at 0."""
    psi = bilinear(tables.multiple, safe_sqrt(h / (medium.R_a - medium.R_p)), _sun_coordinate(medium, mu_s))
    # x = sinθ cosφ of the view direction, from ν = d·s = μ_v μ_s + sinθ_v sinθ_s cosφ.
    x = _safe_div(nu - mu_view * mu_s, safe_sqrt(1.0 - mu_s * mu_s))
    lam = tables.mie_moments
    indices = harmonic_indices(lam.shape[0] - 1)  # the degree is the moments' (static) length
    basis = harmonics(mu_view, jnp.clip(x, -1.0, 1.0), lam.shape[0] - 1)  # (n_Y,)
    rayleigh = jnp.asarray([RAYLEIGH_MOMENTS[ell] if ell < 3 else 0.0 for ell, _ in indices], h.dtype) * basis
    mie = jnp.stack([lam[ell] for ell, _ in indices]) * basis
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


def cell_transmittance(tau, sigma_t, dt):
    r"""The mean transmittance over a cell of length ``dt`` whose extinction ``sigma_t`` is
    constant, entered at optical depth ``tau``: :math:`e^{-\tau}(1 - e^{-x})/x`, x = σ dt.

    A source that is constant over the cell then integrates exactly, however thick the cell:
    the midpoint value :math:`e^{-\tau - x/2}` undercounts a cell of optical thickness x
    by :math:`\sinh(x/2)/(x/2)` — 4% at x = 1, 2.4× at x = 5, which near-horizontal
    directions in a low, thick haze reach (the "energy-conserving" integration of
    Hillaire 2015). Below x = 0.02 a cubic series (error < x⁴/120) replaces the quotient,
    whose float32 rounding it beats there and which it keeps finite at x = 0; the GLSL's
    ``cell_transmittance`` is the same rule.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> round(float(cell_transmittance(0.0, jnp.asarray(5.0), 1.0)), 6), float(cell_transmittance(0.0, jnp.asarray(0.0), 1.0))
    (0.198652, 1.0)
    """
    x = sigma_t * dt
    small = x < 0.02
    x_safe = jnp.where(small, 1.0, x)  # the "double where": no 0/0 in either branch or its derivative
    mean = jnp.where(small, 1.0 - x * (0.5 - x * (1.0 / 6.0 - x / 24.0)), -jnp.expm1(-x_safe) / x_safe)
    return jnp.exp(-tau) * mean


def _march(medium, q, r, mu, cos_sun_direction, b_sun0, steps, sample, init):
    """Integrate ``sample(t, h, q, b_sun, transmittance, σ_s, densities)`` times dt along the ray from a
    point (``q = r² − R_p²``) with zenith cosine ``mu`` to the ground or the top of the
    atmosphere, in ``steps`` cells of u, t = t₁u², each cell's transmittance its mean
    (:func:`cell_transmittance`). Returns the integral and, for a ray that ends on the
    ground, (ground hit, transmittance to it, z·s there)."""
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
        transmittance = cell_transmittance(tau, sigma_t, dt)
        return tau + dt * sigma_t, jax.tree.map(lambda a, v: a + v * dt, total,
                                                 sample(t, h, q_t, b_sun, transmittance, sigma_s, rho))

    tau, total = jax.lax.fori_loop(0, steps, cell, (jnp.zeros_like(medium.beta_R), init), unroll=1)
    return total, hit_ground, jnp.exp(-tau), b_sun0 + t_end * cos_sun_direction


def _direction_grid(medium, h, mu_s, sizes: TableSizes, one_direction):
    """Sum ``one_direction(q, r, μ, x, ω·s, ν)`` (a pytree; q = r² − R_p² of the point, μ and
    x = sinθ cosφ the direction's zenith cosine and component towards the sun's azimuth, ν
    the cosine ω·s clipped to [−1, 1]) over the product rule at height h with the sun at
    zenith cosine mu_s, by the rule's solid-angle weights."""
    R_p = medium.R_p
    r = R_p + h
    q = h * (2.0 * R_p + h)
    sin_s = safe_sqrt(1.0 - mu_s * mu_s)
    mus, weights, phis = _direction_rule(medium, q, r, sizes)

    def at(mu, phi):
        x = safe_sqrt(1.0 - mu * mu) * jnp.cos(phi)
        cos_sun_direction = sin_s * x + mu_s * mu  # ω·s
        return one_direction(q, r, mu, x, cos_sun_direction, jnp.clip(cos_sun_direction, -1.0, 1.0))

    values = jax.vmap(lambda mu: jax.vmap(lambda phi: at(mu, phi))(phis))(mus)
    return jax.tree.map(lambda v: jnp.einsum("m,mp...->...", weights, v), values)


def _second_order_texel(medium, tables_T, albedo, h, mu_s, sizes: TableSizes):
    """The moments (n_Y, 3) of the light of the first order (single scattering with the true
    phase functions, and the sunlit ground) arriving at height h with the sun at zenith
    cosine mu_s, and f_ms (3,) there (the module docstring)."""
    R_p = medium.R_p

    def one_direction(q, r, mu, x, cos_sun_direction, nu):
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
        return harmonics(mu, x, sizes.degree)[:, None] * second, f

    moments, f = _direction_grid(medium, h, mu_s, sizes, one_direction)
    return moments, f / (4.0 * math.pi)


def _next_order_texel(medium, previous: ScatteringTables, albedo, h, mu_s, sizes: TableSizes):
    """The moments (n_Y, 3) of the light of order n + 1 arriving at height h with the sun at
    zenith cosine mu_s, from ``previous``, whose ``multiple`` holds order n's incoming light
    and ``irradiance`` the ground's irradiance by it: :math:`J_n` (:func:`multiple_source`)
    marched along every direction, plus the ground it lights where a direction ends on it."""
    R_p = medium.R_p

    def one_direction(q, r, mu, x, cos_sun_direction, nu):
        def sample(t, h_t, q_t, b_sun, transmittance, sigma_s, rho):
            r_t = jnp.sqrt(R_p * R_p + q_t)
            # The direction's and the sun's zenith cosines at the sample, x·ω / r, x·s / r.
            return transmittance * multiple_source(previous, medium, rho, h_t, (r * mu + t) / r_t, b_sun / r_t, nu)

        light, hit_ground, T_ground, b_sun_ground = _march(
            medium, q, r, mu, cos_sun_direction, r * mu_s, sizes.steps, sample, jnp.zeros_like(medium.beta_R))
        sky = bilinear(previous.irradiance[:, None], _sun_coordinate(medium, jnp.clip(b_sun_ground / R_p, -1.0, 1.0)),
                       0.0)
        light = light + jnp.where(hit_ground, T_ground * albedo / math.pi * sky, 0.0)
        return harmonics(mu, x, sizes.degree)[:, None] * light

    return _direction_grid(medium, h, mu_s, sizes, one_direction)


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


def _irradiance_texel(medium, tables, mu_s, sizes: TableSizes, single: bool = True, multiple: bool = True):
    """The sky's irradiance (3,) of the ground with the sun at zenith cosine mu_s: its
    single scattering (``single``, static) and the light :math:`J` of ``tables.multiple``
    scattered once more (``multiple``, static; without it the table is not read)."""
    q, r = jnp.zeros_like(mu_s), medium.R_p + jnp.zeros_like(mu_s)
    sin_s = safe_sqrt(1.0 - mu_s * mu_s)
    mus, weights, phis = _direction_rule(medium, q, r, sizes, hemisphere=True)

    def one_direction(mu, phi):
        cos_sun_direction = sin_s * safe_sqrt(1.0 - mu * mu) * jnp.cos(phi) + mu_s * mu
        nu = jnp.clip(cos_sun_direction, -1.0, 1.0)
        F_R, F_M = phase_function(nu, 0.0) / (4.0 * math.pi), medium.mie_phase(nu) / (4.0 * math.pi)

        def sample(t, h_t, q_t, b_sun, transmittance, sigma_s, rho):
            r_t = jnp.sqrt(medium.R_p ** 2 + q_t)
            mu_t = (r * mu + t) / r_t  # the direction's zenith cosine at the sample
            if multiple:
                scattered = multiple_source(tables, medium, rho, h_t, mu_t, b_sun / r_t, nu)
            if not single:
                return transmittance * scattered
            first = (medium.beta_R * rho[0] * F_R + medium.beta_M * rho[1] * F_M) * _sun_transmittance(
                tables.transmittance, medium, q_t, b_sun)
            return transmittance * (first + scattered if multiple else first)

        radiance, *_ = _march(medium, q, r, mu, cos_sun_direction, r * mu_s, sizes.steps, sample,
                              jnp.zeros_like(medium.beta_R))
        return radiance * mu

    per_mu = jax.vmap(lambda mu: jax.vmap(lambda phi: one_direction(mu, phi))(phis))(mus)
    return jnp.einsum("m,mpc->c", weights, per_mu)


def _grid(medium, texels: tuple[int, int]):
    """The heights and sun zenith cosines of a table's rows and columns."""
    dtype = medium.R_p.dtype
    heights = (medium.R_a - medium.R_p) * jnp.linspace(0.0, 1.0, texels[0], dtype=dtype) ** 2
    return heights, _table_suns(medium, texels[1])


def _over_texels(texel, heights, mu_s):
    """``texel(h, μ_s)`` (a pytree) at every row height and column sun of a table."""
    return jax.vmap(lambda h: jax.vmap(lambda m: texel(h, m))(mu_s))(heights)


def _with_the_orders_above(moments, f_ms):
    """The last computed order's moments standing for it and every order above (Hillaire's
    series, 1/(1 − f_ms)). f_ms < 1 (scattering never exceeds extinction); the floor keeps an
    opaque, non-absorbing atmosphere finite, where the series itself diverges."""
    return moments / jnp.maximum(1.0 - f_ms[:, :, None, :], 1e-3)


def _resample(table, texels: tuple[int, int]):
    """``table`` (n_h, n_μs, …) interpolated onto another grid of :func:`_grid`: bilinear in
    (x_h, x_μs), in which both grids are equally spaced (so no square root, whose derivative
    at the ground's x_h = 0 would be infinite, is taken)."""
    x_h, x_mu = (jnp.linspace(0.0, 1.0, n, dtype=table.dtype) for n in texels)
    return _over_texels(lambda a, b: bilinear(table, a, b), x_h, x_mu)


def _higher_orders(medium, tables_T, second, sizes: TableSizes, lam):
    """The incoming light of orders 3 … ``sizes.orders`` + 1 on :attr:`TableSizes.higher`'s
    grid, the last over 1 − f_ms, summed (n_h', n_μs', n_Y', 3): each order from the one before
    (:func:`_next_order_texel`), the first from ``second`` (the second order's tables, whose
    irradiance is the sky's single scattering)."""
    higher = sizes.of_higher_orders()
    heights, mu_s = _grid(medium, higher.multiple)
    albedo = medium["surface_albedo"]
    lam_higher = lam[:higher.degree + 1]
    no_irradiance = jnp.zeros((higher.multiple[1], *medium.beta_R.shape), medium.R_p.dtype)

    def order_after(previous):
        moments = _over_texels(lambda h, m: _next_order_texel(medium, previous, albedo, h, m, higher), heights, mu_s)
        light = ScatteringTables(tables_T, moments, no_irradiance, lam_higher)
        irradiance = jax.vmap(lambda m: _irradiance_texel(medium, light, m, higher, single=False))(mu_s)
        return moments, irradiance

    def one_order_more(carry, order):
        moments, irradiance, total = carry
        following = order_after(ScatteringTables(tables_T, moments, irradiance, lam_higher))
        # The carry enters as the second order's light, which is not the higher orders'.
        return (*following, total + jnp.where(order > 0, moments, 0.0)), None

    if sizes.higher.resampled_second:
        # The second order's light and its irradiance of the ground on this grid and degree
        # enter the scan over orders 3 … N, so that the order step is compiled once.
        moments = _resample(second.multiple[:, :, :len(harmonic_indices(higher.degree))], higher.multiple)
        irradiance = _resample(second.irradiance[:, None], (higher.multiple[1], 1))[:, 0]
        carry, orders = (moments, irradiance), jnp.arange(sizes.orders - 1)
    else:
        carry, orders = order_after(second), jnp.arange(1, sizes.orders)
    (last, _, total), _ = jax.lax.scan(one_order_more, (*carry, jnp.zeros_like(carry[0])), orders)
    return total + _with_the_orders_above(last, _resample(second.f_ms, higher.multiple))


def scattering_tables(medium, sizes: TableSizes = DEFAULT_TABLE_SIZES, part: str = "all") -> ScatteringTables:
    """Build the tables of the atmosphere ``medium`` (:class:`atmos._integrator.Medium`;
    differentiable with respect to every parameter): the second order's incoming light, and
    with ``sizes.orders`` > 1 the orders above it one by one on a coarser grid
    (:func:`_higher_orders`), the last over 1 − f_ms for all those above.

    ``part`` (static) keeps some orders only, to compare them order by order with
    :mod:`atmos.reference` (``benchmarks/multiple_scattering_tables.py --by-order``):
    ``"second"`` the second order's light alone (no series), ``"higher"`` the orders ≥ 3
    alone; the ground's irradiance is then by those orders' light alone (the sky's single
    scattering left out)."""
    if part not in ("all", "second", "higher") or (part != "all" and sizes.orders == 1):
        raise ValueError(f"part: 'all', 'second' or 'higher' (the last two with orders > 1), not {part!r}")
    tables_T = transmittance_table(medium, sizes.transmittance)
    heights, mu_s = _grid(medium, sizes.multiple)
    albedo = medium["surface_albedo"]
    lam = mie_moments(medium, medium.R_p.dtype, sizes.degree)
    no_irradiance = jnp.zeros((sizes.multiple[1], *medium.beta_R.shape), medium.R_p.dtype)

    def sky_irradiance(moments, single, multiple=True):
        light = ScatteringTables(tables_T, moments, no_irradiance, lam)
        return jax.vmap(lambda m: _irradiance_texel(medium, light, m, sizes, single, multiple))(mu_s)

    second, f_ms = _over_texels(lambda h, m: _second_order_texel(medium, tables_T, albedo, h, m, sizes), heights, mu_s)
    if sizes.orders == 1:
        psi = _with_the_orders_above(second, f_ms)
        return ScatteringTables(tables_T, psi, sky_irradiance(psi, True), lam)
    # The second order's light lights the ground as the sky's single scattering does.
    if part == "second":
        return ScatteringTables(tables_T, second, sky_irradiance(second, False), lam)
    second_tables = _SecondOrder(tables_T, second, sky_irradiance(second, True, multiple=False), lam, f_ms)
    higher = _resample(_higher_orders(medium, tables_T, second_tables, sizes, lam), sizes.multiple)
    if part == "higher":
        alone = jnp.zeros_like(second).at[:, :, :higher.shape[2]].set(higher)
        return ScatteringTables(tables_T, alone, sky_irradiance(alone, False), lam)
    psi = second.at[:, :, :higher.shape[2]].add(higher)
    # The sky's single scattering is the second order's irradiance already: only the light
    # of orders ≥ 2 scattered once more is integrated again (one march, not two).
    return ScatteringTables(tables_T, psi, second_tables.irradiance + sky_irradiance(psi, False), lam)


def multiple_scattering_view(medium, tables: ScatteringTables, geometry, length, hit_planet, view_steps):
    """Radiance (3,) of every order above the first along one view ray (module docstring);
    the ground's share where ``medium.physics.lit_ground``."""
    in_scattered, ground = multiple_scattering_parts(medium, tables, geometry, length, hit_planet, view_steps)
    return medium["sun_intensity"] * (in_scattered + ground)


def multiple_scattering_parts(medium, tables: ScatteringTables, geometry, length, hit_planet, view_steps,
                              per_length: bool = False):
    """:func:`multiple_scattering_view` in its two parts, per unit sun intensity: the light
    of orders ≥ 2 scattered towards the camera by the air (with ``per_length``, static, per
    unit length of the ray: the cells' mean, whose limit a ray of length 0 still has), and
    the ground's reflection of the sky's light (0 without ``medium.physics.lit_ground``, or
    where the ray does not end on the ground)."""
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
        transmittance = cell_transmittance(tau, sigma_t, ds)
        return tau + ds * sigma_t, total + (transmittance * source if per_length else transmittance * source * ds)

    zero3 = jnp.zeros_like(medium.beta_R)
    tau, total = jax.lax.fori_loop(0, view_steps, cell, (zero3, zero3), unroll=min(view_steps, 2))
    in_scattered = jnp.where(hit_atmosphere, total / view_steps if per_length else total, 0.0)
    ground = jnp.zeros_like(in_scattered)
    if medium.physics.lit_ground:
        q_end = q0 + length * (2.0 * b0 + length)
        cos_sun = jnp.clip((b_sun0 + length * mu) / jnp.sqrt(R_p * R_p + jnp.maximum(q_end, 0.0)), -1.0, 1.0)
        sky = bilinear(tables.irradiance[:, None], _sun_coordinate(medium, cos_sun), 0.0)
        ground = jnp.where(hit_planet, medium["surface_albedo"] / math.pi * sky * jnp.exp(-tau), 0.0)
    return in_scattered, ground
