r"""Transmittance to the top of the atmosphere: computation, precomputation into a table,
and lookup (the first of the tables behind ``scattering="multiple"``).

Along a ray that leaves the atmosphere without meeting the planet, the optical depth from a
point at radius :math:`r` in the direction of zenith cosine :math:`\mu` is a function of
:math:`(r, \mu)` alone. It is tabulated on Bruneton's (2017) parameterisation, which puts
texels where the optical depth changes fastest — near the ground and the horizon: with
:math:`H = \sqrt{R_a^2 - R_p^2}`, :math:`\rho = \sqrt{r^2 - R_p^2}` and :math:`d` the distance
to the top of the atmosphere,

.. math::

    x_r = \rho / H, \qquad x_\mu = \frac{d - d_{min}}{d_{max} - d_{min}},
    \quad d_{min} = R_a - r,\ d_{max} = \rho + H,

both in [0, 1], sampled at ``i/(n - 1)`` and interpolated bilinearly. Each texel's optical
depth is the ``"gauss"`` quadrature's line integral of each density profile
(:func:`atmos._integrator._gauss.line_depths`, accurate to ~1e-4 with 8 nodes), so the
table is exact at its texels and differentiable with respect to every parameter.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._gauss import line_depths
from ._geometry import ray_sphere, safe_sqrt

#: Texels of the transmittance table, (radius, zenith cosine).
TRANSMITTANCE_SIZE = (32, 64)
#: Gauss–Legendre nodes of each texel's line integrals.
TRANSMITTANCE_NODES = 12


def _texel_ray(medium, x_r, x_mu):
    """``(q, b)`` = (r² − R_p², r μ) of the ray a texel stands for."""
    R_p, R_a = medium.R_p, medium.R_a
    H2 = (R_a - R_p) * (R_a + R_p)
    H = jnp.sqrt(H2)
    rho = H * x_r
    r = jnp.sqrt(rho * rho + R_p * R_p)
    d_min, d_max = R_a - r, rho + H
    d = d_min + x_mu * (d_max - d_min)
    # μ from the law of cosines, R_a² = r² + d² + 2 r d μ; straight up where d = 0.
    mu = jnp.where(d > 0, (H2 - rho * rho - d * d) / (2.0 * r * jnp.where(d > 0, d, 1.0)), 1.0)
    return rho * rho, r * jnp.clip(mu, -1.0, 1.0)


def transmittance_table(medium, size: tuple[int, int] = TRANSMITTANCE_SIZE):
    """(n_r, n_μ, 3) optical depths to the top of the atmosphere at the table's texels."""
    n_r, n_mu = size
    x_r = jnp.linspace(0.0, 1.0, n_r, dtype=medium.R_p.dtype)
    x_mu = jnp.linspace(0.0, 1.0, n_mu, dtype=medium.R_p.dtype)

    def texel(a, b_):
        q, b = _texel_ray(medium, a, b_)
        return medium.optical_depth(*line_depths(medium, q, b, jnp.asarray(True), TRANSMITTANCE_NODES))

    return jax.vmap(lambda a: jax.vmap(lambda c: texel(a, c))(x_mu))(x_r)


def bilinear(table, x, y):
    """Bilinear interpolation of ``table[i, j, ...]`` sampled at ``(i/(n_i − 1), j/(n_j − 1))``,
    at ``x, y`` clamped to [0, 1]."""
    n_i, n_j = table.shape[:2]
    fx = jnp.clip(x, 0.0, 1.0) * (n_i - 1)
    fy = jnp.clip(y, 0.0, 1.0) * (max(n_j, 2) - 1)
    i = jnp.clip(jnp.floor(fx), 0, n_i - 2).astype(jnp.int32)
    j = jnp.clip(jnp.floor(fy), 0, max(n_j - 2, 0)).astype(jnp.int32)
    ax, ay = fx - i, fy - j
    # The four corners in one gather from the flattened table (one gather is several
    # times cheaper than four on CPU).
    flat = table.reshape((n_i * n_j,) + table.shape[2:])
    k = i * n_j + j
    step_j = 1 if n_j > 1 else 0
    corners = flat[jnp.stack([k, k + step_j, k + n_j, k + n_j + step_j])]
    top = corners[0] * (1.0 - ay) + corners[1] * ay
    bottom = corners[2] * (1.0 - ay) + corners[3] * ay
    return top * (1.0 - ax) + bottom * ax


def optical_depth_lookup(table, medium, q, b):
    """Optical depth (3,) to the top of the atmosphere from a point with ``q = r² − R_p²``
    along a ray with ``b = x·u`` that does not meet the planet, from the table."""
    R_p, R_a = medium.R_p, medium.R_a
    H2 = (R_a - R_p) * (R_a + R_p)
    H = jnp.sqrt(H2)
    rho = safe_sqrt(q)
    r = jnp.sqrt(R_p * R_p + jnp.maximum(q, 0.0))
    _, _, d = ray_sphere(b, q - H2)
    d_min, d_max = R_a - r, rho + H
    span = d_max - d_min
    x_mu = jnp.where(span > 0, (d - d_min) / jnp.where(span > 0, span, 1.0), 0.0)
    return bilinear(table, rho / H, x_mu)
