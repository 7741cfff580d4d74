r"""A brute-force, float64 reference for all orders of scattering (slow; for validation only).

:func:`radiance_by_order` computes, for given view rays, the radiance that scattered exactly
0, 1, 2, … times, by successive orders of scattering on a fine grid, without any of the
approximations of a fast method (no isotropic or two-stream assumption, no separation of
the sky into a "multiple-scattering LUT"). It exists to measure the error of such methods.

The physics (lengths in km, per channel: RGB or a spectrum)
-------------------------------------------------------------
Heights :math:`h = |x| - R_p`; densities :math:`\rho_R = e^{-h/H_R}`, :math:`\rho_M = e^{-h/H_M}`,
:math:`\rho_O = \max(0, 1 - |h - h_O|/w_O)`; scattering :math:`\sigma_R = 4\pi K_R\lambda^{-4}\rho_R`,
:math:`\sigma_M = 4\pi K_M s_\lambda\rho_M`; extinction
:math:`\sigma_t = \sigma_R + 4\pi(K_M + K_{MA})s_\lambda\rho_M + 4\pi K_O\rho_O`, with the aerosol's
spectral factor :math:`s_\lambda = (\lambda/0.55\,\mu m)^{-\alpha}` (Ångström); phase functions
:math:`p_R = F(\mu, 0)/4\pi` (Cornette–Shanks, :func:`atmos.phase_function`) and
:math:`p_M = [(1 - w)F(\mu, g) + wF(\mu, g_2)]/4\pi`. The sun is parallel light of irradiance :math:`I_s` from the direction
:math:`s`; the planet an opaque Lambertian sphere of albedo :math:`a` that also emits
:math:`I_e` (seen, but lighting nothing). With :math:`T` the transmittance,

.. math::

    L(x, \omega) = \int_0^{t_e} T\,J(x + t\omega, \omega)\,dt + [\text{ground at } z]\;T(x, z)\,L_g(z),

    J(y, \omega) = \sum_c \sigma_c(y)\Big[p_c(s\cdot\omega)\,I_s T_\odot(y)
        + \oint p_c(\omega'\cdot\omega)\,L(y, \omega')\,d\omega'\Big],

    L_g(z) = I_e + \tfrac{a}{\pi}\Big[I_s T_\odot(z)\max(n\cdot s, 0)
        + \int_{n\cdot\omega' > 0} L(z, \omega')\,n\cdot\omega'\,d\omega'\Big],

with :math:`T_\odot = 0` in the planet's shadow. Order :math:`n` is the light that scattered
(in the air or on the ground) exactly :math:`n` times; :math:`I_e` is order 0.

The method
----------
With the sun fixed, the radiance field depends on four numbers: the radius :math:`r`, the
cosine :math:`\mu_s` between the local zenith and the sun, and the view direction's zenith
cosine :math:`\mu` and azimuth :math:`\varphi` from the sun's azimuth (the field is mirror
symmetric in :math:`\varphi`). All geometry below uses these invariants.

1. *Grids.* Radii :math:`h = (R_a - R_p)x^2` (dense near the ground, for Mie's scale height);
   sun zenith angles :math:`\theta_s` 7.5 times denser about 97° than at the poles (twilight:
   the shadow's edge sweeps through the atmosphere while the sun is 0–15° below the ground's
   horizon, and the field falls by orders of magnitude within a few degrees); at
   each radius a direction quadrature: Gauss–Legendre in :math:`\mu` on the sky
   :math:`[\mu_h, 1]` and, separately, on the ground :math:`[-1, \mu_h]`
   (:math:`\mu_h = -\sqrt{1 - R_p^2/r^2}`, so the radiance's jump at the horizon falls
   between nodes) times a uniform azimuth rule. :math:`L_n` is stored at these nodes,
   :math:`L_n(r_i, \theta_{s,j}, \mu_k(r_i), \varphi_l)`.
2. *Order 1 on the grid:* exact single scattering along every grid ray (the planet's shadow
   found in closed form and integrated around, sun transmittance from a fine table of
   optical depths in :math:`(r, \mu_s)` relative to the horizon) plus the sunlit ground.
3. *Order n + 1 on the grid:* the in-scattered radiance
   :math:`S_c(\omega) = \oint p_c(\omega\cdot\omega')L_n(\omega')d\omega'` by the direction
   quadrature (each discrete phase row renormalised to 1, so no energy is gained or lost)
   on a regular grid of output directions (:math:`S` is smooth in direction, unlike
   :math:`L`); then every grid ray is marched again with
   :math:`J = \sum_c \sigma_c(y)S_c(y, \omega)`, :math:`\sigma_c` exact and :math:`S_c`
   interpolated (multilinearly in :math:`r, \theta_s, \theta, \varphi`), plus the ground lit by
   the irradiance of :math:`L_n`.
4. *The gather,* for the requested rays: order 0 and 1 exactly (as in 2, but the sun's
   optical depth integrated for every sample, not tabulated); order :math:`n \ge 2` by
   integrating :math:`T J_n` along the ray, :math:`J_n` at each sample for the exact view
   direction from the direction quadrature of :math:`L_{n-1}` (interpolated in
   :math:`r, \theta_s` only), plus the ground lit by :math:`L_{n-1}`.
5. *Interpolation in log-radiance.* Every interpolation of a grid field (:math:`S_c`,
   :math:`L_n`, the ground irradiance) is of :math:`\log(f + c)`, :math:`c = 10^{-9}\max f`
   per channel: geometric where the field is bright, so exact for the exponential fall of
   the field across the terminator (linear interpolation overestimated twilight's orders
   ≥ 2 by 2.5× at 16 sun angles), and linear where it is below :math:`c` (exact zeros stay
   finite).

Every line integral uses Gauss–Legendre panels (8 nodes) in the variable
:math:`\varsigma = \operatorname{sign}(u)\sqrt{r - p}` (:math:`p` the line's closest approach
to the centre, :math:`u` the signed distance from it): the height is :math:`p - R_p +
\varsigma^2` and :math:`dt/d\varsigma = 2r/\sqrt{2p + \varsigma^2}` is smooth, so equal panels
in :math:`\varsigma` follow the exponential densities on vertical and grazing rays alike.
Optical depths to each node are cumulative panel sums plus the integral of the panel's
interpolating polynomial up to the node.

Accuracy and cost
-----------------
Measured on 24 rays per view type (camera 200 m up with random sky and 4 ground directions,
or from space at random points of the disc), |a − b| / total radiance, median / p95, with
``orders=4`` (the tail estimate on top) for "fine" against "finest" — ``"fine"`` in every
direction about 1.5 times finer (radii 44, sun angles 108, 20 + 14 μ nodes, 36 azimuths,
4 grid panels; not in :data:`RESOLUTIONS`, it takes 5 minutes at 4 orders):

=====================================  ==================  ==================
view                                   fine vs finest      coarse vs fine
=====================================  ==================  ==================
ground, twilight (sun 4° below)        7.7e-4 / 4.0e-3     8.6e-3 / 3.0e-2
ground, hazy (K_M × 10, sun 30° up)    1.7e-4 / 6.7e-4     2.7e-3 / 9.0e-3
ground, noon (sun 70° up)              1.4e-4 / 3.0e-4     6.4e-4 / 3.0e-3
space view of Earth                    1.1e-4 / 3.7e-4     5.0e-4 / 3.3e-3
Mars-like thin (mars_thin.scene.json)  2.5e-4 / 1.1e-3     2.2e-3 / 6.8e-3
=====================================  ==================  ==================

The twilight p95 is the 4 rays that look down at the shadowed ground (pure multiple
scattering, about 0.4% low). At twilight only the sun angles mattered: from a 16-angle
"coarse", doubling them changed the radiance by 7%, doubling the radii, the directions,
the in-scattering table or the panels far less. Before the log-radiance interpolation and
the twilight-dense θ_s grid, coarse and fine disagreed at twilight by 42% / 170%.
``"fine"`` takes 1.2–2.7 minutes at 4 orders and about twice that at 8, per atmosphere and
sun direction on 2 busy cores; ``"coarse"`` 20–40 s.

References
----------
E. Bruneton and F. Neyret, "Precomputed Atmospheric Scattering", Computer Graphics Forum
27(4), 2008 (the invariants, successive orders on a grid).
S. Chandrasekhar, *Radiative Transfer*, Dover, 1960 (orders of scattering).
W. M. Cornette and J. G. Shanks, "Physically reasonable analytic expression for the
single-scattering phase function", Applied Optics 31(16), 1992.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from ._schema import MIE_REFERENCE_WAVELENGTH

__all__ = ["radiance_by_order", "RESOLUTIONS"]

#: Named grid resolutions. Keys: ``radii`` (levels from ground to top), ``sun_angles`` (sun
#: zenith angles), ``sky_nodes`` / ``ground_nodes`` (Gauss–Legendre nodes in μ above and below
#: the local horizon), ``azimuths`` (uniform azimuths on the full circle, even),
#: ``s_zeniths`` / ``s_azimuths`` (the in-scattering table's directions: zenith angles on
#: [0, π], azimuths on [0, π]), ``grid_panels`` (8-node panels per piece of a grid ray),
#: ``view_panels`` (per piece of a requested ray), ``sun_panels`` (per sun ray, order 1),
#: ``table`` ((radii, cosines) of the sun's optical-depth table). A dict with some of these
#: keys overrides ``"fine"``.
RESOLUTIONS: dict[str, dict[str, object]] = {
    "coarse": dict(radii=12, sun_angles=48, sky_nodes=8, ground_nodes=6, azimuths=12, s_zeniths=24,
                   s_azimuths=13, grid_panels=3, view_panels=8, sun_panels=6, table=(96, 384)),
    "fine": dict(radii=30, sun_angles=96, sky_nodes=16, ground_nodes=10, azimuths=28, s_zeniths=32,
                 s_azimuths=17, grid_panels=3, view_panels=16, sun_panels=12, table=(256, 1024)),
}
#: Gauss–Legendre nodes per panel of every line integral.
NODES_PER_PANEL = 8
# A stand-in for ±∞ in interval arithmetic along a ray [km].
_FAR = 1e30


# -- parameters --------------------------------------------------------------------------


def _medium(atmosphere) -> dict[str, jnp.ndarray]:
    """The atmosphere's optical constants as float64 arrays (per channel where they vary)."""
    get = lambda key: np.asarray(getattr(atmosphere, key), dtype=np.float64)  # noqa: E731
    four_pi = 4.0 * math.pi
    spectrum = (get("wavelengths") / MIE_REFERENCE_WAVELENGTH) ** -get("angstrom_exponent")
    med = {
        "R_p": get("planet_radius"), "R_a": get("atmosphere_radius"),
        "beta_R": four_pi * get("K_R") / get("wavelengths") ** 4,
        # Ångström's law: Mie scattering and absorption ∝ (λ/0.55 µm)^−α, per channel.
        "beta_M": four_pi * get("K_M") * spectrum, "beta_ME": four_pi * (get("K_M") + get("K_MA")) * spectrum,
        "beta_O": four_pi * get("K_O"), "H_R": get("H_R"), "H_M": get("H_M"),
        "ozone_height": get("ozone_height"), "ozone_half_width": get("ozone_half_width"),
        "g": get("g"), "g2": get("g2"), "g2_weight": get("g2_weight"), "I_s": get("sun_intensity"), "I_e": get("surface_color"), "albedo": get("surface_albedo"),
    }
    return {k: jnp.asarray(v, dtype=jnp.float64) for k, v in med.items()}


