"""The ``"gauss"`` quadrature (:mod:`atmos._integrator`, items 1–3): Gauss–Legendre tables,
density lengths along a line to the top of the atmosphere, the view sums, and the scheme
(:class:`Gauss`)."""

from __future__ import annotations

import functools
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from ._density import _height, _ozone_density, _sum_samples
from ._geometry import _safe_div, _shadow_interval, _sunlit, safe_sqrt
from ._quadrature import AbstractQuadrature

#: Most view or sun nodes for ``gauss``. Each lit piece of a view ray (either side of the
#: planet's shadow) gets its own node count, so the compiled program carries a table of the
#: Gauss–Legendre rules for *every* count up to ``view_steps``, built by NumPy's eigenvalue
#: method: O(n⁴) in all and an n² constant in the program (0.6 s for 256, minutes for
#: 1024). The scheme has converged to float32 long before (p99 error 2e-4 at 12×6; the
#: accuracy benchmark's float64 reference is 256×64).
MAX_GAUSS_STEPS = 256


def gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes and weights on [-1, 1] (float64; exact for degree ``2n - 1``).

    Examples
    --------
    >>> x, w = gauss_legendre(2)
    >>> [round(float(v), 6) for v in x], float(w.sum())
    ([-0.57735, 0.57735], 2.0)
    """
    return np.polynomial.legendre.leggauss(n)


def _line_depth_gauss(q, b, lit, H, R_p, R_a, nodes, weights):
    r"""Density length :math:`\int\rho\,dt` with scale height ``H`` from a point with
    :math:`q = r^2 - R_p^2` to the top of the atmosphere along a ray with
    :math:`b = x\cdot\hat u`, by Gauss–Legendre in :math:`w` where :math:`r(w) = p + Hw^2`
    (see the package docstring, :mod:`atmos._integrator`, item 2)."""
    q_safe = jnp.where(lit, q, (R_a - R_p) * (R_a + R_p))
    b_safe = jnp.where(lit, b, 0.0)
    # r ≥ R_p: the point is lit, so outside the planet. Where q carries rounding larger than
    # R_p² (a planet metres across seen from kilometres away) its altitude can come out below
    # −R_p, and sqrt(H (r + p)) below would be NaN.
    r = R_p + _height(q_safe, R_p)
    p2_minus = q_safe - b_safe * b_safe  # p² − R_p², p the line's closest approach to the centre
    p = safe_sqrt(R_p * R_p + p2_minus)
    p_altitude = p2_minus / (p + R_p)  # p − R_p, accurate near the ground
    w_lo = b_safe / jnp.sqrt(H * (r + p))  # = sign(b) sqrt((r − p)/H), without cancellation
    w_lo = jnp.maximum(w_lo, -4.0)
    w_hi = jnp.minimum(safe_sqrt((R_a - R_p - p_altitude) / H), jnp.sqrt(jnp.maximum(w_lo, 0.0) ** 2 + 16.0))
    w_hi = jnp.maximum(w_hi, w_lo)
    # Nodes equally spread in z = k(w − c)/sqrt(1 + k²(w − c)²), k = 1/2, about the densest
    # point c of the interval: the map's density (1 + k²w²)^{−3/2} follows the Gaussian's
    # peak, so 8 nodes integrate e^{−w²} over any [w_lo, w_hi] ⊂ [−4, 4] to ~1e-4.
    c = jnp.clip(0.0, w_lo, w_hi)
    z_lo, z_hi = _to_z(w_lo - c), _to_z(w_hi - c)
    centre, half = 0.5 * (z_hi + z_lo), 0.5 * (z_hi - z_lo)
    nodes, weights = jnp.asarray(nodes, q.dtype), jnp.asarray(weights, q.dtype)

    def sample(k):
        z = centre + half * nodes[k]
        inv = jax.lax.rsqrt(1.0 - z * z)  # sqrt(1 + k²(w − c)²)
        w = c + z * inv / _Z_SCALE
        height_above_p = H * w * w
        r_w = p + height_above_p
        # ρ(r_w) dt/dw dw/dz, with dt/dw = 2H r_w / sqrt(H (p + r_w)) and dw/dz = inv³/k;
        # r_w ≥ r ≥ R_p on lit samples.
        dt_dz = (2.0 * H * r_w) * jax.lax.rsqrt(H * (p + r_w)) * (inv * inv * inv / _Z_SCALE)
        # The height p − R_p + H w² is ≥ 0 on the segment; rounding may take it below.
        return weights[k] * jnp.exp(-jnp.maximum(p_altitude + height_above_p, 0.0) / H) * dt_dz

    total = _sum_samples(len(nodes), sample, jnp.zeros_like(q))
    return jnp.where(lit, half * total, 0.0)


_Z_SCALE = 0.5


def _to_z(w):
    kw = _Z_SCALE * w
    return kw * jax.lax.rsqrt(1.0 + kw * kw)


#: Gauss–Legendre points on each piece of a line through the ozone layer.
_OZONE_NODES = 3


def _line_depth_ozone(q, b, lit, medium):
    r"""Ozone density length :math:`\int\rho_O\,dt` from a point with :math:`q = r^2 - R_p^2`
    to the top of the atmosphere along a ray with :math:`b = x\cdot\hat u`.

    In :math:`s`, the distance along the line from its closest approach :math:`p` to the
    centre, :math:`r = \sqrt{p^2 + s^2}` is smooth and the tent profile is linear in
    :math:`r` between its three spheres :math:`r = R_p + h_O - w_O,\ R_p + h_O,\ R_p + h_O + w_O`,
    which the line crosses at :math:`\pm s_k`. The segment :math:`[b, s_{top}]` is the
    outgoing half :math:`[\max(b, 0), s_{top}]` plus, when it starts before the closest
    approach, the mirror image :math:`[0, -b]` of the incoming half; each half is cut at the
    :math:`s_k` (ordered, so no sorting) into four pieces on which ``_OZONE_NODES``-point
    Gauss–Legendre is exact to rounding for all practical purposes."""
    R_p, R_a = medium.R_p, medium.R_a
    q_safe = jnp.where(lit, q, (R_a - R_p) * (R_a + R_p))
    b_safe = jnp.where(lit, b, 0.0)
    p2_minus = q_safe - b_safe * b_safe  # p² − R_p², accurate near the ground
    s_top = safe_sqrt((R_a - R_p) * (R_a + R_p) - p2_minus)
    ozone_height, ozone_half_width = medium["ozone_height"], medium["ozone_half_width"]
    heights = (ozone_height - ozone_half_width, ozone_height, ozone_height + ozone_half_width)
    # r_k² − p² = h_k(2R_p + h_k) − (p² − R_p²): increasing in h_k, so the s_k are ordered.
    crossings = [safe_sqrt(h * (2.0 * R_p + h) - p2_minus) for h in heights]
    nodes, weights = (jnp.asarray(a, q.dtype) for a in gauss_legendre(_OZONE_NODES))

    def half(lo, hi):
        cuts = jnp.stack([lo] + [jnp.clip(s_k, lo, hi) for s_k in crossings] + [hi])

        def sample(k):
            # The pieces' nodes as one loop, so the program holds one copy of this body
            # instead of twelve (XLA compiles it that much faster).
            piece, node = k // _OZONE_NODES, k % _OZONE_NODES
            a, b_ = cuts[piece], cuts[piece + 1]
            centre, width = 0.5 * (a + b_), 0.5 * (b_ - a)
            s_node = centre + width * nodes[node]
            h = _height(p2_minus + s_node * s_node, R_p)
            return (weights[node] * width) * _ozone_density(h, ozone_height, ozone_half_width)

        pieces = cuts.shape[0] - 1
        return jax.lax.fori_loop(0, pieces * _OZONE_NODES, lambda k, total: total + sample(k), jnp.zeros_like(q))

    lo = jnp.minimum(jnp.maximum(b_safe, 0.0), s_top)
    depth = half(lo, s_top) + half(jnp.zeros_like(q), jnp.maximum(-b_safe, 0.0))
    return jnp.where(lit, depth, 0.0)


def line_depths(medium, q, b, lit, nodes: int, partials: bool = False) -> tuple:
    r"""Each component's density length from a point (``q = r² − R_p²``) along a ray with
    ``b = x·u`` to the top of the atmosphere: Rayleigh and Mie by :func:`_line_depth_gauss`
    with ``nodes`` Gauss–Legendre points, and ozone by :func:`_line_depth_ozone` when
    ``medium.absorbing``; 0 where not ``lit``. The sun rays of the ``"gauss"`` scheme, its
    view line across the shadow, the ground's sun ray and the transmittance table's texels
    all use it.

    With ``partials``, also :math:`\partial D_R/\partial H_R` and
    :math:`\partial D_M/\partial H_M` after the density lengths: the derivatives of the
    discrete sums (whose nodes move with H), by forward-mode differentiation of this
    function alone. One tangent serves both: each density length depends on its own scale
    height only, so the tangent (1, 1) on (H_R, H_M) gives each its own derivative.
    """
    x, w = gauss_legendre(nodes)

    def rayleigh_and_mie(H_R, H_M):
        return tuple(_line_depth_gauss(q, b, lit, H, medium.R_p, medium.R_a, x, w) for H in (H_R, H_M))

    if partials:
        one = jnp.ones_like(medium.H_R)
        depths, derivatives = jax.jvp(rayleigh_and_mie, (medium.H_R, medium.H_M), (one, one))
    else:
        depths, derivatives = rayleigh_and_mie(medium.H_R, medium.H_M), ()
    if medium.absorbing:
        depths += (_line_depth_ozone(q, b, lit, medium),)
    return depths + tuple(derivatives)


@functools.lru_cache(maxsize=16)
def _gauss_legendre_table(n_max: int) -> tuple[np.ndarray, np.ndarray]:
    """Row ``n`` holds the ``n`` Gauss–Legendre nodes and weights on [-1, 1], zero-padded to
    ``n_max`` (row 0 is empty), so a traced node count can pick its row. Building it costs
    O(n_max⁴) (an eigenvalue problem per row; 0.6 s for 256), hence the cache and the
    limit :data:`MAX_GAUSS_STEPS`."""
    x = np.zeros((n_max + 1, max(n_max, 1)))
    w = np.zeros_like(x)
    for n in range(1, n_max + 1):
        x[n, :n], w[n, :n] = gauss_legendre(n)
    x.flags.writeable = w.flags.writeable = False
    return x, w


#: Gauss–Legendre points for the density between neighbouring view nodes.
_GAP_NODES = 4


def _view_gauss(geometry, medium, length, view_steps, sun_steps, ends_on_ground, partials=False):
    """Density lengths of the whole view segment and the in-scattering integrals, by the
    ``"gauss"`` scheme (:mod:`atmos._integrator` docstring, items 1–3).

    With ``partials`` the loop also carries the sums that the hand-written derivative needs,
    in the order and meaning of :func:`atmos._integrator._midpoint._view_midpoint`'s: the
    view nodes and the gaps' nodes sit where the geometry puts them (the shadow interval
    does not depend on the parameters), so ∂ρ/∂H = ρh/H² there; only the line depths'
    nodes move with H, and :func:`line_depths` differentiates those.
    """
    b0, q0, b_sun0, mu, hit_atmosphere = geometry
    R_p, H_R, H_M = medium.R_p, medium.H_R, medium.H_M
    beta_R, beta_M = medium.beta_R, medium.beta_M_extinction
    V = view_steps
    dtype = length.dtype
    table_x, table_w = (jnp.asarray(a, dtype) for a in _gauss_legendre_table(V))
    gap_x, gap_w = (jnp.asarray(a, dtype) for a in gauss_legendre(_GAP_NODES))

    t_a, t_b = _shadow_interval(b0, q0, b_sun0, mu, R_p, length)
    lit_before, lit_after = t_a, length - t_b
    share = jnp.round(V * _safe_div(lit_before, lit_before + lit_after))
    if V > 1:
        share = jnp.clip(share, 1, V - 1)
    # Nodes before the shadow; the rest, V − n_before, come after it.
    n_before = jnp.where(lit_after > 0, jnp.where(lit_before > 0, share, 0), V).astype(jnp.int32)

    def q_at(t):
        return q0 + t * (2.0 * b0 + t)

    n_c = medium.components

    def gap(a, b):
        """Density lengths from a to b on the view ray, by _GAP_NODES-point Gauss–Legendre
        (the gaps between neighbouring nodes are short: the nodes resolve the density);
        with ``partials`` also the Rayleigh and Mie ones' H derivatives."""
        def sample(k):
            h = _height(q_at(0.5 * (a + b) + 0.5 * (b - a) * gap_x[k]), R_p)
            densities = medium.densities(h)
            if partials:
                densities += (densities[0] * h, densities[1] * h)
            return tuple(gap_w[k] * rho for rho in densities)

        totals = _sum_samples(_GAP_NODES, sample, (jnp.zeros_like(length),) * (n_c + 2 if partials else n_c))
        lengths = tuple(0.5 * (b - a) * total for total in totals)
        if not partials:
            return lengths
        return lengths[:n_c] + (lengths[n_c] / (H_R * H_R), lengths[n_c + 1] / (H_M * H_M))

    # Across the shadowed stretch, which may be long and dip into dense air, the view density
    # lengths come from differences of line depths to the top of the atmosphere, along a
    # direction whose line never dips below the ground: towards the camera (−d) for rays
    # that end on the planet, away from it otherwise. depth(t) = ±(D(x_0) − D(x(t))).
    sign = jnp.where(ends_on_ground, -1.0, 1.0).astype(dtype)

    def shadow_depths(medium):
        def view_line_depths(t):
            return line_depths(medium, q_at(t), sign * (b0 + t), hit_atmosphere, sun_steps)

        start, before_shadow, after_shadow = view_line_depths(0.0), view_line_depths(t_a), view_line_depths(t_b)
        # Differences of two line depths; rounding may make a short one negative, which a
        # large β would turn into an overflowing exp(−τ): density lengths are ≥ 0.
        depth_at_t_b = tuple(jnp.maximum(sign * (a - b), 0.0) for a, b in zip(start, after_shadow))
        shadow = tuple(jnp.maximum(sign * (a - b), 0.0) for a, b in zip(before_shadow, after_shadow))
        return depth_at_t_b, shadow

    if partials:
        # With their H derivatives: the tangent (1, 1) on (H_R, H_M), as in line_depths
        # (each length depends on its own H only; ozone's on neither).
        def of_scale_heights(H_R, H_M):
            return shadow_depths(medium.replace(H_R=H_R, H_M=H_M))

        one = jnp.ones_like(H_R)
        (depth_at_t_b, shadow), (d_depth_at_t_b, d_shadow) = jax.jvp(of_scale_heights, (H_R, H_M), (one, one))
    else:
        depth_at_t_b, shadow = shadow_depths(medium)

    def view_node(i, carry):
        t_prev, depths, (scattered_R, scattered_M) = carry[0], carry[1:1 + n_c], carry[1 + n_c:3 + n_c]
        after = i >= n_before
        k = jnp.where(after, i - n_before, i)
        n = jnp.where(after, V - n_before, n_before)
        start = jnp.where(after, t_b, 0.0)
        half = 0.5 * jnp.where(after, lit_after, lit_before)
        t = start + half * (1.0 + table_x[n, k])
        weight = half * table_w[n, k]
        # View density lengths: the running sum over the gaps between nodes; the first node
        # after the shadow starts again from the line-depth value at t_b.
        crossing = i == n_before
        gaps = gap(jnp.where(crossing, t_b, t_prev), t)
        depths = tuple(jnp.where(crossing, restart, depth) + extra
                       for depth, restart, extra in zip(depths, depth_at_t_b, gaps))
        q = q_at(t)
        h = _height(q, R_p)
        rho_R, rho_M = jnp.exp(-h / H_R), jnp.exp(-h / H_M)
        b_sun = b_sun0 + t * mu
        lit = hit_atmosphere & _sunlit(q, b_sun)
        sun = line_depths(medium, q, b_sun, lit, sun_steps, partials)
        total = [depth + sun_c for depth, sun_c in zip(depths, sun)]
        attenuation = jnp.where(lit, jnp.exp(-medium.optical_depth(*total)), 0.0)  # (3,)
        w_R, w_M = (weight * rho_R) * attenuation, (weight * rho_M) * attenuation
        out = (t,) + depths + (scattered_R + w_R, scattered_M + w_M)
        if not partials:
            return out
        # The sums of _view_midpoint's partials, with A, B the Rayleigh and Mie density
        # lengths camera → node → sun.
        (SA_R, SA_M, SB_R, SB_M, dS_R_dHR, dS_M_dHR, dS_R_dHM, dS_M_dHM, d_depth_R, d_depth_M) = carry[3 + n_c:]
        d_depth_R = jnp.where(crossing, d_depth_at_t_b[0], d_depth_R) + gaps[n_c]
        d_depth_M = jnp.where(crossing, d_depth_at_t_b[1], d_depth_M) + gaps[n_c + 1]
        A, B = total[0], total[1]
        d_rho_R, d_rho_M = rho_R * h / (H_R * H_R), rho_M * h / (H_M * H_M)
        dA = d_depth_R + sun[n_c]  # ∂A/∂H_R
        dB = d_depth_M + sun[n_c + 1]  # ∂B/∂H_M
        return out + (
            SA_R + w_R * A, SA_M + w_M * A, SB_R + w_R * B, SB_M + w_M * B,
            dS_R_dHR + (weight * d_rho_R) * attenuation - w_R * beta_R * dA, dS_M_dHR - w_M * beta_R * dA,
            dS_R_dHM - w_R * beta_M * dB, dS_M_dHM + (weight * d_rho_M) * attenuation - w_M * beta_M * dB,
            d_depth_R, d_depth_M,
        )

    zero, zero3 = jnp.zeros_like(length), jnp.zeros_like(medium.beta_R)
    init = (zero,) * (1 + n_c) + (zero3, zero3) + ((zero3,) * 8 + (zero, zero) if partials else ())
    out = jax.lax.fori_loop(0, V, view_node, init)
    t_last, depths, scattered = out[0], out[1:1 + n_c], out[1 + n_c:3 + n_c]
    # The rest of the last piece, and the shadowed stretch if it runs to the end.
    tail = gap(t_last, jnp.where(n_before < V, length, t_a))
    dark_to_the_end = n_before >= V
    depths = tuple(depth + extra + jnp.where(dark_to_the_end, dark, 0.0) for depth, extra, dark in zip(depths, tail, shadow))
    if not partials:
        return depths + scattered
    d_depths = tuple(d_depth + extra + jnp.where(dark_to_the_end, dark, 0.0)
                     for d_depth, extra, dark in zip(out[-2:], tail[n_c:], d_shadow))
    return depths + scattered + out[3 + n_c:-2] + d_depths


class Gauss(AbstractQuadrature):
    """The accurate scheme (:mod:`atmos._integrator` docstring, items 1–3): the planet's
    shadow cut out of the view segment exactly, Gauss–Legendre nodes on each lit piece
    (``view_steps`` in all) and on each line depth (``sun_steps``) in a variable where the
    density is Gaussian (:func:`_view_gauss`, :func:`line_depths`). Its derivative's sums
    are carried in the same loop with ``partials``; the line depths' nodes, which move with
    the scale heights, are differentiated on their own.

    Examples
    --------
    >>> Gauss(view_steps=10, sun_steps=5).max_steps
    256
    """

    name: ClassVar[str] = "gauss"
    glsl_scheme: ClassVar[int] = 1
    max_steps: ClassVar[int] = MAX_GAUSS_STEPS

    def view_sums(self, geometry, medium, length, ends_on_ground, partials=False):
        return _view_gauss(geometry, medium, length, self.view_steps, self.sun_steps, ends_on_ground, partials)

    def sun_depths(self, medium, q, b_sun, lit, partials=False):
        return line_depths(medium, q, b_sun, lit, self.sun_steps, partials)
