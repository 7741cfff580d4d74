r"""Heights for the densities :math:`\rho_c = e^{-h/H_c}`, and the unrolled sum over samples
that both quadratures use."""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._geometry import safe_sqrt


def _sum_samples(n: int, sample, init):
    """``sum(sample(k) for k in range(n))`` for a pytree-valued ``sample``, as a loop unrolled
    by 4 (on CPU faster than straight-line code, whose size also makes derivatives slow to
    compile and run)."""
    return jax.lax.fori_loop(0, n, lambda k, acc: jax.tree.map(jnp.add, acc, sample(k)), init, unroll=min(n, 4))


def _altitude(q, R_p):
    """Height :math:`r - R_p` from :math:`q = r^2 - R_p^2`, without the cancellation of
    ``sqrt(r²) − R_p`` (float32 resolves r at Earth radius only to 0.5 m)."""
    # safe_sqrt: r = 0 (a line through the centre, at its closest approach) has a finite
    # derivative too.
    return q / (safe_sqrt(R_p * R_p + q) + R_p)


def _height(q, R_p):
    """The height of a sample for its density: :func:`_altitude`, but at least 0. Rounding
    can put a sample a little below the surface (a ray from a camera far away, whose start
    point carries the rounding of its distance, or a sample next to a ray's ground hit),
    where ``exp(−h/H)`` would exceed 1 and overflow for a small ``H``; the planet is
    opaque, so no density is larger than the surface's."""
    return jnp.maximum(_altitude(q, R_p), 0.0)


def _ozone_density(h, ozone_height, ozone_half_width):
    r"""The ozone layer's tent profile :math:`\rho_O = \max(0, 1 - |h - h_O|/w_O)`
    (Bruneton 2017's two linear layers: 0 at :math:`h_O \pm w_O`, 1 at the peak)."""
    return jnp.maximum(1.0 - jnp.abs(h - ozone_height) / ozone_half_width, 0.0)


class Medium(NamedTuple):
    r"""The atmosphere's constants as one ray's integrals use them (arrays of the working
    precision): the spheres, the density profiles and the coefficients that multiply their
    density lengths — per-channel Rayleigh scattering (also its extinction)
    :math:`\beta_R = 4\pi K_R/\lambda^4`, Mie scattering :math:`\beta_M = 4\pi K_M` and
    extinction :math:`4\pi(K_M + K_{MA})`, ozone absorption :math:`\beta_O = 4\pi K_O`.

    ``absorbing`` (static) says whether the ozone layer is integrated at all: the components
    are (Rayleigh, Mie, ozone) when it is and (Rayleigh, Mie) when the atmosphere is known to
    have no ozone, so that an atmosphere without absorption costs, and renders bit for bit,
    what it did before absorption existed."""

    R_p: jax.Array
    R_a: jax.Array
    H_R: jax.Array
    H_M: jax.Array
    ozone_height: jax.Array
    ozone_half_width: jax.Array
    beta_R: jax.Array  # (3,)
    beta_M: jax.Array
    beta_M_extinction: jax.Array
    beta_O: jax.Array  # (3,)
    absorbing: bool

    @classmethod
    def from_params(cls, params, absorbing: bool = True) -> Medium:
        beta_R = 4.0 * math.pi * (params["K_R"] * params["wavelengths"] ** -4.0)
        beta_M = 4.0 * math.pi * params["K_M"]
        beta_M_extinction = 4.0 * math.pi * (params["K_M"] + params["K_MA"]) if absorbing else beta_M
        return cls(params["planet_radius"], params["atmosphere_radius"], params["H_R"], params["H_M"],
                   params["ozone_height"], params["ozone_half_width"], beta_R, beta_M, beta_M_extinction,
                   4.0 * math.pi * params["K_O"], absorbing)

    @property
    def components(self) -> int:
        """How many density profiles the integrals carry: 3 with ozone, else 2."""
        return 3 if self.absorbing else 2

    def densities(self, h) -> tuple:
        """Rayleigh, Mie (and ozone) densities at height ``h`` (≥ 0)."""
        rho = (jnp.exp(-h / self.H_R), jnp.exp(-h / self.H_M))
        if self.absorbing:
            rho += (_ozone_density(h, self.ozone_height, self.ozone_half_width),)
        return rho

    def optical_depth(self, *depths):
        """Per-channel optical depth of the components' density lengths."""
        tau = self.beta_R * depths[0] + self.beta_M_extinction * depths[1]
        return tau + self.beta_O * depths[2] if self.absorbing else tau

    def scattering(self, rho_R, rho_M):
        """Per-channel scattering coefficient σ_s = β_R ρ_R + β_M ρ_M [km⁻¹]."""
        return self.beta_R * rho_R + self.beta_M * rho_M
