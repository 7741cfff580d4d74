"""The ``"midpoint"`` quadrature (O'Neil's reference scheme): equal cells on the view segment
and on each sun ray, one sample at each cell's midpoint; with ``partials``, the loop also
carries the sums from which :mod:`atmos._integrator._ray` forms the hand-written
derivative."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._density import _height, _sum_samples
from ._geometry import _sunlit, ray_sphere


def _sun_depths_midpoint(q, b_sun, lit, R_p, R_a, H_R, H_M, sun_steps, partials=False):
    """Rayleigh and Mie density lengths from a point (``q = r² − R_p²``) to the top of the
    atmosphere towards the sun: ``sun_steps`` equal cells, sampled at their midpoints. With
    ``partials``, also their derivatives with respect to H_R and H_M (∂ρ/∂H = ρ h/H²)."""
    _, _, t_exit = ray_sphere(b_sun, q - (R_a - R_p) * (R_a + R_p))
    # Shadowed or missing samples get a zero-length sun ray, which keeps its samples outside
    # the planet (where exp(−h/H) would overflow) for the discarded branch too.
    ds = jnp.where(lit, jnp.maximum(t_exit, 0.0), 0.0) / sun_steps

    def sample(k):
        t = (k + 0.5) * ds
        h = _height(q + t * (2.0 * b_sun + t), R_p)
        rho_R, rho_M = jnp.exp(-h / H_R), jnp.exp(-h / H_M)
        return (rho_R, rho_M, rho_R * h, rho_M * h) if partials else (rho_R, rho_M)

    zero = jnp.zeros_like(q)
    sums = _sum_samples(sun_steps, sample, (zero,) * (4 if partials else 2))
    if not partials:
        return ds * sums[0], ds * sums[1]
    return ds * sums[0], ds * sums[1], ds * sums[2] / (H_R * H_R), ds * sums[3] / (H_M * H_M)


def _view_midpoint(geometry, length, view_steps, sun_steps, partials=False):
    """Density lengths of the whole view segment and the in-scattering sums (the reference
    scheme): ``view_steps`` equal cells sampled at their midpoints.

    With ``partials`` the loop also carries what the derivatives need (sample positions do
    not depend on the parameters, so these are exact derivatives of the sums): with A, B the
    Rayleigh and Mie density lengths camera → sample → sun and att = e^{−β_R A − β_M B},
    SA_c = Σ Δ ρ_c att A and SB_c = Σ Δ ρ_c att B (∂S_c/∂β_R = −SA_c, ∂S_c/∂β_M = −SB_c),
    dS_c/dH_R = Σ Δ (∂ρ_c/∂H_R − ρ_c β_R ∂A/∂H_R) att (likewise H_M), and the derivatives of
    the whole-segment density lengths.
    """
    R_p, R_a, H_R, H_M, b0, q0, b_sun0, mu, hit_atmosphere, beta_R, beta_M = geometry
    ds = length / view_steps

    def view_cell(i, carry):
        depth_R, depth_M, scattered_R, scattered_M = carry[:4]
        t = (i + 0.5) * ds
        # q = |x|² − R_p² = q_0 + t(2 x_0·d + t): no vector arithmetic per sample.
        q = q0 + t * (2.0 * b0 + t)
        h = _height(q, R_p)
        rho_R, rho_M = jnp.exp(-h / H_R), jnp.exp(-h / H_M)
        # The sun ray from the sample: x·s from x_0·s and d·s, again without forming x.
        b_sun = b_sun0 + t * mu
        lit = hit_atmosphere & _sunlit(q, b_sun)
        sun = _sun_depths_midpoint(q, b_sun, lit, R_p, R_a, H_R, H_M, sun_steps, partials)
        # Optical depth camera → sample → sun: the running view sum plus half this cell.
        A = depth_R + 0.5 * ds * rho_R + sun[0]
        B = depth_M + 0.5 * ds * rho_M + sun[1]
        attenuation = jnp.where(lit, jnp.exp(-(beta_R * A + beta_M * B)), 0.0)  # (3,)
        w_R, w_M = (ds * rho_R) * attenuation, (ds * rho_M) * attenuation
        out = (depth_R + ds * rho_R, depth_M + ds * rho_M, scattered_R + w_R, scattered_M + w_M)
        if not partials:
            return out
        (SA_R, SA_M, SB_R, SB_M, dS_R_dHR, dS_M_dHR, dS_R_dHM, dS_M_dHM, d_depth_R, d_depth_M) = carry[4:]
        d_rho_R, d_rho_M = rho_R * h / (H_R * H_R), rho_M * h / (H_M * H_M)
        dA = d_depth_R + 0.5 * ds * d_rho_R + sun[2]  # ∂A/∂H_R
        dB = d_depth_M + 0.5 * ds * d_rho_M + sun[3]  # ∂B/∂H_M
        return out + (
            SA_R + w_R * A, SA_M + w_M * A, SB_R + w_R * B, SB_M + w_M * B,
            dS_R_dHR + (ds * d_rho_R) * attenuation - w_R * beta_R * dA, dS_M_dHR - w_M * beta_R * dA,
            dS_R_dHM - w_R * beta_M * dB, dS_M_dHM + (ds * d_rho_M) * attenuation - w_M * beta_M * dB,
            d_depth_R + ds * d_rho_R, d_depth_M + ds * d_rho_M,
        )

    zero, zero3 = jnp.zeros_like(length), jnp.zeros_like(beta_R)
    init = (zero, zero, zero3, zero3) + ((zero3,) * 8 + (zero, zero) if partials else ())
    return jax.lax.fori_loop(0, view_steps, view_cell, init, unroll=min(view_steps, 2))
