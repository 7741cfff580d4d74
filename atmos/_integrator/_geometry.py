r"""Geometry of one ray: safe ``sqrt`` and division ("double where"), :math:`|x|^2 - R^2`
without cancellation, roots against a sphere, and the planet's shadow (the stretch of a view
ray inside it, and the per-sample test)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float


def safe_sqrt(x: Float[Array, ...]) -> Float[Array, ...]:
    """``sqrt(max(x, 0))`` whose derivative is 0 (not inf or NaN) where ``x <= 0``."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def _safe_div(a, b):
    """``a / b``, 0 where ``b == 0`` (derivatives too)."""
    nonzero = b != 0
    return jnp.where(nonzero, a / jnp.where(nonzero, b, 1.0), 0.0)


def _two_sum(a, b):
    """``a + b`` as ``(s, e)`` with ``s + e`` exact (Knuth's TwoSum)."""
    s = a + b
    b_virtual = s - a
    return s, (a - (s - b_virtual)) + (b - b_virtual)


def _split(x):
    """Veltkamp's split ``x = hi + lo`` into halves of the mantissa, whose products are exact."""
    factor = 134217729.0 if x.dtype == jnp.float64 else 4097.0  # 2^⌈p/2⌉ + 1
    scaled = factor * x
    hi = scaled - (scaled - x)
    return hi, x - hi


def norm2_minus_square(x: Float[Array, 3], radius: Float[Array, ""]) -> Float[Array, ""]:
    """:math:`|x|^2 - R^2`, accurate to a few ulps of the *result* even when the two terms
    nearly cancel — a camera metres above the ground, where the plain float32 difference of
    two numbers ~4e7 km² is off by several km² and ground-ending rays get the wrong length.
    Every product is split into exact halves and the terms are added with TwoSum."""
    x_hi, x_lo = _split(x)
    r_hi, r_lo = _split(radius)
    terms = [x_hi[0] * x_hi[0], x_hi[1] * x_hi[1], x_hi[2] * x_hi[2], -(r_hi * r_hi),
             2.0 * x_hi * x_lo, x_lo * x_lo, -2.0 * r_hi * r_lo, -(r_lo * r_lo)]
    total, error = terms[0], jnp.zeros_like(radius)
    for term in terms[1:4]:
        total, e = _two_sum(total, term)
        error = error + e
    # The small terms (products with a low half) need no compensation.
    small = jnp.sum(terms[4]) + jnp.sum(terms[5]) + terms[6] + terms[7]
    return total + (error + small)


def ray_sphere(b: Float[Array, ""], c: Float[Array, ""]):
    r"""Roots of :math:`t^2 + 2bt + c = 0`: the ray :math:`o + td` against a sphere.

    With :math:`b = o\cdot d` and :math:`c = |o|^2 - R^2`, returns ``(hit, t_near, t_far)``;
    ``hit`` is False when the line misses or is tangent, and the roots are then ``-b``.
    The root of larger magnitude is formed without cancellation and the other as ``c`` over
    it, so a near root a few metres away is exact even when ``|b|`` is thousands of km.
    """
    disc = b * b - c
    hit = disc > 0
    root = safe_sqrt(disc)
    big = -b + jnp.where(b < 0, root, -root)
    small = _safe_div(c, big)
    t_near = jnp.where(hit, jnp.where(b < 0, small, big), -b)
    t_far = jnp.where(hit, jnp.where(b < 0, big, small), -b)
    return hit, t_near, t_far


def _shadow_interval(b0, q0, b_sun0, mu, R_p, length):
    r"""The stretch :math:`[t_a, t_b] \subset [0, L]` of the view segment (from :math:`x_0`) in
    the planet's shadow; ``(L, L)`` when there is none.

    Inside the shadow cylinder :math:`f(t) = |x|^2 - (x\cdot s)^2 - R_p^2 < 0`, with
    :math:`f(t) = At^2 + 2Bt + C`, :math:`A = 1-\mu^2`, :math:`B = x_0\cdot d - \mu\, x_0\cdot s`,
    :math:`C = q_0 - (x_0\cdot s)^2` with :math:`q_0 = |x_0|^2 - R_p^2`; the shadow is the part with
    :math:`x\cdot s = x_0\cdot s + \mu t < 0`.
    """
    A = 1.0 - mu * mu
    B = b0 - mu * b_sun0
    C = q0 - b_sun0 * b_sun0
    disc = B * B - A * C
    # Rays (almost) parallel to the sun are left to the per-sample shadow test.
    crosses = (disc > 0) & (A > 1e-6)
    root = safe_sqrt(disc)
    q = -(B + jnp.where(B < 0, -root, root))  # the roots are q/A and C/q, without cancellation
    t1, t2 = _safe_div(q, jnp.where(crosses, A, 1.0)), _safe_div(C, q)
    lo, hi = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
    t_cross = _safe_div(-b_sun0, mu)  # where x·s changes sign
    lo = jnp.where(mu < 0, jnp.maximum(lo, t_cross), lo)
    hi = jnp.where(mu > 0, jnp.minimum(hi, t_cross), hi)
    night = jnp.where(mu == 0, b_sun0 < 0, True)
    lo, hi = jnp.clip(lo, 0.0, length), jnp.clip(hi, 0.0, length)
    shadowed = crosses & night & (hi > lo)
    return jnp.where(shadowed, lo, length), jnp.where(shadowed, hi, length)


def _sunlit(q, b_sun):
    """Not in the planet's shadow: the sun ray heads up (x·s ≥ 0) or passes outside R_p
    (``q = |x|² − R_p²`` > (x·s)²)."""
    return ~((b_sun < 0) & (b_sun * b_sun > q))
