r"""Single scattering along one view ray: O'Neil (GPU Gems 2, ch. 16) after Nishita 1993.

The radiance reaching the camera along the ray :math:`x(t) = o + t\,d`, :math:`t\in[t_0,t_1]`, is

.. math::

    I(\lambda) = I_s(\lambda) \sum_{c \in \{R, M\}} K_c(\lambda)\, F(d\cdot s, g_c)
        \int_{t_0}^{t_1} \rho_c(x)\, e^{-\tau(x, x_\odot) - \tau(o_0, x)}\, dt
        \;+\; [\text{ray ends on the planet}]\; I_e\, e^{-\tau(o_0, x(t_1))},

with densities :math:`\rho_c = e^{-h/H_c}` at height :math:`h = |x| - R_p`, optical depth
:math:`\tau(A, B) = \int_A^B \beta_R(\lambda)\rho_R + \beta_M\rho_M\, ds`, extinction
:math:`\beta_R = 4\pi K_R/\lambda^4`, :math:`\beta_M = 4\pi K_M`, scattering constants
:math:`K_R(\lambda) = K_R/\lambda^4`, :math:`K_M(\lambda) = K_M`, :math:`g_R = 0`,
:math:`g_M = g`, and :math:`x_\odot` the point where the sun ray from :math:`x` leaves the
atmosphere. A sample whose sun ray hits the planet is in its shadow and contributes nothing.

Optical depth is kept as two *density lengths* (:math:`\int\rho_R\,ds`, :math:`\int\rho_M\,ds`)
and only turned into per-channel extinction where it is used, so each sample evaluates two
exponentials, not six. The view optical depth to a sample reuses the running sum of the
densities already sampled (no inner loop): :math:`\sum_{j<i}\rho_j\Delta_j + \rho_i\Delta_i/2`,
second-order accurate like the midpoint rule itself.

Two quadratures (``quadrature=``):

``"midpoint"`` — the reference scheme (O'Neil's): ``view_steps`` equal cells on the view
segment, ``sun_steps`` equal cells on each sun ray, one sample at each cell's midpoint.

``"gauss"`` — the same integrals with the three places where midpoint sums lose accuracy
handled exactly or spectrally (``benchmarks/accuracy.py``, float64: p99 error 3e-3 at 10×5,
1e-4 at 12×6 and 3e-5 at 16×8, against 8% for midpoint sums at 16×8):

1. *The shadow boundary.* The planet's shadow is the half-cylinder
   :math:`|x|^2 - (x\cdot s)^2 < R_p^2,\ x\cdot s < 0`; along the view ray that is a quadratic
   in :math:`t`, so the shadowed stretch :math:`[t_a, t_b]` is found in closed form. The
   ``view_steps`` nodes are shared between the lit pieces before and after it in proportion to
   their lengths, and each lit piece gets its own Gauss–Legendre nodes: no node is wasted in
   the dark and the integrand has no kink inside a piece.
2. *Optical depths as line integrals.* Along any straight line :math:`r^2 = p^2 + u^2`
   (:math:`p` the closest approach to the centre, :math:`u` the distance from it), and in
   :math:`w = \operatorname{sign}(u)\sqrt{(r - p)/H}` the height is exactly
   :math:`r - p = Hw^2`: the density is a Gaussian :math:`\rho(p)e^{-w^2}` and
   :math:`dt/dw = 2Hr/\sqrt{H(p + r)}` is smooth. The density length from a point to the top
   of the atmosphere, :math:`D = \int e^{-(p + Hw^2 - R_p)/H}\,dt/dw\,dw` over
   :math:`w \in [\,b/\sqrt{H(r + p)},\ \sqrt{(R_a - p)/H}\,]` (:math:`b` = position · direction),
   is integrated with ``sun_steps`` Gauss–Legendre nodes spread by the algebraic map
   :math:`z = kw/\sqrt{1 + k^2w^2}`, :math:`k = 1/2`, about the interval's densest point,
   which follows the Gaussian's peak: 8 nodes give ~1e-4 on any interval. Air beyond
   :math:`|w| = 4` about the peak (densities below :math:`e^{-16}`) is not sampled.
3. *Sun and view depths.* The sun depth of a sample is :math:`D` towards the sun. The view
   depth to a node is the running sum of the density over the gaps between neighbouring
   nodes (4-point Gauss–Legendre each: the nodes resolve the density, so the gaps are short),
   restarted after the shadowed stretch from a difference of two :math:`D` along the view
   line (taken towards the camera for rays that end on the ground and away from it
   otherwise, so that the line never dips below the surface).

Every ``sqrt`` and every quantity that could blow up on a branch that ``jnp.where`` later
discards is computed from safe arguments ("double where"), so values *and* derivatives are
finite on misses, grazing rays and in the planet's shadow.

The code is written for one ray with scalar arithmetic — a :func:`jax.lax.fori_loop` over the
view cells carrying the running sums, with a short unrolled loop over each sun ray inside —
and vectorised with :func:`jax.vmap`: XLA then fuses each view cell into one loop body over a
batch of rays, which on CPU is several times faster than materialising (rays, view, sun)
arrays. The midpoint scheme's derivative with respect to the atmosphere's optical
parameters is written by hand and carried in the same loop (:func:`_integrate_midpoint_jvp`):
a 5-parameter Jacobian costs about twice the forward pass instead of ten times.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = ["phase_function", "integrate_ray", "ray_sphere", "safe_sqrt", "QUADRATURES", "gauss_legendre"]

#: Quadrature names accepted by ``quadrature=``; the first is the default.
QUADRATURES = ("midpoint", "gauss")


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


def phase_function(mu: Float[Array, ...], g: Float[Array, ...]) -> Float[Array, ...]:
    r"""Cornette–Shanks phase function as used by O'Neil.

    .. math:: F(\theta, g) = \frac{3(1-g^2)}{2(2+g^2)}
              \frac{1+\cos^2\theta}{(1+g^2-2g\cos\theta)^{3/2}}

    Parameters
    ----------
    mu
        :math:`\cos\theta`, the cosine between the view direction and the direction towards
        the sun, in [-1, 1].
    g
        Asymmetry in (-1, 1); ``g = 0`` gives the Rayleigh phase :math:`\tfrac34(1+\mu^2)`.

    Returns
    -------
    The phase function, normalised so that :math:`\oint F\,d\Omega = 4\pi`.

    Examples
    --------
    >>> float(phase_function(1.0, 0.0))
    1.5
    """
    g2 = g * g
    # 1 + g² − 2gμ ≥ (1 − |g|)² > 0 for |g| < 1: no guard needed.
    return 1.5 * (1.0 - g2) / (2.0 + g2) * (1.0 + mu * mu) / (1.0 + g2 - 2.0 * g * mu) ** 1.5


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


def gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes and weights on [-1, 1] (float64; exact for degree ``2n - 1``).

    Examples
    --------
    >>> x, w = gauss_legendre(2)
    >>> [round(float(v), 6) for v in x], float(w.sum())
    ([-0.57735, 0.57735], 2.0)
    """
    return np.polynomial.legendre.leggauss(n)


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