def _resolution(resolution) -> dict[str, object]:
    if isinstance(resolution, str):
        if resolution not in RESOLUTIONS:
            raise ValueError(f"resolution must be one of {', '.join(RESOLUTIONS)} or a dict, got {resolution!r}")
        return dict(RESOLUTIONS[resolution])
    unknown = set(resolution) - set(RESOLUTIONS["fine"])
    if unknown:
        raise ValueError(f"unknown resolution keys {sorted(unknown)}")
    res = {**RESOLUTIONS["fine"], **resolution}
    if res["azimuths"] % 2:
        raise ValueError("resolution['azimuths'] must be even (the mirror of every azimuth is a node)")
    return res


# -- the medium --------------------------------------------------------------------------


def _extinction(med, h):
    """Extinction σ_t [km⁻¹] at heights h [km], shape h.shape + (3,)."""
    rho_R = jnp.exp(-h / med["H_R"])
    rho_M = jnp.exp(-h / med["H_M"])
    rho_O = jnp.maximum(0.0, 1.0 - jnp.abs(h - med["ozone_height"]) / med["ozone_half_width"])
    return rho_R[..., None] * med["beta_R"] + rho_M[..., None] * med["beta_ME"] + rho_O[..., None] * med["beta_O"]


def _scattering(med, h):
    """Rayleigh σ_R and Mie σ_M scattering coefficients [km⁻¹], each h.shape + (channels,)."""
    return jnp.exp(-h / med["H_R"])[..., None] * med["beta_R"], jnp.exp(-h / med["H_M"])[..., None] * med["beta_M"]


