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

Two quadratures (``quadrature=``, a name in :data:`QUADRATURES`; each is a subclass of
:class:`AbstractQuadrature`, :class:`Midpoint` and :class:`Gauss`, found by name in
:data:`QUADRATURE_SCHEMES`):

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
arrays. Either scheme's derivative with respect to the atmosphere's optical parameters is
written by hand and carried in the same loop (:func:`atmos._integrator._ray._integrate_jvp`):
the view samples do not move with them, so the loop carries exact derivatives of its sums;
only the ``"gauss"`` line depths' nodes move with the scale heights, and each is
differentiated on its own (one forward-mode tangent serves both). A 5-parameter Jacobian
costs about twice the forward pass (midpoint) and three times (gauss) instead of five to
eleven times (``benchmarks/fit_speed.py``, part e).
"""

from __future__ import annotations

# The package, in dependency order (each module imports only those above it):
#
#   _geometry   rays against spheres, |x|² − R² without cancellation, the planet's shadow
#   _phase      the Cornette–Shanks phase function
#   _density    the Medium (an atmosphere as the integrator takes it, with its static Physics),
#               heights for densities, and the unrolled sum over samples both schemes use
#   _quadrature AbstractQuadrature: static step counts, the view sums and sun depths each scheme
#               computes its own way, its GLSL scheme and step limit
#   _midpoint   the "midpoint" view and sun sums, with the sums its derivative needs (Midpoint)
#   _gauss      Gauss–Legendre tables, line depths (Rayleigh, Mie, ozone) and the "gauss" view sums,
#               with the same sums for its derivative (Gauss)
#   _registry   the schemes by name (QUADRATURES, quadrature_scheme, glsl_scheme_index)
#   _transmittance  the transmittance table: computation, precomputation, lookup
#   _multiple   the multiple-scattering tables (Ψ_lm moments, sky irradiance) and their lookup
#               along a view ray
#   _view_table the orders ≥ 2 seen from one origin, tabulated by direction, and its lookup
#   _ray        the view segment, a scheme's sums combined into radiance (with the lit
#               ground and, given tables, multiple scattering), the custom_jvp combining any
#               scheme's partial sums, and integrate_ray
#
# Names other modules import from here; the private ones are semi-public for tests.
from ._density import FULL_PHYSICS, Medium, Physics, float_dtype
from ._gauss import MAX_GAUSS_STEPS, Gauss, gauss_legendre
from ._geometry import _shadow_interval as _shadow_interval
from ._geometry import norm2_minus_square, ray_sphere, safe_sqrt
from ._midpoint import Midpoint
from ._multiple import DEFAULT_TABLE_SIZES, REALTIME_TABLE_SIZES, ScatteringTables, TableSizes, scattering_tables
from ._phase import phase_function
from ._quadrature import MAX_STEPS, AbstractQuadrature
from ._ray import _CARRIED as _CARRIED
from ._ray import _integrate as _integrate
from ._ray import integrate_ray
from ._registry import QUADRATURE_SCHEMES, QUADRATURES, glsl_scheme_index, quadrature_scheme
from ._view_table import DEFAULT_VIEW_TABLE_SIZES, ViewTable, ViewTableSizes, view_table

#: Scattering modes accepted by ``scattering=``; the first is the default.
SCATTERINGS = ("single", "multiple")

__all__ = ["phase_function", "integrate_ray", "ray_sphere", "safe_sqrt", "QUADRATURES", "SCATTERINGS", "gauss_legendre",
           "Physics", "FULL_PHYSICS", "Medium", "ScatteringTables", "TableSizes", "DEFAULT_TABLE_SIZES", "REALTIME_TABLE_SIZES",
           "scattering_tables", "AbstractQuadrature", "Midpoint", "Gauss", "QUADRATURE_SCHEMES", "quadrature_scheme",
           "glsl_scheme_index", "MAX_STEPS", "MAX_GAUSS_STEPS", "norm2_minus_square", "float_dtype", "ViewTable",
           "ViewTableSizes", "DEFAULT_VIEW_TABLE_SIZES", "view_table"]