def _line_depth_gauss(q, b, lit, H, R_p, R_a, nodes, weights):
    r"""Density length :math:`\int\rho\,dt` with scale height ``H`` from a point with
    :math:`q = r^2 - R_p^2` to the top of the atmosphere along a ray with
    :math:`b = x\cdot\hat u`, by Gauss–Legendre in :math:`w` where :math:`r(w) = p + Hw^2`
    (see the module docstring, item 2)."""
    q_safe = jnp.where(lit, q, (R_a - R_p) * (R_a + R_p))
    b_safe = jnp.where(lit, b, 0.0)
    r = R_p + _altitude(q_safe, R_p)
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


def _sunlit(q, b_sun):
    """Not in the planet's shadow: the sun ray heads up (x·s ≥ 0) or passes outside R_p
    (``q = |x|² − R_p²`` > (x·s)²)."""
    return ~((b_sun < 0) & (b_sun * b_sun > q))


@functools.lru_cache(maxsize=16)
def _gauss_legendre_table(n_max: int) -> tuple[np.ndarray, np.ndarray]:
    """Row ``n`` holds the ``n`` Gauss–Legendre nodes and weights on [-1, 1], zero-padded to
    ``n_max`` (row 0 is empty), so a traced node count can pick its row. Building it costs
    O(n_max⁴) (an eigenvalue problem per row; 0.6 s for 256), hence the cache and the
    renderer's limit ``MAX_GAUSS_STEPS``."""
    x = np.zeros((n_max + 1, max(n_max, 1)))
    w = np.zeros_like(x)
    for n in range(1, n_max + 1):
        x[n, :n], w[n, :n] = gauss_legendre(n)
    x.flags.writeable = w.flags.writeable = False
    return x, w