def _phase(mu, g):
    """Cornette–Shanks phase function normalised to ∮p dω = 1 [sr⁻¹] (atmos's F / 4π)."""
    g2 = g * g
    return 1.5 * (1.0 - g2) / (2.0 + g2) * (1.0 + mu * mu) / (1.0 + g2 - 2.0 * g * mu) ** 1.5 / (4.0 * math.pi)


def _phases(med):
    """The Rayleigh and Mie phase functions of cosines, each normalised to 1 [sr⁻¹]; Mie
    with its second lobe, (1 − w) p(g) + w p(g2)."""
    w = med["g2_weight"]
    return (lambda mu: _phase(mu, 0.0),
            lambda mu: (1.0 - w) * _phase(mu, med["g"]) + w * _phase(mu, med["g2"]))


# -- geometry along a line -----------------------------------------------------------------


def _sqrt(x):
    return jnp.sqrt(jnp.maximum(x, 0.0))


def _segment(med, r0, mu0):
    """The part [t0, t1] [km] of the ray from radius r0 with zenith cosine mu0 that lies in
    the atmosphere, and whether it ends on the ground (t0 = t1 and False for a miss)."""
    R_p, R_a = med["R_p"], med["R_a"]
    b = r0 * mu0
    disc_a = b * b - (r0 - R_a) * (r0 + R_a)
    disc_g = b * b - (r0 - R_p) * (r0 + R_p)
    ground = (disc_g >= 0.0) & (b < 0.0)
    t_ground = -b - _sqrt(disc_g)
    t_exit = -b + _sqrt(disc_a)
    t_enter = jnp.where(r0 > R_a, -b - _sqrt(disc_a), 0.0)
    crosses = (disc_a > 0.0) & (t_exit > 0.0) | (r0 <= R_a)
    t1 = jnp.where(ground, t_ground, t_exit)
    t0 = jnp.maximum(t_enter, 0.0)
    t0 = jnp.where(crosses, t0, 0.0)
    t1 = jnp.where(crosses, jnp.maximum(t1, t0), 0.0)
    return t0, t1, ground & crosses


def _shadow(med, r0, mu0, mu_s0, nu, t0, t1):
    """The stretch [ta, tb] ⊂ [t0, t1] of the ray in the planet's shadow (ta = tb = t1 if none).

    The shadow is the half cylinder |y|² − (y·s)² < R_p², y·s < 0; along the ray
    y·s = r0 μ_s0 + tν and |y|² = r0² + 2t r0 μ0 + t², a quadratic inequality in t.
    """
    R_p = med["R_p"]
    a0 = r0 * mu_s0
    b = r0 * mu0
    A = (1.0 - nu) * (1.0 + nu)
    B = b - a0 * nu
    C = r0 * r0 * (1.0 - mu_s0) * (1.0 + mu_s0) - R_p * R_p
    disc = B * B - A * C
    root = _sqrt(disc)
    # The stable pair of roots of A t² + 2B t + C: q/A and C/q with q = −(B + sign(B)√disc).
    q = -(B + jnp.where(B >= 0.0, root, -root))
    q_safe = jnp.where(q == 0.0, 1.0, q)
    A_safe = jnp.where(A > 1e-14, A, 1.0)
    r1, r2 = q / A_safe, C / q_safe
    cyl_lo = jnp.where(A > 1e-14, jnp.minimum(r1, r2), jnp.where(C < 0.0, -_FAR, _FAR))
    cyl_hi = jnp.where(A > 1e-14, jnp.maximum(r1, r2), jnp.where(C < 0.0, _FAR, -_FAR))
    cyl_lo = jnp.where((A > 1e-14) & (disc <= 0.0), _FAR, cyl_lo)
    nu_safe = jnp.where(nu == 0.0, 1.0, nu)
    cut = -a0 / nu_safe
    half_lo = jnp.where(nu > 0.0, -_FAR, jnp.where(nu < 0.0, cut, jnp.where(a0 < 0.0, -_FAR, _FAR)))
    half_hi = jnp.where(nu > 0.0, cut, jnp.where(nu < 0.0, _FAR, jnp.where(a0 < 0.0, _FAR, -_FAR)))
    ta = jnp.maximum(jnp.maximum(cyl_lo, half_lo), t0)
    tb = jnp.minimum(jnp.minimum(cyl_hi, half_hi), t1)
    empty = ta >= tb
    return jnp.where(empty, t1, ta), jnp.where(empty, t1, tb)


@functools.cache
def _panel_rule(q: int):
    """q-point Gauss–Legendre nodes x, weights w on [-1, 1] and the matrix
    A[j, m] = ∫_{-1}^{x_j} ℓ_m(x) dx of the Lagrange basis (integrals up to each node)."""
    x, w = np.polynomial.legendre.leggauss(q)
    vander = np.polynomial.legendre.legvander(x, q - 1)  # P_n(x_j)
    coeffs = np.linalg.inv(vander)  # ℓ_m(x) = Σ_n coeffs[n, m] P_n(x), since ℓ_m(x_j) = δ_jm
    A = np.zeros((q, q))
    for n in range(q):
        c = np.zeros(q)
        c[n] = 1.0
        integral = np.polynomial.legendre.legint(c, lbnd=-1.0)
        A += np.outer(np.polynomial.legendre.legval(x, integral), coeffs[n])
    return x, w, A


