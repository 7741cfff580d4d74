"""Rendering rays and images: jit-compiled, vmapped per ray, tiled for bounded memory."""

from __future__ import annotations

import collections
import functools
import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from ._atmosphere import Atmosphere, _is_traced
from ._camera import BYTES_PER_PIXEL, MAX_COORDINATE, Camera
from ._devices import render_devices
from ._errors import SceneError
from ._integrator import (
    DEFAULT_TABLE_SIZES,
    DEFAULT_VIEW_TABLE_SIZES,
    MAX_GAUSS_STEPS,
    MAX_STEPS,
    QUADRATURE_SCHEMES,
    QUADRATURES,
    SCATTERINGS,
    Medium,
    ScatteringTables,
    TableSizes,
    ViewTable,
    ViewTableSizes,
    float_dtype,
    integrate_ray,
    norm2_minus_square,
    scattering_tables,
    view_table,
)
from ._rays import Rays, view_positions, view_rays, view_shape, view_size
from ._resources import check_memory
from ._schema import is_real_array

__all__ = ["render_rays", "render", "check_steps", "check_quadrature", "check_scattering", "atmosphere_tables",
           "tables_for", "clear_table_cache", "origin_view_table", "multiple_for", "check_sun_direction", "scaled_sun_direction", "check_rays", "check_outside_planet",
           "run_time_rules", "enforce_at_run_time", "RUN_TIME_RULES", "float_dtype", "DEFAULT_TILE_SIZE",
           "MAX_STEPS", "MAX_GAUSS_STEPS"]

#: Rays per compiled tile in :func:`render`; bounds the working set (about
#: tile × view_steps × sun_steps × 4 bytes per live intermediate).
DEFAULT_TILE_SIZE = 1 << 14
# MAX_STEPS (4096, any scheme) and MAX_GAUSS_STEPS (256, the gauss scheme's max_steps) are
# defined by the quadratures (atmos._integrator) and re-exported here with the limits.