#: Gauss–Legendre points for the density between neighbouring view nodes.
_GAP_NODES = 4


def _view_gauss(geometry, length, view_steps, sun_steps, ends_on_ground):
    """Density lengths of the whole view segment and the in-scattering integrals, by the
    ``"gauss"`` scheme (module docstring, items 1–3)."""
    R_p, R_a, H_R, H_M, b0, q0, b_sun0, mu, hit_atmosphere, beta_R, beta_M = geometry
    V = view_steps
    dtype = length.dtype
    sun_nodes, sun_weights = gauss_legendre(sun_steps)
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

    def log_densities(t):
        h = _height(q_at(t), R_p)
        return -h / H_R, -h / H_M

    def gap(a, b):
        """Density lengths from a to b on the view ray, by _GAP_NODES-point Gauss–Legendre
        (the gaps between neighbouring nodes are short: the nodes resolve the density)."""
        def sample(k):
            ln_R, ln_M = log_densities(0.5 * (a + b) + 0.5 * (b - a) * gap_x[k])
            return gap_w[k] * jnp.exp(ln_R), gap_w[k] * jnp.exp(ln_M)

        zero = jnp.zeros_like(length)
        total_R, total_M = _sum_samples(_GAP_NODES, sample, (zero, zero))
        return 0.5 * (b - a) * total_R, 0.5 * (b - a) * total_M

    # Across the shadowed stretch, which may be long and dip into dense air, the view density
    # lengths come from differences of line depths to the top of the atmosphere, along a
    # direction whose line never dips below the ground: towards the camera (−d) for rays
    # that end on the planet, away from it otherwise. depth(t) = ±(D(x_0) − D(x(t))).
    sign = jnp.where(ends_on_ground, -1.0, 1.0).astype(dtype)

    def line_depths(t):
        return [_line_depth_gauss(q_at(t), sign * (b0 + t), hit_atmosphere, H, R_p, R_a, sun_nodes, sun_weights)
                for H in (H_R, H_M)]

    start, before_shadow, after_shadow = line_depths(0.0), line_depths(t_a), line_depths(t_b)
    # Differences of two line depths; rounding may make a short one negative, which a large
    # β would turn into an overflowing exp(−τ): density lengths are ≥ 0.
    depth_at_t_b = [jnp.maximum(sign * (a - b), 0.0) for a, b in zip(start, after_shadow)]
    shadow_R, shadow_M = (jnp.maximum(sign * (a - b), 0.0) for a, b in zip(before_shadow, after_shadow))

    def view_node(i, carry):
        t_prev, depth_R, depth_M, scattered_R, scattered_M = carry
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
        gap_R, gap_M = gap(jnp.where(crossing, t_b, t_prev), t)
        depth_R = jnp.where(crossing, depth_at_t_b[0], depth_R) + gap_R
        depth_M = jnp.where(crossing, depth_at_t_b[1], depth_M) + gap_M
        q = q_at(t)
        h = _height(q, R_p)
        rho_R, rho_M = jnp.exp(-h / H_R), jnp.exp(-h / H_M)
        b_sun = b_sun0 + t * mu
        lit = hit_atmosphere & _sunlit(q, b_sun)
        sun_R = _line_depth_gauss(q, b_sun, lit, H_R, R_p, R_a, sun_nodes, sun_weights)
        sun_M = _line_depth_gauss(q, b_sun, lit, H_M, R_p, R_a, sun_nodes, sun_weights)
        tau = beta_R * (depth_R + sun_R) + beta_M * (depth_M + sun_M)
        attenuation = jnp.where(lit, jnp.exp(-tau), 0.0)  # (3,)
        return (t, depth_R, depth_M,
                scattered_R + (weight * rho_R) * attenuation, scattered_M + (weight * rho_M) * attenuation)

    zero, zero3 = jnp.zeros_like(length), jnp.zeros_like(beta_R)
    t_last, depth_R, depth_M, scattered_R, scattered_M = jax.lax.fori_loop(
        0, V, view_node, (zero, zero, zero, zero3, zero3))
    # The rest of the last piece, and the shadowed stretch if it runs to the end.
    tail_R, tail_M = gap(t_last, jnp.where(n_before < V, length, t_a))
    depth_R = depth_R + tail_R + jnp.where(n_before >= V, shadow_R, 0.0)
    depth_M = depth_M + tail_M + jnp.where(n_before >= V, shadow_M, 0.0)
    return depth_R, depth_M, scattered_R, scattered_M