def _line_nodes(med, r0, mu0, breaks, panels):
    """Gauss–Legendre nodes on the pieces between consecutive ``breaks`` (..., K+1) [km].

    Returns a dict of arrays of shape (..., K, panels, q): ``t`` [km], ``r`` [km], ``w`` (the
    weights for ∫dt) and ``tau`` (..., K, panels, q, 3), the optical depth from breaks[..., 0]
    to each node; and ``tau_end`` (..., 3), to breaks[..., -1].
    """
    x, w, A = (jnp.asarray(a) for a in _panel_rule(NODES_PER_PANEL))
    b = r0 * mu0
    p = r0 * _sqrt((1.0 - mu0) * (1.0 + mu0))
    u = breaks + b[..., None]
    r_br = jnp.sqrt(p[..., None] ** 2 + u * u)
    s_br = u / jnp.sqrt(r_br + p[..., None])  # ς = sign(u)√(r − p), without cancellation
    frac = jnp.linspace(0.0, 1.0, panels + 1)
    edges = s_br[..., :-1, None] + (s_br[..., 1:, None] - s_br[..., :-1, None]) * frac  # (..., K, P+1)
    s_a = edges[..., :-1]
    ds = edges[..., 1:] - s_a  # (..., K, P)
    s = s_a[..., None] + ds[..., None] * (x + 1.0) / 2.0  # (..., K, P, q)
    pp = p[..., None, None, None]
    root = jnp.sqrt(jnp.maximum(2.0 * pp + s * s, 1e-300))
    t = -b[..., None, None, None] + s * root
    dtds = 2.0 * (pp + s * s) / root
    r = pp + s * s
    f = _extinction(med, r - med["R_p"]) * dtds[..., None]  # dτ/dς
    half = (ds / 2.0)[..., None]
    panel_tau = jnp.sum(f * (w[:, None] * half[..., None]), axis=-2)  # (..., K, P, 3)
    shape = panel_tau.shape
    flat = panel_tau.reshape(shape[:-3] + (-1, shape[-1]))
    before = jnp.cumsum(flat, axis=-2) - flat  # exclusive sums over panels in ray order
    before = before.reshape(shape)
    partial = jnp.einsum("jm,...mc->...jc", A, f) * half[..., None]
    tau = before[..., None, :] + partial
    return {"t": t, "r": r, "w": w * (ds[..., None] / 2.0) * dtds, "tau": tau,
            "tau_end": jnp.sum(flat, axis=-2)}


def _along(r0, mu0, mu_s0, nu, t, r):
    """Zenith cosines of the view (μ) and of the sun (μ_s) at distance t along a ray."""
    mu = jnp.clip((r0 * mu0 + t) / r, -1.0, 1.0)
    mu_s = jnp.clip((r0 * mu_s0 + t * nu) / r, -1.0, 1.0)
    return mu, mu_s


def _cos_azimuth(mu, mu_s, nu):
    """cos of the azimuth between the view and the sun about the local zenith (1 where
    either is vertical: the field is then symmetric)."""
    den = jnp.sqrt(jnp.maximum((1.0 - mu * mu) * (1.0 - mu_s * mu_s), 0.0))
    return jnp.where(den > 1e-12, jnp.clip((nu - mu * mu_s) / jnp.where(den > 1e-12, den, 1.0), -1.0, 1.0), 1.0)


def _horizon(med, r):
    """Cosine of the local horizon's zenith angle, −√(1 − R_p²/r²) (0 on the ground)."""
    R_p = med["R_p"]
    return -_sqrt((r - R_p) * (r + R_p)) / r


def _direction_nodes(med, r, sky, ground):
    """Zenith cosines (..., ground + sky) and weights of the μ quadrature at radius r:
    Gauss–Legendre on [−1, μ_h] (ground) and [μ_h, 1] (sky)."""
    xg, wg = np.polynomial.legendre.leggauss(ground)
    xs, ws = np.polynomial.legendre.leggauss(sky)
    mu_h = _horizon(med, r)[..., None]
    mu_ground = -1.0 + (mu_h + 1.0) * (jnp.asarray(xg) + 1.0) / 2.0
    mu_sky = mu_h + (1.0 - mu_h) * (jnp.asarray(xs) + 1.0) / 2.0
    w = jnp.concatenate([(mu_h + 1.0) / 2.0 * jnp.asarray(wg), (1.0 - mu_h) / 2.0 * jnp.asarray(ws)], axis=-1)
    return jnp.concatenate([mu_ground, mu_sky], axis=-1), w


# -- grids ---------------------------------------------------------------------------------


def _radius_grid(med, n):
    x = np.linspace(0.0, 1.0, n)
    R_p, R_a = float(med["R_p"]), float(med["R_a"])
    r = R_p + (R_a - R_p) * x**2
    r[-1] = R_a
    return r


def _sun_angle_grid(n):
    """n sun zenith angles [rad] on [0, π], densest (7.5 times the poles') about 97°.

    Twilight needs them most: there the field falls by orders of magnitude within a few
    degrees of θ_s (the sun 0–15° below the horizon of points up to the top of the
    atmosphere), while on the day side it changes slowly. The nodes are equally spaced in
    the integral of the density 0.4 + 2.6 exp(−((θ − 97°)/15°)²).
    """
    theta = np.linspace(0.0, 180.0, 4001)
    density = 0.4 + 2.6 * np.exp(-(((theta - 97.0) / 15.0) ** 2))
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]))])
    grid = np.radians(np.interp(np.linspace(0.0, 1.0, n), cdf / cdf[-1], theta))
    grid[0], grid[-1] = 0.0, math.pi
    return grid


def _fractional_index(value, grid):
    """(i, f): value lies between grid[i] and grid[i + 1] at fraction f (clamped to the grid)."""
    n = grid.shape[0]
    x = jnp.interp(value, grid, jnp.arange(n, dtype=jnp.float64))
    i = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, n - 2)
    return i, jnp.clip(x - i, 0.0, 1.0)


