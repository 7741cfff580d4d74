r"""The light of orders ≥ 2 seen from one point, tabulated by direction (a *view table*, after
Hillaire's 2020 sky-view table): what :func:`multiple_scattering_view` marches along each view
ray, computed along a few thousand directions instead and interpolated per ray.

**Why.** The orders ≥ 2 seen along a ray cost a second march: at every cell a bilinear lookup
of 15 moments × 3 channels and their harmonics (:func:`._multiple.multiple_source`), 3–5× the
single scattering of a 512² image. But from one origin the result is a function of the
direction alone, and a smooth one — :math:`J` has degree ≤ 4 in direction, and the path
through the air changes smoothly except across the horizon — so a table of it over the
sphere of directions, built once per image, replaces the per-ray march by one interpolation.

**Coordinates.** At the origin (radius r, zenith :math:`\hat z`), a direction has zenith
angle :math:`\theta` and azimuth :math:`\varphi \in [0, \pi]` from the sun's (the field is
mirror-symmetric about the plane of the zenith and the sun). The planet's edge is at
:math:`\theta_h = \pi/2 + \arctan(\sqrt{r^2 - R_p^2}/R_p)` (the horizon seen from the ground,
the planet's limb from space), and the sky ends at :math:`\theta_{top}` (0 inside the
atmosphere; the atmosphere's limb :math:`\pi/2 + \arctan(\sqrt{r^2 - R_a^2}/R_a)` from
space). The table has two parts that meet at :math:`\theta_h` and are never interpolated
across it — a ray just below the horizon ends on the ground at the tangent point, one just
above runs on through as much air again, so the light jumps there (Bruneton's 2017 tables
split at the horizon for the same reason):

* the sky, :math:`x = \sqrt{(\theta_h - \theta)/(\theta_h - \theta_{top})}`;
* the ground, :math:`x = \sqrt{(\theta - \theta_h)/(\pi - \theta_h)}`;

each × :math:`\varphi/\pi`, nodes equally spaced in both. The square roots crowd the nodes
about the horizon, where the path changes fastest (Hillaire's compression). A ray uses the
part its own set-up says it is in (``hit_planet``), so a node's side and a ray's always
agree; the node at :math:`x = 0` is the tangent ray itself, taken as the limit from its side.

**What is stored, and how it is interpolated.** Not the light L scattered by the air but
L/ℓ, ℓ the ray's length in the atmosphere — the mean of :math:`T J` along the ray, which a
ray of length 0 (the sky's last node from space, grazing the top) still has — and, for the
ground part, apart from it the ground's reflection of the sky's light :math:`\tfrac{a}{\pi}E\,T`:
from a camera 2 m up, L grows from 0 straight down to a 5 km path at the horizon, and L/ℓ
barely changes. Each is kept as its logarithm (plus 10⁻⁶ of its largest value, so that 0
stays finite) and interpolated by Catmull–Rom splines in both coordinates, sampled four
times per node interval when the table is built (:func:`catmull_rom_matrix`; a ray then
interpolates bilinearly between those samples, as cheap as a bilinear lookup of the nodes):
across the terminator seen from space the light falls by orders of magnitude between nodes,
which linear interpolation of the light overshot by 10–100%, and the spline in the logarithm
halves the bilinear one's error from space. Measured against the per-ray
march (``benchmarks/multiple_scattering.py``, "the view table against the per-ray march"):
≤ 0.02% at p95 from the ground (0.17% in an optically thick haze), 0.7–1.4% at p95 from space,
where the terminator is the worst.

Jacobians stay exact: the table is built by the same differentiable march, and the lookup is
a spline of it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._geometry import _safe_div, norm2_minus_square, ray_sphere, safe_sqrt
from ._multiple import ScatteringTables, multiple_scattering_parts


class ViewTableSizes(NamedTuple):
    """Nodes of a :class:`ViewTable` (static)."""

    sky: int = 32  # zenith angles between the sky's end and the horizon
    ground: int = 32  # zenith angles between the horizon and the nadir
    azimuths: int = 32  # azimuths from the sun's, over a half turn (both ends included)
    upsampling: int = 4  # the spline's points per node interval, between which rays interpolate linearly

    @property
    def rays(self) -> int:
        """The directions marched to build the table."""
        return (self.sky + self.ground) * self.azimuths

    def pays_for(self, rays: int) -> bool:
        """Whether a view of ``rays`` rays from one origin is worth the table: at least twice
        the directions it marches."""
        return rays >= 2 * self.rays


#: The view table that ``render`` and the fits build (``benchmarks/multiple_scattering.py`` measures it).
DEFAULT_VIEW_TABLE_SIZES = ViewTableSizes()


class ViewTable(eqx.Module):
    """The light of orders ≥ 2 seen from one origin, by direction (module docstring): a
    pytree of arrays, used in place of :class:`ScatteringTables` by
    :func:`atmos.internal.integrate_ray` for rays from that origin. Per unit sun intensity.

    Attributes
    ----------
    table
        (n_sky' + n_ground', n_φ', 2C) the sky's rows, then the ground's, on the spline's
        points (:attr:`ViewTableSizes.upsampling` per node interval): in the first C
        channels log(L/ℓ + floor) — L the light scattered towards the origin by the air
        along the ray, ℓ the ray's length in the atmosphere —, in the last C log(G + floor)
        of the ground's reflection of the sky's light G (the floor, on the sky's rows).
    floor
        (2C,) 10⁻⁶ of each channel's largest L/ℓ and G: below it the interpolation is linear.
    frame
        (3, 3) the zenith at the origin, the unit vector towards the sun's azimuth, and their
        cross product.
    horizon, top
        θ_h and θ_top [rad].
    sky_rows
        n_sky' (static).
    """

    table: Float[Array, "rows n_phi C2"]
    floor: Float[Array, " C2"]
    frame: Float[Array, "3 3"]
    horizon: Float[Array, ""]
    top: Float[Array, ""]
    sky_rows: int = eqx.field(static=True)


def _frame(origin, sun):
    """The zenith at ``origin`` and two unit vectors across it, the first towards the sun's
    azimuth (any, where the sun is at the zenith or the nadir)."""
    up = origin / jnp.linalg.norm(origin)
    across = sun - jnp.dot(sun, up) * up
    # The sun on the vertical: the field is symmetric about every vertical plane; take the
    # axis least aligned with the zenith.
    axis = jnp.eye(3, dtype=up.dtype)[jnp.argmin(jnp.abs(up))]
    fallback = axis - jnp.dot(axis, up) * up
    norm2 = jnp.dot(across, across)
    use = norm2 > 1e-12
    across = jnp.where(use, across, fallback)
    x_axis = across / jnp.sqrt(jnp.dot(across, across))
    return jnp.stack([up, x_axis, jnp.cross(up, x_axis)])


def _limbs(medium, origin):
    """θ_h (the planet's edge) and θ_top (the sky's end) seen from ``origin``."""
    R_p, R_a = medium.R_p, medium.R_a
    q = norm2_minus_square(origin, R_p)  # r² − R_p², accurate for a camera metres up
    horizon = 0.5 * math.pi + jnp.arctan2(safe_sqrt(q), R_p)
    q_top = norm2_minus_square(origin, R_a)
    top = jnp.where(q_top > 0, 0.5 * math.pi + jnp.arctan2(safe_sqrt(q_top), R_a), 0.0)
    return horizon, top


def _segment(medium, origin, direction, sun, ground: bool):
    """The set-up of ``_ray._ray_setup`` for a node's ray, its side forced (``ground``,
    static): the segment ends on the planet's near root, or at the top of the atmosphere,
    whatever rounding says of a tangent ray. Every node looks into the atmosphere (between
    θ_top and π), so it is taken to meet it, the sky's last node from space as the limit of
    a ray that grazes its top."""
    R_p, R_a = medium.R_p, medium.R_a
    # ray_sphere's roots: formed without cancellation (a ray straight down from 2 m up ends
    # 2 m away, not as the difference of two numbers ~6360), and −b on a tangent.
    _, t_in, _ = ray_sphere(jnp.dot(origin, direction), norm2_minus_square(origin, R_a))
    x0 = origin + jnp.maximum(t_in, 0.0) * direction
    b0 = jnp.dot(x0, direction)
    q0 = norm2_minus_square(x0, R_p)
    if ground:
        _, end, _ = ray_sphere(b0, q0)  # the near root
    else:
        _, _, end = ray_sphere(b0, q0 - (R_a - R_p) * (R_a + R_p))
    hit_atmosphere = jnp.ones((), bool)
    geometry = (b0, q0, jnp.dot(x0, sun), jnp.dot(direction, sun), hit_atmosphere)
    return geometry, jnp.maximum(end, 0.0), hit_atmosphere & ground


def _node_directions(frame, cos_thetas, n_phi):
    """(n_θ, n_φ, 3) unit directions at zenith cosines ``cos_thetas`` and azimuths 0 … π."""
    up, x_axis, y_axis = frame
    phis = jnp.linspace(0.0, math.pi, n_phi, dtype=cos_thetas.dtype)
    sin_t = safe_sqrt(1.0 - cos_thetas * cos_thetas)[:, None, None]
    return sin_t * (jnp.cos(phis)[None, :, None] * x_axis + jnp.sin(phis)[None, :, None] * y_axis) \
        + cos_thetas[:, None, None] * up


def view_table(medium, tables: ScatteringTables, origin, sun, view_steps: int,
               sizes: ViewTableSizes = DEFAULT_VIEW_TABLE_SIZES) -> ViewTable:
    """The :class:`ViewTable` of the orders ≥ 2 seen from ``origin`` [km] (working precision)
    with the unit sun direction ``sun``, each node marched by
    :func:`._multiple.multiple_scattering_view` with ``view_steps`` cells (static, as the
    rays it stands for)."""
    frame = _frame(origin, sun)
    horizon, top = _limbs(medium, origin)
    dtype = origin.dtype
    # The sky: zenith angles from the horizon up, crowded about it.
    x_sky = jnp.linspace(0.0, 1.0, sizes.sky, dtype=dtype)
    cos_sky = jnp.cos(horizon - (horizon - top) * x_sky ** 2)
    # The ground: zenith angles from the horizon down, crowded about it.
    x_ground = jnp.linspace(0.0, 1.0, sizes.ground, dtype=dtype)
    cos_ground = jnp.cos(horizon + (math.pi - horizon) * x_ground ** 2)
    parts = {}
    for name, ground, cosines in (("sky", False, cos_sky), ("ground", True, cos_ground)):
        directions = _node_directions(frame, cosines, sizes.azimuths)

        def node(direction, ground=ground):
            geometry, length, hit_planet = _segment(medium, origin, direction, sun, ground)
            return multiple_scattering_parts(medium, tables, geometry, length, hit_planet, view_steps,
                                             per_length=True)

        parts[name] = jax.vmap(jax.vmap(node))(directions)
    # Per unit length: the light scattered along a short ray grows with its length, and varies
    # little otherwise. Logarithms: across the terminator seen from space the light falls by
    # orders of magnitude between nodes, which linear interpolation overshoots by 10–100%.
    (sky_in, _), (ground_in, ground_light) = parts["sky"], parts["ground"]
    tiny = jnp.finfo(dtype).tiny
    floor = jnp.maximum(1e-6 * jnp.concatenate([jnp.maximum(jnp.max(sky_in, axis=(0, 1)),
                                                            jnp.max(ground_in, axis=(0, 1))),
                                                jnp.max(ground_light, axis=(0, 1))]), tiny)
    sky = jnp.log(jnp.concatenate([sky_in, jnp.zeros_like(sky_in)], axis=-1) + floor)
    ground = jnp.log(jnp.concatenate([ground_in, ground_light], axis=-1) + floor)
    # Catmull–Rom splines through the nodes, sampled `upsampling` times per interval: the
    # rays' bilinear lookups then cost what one of the nodes would (a spline per ray costs
    # four times the gathers).
    phi = jnp.asarray(catmull_rom_matrix(sizes.azimuths, sizes.upsampling, mirrored=True), dtype)
    sky, ground = (jnp.einsum("ai,ijc,bj->abc", jnp.asarray(catmull_rom_matrix(part.shape[0], sizes.upsampling),
                                                            dtype), part, phi) for part in (sky, ground))
    return ViewTable(jnp.concatenate([sky, ground]), floor, frame, horizon, top, sky.shape[0])


def catmull_rom_matrix(n: int, upsampling: int, mirrored: bool = False) -> np.ndarray:
    """The (upsampling (n − 1) + 1, n) matrix of the Catmull–Rom spline through n equally
    spaced nodes, at ``upsampling`` equally spaced points per interval (the nodes among them).
    Past its ends the nodes continue linearly (2 f₀ − f₁), or, ``mirrored``, as their mirror
    image (f₋₁ = f₁: azimuths 0 … π of a field symmetric about both ends).

    Examples
    --------
    Through the nodes, and exact for quadratics between the inner ones (the linear
    continuation makes the end intervals first-order):

    >>> import numpy as np
    >>> m = catmull_rom_matrix(6, 4)
    >>> error = m @ np.linspace(0.0, 1.0, 6) ** 2 - np.linspace(0.0, 1.0, 21) ** 2
    >>> bool(np.allclose(m[::4], np.eye(6))), bool(np.abs(error[4:-4]).max() < 1e-12)
    (True, True)
    """
    points = upsampling * (n - 1) + 1
    matrix = np.zeros((points, n))
    for k in range(points):
        i = min(k // upsampling, n - 2)
        t = k / upsampling - i
        weights = 0.5 * np.array([-t ** 3 + 2 * t ** 2 - t, 3 * t ** 3 - 5 * t ** 2 + 2, -3 * t ** 3 + 4 * t ** 2 + t,
                                  t ** 3 - t ** 2])
        for offset, w in zip(range(-1, 3), weights):
            node = i + offset
            if 0 <= node < n:
                matrix[k, node] += w
            elif mirrored:
                matrix[k, 1 if node < 0 else n - 2] += w
            else:  # the linear continuation of the two nodes at that end
                end, inner = (0, 1) if node < 0 else (n - 1, n - 2)
                matrix[k, end] += 2.0 * w
                matrix[k, inner] -= w
    return matrix


def view_table_lookup(view: ViewTable, medium, direction, length, hit_atmosphere, hit_planet):
    """The radiance (C,) of orders ≥ 2 along ``direction`` from the table's origin, whose
    segment in the atmosphere is ``length`` long: the table's part on the ray's side of the
    horizon (``hit_planet``), bilinear in the logarithm; 0 where the ray misses the atmosphere."""
    up, x_axis, y_axis = view.frame
    cos_t = jnp.dot(direction, up)
    x, y = jnp.dot(direction, x_axis), jnp.abs(jnp.dot(direction, y_axis))
    # atan2 of the direction's components: finite derivatives at the poles ("double where").
    sin_t = safe_sqrt(x * x + y * y)
    pole = sin_t == 0
    phi = jnp.where(pole, 0.0, jnp.arctan2(y, jnp.where(pole, 1.0, x)))
    theta = jnp.arctan2(sin_t, cos_t)
    x_sky = safe_sqrt(_safe_div(view.horizon - theta, view.horizon - view.top))
    x_ground = safe_sqrt(_safe_div(theta - view.horizon, math.pi - view.horizon))
    # One bilinear lookup in the part on the ray's side, never across the horizon.
    n_rows, n_phi = view.table.shape[:2]
    first, rows = jnp.where(hit_planet, view.sky_rows, 0), jnp.where(hit_planet, n_rows - view.sky_rows, view.sky_rows)
    f_row = jnp.clip(jnp.where(hit_planet, x_ground, x_sky), 0.0, 1.0) * (rows - 1)
    i = jnp.clip(jnp.floor(f_row), 0, rows - 2)
    f_phi = jnp.clip(phi / math.pi, 0.0, 1.0) * (n_phi - 1)
    j = jnp.clip(jnp.floor(f_phi), 0, n_phi - 2)
    a_row, a_phi = f_row - i, f_phi - j
    k = (first + i.astype(jnp.int32)) * n_phi + j.astype(jnp.int32)
    corners = view.table.reshape((n_rows * n_phi,) + view.table.shape[2:])[jnp.stack([k, k + 1, k + n_phi,
                                                                                        k + n_phi + 1])]
    log_value = (corners[0] * (1.0 - a_phi) + corners[1] * a_phi) * (1.0 - a_row) \
        + (corners[2] * (1.0 - a_phi) + corners[3] * a_phi) * a_row
    value = jnp.maximum(jnp.exp(log_value) - view.floor, 0.0)
    channels = value.shape[0] // 2
    radiance = length * value[:channels]
    if medium.physics.lit_ground:
        radiance = radiance + jnp.where(hit_planet, value[channels:], 0.0)
    return medium["sun_intensity"] * jnp.where(hit_atmosphere, radiance, 0.0)