def integrate_ray(
    params: dict[str, Float[Array, ...]],
    origin: Float[Array, 3],
    direction: Float[Array, 3],
    sun: Float[Array, 3],
    view_steps: int,
    sun_steps: int,
    quadrature: str = "midpoint",
) -> tuple[Float[Array, 3], Float[Array, 3]]:
    """Radiance and background transmittance along one ray (see the module docstring).

    Parameters
    ----------
    params
        Atmosphere fields by schema key, as arrays of the working precision.
    origin, direction, sun
        Ray origin [km], unit view direction, unit direction towards the sun.
    view_steps, sun_steps
        Samples on the view segment and on each sun ray (static).
    quadrature
        ``"midpoint"`` (the reference scheme) or ``"gauss"`` (static).

    Returns
    -------
    radiance
        RGB radiance (same units as ``sun_intensity``).
    transmittance
        RGB transmittance of whatever lies behind the atmosphere along the ray: 1 for a miss,
        :math:`e^{-\\tau}` through the atmosphere, 0 where the opaque planet is hit.
    """
    if quadrature not in QUADRATURES:
        raise ValueError(f"quadrature must be one of {QUADRATURES}, got {quadrature!r}")
    if quadrature == "midpoint":
        return _integrate_midpoint(params, origin, direction, sun, view_steps, sun_steps)
    return _integrate(params, origin, direction, sun, view_steps, sun_steps, quadrature)[:2]


def _ray_setup(params, origin, direction, sun):
    """The view segment, its start x_0 and the per-channel constants (shared by both
    quadratures and by the midpoint scheme's hand-written derivative)."""
    R_p = params["planet_radius"]
    R_a = params["atmosphere_radius"]
    H_R = params["H_R"]
    H_M = params["H_M"]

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

    inv_lambda4 = params["wavelengths"] ** -4.0  # (3,)
    K_R = params["K_R"] * inv_lambda4  # K_R(λ)
    K_M = params["K_M"]
    beta_R = 4.0 * math.pi * K_R  # (3,)
    beta_M = 4.0 * math.pi * K_M

    geometry = (R_p, R_a, H_R, H_M, b0, q0, b_sun0, mu, hit_atmosphere, beta_R, beta_M)
    return geometry, length, hit_planet, K_R, K_M


def _integrate(params, origin, direction, sun, view_steps, sun_steps, quadrature, partials=False):
    """Radiance, transmittance and (``partials=True``, midpoint only) the partial
    derivatives of both with respect to the parameters that the loop can carry."""
    geometry, length, hit_planet, K_R, K_M = _ray_setup(params, origin, direction, sun)
    mu, beta_R, beta_M = geometry[7], geometry[9], geometry[10]
    if quadrature == "gauss":
        sums = _view_gauss(geometry, length, view_steps, sun_steps, hit_planet)
    else:
        sums = _view_midpoint(geometry, length, view_steps, sun_steps, partials)
    depth_R, depth_M, scattered_R, scattered_M = sums[:4]

    # d·s of two unit vectors in floating point may exceed 1 by an ulp or two, which near
    # |g| = 1 can take 1 + g² − 2gμ through zero: the phase sees a cosine.
    mu_phase = jnp.clip(mu, -1.0, 1.0)
    F_R, F_M = phase_function(mu_phase, 0.0), phase_function(mu_phase, params["g"])
    I_s, I_e = params["sun_intensity"], params["surface_color"]
    in_scattered = I_s * (K_R * F_R * scattered_R + K_M * F_M * scattered_M)
    view_transmittance = jnp.exp(-(beta_R * depth_R + beta_M * depth_M))
    surface = jnp.where(hit_planet, I_e * view_transmittance, 0.0)
    transmittance = jnp.where(hit_planet, 0.0, view_transmittance)
    if not partials:
        return in_scattered + surface, transmittance

    # ∂/∂β of the in-scattering sums is −Σ ω ρ_c att × (density length), so the loop's
    # SA (Rayleigh lengths) and SB (Mie lengths) sums give the K derivatives; its dS sums
    # are the H derivatives (see _view_midpoint).
    (SA_R, SA_M, SB_R, SB_M, dS_R_dHR, dS_M_dHR, dS_R_dHM, dS_M_dHM, d_depth_R, d_depth_M) = sums[4:]
    four_pi = 4.0 * math.pi
    g = params["g"]
    _, dF_M_dg = jax.jvp(lambda x: phase_function(mu_phase, x), (g,), (jnp.ones_like(g),))
    ground = hit_planet.astype(K_R.dtype)
    surface_T = ground * I_e * view_transmittance
    # Derivatives with respect to K_R(λ) (per channel), from which K_R and λ follow.
    d_rad_dKRl = I_s * (F_R * scattered_R - four_pi * (K_R * F_R * SA_R + K_M * F_M * SA_M)) - four_pi * depth_R * surface_T
    d_rad = {
        "K_R": d_rad_dKRl * params["wavelengths"] ** -4.0,
        "wavelengths": d_rad_dKRl * (-4.0 * K_R / params["wavelengths"]),
        "K_M": I_s * (F_M * scattered_M - four_pi * (K_R * F_R * SB_R + K_M * F_M * SB_M)) - four_pi * depth_M * surface_T,
        "g": I_s * K_M * dF_M_dg * scattered_M,
        "H_R": I_s * (K_R * F_R * dS_R_dHR + K_M * F_M * dS_M_dHR) - beta_R * d_depth_R * surface_T,
        "H_M": I_s * (K_R * F_R * dS_R_dHM + K_M * F_M * dS_M_dHM) - beta_M * d_depth_M * surface_T,
        "sun_intensity": K_R * F_R * scattered_R + K_M * F_M * scattered_M,
        "surface_color": ground * view_transmittance,
    }
    T = transmittance
    d_trans = {
        "K_R": -four_pi * params["wavelengths"] ** -4.0 * depth_R * T,
        "wavelengths": -four_pi * depth_R * (-4.0 * K_R / params["wavelengths"]) * T,
        "K_M": -four_pi * depth_M * T,
        "H_R": -beta_R * d_depth_R * T,
        "H_M": -beta_M * d_depth_M * T,
    }
    return in_scattered + surface, transmittance, d_rad, d_trans


