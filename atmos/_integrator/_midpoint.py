"""The ``"midpoint"`` quadrature (O'Neil's reference scheme): equal cells on the view segment
and on each sun ray, one sample at each cell's midpoint; with ``partials``, the loop also
carries the sums from which :mod:`atmos._integrator._ray` forms the hand-written
derivative (:class:`Midpoint`)."""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp

from ._density import _height, _sum_samples
from ._geometry import _sunlit, ray_sphere
from ._quadrature import MAX_STEPS, AbstractQuadrature


def _sun_depths_midpoint(q, b_sun, lit, medium, sun_steps, partials=False):
    """Density lengths of each component from a point (``q = r² − R_p²``) to the top of the
    atmosphere towards the sun: ``sun_steps`` equal cells, sampled at their midpoints.
    With ``partials``, also the Rayleigh and Mie ones' derivatives with respect to H_R and
    H_M (∂ρ/∂H = ρ h/H²), after the density lengths."""
    R_p, R_a, H_R, H_M = medium.R_p, medium.R_a, medium.H_R, medium.H_M
    _, _, t_exit = ray_sphere(b_sun, q - (R_a - R_p) * (R_a + R_p))
    # Shadowed or missing samples get a zero-length sun ray, which keeps its samples outside
    # the planet (where exp(−h/H) would overflow) for the discarded branch too.
    ds = jnp.where(lit, jnp.maximum(t_exit, 0.0), 0.0) / sun_steps

    def sample(k):
        t = (k + 0.5) * ds
        h = _height(q + t * (2.0 * b_sun + t), R_p)
        rho = medium.densities(h)
        return rho + (rho[0] * h, rho[1] * h) if partials else rho

    n = medium.components
    zero = jnp.zeros_like(q)
    sums = _sum_samples(sun_steps, sample, (zero,) * (n + 2 if partials else n))
    depths = tuple(ds * total for total in sums[:n])
    if not partials:
        return depths
    return depths + (ds * sums[n] / (H_R * H_R), ds * sums[n + 1] / (H_M * H_M))


def _view_midpoint(geometry, medium, length, view_steps, sun_steps, partials=False):
    """Density lengths of the whole view segment (one per component) and the Rayleigh and
    Mie in-scattering sums (the reference scheme): ``view_steps`` equal cells sampled at
    their midpoints.

    With ``partials`` the loop also carries what the derivatives need (sample positions do
    not depend on the parameters, so these are exact derivatives of the sums): with A, B the
    Rayleigh and Mie density lengths camera → sample → sun and att = e^{−τ},
    SA_c = Σ Δ ρ_c att A and SB_c = Σ Δ ρ_c att B (∂S_c/∂β_R = −SA_c, and −SB_c for either
    Mie coefficient), dS_c/dH_R = Σ Δ (∂ρ_c/∂H_R − ρ_c β_R ∂A/∂H_R) att (likewise H_M, with
    the Mie extinction), and the derivatives of the whole-segment density lengths.
    """
    b0, q0, b_sun0, mu, hit_atmosphere = geometry
    R_p, H_R, H_M = medium.R_p, medium.H_R, medium.H_M
    beta_R, beta_M = medium.beta_R, medium.beta_M_extinction
    n = medium.components
    ds = length / view_steps

    def view_cell(i, carry):
        depths, (scattered_R, scattered_M) = carry[:n], carry[n:n + 2]
        t = (i + 0.5) * ds
        # q = |x|² − R_p² = q_0 + t(2 x_0·d + t): no vector arithmetic per sample.
        q = q0 + t * (2.0 * b0 + t)
        h = _height(q, R_p)
        rho = medium.densities(h)
        # The sun ray from the sample: x·s from x_0·s and d·s, again without forming x.
        b_sun = b_sun0 + t * mu
        lit = hit_atmosphere & _sunlit(q, b_sun)
        sun = _sun_depths_midpoint(q, b_sun, lit, medium, sun_steps, partials)
        # Density lengths camera → sample → sun: the running view sum plus half this cell.
        total = [depth + 0.5 * ds * rho_c + sun_c for depth, rho_c, sun_c in zip(depths, rho, sun)]
        attenuation = jnp.where(lit, jnp.exp(-medium.optical_depth(*total)), 0.0)  # (3,)
        w_R, w_M = (ds * rho[0]) * attenuation, (ds * rho[1]) * attenuation
        out = tuple(depth + ds * rho_c for depth, rho_c in zip(depths, rho)) + (scattered_R + w_R, scattered_M + w_M)
        if not partials:
            return out
        (SA_R, SA_M, SB_R, SB_M, dS_R_dHR, dS_M_dHR, dS_R_dHM, dS_M_dHM, d_depth_R, d_depth_M) = carry[n + 2:]
        A, B = total[0], total[1]
        d_rho_R, d_rho_M = rho[0] * h / (H_R * H_R), rho[1] * h / (H_M * H_M)
        dA = d_depth_R + 0.5 * ds * d_rho_R + sun[n]  # ∂A/∂H_R
        dB = d_depth_M + 0.5 * ds * d_rho_M + sun[n + 1]  # ∂B/∂H_M
        return out + (
            SA_R + w_R * A, SA_M + w_M * A, SB_R + w_R * B, SB_M + w_M * B,
            dS_R_dHR + (ds * d_rho_R) * attenuation - w_R * beta_R * dA, dS_M_dHR - w_M * beta_R * dA,
            dS_R_dHM - w_R * beta_M * dB, dS_M_dHM + (ds * d_rho_M) * attenuation - w_M * beta_M * dB,
            d_depth_R + ds * d_rho_R, d_depth_M + ds * d_rho_M,
        )

    zero, zero3 = jnp.zeros_like(length), jnp.zeros_like(beta_R)
    init = (zero,) * n + (zero3, zero3) + ((zero3,) * 8 + (zero, zero) if partials else ())
    return jax.lax.fori_loop(0, view_steps, view_cell, init, unroll=min(view_steps, 2))


class Midpoint(AbstractQuadrature):
    """O'Neil's reference scheme: ``view_steps`` equal cells on the view segment and
    ``sun_steps`` on each sun ray, one sample at each cell's midpoint (:func:`_view_midpoint`,
    :func:`_sun_depths_midpoint`). Its derivative's sums are exact derivatives of these sums
    (the samples do not move with the parameters), carried in the same loop with
    ``partials``.

    Examples
    --------
    >>> Midpoint(view_steps=16, sun_steps=8)
    Midpoint(view_steps=16, sun_steps=8)
    """

    name: ClassVar[str] = "midpoint"
    glsl_scheme: ClassVar[int] = 0
    max_steps: ClassVar[int] = MAX_STEPS

    def view_sums(self, geometry, medium, length, ends_on_ground, partials=False):
        # The cells do not depend on where the segment ends.
        del ends_on_ground
        return _view_midpoint(geometry, medium, length, self.view_steps, self.sun_steps, partials)

    def sun_depths(self, medium, q, b_sun, lit, partials=False):
        return _sun_depths_midpoint(q, b_sun, lit, medium, self.sun_steps, partials)