def check_steps(view_steps, sun_steps, quadrature: str) -> tuple[int, int]:
    """Validate step counts: whole numbers in [1, 4096] (``MAX_STEPS``), and at most the
    quadrature's ``max_steps`` (256, ``MAX_GAUSS_STEPS``, for ``quadrature="gauss"``).

    Examples
    --------
    >>> from atmos.internal import check_steps
    >>> check_steps(16, 8, "gauss")
    (16, 8)
    >>> check_steps(512, 8, "gauss")
    Traceback (most recent call last):
    atmos._errors.SceneError: view_steps: ...
    >>> check_steps(16, 8.0, "gauss")
    Traceback (most recent call last):
    atmos._errors.SceneError: sun_steps: must be a whole number, got 8.0
    """
    scheme = QUADRATURE_SCHEMES.get(quadrature)
    limit = MAX_STEPS if scheme is None else scheme.max_steps
    for name, value in (("view_steps", view_steps), ("sun_steps", sun_steps)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise SceneError(name, f"must be a whole number, got {value!r}")
        if not 1 <= value <= MAX_STEPS:
            raise SceneError(name, f"must be between 1 and {MAX_STEPS}, got {value}")
        if value > limit:
            raise SceneError(name, f"must be at most {limit} for the {quadrature} quadrature, got {value}")
    return int(view_steps), int(sun_steps)


def check_quadrature(quadrature) -> str:
    """Validate a quadrature name (see :data:`atmos.QUADRATURES`).

    Examples
    --------
    >>> from atmos.internal import check_quadrature
    >>> check_quadrature("gauss")
    'gauss'
    >>> check_quadrature("simpson")
    Traceback (most recent call last):
    atmos._errors.SceneError: quadrature: must be one of midpoint, gauss, got 'simpson'
    """
    return _one_of("quadrature", quadrature, QUADRATURES)


def _one_of(field: str, value, choices) -> str:
    """``value`` if it is one of ``choices``, else SceneError naming ``field``."""
    if value not in choices:
        raise SceneError(field, f"must be one of {', '.join(choices)}, got {value!r}")
    return value


def check_sun_direction(sun_direction) -> np.ndarray:
    """Validate a concrete sun direction and return it as float64 (not normalised: the
    renderer normalises, and a scene keeps the vector it was given).

    Examples
    --------
    >>> from atmos.internal import check_sun_direction
    >>> check_sun_direction([0, 2, 0]).tolist()
    [0.0, 2.0, 0.0]
    >>> check_sun_direction([0, 0, 0])
    Traceback (most recent call last):
    atmos._errors.SceneError: sun_direction: ...
    """
    try:
        if not is_real_array(sun_direction):
            raise TypeError
        s = np.asarray(sun_direction, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise SceneError("sun_direction", f"must be a list of 3 numbers, got {sun_direction!r}") from None
    if s.shape != (3,):
        raise SceneError("sun_direction", f"must be a list of 3 numbers, got shape {list(s.shape)}")
    if not np.all(np.isfinite(s)):
        raise SceneError("sun_direction", "must be finite")
    if not np.any(s != 0):  # not the norm, which overflows for components near 1e308
        raise SceneError("sun_direction", "must not be the zero vector")
    return s


def scaled_sun_direction(sun_direction) -> np.ndarray:
    """:func:`check_sun_direction`, then scaled on the host (float64) by the power of two
    that puts its largest component in [0.5, 1).

    The renderer normalises the sun direction in the working precision; a vector such as
    (1e39, 0, 0) or (1e-30, 0, 0) overflows or underflows there (its float32 cast, or the
    square in its norm). A power of two changes no bit of the normalised result, so every
    vector that was fine renders exactly as before.
    """
    s = check_sun_direction(sun_direction)
    _, exponent = np.frexp(np.max(np.abs(s)))
    return np.ldexp(s, -exponent)


def check_rays(origins, directions) -> None:
    """SceneError naming ``origins`` or ``directions`` unless the concrete rays are finite,
    the origins within ``MAX_COORDINATE`` km of the centre (as a camera) and the directions
    unit vectors (to 1e-3). Traced rays are checked at run time instead
    (:func:`run_time_rules`)."""
    for field, value in (("origins", origins), ("directions", directions)):
        if _is_traced(value):
            continue
        array = np.asarray(value, dtype=np.float64)
        if not np.all(np.isfinite(array)):
            raise SceneError(field, "must be finite (no NaN or infinity)")
        norms = np.linalg.norm(array.reshape(-1, 3), axis=-1)
        if field == "origins" and norms.size and np.max(norms) > MAX_COORDINATE:
            raise SceneError(field, f"must be within {MAX_COORDINATE:g} km of the planet's centre, got {np.max(norms):g} km")
        if field == "directions" and norms.size and np.max(np.abs(norms - 1.0)) > 1e-3:
            bad = norms[np.argmax(np.abs(norms - 1.0))]
            raise SceneError(field, f"must be unit vectors, got one of length {bad:g}")


def check_scattering(scattering) -> str:
    """Validate a scattering mode (see :data:`atmos.SCATTERINGS`).

    Examples
    --------
    >>> from atmos.internal import check_scattering
    >>> check_scattering("multiple")
    'multiple'
    >>> check_scattering("double")
    Traceback (most recent call last):
    atmos._errors.SceneError: scattering: must be one of single, multiple, got 'double'
    """
    return _one_of("scattering", scattering, SCATTERINGS)


@functools.partial(jax.jit, static_argnames="sizes")
def atmosphere_tables(medium: Medium, sizes: TableSizes = DEFAULT_TABLE_SIZES) -> ScatteringTables:
    """The multiple-scattering tables (:mod:`atmos._integrator._multiple`) of the atmosphere
    ``medium`` (:meth:`Medium.of <atmos.internal.Medium.of>`), in its precision and with its
    physics; built once per render and once per fit step (differentiable). ``sizes``
    (static): :data:`~atmos.internal.REALTIME_TABLE_SIZES` builds the shaders' tables."""
    return scattering_tables(medium, sizes)


#: Atmospheres whose tables :func:`tables_for` keeps (least recently used first out).
TABLE_CACHE_SIZE = 8
_TABLE_CACHE: collections.OrderedDict = collections.OrderedDict()


def clear_table_cache() -> None:
    """Forget the tables :func:`tables_for` keeps (benchmarks time their building this way)."""
    _TABLE_CACHE.clear()


def _concrete_key(medium: Medium):
    """A key for ``medium``'s exact values and physics, or ``None`` where any value is traced."""
    key = [medium.physics]
    for name in sorted(medium.values):
        value = medium.values[name]
        if not isinstance(value, np.ndarray):
            return None
        key.append((name, value.dtype.str, value.shape, value.tobytes()))
    return tuple(key)


def tables_for(medium: Medium, scattering: str):
    """The tables ``scattering`` needs: ``None`` for ``"single"``. The tables depend on the
    atmosphere alone (not the camera or the sun), so those of the last
    :data:`TABLE_CACHE_SIZE` concrete atmospheres are kept: a sequence of renders of one
    atmosphere — a day's sun, a turntable, both views of a scene — builds them once."""
    if scattering == "single":
        return None
    key = _concrete_key(medium)
    if key is None:
        return atmosphere_tables(medium)
    if key in _TABLE_CACHE:
        _TABLE_CACHE.move_to_end(key)
        return _TABLE_CACHE[key]
    tables = atmosphere_tables(medium)
    if isinstance(tables.multiple, jax.core.Tracer):
        return tables  # built inside someone's trace: its values belong to that trace alone
    _TABLE_CACHE[key] = tables
    while len(_TABLE_CACHE) > TABLE_CACHE_SIZE:
        _TABLE_CACHE.popitem(last=False)
    return tables


@functools.partial(jax.jit, static_argnames=("view_steps", "sizes"))
def origin_view_table(medium: Medium, tables: ScatteringTables, origin, sun, view_steps: int,
                      sizes: ViewTableSizes = DEFAULT_VIEW_TABLE_SIZES) -> ViewTable:
    """The :class:`~atmos.internal.ViewTable` of the rays from ``origin`` (working precision)
    under the sun ``sun`` (any length; normalised as :func:`render_rays` does): their orders ≥ 2
    by one lookup each instead of a march (:mod:`atmos._integrator._view_table`)."""
    sun = sun.astype(origin.dtype)
    return view_table(medium, tables, origin, sun / jnp.linalg.norm(sun), view_steps, sizes)


def multiple_for(medium: Medium, tables, origins, sun, view_steps: int, rays: int, one_origin: bool):
    """What ``rays`` rays from ``origins`` take their orders ≥ 2 from: ``tables`` (``None``
    for single scattering, or the per-ray march), or, for rays of one origin that outnumber
    twice the nodes of a view table, that origin's :func:`origin_view_table`."""
    if tables is None or not one_origin or not DEFAULT_VIEW_TABLE_SIZES.pays_for(rays):
        return tables
    return origin_view_table(medium, tables, origins[0], jnp.asarray(sun, origins.dtype), view_steps)


@functools.partial(jax.jit, static_argnames=("view_steps", "sun_steps", "quadrature"))
def _render_rays_jit(medium, origins, directions, sun, view_steps, sun_steps, quadrature, tables):
    dtype = directions.dtype
    sun = sun.astype(dtype)
    sun = sun / jnp.linalg.norm(sun)
    one_ray = functools.partial(integrate_ray, medium, sun=sun, view_steps=view_steps, sun_steps=sun_steps,
                                quadrature=quadrature, tables=tables)
    return jax.vmap(lambda o, d: one_ray(o, d))(origins.astype(dtype), directions)


def check_outside_planet(atmosphere: Atmosphere, origins) -> None:
    """SceneError naming camera.position if any concrete origin is not above the surface.
    Where the origins or the planet's radius are traced, the rule is checked at run time
    instead (:func:`run_time_rules`).

    Examples
    --------
    >>> import atmos
    >>> from atmos.internal import check_outside_planet
    >>> earth = atmos.preset("earth")
    >>> check_outside_planet(earth, [[0.0, 0.0, 6360.5]])  # 500 m up: fine
    >>> check_outside_planet(earth, [[0.0, 0.0, 6000.0]])
    Traceback (most recent call last):
    atmos._errors.SceneError: camera.position: is inside the planet (distance 6000 km from the centre, planet_radius 6360 km)
    """
    if _is_traced(origins) or _is_traced(atmosphere.planet_radius):
        return
    r = np.linalg.norm(np.asarray(origins, dtype=np.float64).reshape(-1, 3), axis=-1)
    if r.size and np.min(r) <= float(atmosphere.planet_radius):
        raise SceneError(
            "camera.position",
            f"{_INSIDE_PLANET} (distance {np.min(r):g} km from the centre, "
            f"planet_radius {float(atmosphere.planet_radius):g} km)",
        )


_INSIDE_PLANET = "is inside the planet"

#: The rules that the check_* functions enforce on concrete input, as ``"field: rule"`` texts
#: for traced input (whose values are not known when the message is written).
RUN_TIME_RULES = {
    "sun_finite": "sun_direction: must be finite",
    "sun_nonzero": "sun_direction: must not be the zero vector",
    "origins_finite": "origins: must be finite (no NaN or infinity)",
    "origins_near": f"origins: must be within {MAX_COORDINATE:g} km of the planet's centre",
    "directions_finite": "directions: must be finite (no NaN or infinity)",
    "directions_unit": "directions: must be unit vectors (length 1 to within 1e-3)",
    "outside_planet": f"camera.position: {_INSIDE_PLANET} (a ray origin is at most planet_radius from the "
                      "centre). Put the camera above the surface; to see the distance, call the function "
                      "outside jax.jit, where the check names it",
}


def run_time_rules(atmosphere: Atmosphere, origins=None, directions=None, sun_direction=None) -> list:
    """The rules of :func:`check_sun_direction`, :func:`check_rays` and
    :func:`check_outside_planet` that concern traced input, as ``(broken, "field: rule")``
    pairs (``broken`` a traced bool): what those checks skip under ``jax.jit`` or ``jax.grad``.
    Input that is concrete, or ``None``, has been (or is) checked eagerly and adds no pair.

    :func:`enforce_at_run_time` turns the pairs into one ``equinox.error_if``.
    """
    rules = []
    if sun_direction is not None and _is_traced(sun_direction):
        s = jnp.asarray(sun_direction)
        rules += [(~jnp.all(jnp.isfinite(s)), RUN_TIME_RULES["sun_finite"]),
                  (~jnp.any(s != 0), RUN_TIME_RULES["sun_nonzero"])]
    if origins is not None and _is_traced(origins):
        o = jnp.asarray(origins).reshape(-1, 3)
        rules += [(~jnp.all(jnp.isfinite(o)), RUN_TIME_RULES["origins_finite"]),
                  (jnp.any(jnp.linalg.norm(o, axis=-1) > MAX_COORDINATE), RUN_TIME_RULES["origins_near"])]
    if directions is not None and _is_traced(directions):
        d = jnp.asarray(directions).reshape(-1, 3)
        rules += [(~jnp.all(jnp.isfinite(d)), RUN_TIME_RULES["directions_finite"]),
                  (jnp.any(jnp.abs(jnp.linalg.norm(d, axis=-1) - 1.0) > 1e-3), RUN_TIME_RULES["directions_unit"])]
    if origins is not None and (_is_traced(origins) or _is_traced(atmosphere.planet_radius)):
        if _is_traced(origins):
            o = jnp.asarray(origins).reshape(-1, 3)
            residual = jnp.zeros_like(o)
        else:
            # Concrete origins are judged as given (float64), like check_outside_planet's: a
            # camera 10 cm above the ground is valid though the working precision rounds it
            # onto the surface. The rounding error is kept as a second, small term.
            given = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
            o = given.astype(float_dtype())
            residual = jnp.asarray(given - o, o.dtype)
            o = jnp.asarray(o)
        radius = jnp.asarray(atmosphere.planet_radius, o.dtype)
        # |o|² − R_p² without cancellation (as the integrator tests for a camera on the
        # surface), plus the first-order term of the residual.
        q = jax.vmap(norm2_minus_square, (0, None))(o, radius) + 2.0 * jnp.sum(o * residual, axis=-1)
        rules.append((jnp.any(q <= 0), RUN_TIME_RULES["outside_planet"]))
    return rules


def enforce_at_run_time(x, rules):
    """``x`` unchanged, tied to one ``equinox.error_if`` that raises the first broken rule's
    text of ``rules`` (:func:`run_time_rules`) when the program runs; ``x`` itself if there
    are none. Only a value computed from the result is checked: return the result.
    Derivatives pass through unchanged."""
    if not rules:
        return x
    broken = jnp.stack([jnp.asarray(b) for b, _ in rules])
    return eqx.branched_error_if(x, jnp.any(broken), jnp.argmax(broken), [text for _, text in rules])


def render_rays(
    atmosphere: Atmosphere,
    origins: Float[ArrayLike, "N 3"],
    directions: Float[ArrayLike, "N 3"],
    sun_direction: Float[ArrayLike, 3],
    *,
    view_steps: int = 16,
    sun_steps: int = 8,
    quadrature: str = "midpoint",
    scattering: str = "single",
    return_transmittance: bool = False,
    tables: ScatteringTables | None = None,
):
    """Radiance along each ray (jit-compiled, vmapped per ray, differentiable).

    Parameters
    ----------
    atmosphere
        The atmosphere; derivatives with respect to any of its fields are exact
        (``jax.jacfwd`` / ``jax.grad`` through the quadrature).
    origins
        (N, 3) ray origins [km], outside the planet (in space or inside the atmosphere).
    directions
        (N, 3) unit view directions.
    sun_direction
        (3,) direction towards the sun; normalised here.
    view_steps, sun_steps
        Samples on each view segment and each sun ray, 1 to 4096.
    quadrature
        ``"midpoint"``: O'Neil's midpoint sums (the reference scheme). ``"gauss"``: the
        shadow boundary found exactly and Gauss–Legendre nodes in a variable where the density
        is Gaussian — p99 error 3e-3 at 10×5 and 2e-4 at 16×8 (float32; 3e-5 in float64),
        against 8% for midpoint sums at 16×8 (``benchmarks/accuracy.py``); a sample costs
        about 1.6 times a midpoint one.
        See :mod:`atmos._integrator`.
    scattering
        ``"single"``: light scattered once, by the air or the ground (O'Neil's model, the
        default). ``"multiple"``: every order, by Hillaire's (2020) tables built from the
        atmosphere (once per call; see :mod:`atmos._integrator._multiple`); the ground is
        then lit by the sky too.
    return_transmittance
        Also return the (N, 3) transmittance of the background along each ray
        (1 for misses, 0 where the planet is hit) for compositing.

    Returns
    -------
    (N, 3) linear RGB radiance, or ``(radiance, transmittance)``.

    Raises
    ------
    SceneError
        For concrete input that breaks a rule (``field: rule``).
    equinox.EquinoxRuntimeError
        When traced input (under ``jax.jit``) breaks one, as the program runs, with the same
        ``field: rule`` text (:func:`run_time_rules`; ``jax.errors.JaxRuntimeError`` on
        some backends).

    Examples
    --------
    >>> import atmos, numpy as np
    >>> atm = atmos.preset("earth")
    >>> up = np.array([[0.0, 0.0, 1.0]])
    >>> sky = atmos.render_rays(atm, np.array([[0.0, 0.0, 6360.001]]), up, [0.0, 0.0, 1.0])
    >>> bool(sky[0, 2] > sky[0, 0])  # the zenith sky at noon is blue
    True
    """
    radiance, transmittance = _render_rays(atmosphere, origins, directions, sun_direction, view_steps, sun_steps,
                                           quadrature, scattering, tables)
    return (radiance, transmittance) if return_transmittance else radiance


def _render_rays(atmosphere, origins, directions, sun_direction, view_steps, sun_steps, quadrature, scattering,
                 tables):
    """:func:`render_rays`' radiance and transmittance."""
    given = (origins, directions, sun_direction)
    quadrature = check_quadrature(quadrature)
    scattering = check_scattering(scattering)
    view_steps, sun_steps = check_steps(view_steps, sun_steps, quadrature)
    if not _is_traced(sun_direction):
        sun_direction = scaled_sun_direction(sun_direction)
    o_shape, d_shape = np.shape(origins), np.shape(directions)
    if len(o_shape) != 2 or o_shape[-1] != 3 or d_shape != o_shape:
        raise SceneError("origins", f"origins and directions must both be (N, 3), got {o_shape} and {d_shape}")
    check_rays(origins, directions)
    # Checked as given (float64), like a camera's position: a camera 10 cm above the ground
    # is valid though float32 rounds it onto the surface.
    check_outside_planet(atmosphere, origins)
    medium = Medium.of(atmosphere)
    if tables is None:
        tables = tables_for(medium, scattering)
    radiance, transmittance = _medium_rays(medium, origins, directions, sun_direction, view_steps, sun_steps,
                                           quadrature, tables if scattering == "multiple" else None)
    return enforce_at_run_time((radiance, transmittance), run_time_rules(atmosphere, *given))


def _medium_rays(medium: Medium, origins, directions, sun_direction, view_steps, sun_steps, quadrature, tables):
    """Radiance and transmittance of valid rays through ``medium`` (rays and sun in any
    precision; ``tables`` ``None`` for single scattering)."""
    dtype = float_dtype()
    return _render_rays_jit(medium, jnp.asarray(origins, dtype=dtype), jnp.asarray(directions, dtype=dtype),
                            jnp.asarray(sun_direction, dtype=dtype), view_steps, sun_steps, quadrature, tables)


def ray_bucket(n: int) -> int:
    """The power of two (at least 256) that ``n`` rays are padded to, so that jobs of
    similar size share one compiled program.

    Examples
    --------
    >>> from atmos.internal import ray_bucket
    >>> ray_bucket(64), ray_bucket(256), ray_bucket(257), ray_bucket(128 * 128)
    (256, 256, 512, 16384)
    """
    return max(256, 1 << max(n - 1, 1).bit_length())


@jax.jit
def rays_meet_sphere(origins, directions, radius):
    """Rays that may meet the sphere ahead of their origin, in the working precision (a
    generous margin for rounding: rays kept by mistake are integrated as the misses they are)."""
    b = jnp.sum(origins * directions, axis=-1)
    disc = b * b - (jnp.sum(origins * origins, axis=-1) - radius * radius)
    return (disc > -1e-5 * radius * radius) & (-b + jnp.sqrt(jnp.maximum(disc, 0.0)) > -1e-5 * radius)


def render(
    atmosphere: Atmosphere,
    camera: Camera | Rays,
    sun_direction: Float[ArrayLike, 3],
    *,
    view_steps: int = 16,
    sun_steps: int = 8,
    quadrature: str = "midpoint",
    scattering: str = "single",
    return_transmittance: bool = False,
    tile_size: int = DEFAULT_TILE_SIZE,
    progress: Callable[[int, int], None] | None = None,
):
    """Render an image (or the rays of :class:`atmos.Rays`), in tiles so memory stays bounded for any size.

    With a concrete atmosphere only the rays that meet the atmosphere are integrated (the
    rest are black with transmittance 1). Under ``jax.jit``/``jax.grad`` every ray is
    integrated, in tiles through :func:`jax.lax.map`, so the result is differentiable, and
    the camera (against the traced planet radius) and a traced sun direction are checked
    once per image as the program runs (:func:`render_rays`, Raises).
    Pixels that are not rays (outside a fisheye's image circle, :func:`atmos.pixel_mask`)
    are black with transmittance 0, so that a composite over any background stays black
    there; the concrete path does not integrate them.

    Parameters
    ----------
    atmosphere
        The atmosphere (:class:`atmos.Atmosphere`); every field may be traced.
    camera
        The camera (any of :data:`atmos.PROJECTIONS`), outside the planet; fixes the image size.
        Or :class:`atmos.Rays`: n rays in any directions (a measured sky scan), rendered as
        a camera's pixels are, with every output (n, C) instead of (height, width, C).
    sun_direction
        (3,) direction towards the sun, any non-zero length (normalised here).
    view_steps, sun_steps
        Samples on each view segment and each sun ray, 1 to 4096 (gauss: 1 to 256).
    quadrature
        One of :data:`atmos.QUADRATURES` (``"midpoint"``, ``"gauss"``; see :func:`render_rays`).
    scattering
        One of :data:`atmos.SCATTERINGS`. With ``"multiple"`` the atmosphere's tables are built
        once (and kept for the next renders of the same atmosphere), and the orders ≥ 2 of a
        view from one position with at least twice a view table's 2 048 nodes in rays (a 64²
        image) are looked up in that position's view table instead of marched along every ray
        (:mod:`atmos._integrator._view_table`: ≤ 0.02% at p95 from the ground, 0.7–1.4% from
        space, against the march).
    return_transmittance
        Also return the (height, width, C) transmittance of the background, in [0, 1].
    tile_size
        Rays per compiled tile, a whole number >= 1.
    progress
        Called as ``progress(tiles_done, tiles_total)`` after each tile (concrete path).

    Returns
    -------
    (height, width, C) linear radiance (>= 0, in the units of the atmosphere's
    ``sun_intensity``; C channels, one per ``wavelengths``), or ``(radiance, transmittance)``;
    (n, C) for :class:`atmos.Rays`.

    Examples
    --------
    An 8×8 view of the Earth preset from 2 m above the ground, looking at the horizon:

    >>> import atmos, numpy as np
    >>> atm = atmos.preset("earth")
    >>> ground = float(atm.planet_radius) + 0.002
    >>> cam = atmos.Camera(position=[0, 0, ground], look_at=[1, 0, ground], up=[0, 0, 1],
    ...                    fov_deg=60, width=8, height=8)
    >>> radiance, transmittance = atmos.render(atm, cam, [1, 0, 1], return_transmittance=True)
    >>> radiance.shape, bool(np.all(radiance >= 0)), bool(np.all((0 <= transmittance) & (transmittance <= 1)))
    ((8, 8, 3), True, True)
    """
    quadrature = check_quadrature(quadrature)
    scattering = check_scattering(scattering)
    view_steps, sun_steps = check_steps(view_steps, sun_steps, quadrature)
    if isinstance(tile_size, bool) or not isinstance(tile_size, (int, np.integer)) or tile_size < 1:
        raise SceneError("tile_size", f"must be a whole number >= 1, got {tile_size!r}")
    tile_size = int(tile_size)
    if not _is_traced(sun_direction):
        sun_direction = scaled_sun_direction(sun_direction)
    positions = view_positions(camera)
    check_outside_planet(atmosphere, positions)
    pixels = math.prod(view_shape(camera))
    check_memory(pixels * BYTES_PER_PIXEL * np.dtype(float_dtype()).itemsize / 4, "camera",
                 f"a {view_size(camera)} render")
    # Flat rays (a camera's in row-major pixel order) and which of them are rays at all.
    origins, directions, mask = view_rays(camera)
    shape = view_shape(camera)
    channels = np.shape(atmosphere.wavelengths)[-1]
    medium = Medium.of(atmosphere)
    tables = tables_for(medium, scattering)
    n = origins.shape[0]
    one_origin = len(positions) == 1

    if _is_traced(atmosphere) or _is_traced(sun_direction):
        tile_size = min(tile_size, n)  # a small image is one tile of its own size
        tiles = -(-n // tile_size)
        pad = tiles * tile_size - n
        o = jnp.pad(origins, ((0, pad), (0, 0)), mode="edge").reshape(tiles, tile_size, 3)
        d = jnp.pad(directions, ((0, pad), (0, 0)), mode="edge").reshape(tiles, tile_size, 3)
        tables = multiple_for(medium, tables, origins, sun_direction, view_steps, n, one_origin)
        # The rays come from a valid camera; the traced atmosphere and sun are checked once
        # for the image, not per tile.
        radiance, transmittance = jax.lax.map(
            lambda od: _medium_rays(medium, od[0], od[1], sun_direction, view_steps, sun_steps, quadrature, tables),
            (o, d))
        radiance = radiance.reshape(-1, channels)[:n]
        transmittance = transmittance.reshape(-1, channels)[:n]
        if not mask.all():
            # Masked pixels were integrated along the forward direction (finite): drop them.
            ray = jnp.asarray(mask)[:, None]
            radiance = jnp.where(ray, radiance, 0.0)
            transmittance = jnp.where(ray, transmittance, 0.0)
        radiance = radiance.reshape(shape + radiance.shape[-1:])
        transmittance = transmittance.reshape(shape + transmittance.shape[-1:])
        radiance, transmittance = enforce_at_run_time(
            (radiance, transmittance), run_time_rules(atmosphere, positions, sun_direction=sun_direction))
    else:
        np_dtype = np.dtype(float_dtype())
        active = np.flatnonzero(np.asarray(rays_meet_sphere(origins, directions, float(atmosphere.atmosphere_radius)))
                                & mask)
        o_np = np.asarray(origins)
        d_np = np.asarray(directions)
        radiance = np.zeros((n, channels), np_dtype)
        transmittance = np.where(mask[:, None], np.ones((n, channels), np_dtype), np_dtype.type(0))
        devices = render_devices()
        # Small jobs get smaller tiles, at least one per device (powers of two, so that
        # programs are still shared).
        tile_size = min(tile_size, ray_bucket(-(-active.size // len(devices))))
        tiles = -(-active.size // tile_size)
        sun = jnp.asarray(sun_direction, dtype=np_dtype)
        tables = multiple_for(medium, tables, origins, sun, view_steps, active.size, one_origin)
        pending = collections.deque()
        for k in range(tiles):
            index = active[k * tile_size : (k + 1) * tile_size]
            # Pad every tile to the same size so one compiled program serves them all, and
            # deal the tiles out to the devices in turn (dispatch is asynchronous).
            padded = np.pad(index, (0, tile_size - index.size), mode="edge")
            device = devices[k % len(devices)]
            o_tile, d_tile = (jax.device_put(a[padded], device) for a in (o_np, d_np))
            pending.append((index, _render_rays_jit(medium, o_tile, d_tile, sun, view_steps, sun_steps, quadrature,
                                                    tables)))
            # A bounded number of tiles in flight: two per device.
            if len(pending) > 2 * len(devices):
                _store(pending.popleft(), radiance, transmittance)
                if progress is not None:
                    progress(k + 1 - len(pending), tiles)
        while pending:
            _store(pending.popleft(), radiance, transmittance)
        if progress is not None and tiles:
            progress(tiles, tiles)
        radiance = jnp.asarray(radiance.reshape(shape + radiance.shape[-1:]))
        transmittance = jnp.asarray(transmittance.reshape(shape + transmittance.shape[-1:]))
    return (radiance, transmittance) if return_transmittance else radiance


def _store(item, radiance: np.ndarray, transmittance: np.ndarray) -> None:
    index, (rad, trans) = item
    radiance[index] = np.asarray(rad)[: index.size]
    transmittance[index] = np.asarray(trans)[: index.size]