#: Parameters whose derivatives the midpoint loop carries; tangents of the others (radii)
#: or of the rays themselves fall back to differentiating the loop.
_CARRIED = ("K_R", "K_M", "g", "H_R", "H_M", "wavelengths", "sun_intensity", "surface_color")


@functools.partial(jax.custom_jvp, nondiff_argnums=(4, 5))
def _integrate_midpoint(params, origin, direction, sun, view_steps, sun_steps):
    return _integrate(params, origin, direction, sun, view_steps, sun_steps, "midpoint")


@functools.partial(_integrate_midpoint.defjvp, symbolic_zeros=True)
def _integrate_midpoint_jvp(view_steps, sun_steps, primals, tangents):
    r"""Forward-mode derivative of the midpoint scheme in one pass: the loop carries, next to
    its sums, the sums whose combinations are the partial derivatives with respect to the
    scattering constants, g, the scale heights, the wavelengths and the two intensities
    (exact derivatives of the discrete sums: the sample positions do not depend on them).
    That costs a few multiply-adds per sample where differentiating the loop generically
    costs several times the forward pass. Any other tangent (radii, rays, sun) takes the
    generic path."""
    params, origin, direction, sun = primals
    t_params, t_origin, t_direction, t_sun = tangents

    def is_zero(t):
        return isinstance(t, jax.custom_derivatives.SymbolicZero)

    generic = not all(is_zero(t) for t in (t_origin, t_direction, t_sun)) or any(
        not is_zero(t) for k, t in t_params.items() if k not in _CARRIED)
    if generic:
        def instantiate(t, x):
            return jnp.zeros_like(x) if is_zero(t) else t

        tangents = jax.tree.map(instantiate, tangents, primals, is_leaf=is_zero)
        return jax.jvp(lambda *a: _integrate(*a, view_steps, sun_steps, "midpoint"), primals, tangents)

    radiance, transmittance, d_rad, d_trans = _integrate(
        params, origin, direction, sun, view_steps, sun_steps, "midpoint", partials=True)
    t_rad = jnp.zeros_like(radiance)
    t_trans = jnp.zeros_like(transmittance)
    for key in _CARRIED:
        t = t_params[key]
        if is_zero(t):
            continue
        # Vector parameters act channel by channel (their derivative is diagonal).
        t_rad = t_rad + d_rad[key] * t
        if key in d_trans:
            t_trans = t_trans + d_trans[key] * t
    return (radiance, transmittance), (t_rad, t_trans)