# -- the sun's transmittance ---------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("panels",))
def _sun_depth(med, r, mu_s, panels):
    """Optical depth [–] (..., 3) from radius r towards the sun at zenith cosine mu_s, to the
    top of the atmosphere (finite also where the planet blocks the sun; callers mask)."""
    t0, t1, _ = _segment(med, r, mu_s)
    # Through the ground if blocked: the line integral still ends at the far top.
    b = r * mu_s
    t1 = -b + _sqrt(b * b - (r - med["R_a"]) * (r + med["R_a"]))
    nodes = _line_nodes(med, r, mu_s, jnp.stack([t0, t1], axis=-1), panels)
    return nodes["tau_end"]


def _sun_table(med, shape):
    """Optical depth to the sun tabulated on radii h = H x² and, at each, cosines
    μ = μ_h + (1 − μ_h) v, v ∈ [0, 1] (the lit side of the horizon only)."""
    n_r, n_v = shape
    r = jnp.asarray(_radius_grid(med, n_r))
    v = jnp.linspace(0.0, 1.0, n_v)
    rows = []
    for chunk in np.array_split(np.arange(n_r), max(1, n_r // 16)):
        rr = r[chunk][:, None]
        mu_h = _horizon(med, rr)
        mu = jnp.clip(mu_h + (1.0 - mu_h) * v, -1.0, 1.0)
        rows.append(_sun_depth(med, jnp.broadcast_to(rr, mu.shape), mu, 16))
    return jnp.concatenate(rows, axis=0)


def _sun_transmittance_table(med, table, r, mu_s):
    """T_⊙ (..., 3) from the table; 0 below the horizon (the planet's shadow)."""
    n_r, n_v = table.shape[:2]
    R_p, R_a = med["R_p"], med["R_a"]
    x = jnp.sqrt(jnp.clip((r - R_p) / (R_a - R_p), 0.0, 1.0)) * (n_r - 1)
    mu_h = _horizon(med, r)
    v = jnp.clip((mu_s - mu_h) / (1.0 - mu_h), 0.0, 1.0) * (n_v - 1)
    i = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, n_r - 2)
    j = jnp.clip(jnp.floor(v).astype(jnp.int32), 0, n_v - 2)
    fi, fj = (x - i)[..., None], (v - j)[..., None]
    tau = ((1 - fi) * (1 - fj) * table[i, j] + fi * (1 - fj) * table[i + 1, j]
           + (1 - fi) * fj * table[i, j + 1] + fi * fj * table[i + 1, j + 1])
    return jnp.where((mu_s >= mu_h)[..., None], jnp.exp(-tau), 0.0)


# -- order 1 -------------------------------------------------------------------------------


def _single_scattering(med, r0, mu0, mu_s0, nu, panels, sun):
    """Order 0 and order 1 radiance (..., 3) along rays given by their invariants.

    ``sun`` is a function (r, μ_s) → T_⊙ (..., 3), tabulated or exact. Returns (order 0,
    order 1, ground flag, ray transmittance).
    """
    t0, t1, ground = _segment(med, r0, mu0)
    ta, tb = _shadow(med, r0, mu0, mu_s0, nu, t0, t1)
    nodes = _line_nodes(med, r0, mu0, jnp.stack([t0, ta, tb, t1], axis=-1), panels)
    r, t = nodes["r"], nodes["t"]
    _, mu_s = _along(r0[..., None, None, None], mu0[..., None, None, None], mu_s0[..., None, None, None],
                     nu[..., None, None, None], t, r)
    h = r - med["R_p"]
    sigma_R, sigma_M = _scattering(med, h)
    nu_b = nu[..., None, None, None, None]
    rayleigh, mie = _phases(med)
    scatter = sigma_R * rayleigh(nu_b) + sigma_M * mie(nu_b)
    lit = jnp.asarray([1.0, 0.0, 1.0])[:, None, None, None]
    integrand = scatter * sun(r, mu_s) * jnp.exp(-nodes["tau"]) * (nodes["w"][..., None] * lit)
    order1 = med["I_s"] * jnp.sum(integrand, axis=(-4, -3, -2))
    transmittance = jnp.exp(-nodes["tau_end"])
    # The ground point: r = R_p, its sun cosine from the same invariants.
    mu_s_ground = jnp.clip((r0 * mu_s0 + t1 * nu) / med["R_p"], -1.0, 1.0)
    sun_ground = sun(jnp.broadcast_to(med["R_p"], mu_s_ground.shape), mu_s_ground)
    lit_ground = med["albedo"] / math.pi * med["I_s"] * sun_ground * jnp.maximum(mu_s_ground, 0.0)[..., None]
    gmask = ground[..., None]
    order1 = order1 + jnp.where(gmask, transmittance * lit_ground, 0.0)
    order0 = jnp.where(gmask, transmittance * med["I_e"], 0.0)
    return order0, order1, ground, transmittance


@functools.partial(jax.jit, static_argnames=("panels",))
def _grid_order1(med, table, r0, mu0, mu_s0, nu, panels):
    sun = functools.partial(_sun_transmittance_table, med, table)
    return _single_scattering(med, r0, mu0, mu_s0, nu, panels, sun)[1]


@functools.partial(jax.jit, static_argnames=("panels", "sun_panels"))
def _gather_order01(med, r0, mu0, mu_s0, nu, panels, sun_panels):
    def sun(r, mu_s):
        blocked = mu_s < _horizon(med, r)
        return jnp.where(blocked[..., None], 0.0, jnp.exp(-_sun_depth(med, r, mu_s, sun_panels)))

    order0, order1, _, _ = _single_scattering(med, r0, mu0, mu_s0, nu, panels, sun)
    return order0, order1


# -- orders n ≥ 2 on the grid ----------------------------------------------------------------


def _azimuths(n):
    """Full-circle azimuths 2πl/n and the folded weight of each of the n/2 + 1 stored ones."""
    phi = 2.0 * math.pi * np.arange(n) / n
    fold = np.minimum(np.arange(n), n - np.arange(n))  # stored index of each azimuth
    counts = np.bincount(fold, minlength=n // 2 + 1).astype(np.float64)
    return phi, fold, counts * (2.0 * math.pi / n)


@functools.partial(jax.jit, static_argnames=("sky", "ground", "azimuths", "s_zeniths", "s_azimuths"))
def _inscatter(med, r, L, sky, ground, azimuths, s_zeniths, s_azimuths):
    """S_c(r, θ_s, θ, φ) (n_s, s_zeniths, s_azimuths, 2, 3) = ∮ p_c(ω·ω') L(ω') dω' at radius r
    from L (n_s, n_μ, n_φ/2+1, 3) by the direction quadrature, rows normalised to 1."""
    mu_k, w_k = _direction_nodes(med, r, sky, ground)  # (n_μ,)
    phi, fold, _ = _azimuths(azimuths)
    theta_a = jnp.linspace(0.0, math.pi, s_zeniths)
    phi_b = jnp.linspace(0.0, math.pi, s_azimuths)
    cos_a, sin_a = jnp.cos(theta_a), jnp.sin(theta_a)
    sin_k = _sqrt(1.0 - mu_k * mu_k)
    dphi = phi_b[:, None] - jnp.asarray(phi)[None, :]  # (b, l)
    cosg = (cos_a[:, None, None, None] * mu_k[None, None, :, None]
            + sin_a[:, None, None, None] * sin_k[None, None, :, None] * jnp.cos(dphi)[None, :, None, :])
    weights = (w_k[:, None] * (2.0 * math.pi / azimuths))[None, None]  # (1, 1, k, l)
    out = []
    for phase in _phases(med):
        P = phase(cosg) * weights  # (a, b, k, l)
        P = P / jnp.sum(P, axis=(-2, -1), keepdims=True)
        P_fold = jnp.zeros(P.shape[:-1] + (azimuths // 2 + 1,)).at[..., jnp.asarray(fold)].add(P)
        out.append(jnp.einsum("abkl,jklc->jabc", P_fold, L))
    return jnp.stack(out, axis=-2)


def _interp_S(S, grids, r, theta_s, theta, phi):
    """Multilinear interpolation of S (n_r, n_s, n_θ, n_φ, 2, 3) at (r, θ_s, θ, φ)."""
    r_grid, ts_grid = grids
    n_t, n_p = S.shape[2], S.shape[3]
    i, fi = _fractional_index(r, r_grid)
    j, fj = _fractional_index(theta_s, ts_grid)
    xt = jnp.clip(theta / math.pi, 0.0, 1.0) * (n_t - 1)
    k = jnp.clip(jnp.floor(xt).astype(jnp.int32), 0, n_t - 2)
    fk = xt - k
    xp = jnp.clip(phi / math.pi, 0.0, 1.0) * (n_p - 1)
    m = jnp.clip(jnp.floor(xp).astype(jnp.int32), 0, n_p - 2)
    fm = xp - m
    shape = i.shape
    # One gather of the 2×2×2×2 block around each point (much faster on CPU than 16 gathers).
    block = jax.vmap(lambda a, b, c, d: jax.lax.dynamic_slice(S, (a, b, c, d) + (jnp.int32(0),) * (S.ndim - 4), (2, 2, 2, 2) + S.shape[4:]))(
        i.ravel(), j.ravel(), k.ravel(), m.ravel())
    pair = lambda f: jnp.stack([1.0 - f.ravel(), f.ravel()], axis=-1)  # noqa: E731
    out = jnp.einsum("na,nb,nc,nd,nabcdxy->nxy", pair(fi), pair(fj), pair(fk), pair(fm), block)
    return out.reshape(shape + S.shape[4:])


def _interp_1d(values, grid, x):
    i, f = _fractional_index(x, grid)
    f = f[..., None]
    return (1 - f) * values[i] + f * values[i + 1]


#: The offset of the log-radiance that grid fields are interpolated in, relative to the
#: field's largest value (per channel): values far above it are interpolated geometrically,
#: values far below it linearly (and exact zeros stay finite).
LOG_FLOOR = 1e-9


def _to_log(values):
    """(log(values + c), c) with c = LOG_FLOOR × the largest value per channel (last axis).

    Across the terminator the field falls by orders of magnitude within a few degrees of
    θ_s and kilometres of r, roughly exponentially; linear interpolation of such a field
    overestimates it between nodes (by 2.5× at twilight on the "coarse" grid), while the
    interpolation of its logarithm is exact for an exponential.
    """
    c = LOG_FLOOR * jnp.max(values.reshape(-1, values.shape[-1]), axis=0) + 1e-300
    return jnp.log(values + c), c


def _from_log(log_values, c):
    """The inverse of :func:`_to_log` (clamped at 0 against rounding where values ≈ 0)."""
    return jnp.maximum(jnp.exp(log_values) - c, 0.0)


@functools.partial(jax.jit, static_argnames=("panels",))
def _grid_order_n(med, S, E, grids, r0, mu0, mu_s0, nu, panels):
    """L_n (..., 3) on grid rays from the in-scattering S of L_{n−1} and the ground
    irradiance E (n_s, 3) of L_{n−1}, both as :func:`_to_log` pairs."""
    t0, t1, ground = _segment(med, r0, mu0)
    nodes = _line_nodes(med, r0, mu0, jnp.stack([t0, t1], axis=-1), panels)
    r, t = nodes["r"], nodes["t"]
    ex = lambda a: a[..., None, None, None]  # noqa: E731
    mu, mu_s = _along(ex(r0), ex(mu0), ex(mu_s0), ex(nu), t, r)
    phi = jnp.arccos(_cos_azimuth(mu, mu_s, ex(nu)))
    S_here = _from_log(_interp_S(S[0], grids, r, jnp.arccos(mu_s), jnp.arccos(mu), phi), S[1])
    sigma_R, sigma_M = _scattering(med, r - med["R_p"])
    J = sigma_R * S_here[..., 0, :] + sigma_M * S_here[..., 1, :]
    L = jnp.sum(J * jnp.exp(-nodes["tau"]) * nodes["w"][..., None], axis=(-4, -3, -2))
    mu_s_ground = jnp.clip((r0 * mu_s0 + t1 * nu) / med["R_p"], -1.0, 1.0)
    E_ground = _from_log(_interp_1d(E[0], grids[1], jnp.arccos(mu_s_ground)), E[1])
    return L + jnp.where(ground[..., None], jnp.exp(-nodes["tau_end"]) * med["albedo"] / math.pi * E_ground, 0.0)


def _irradiance(med, L0, sky, ground, azimuths):
    """Ground irradiance (n_s, 3) of L on the ground level (n_s, n_μ, n_φ/2+1, 3)."""
    mu_k, w_k = _direction_nodes(med, med["R_p"], sky, ground)
    _, _, folded = _azimuths(azimuths)
    up = jnp.where(mu_k > 0.0, mu_k * w_k, 0.0)
    return jnp.einsum("k,l,jklc->jc", up, jnp.asarray(folded), L0)


# -- orders n ≥ 2 at the requested rays --------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("panels", "sky", "ground", "azimuths"))
def _gather_setup(med, r0, mu0, mu_s0, nu, panels, sky, ground, azimuths):
    """Per-node quantities of the requested rays that every order n ≥ 2 shares."""
    t0, t1, hit = _segment(med, r0, mu0)
    nodes = _line_nodes(med, r0, mu0, jnp.stack([t0, t1], axis=-1), panels)
    r, t = nodes["r"][..., 0, :, :], nodes["t"][..., 0, :, :]  # (n, P, q)
    ex = lambda a: a[..., None, None]  # noqa: E731
    mu, mu_s = _along(ex(r0), ex(mu0), ex(mu_s0), ex(nu), t, r)
    cos_phi = _cos_azimuth(mu, mu_s, ex(nu))
    sin_phi = _sqrt(1.0 - cos_phi**2)
    mu_k, w_k = _direction_nodes(med, r, sky, ground)  # (n, P, q, k)
    phi, _, _ = _azimuths(azimuths)
    sin_v = _sqrt(1.0 - mu * mu)
    sin_k = _sqrt(1.0 - mu_k * mu_k)
    # cos(φ_v − φ_l) = cos φ_v cos φ_l + sin φ_v sin φ_l
    cos_dphi = cos_phi[..., None] * jnp.cos(phi) + sin_phi[..., None] * jnp.sin(phi)  # (n, P, q, l)
    cosg = mu[..., None, None] * mu_k[..., :, None] + (sin_v[..., None, None] * sin_k[..., :, None]) * cos_dphi[..., None, :]
    weights = w_k[..., :, None] * (2.0 * math.pi / azimuths)
    P = []
    for phase in _phases(med):
        p = phase(cosg) * weights
        P.append(p / jnp.sum(p, axis=(-2, -1), keepdims=True))
    sigma_R, sigma_M = _scattering(med, r - med["R_p"])
    Tw = jnp.exp(-nodes["tau"][..., 0, :, :, :]) * nodes["w"][..., 0, :, :, None]
    mu_s_ground = jnp.clip((r0 * mu_s0 + t1 * nu) / med["R_p"], -1.0, 1.0)
    ground_weight = jnp.where(hit[..., None], jnp.exp(-nodes["tau_end"]) * med["albedo"] / math.pi, 0.0)
    return dict(r=r, theta_s=jnp.arccos(mu_s), P_R=P[0], P_M=P[1], sigma_R=sigma_R * Tw, sigma_M=sigma_M * Tw,
                theta_ground=jnp.arccos(mu_s_ground), ground_weight=ground_weight)


@functools.partial(jax.jit, static_argnames=("azimuths",))
def _gather_order_n(setup, L, E, grids, azimuths):
    """Order n (n, 3) at the requested rays from the grid's L_{n−1} and its ground irradiance
    (both as :func:`_to_log` pairs)."""
    r_grid, ts_grid = grids
    i, fi = _fractional_index(setup["r"], r_grid)
    j, fj = _fractional_index(setup["theta_s"], ts_grid)
    _, fold, _ = _azimuths(azimuths)
    Lf = L[0][..., jnp.asarray(fold), :]  # (n_r, n_s, k, l, 3)
    here = 0.0
    for di, wi in ((0, 1 - fi), (1, fi)):
        for dj, wj in ((0, 1 - fj), (1, fj)):
            here = here + (wi * wj)[..., None, None, None] * Lf[i + di, j + dj]
    here = _from_log(here, L[1])
    S_R = jnp.einsum("...kl,...klc->...c", setup["P_R"], here)
    S_M = jnp.einsum("...kl,...klc->...c", setup["P_M"], here)
    inscatter = jnp.sum(setup["sigma_R"] * S_R + setup["sigma_M"] * S_M, axis=(-3, -2))
    return inscatter + setup["ground_weight"] * _from_log(_interp_1d(E[0], ts_grid, setup["theta_ground"]), E[1])


# -- the public function ---------------------------------------------------------------------


def radiance_by_order(atmosphere, origins, directions, sun_direction, *, orders: int = 8, resolution="fine",
                      tail: bool = True, chunk: int = 8) -> np.ndarray:
    r"""Radiance of each scattering order along view rays, by brute force in float64.

    Parameters
    ----------
    atmosphere
        An :class:`atmos.Atmosphere` (every parameter is used, including ``K_MA``, ``K_O``,
        the ozone layer and ``surface_albedo``).
    origins
        (N, 3) ray origins [km] outside the planet, in the atmosphere or in space.
    directions
        (N, 3) view directions (normalised here).
    sun_direction
        (3,) direction towards the sun (normalised here).
    orders
        The highest order computed, ≥ 1.
    resolution
        ``"fine"`` (the reference; about 4 minutes per atmosphere and sun direction on two busy cores),
        ``"coarse"`` (seconds; for tests) or a dict overriding some of ``"fine"``'s
        :data:`RESOLUTIONS`.
    tail
        Add to the last order the geometric-series estimate of all higher orders,
        :math:`L_N q/(1 - q)` with :math:`q = L_N/L_{N-1}` per ray and channel (clipped to
        [0, 0.9]); with ``tail=False`` the last entry is order ``orders`` alone.
    chunk
        Requested rays per batch of the gather (bounds its memory, about 30 MB a ray at
        ``"fine"``).

    Returns
    -------
    (N, orders + 1, 3) float64 radiance: ``[:, 0]`` the surface's own emission ``I_e`` seen
    through the air, ``[:, 1]`` single scattering plus the directly sunlit ground, ``[:, n]``
    light scattered exactly n times. ``.sum(axis=1)`` is the total radiance and
    ``[:, 2:].sum(axis=1)`` its multiple-scattering part.

    Examples
    --------
    Orders 0 and 1 need no grid (seconds); higher orders build one first (minutes at
    ``"fine"``, so not run here):

    >>> import atmos, atmos.reference
    >>> atm = atmos.preset("earth_full")
    >>> L = atmos.reference.radiance_by_order(atm, [[0, 0, 6360.5]], [[0, 0.6, 0.8]], [0, 0, 1], orders=1)
    >>> L.shape, bool(L[0, 1, 2] > L[0, 1, 0])  # the sky is bluer than red
    ((1, 2, 3), True)
    >>> L = atmos.reference.radiance_by_order(atm, [[0, 0, 6360.5]], [[0, 0.6, 0.8]], [0, 0, 1])  # doctest: +SKIP
    >>> L[:, 2:].sum(axis=1)  # the multiple-scattering part  # doctest: +SKIP
    """
    if int(orders) != orders or orders < 1:
        raise ValueError(f"orders must be a whole number >= 1, got {orders!r}")
    orders = int(orders)
    res = _resolution(resolution)
    origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    directions = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    sun = np.asarray(sun_direction, dtype=np.float64)
    sun = sun / np.linalg.norm(sun)
    with jax.enable_x64(True):
        med = _medium(atmosphere)
        r0 = np.linalg.norm(origins, axis=-1)
        if np.any(r0 <= float(med["R_p"])):
            raise ValueError("every origin must be outside the planet")
        inv = dict(r0=r0, mu0=np.sum(origins * directions, -1) / r0, mu_s0=origins @ sun / r0, nu=directions @ sun)
        inv = {k: jnp.asarray(np.clip(v, -1.0, 1.0) if k != "r0" else v) for k, v in inv.items()}
        out = np.zeros((len(origins), orders + 1, med["beta_R"].shape[-1]))
        if orders >= 2:
            Ls, Es, grids = _grid_orders(med, res, orders - 1)
            Ls, Es = [_to_log(L) for L in Ls], [_to_log(E) for E in Es]
        for start in range(0, len(origins), chunk):
            part = {k: v[start:start + chunk] for k, v in inv.items()}
            n = part["r0"].shape[0]
            if n < chunk:  # pad to one compiled shape with copies of the first ray
                part = {k: jnp.concatenate([v, jnp.repeat(v[:1], chunk - n)]) for k, v in part.items()}
            rays = (part["r0"], part["mu0"], part["mu_s0"], part["nu"])
            o0, o1 = _gather_order01(med, *rays, 2 * res["view_panels"], res["sun_panels"])
            out[start:start + n, 0], out[start:start + n, 1] = np.asarray(o0)[:n], np.asarray(o1)[:n]
            if orders < 2:
                continue
            setup = _gather_setup(med, *rays, res["view_panels"], res["sky_nodes"], res["ground_nodes"], res["azimuths"])
            for order in range(2, orders + 1):
                value = _gather_order_n(setup, Ls[order - 2], Es[order - 2], grids, res["azimuths"])
                out[start:start + n, order] = np.asarray(value)[:n]
    if tail and orders >= 3:
        last, before = out[:, -1], out[:, -2]
        ratio = np.clip(np.divide(last, before, out=np.zeros_like(last), where=before > 0), 0.0, 0.9)
        out[:, -1] = last / (1.0 - ratio)
    return out


def _grid_orders(med, res, highest):
    """L_1 … L_highest on the grid (each (n_r, n_s, n_μ, n_φ/2+1, 3)) and their ground
    irradiances (n_s, 3), with the grids (radii [km], sun zenith angles [rad])."""
    r_grid = _radius_grid(med, res["radii"])
    ts_grid = _sun_angle_grid(res["sun_angles"])
    grids = (jnp.asarray(r_grid), jnp.asarray(ts_grid))
    sky, ground, azimuths = res["sky_nodes"], res["ground_nodes"], res["azimuths"]
    phi = 2.0 * math.pi * np.arange(azimuths // 2 + 1) / azimuths
    table = _sun_table(med, res["table"])

    def rays(r):
        mu_k, _ = _direction_nodes(med, jnp.asarray(r), sky, ground)
        mu_s = jnp.cos(jnp.asarray(ts_grid))[:, None, None]
        mu = mu_k[None, :, None]
        nu = mu * mu_s + _sqrt(1 - mu * mu) * _sqrt(1 - mu_s * mu_s) * jnp.cos(jnp.asarray(phi))[None, None, :]
        shape = (len(ts_grid), sky + ground, len(phi))
        return (jnp.full(shape, r), jnp.broadcast_to(mu, shape), jnp.broadcast_to(mu_s, shape),
                jnp.clip(nu, -1.0, 1.0))

    L = jnp.stack([_grid_order1(med, table, *rays(r), res["grid_panels"]) for r in r_grid])
    Ls, Es = [L], [_irradiance(med, L[0], sky, ground, azimuths)]
    for _ in range(highest - 1):
        S = jnp.stack([_inscatter(med, jnp.asarray(r), L[i], sky, ground, azimuths, res["s_zeniths"],
                                  res["s_azimuths"]) for i, r in enumerate(r_grid)])
        S, E = _to_log(S), _to_log(Es[-1])
        L = jnp.stack([_grid_order_n(med, S, E, grids, *rays(r), res["grid_panels"]) for r in r_grid])
        Ls.append(L)
        Es.append(_irradiance(med, L[0], sky, ground, azimuths))
    return Ls, Es, grids
