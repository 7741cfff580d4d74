r"""Heights for the densities :math:`\rho_c = e^{-h/H_c}`, and the unrolled sum over samples
that both quadratures use."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _sum_samples(n: int, sample, init):
    """``sum(sample(k) for k in range(n))`` for a pytree-valued ``sample``, as a loop unrolled
    by 4 (on CPU faster than straight-line code, whose size also makes derivatives slow to
    compile and run)."""
    return jax.lax.fori_loop(0, n, lambda k, acc: jax.tree.map(jnp.add, acc, sample(k)), init, unroll=min(n, 4))


def _altitude(q, R_p):
    """Height :math:`r - R_p` from :math:`q = r^2 - R_p^2`, without the cancellation of
    ``sqrt(r²) − R_p`` (float32 resolves r at Earth radius only to 0.5 m)."""
    return q / (jnp.sqrt(jnp.maximum(R_p * R_p + q, 0.0)) + R_p)


def _height(q, R_p):
    """The height of a sample for its density: :func:`_altitude`, but at least 0. Rounding
    can put a sample a little below the surface (a ray from a camera far away, whose start
    point carries the rounding of its distance, or a sample next to a ray's ground hit),
    where ``exp(−h/H)`` would exceed 1 and overflow for a small ``H``; the planet is
    opaque, so no density is larger than the surface's."""
    return jnp.maximum(_altitude(q, R_p), 0.0)
