"""The least-squares problem of a fit: its images, the residual model, and how it is built.

The residuals are ``sqrt(w)·(e_i · b_i ⊙ render(atmosphere(u)) − target)`` over the unmasked
pixels of every image ``i`` (exposure ``e_i``, white-balance gains ``b_i = (b_R, 1, b_B)``),
followed by one prior residual ``(x_k − μ_k)/σ_k`` per free component (0 where it has no
prior); ``u`` is the flat unconstrained vector of :class:`fitting.FreeParameters`, which keeps
every component inside its bounds.

Compile once, fit many: the residual function is module-level and all data (rays, suns,
targets, weights, bounds, priors, the fixed parameters) travel in a :class:`FitProblem` as
arrays, so a second fit of the same ray bucket and free set reuses the compiled solver.
:func:`build_problem` checks a fit's inputs and builds that problem and its start; the
solvers (:mod:`fitting._solve`, :mod:`fitting._batched`) and benchmarks drive
:func:`residuals` with :data:`SOLVER_OPTIONS`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import atmos
from atmos import InputError
from atmos.internal import (
    DEFAULT_VIEW_TABLE_SIZES,
    Medium,
    atmosphere_tables,
    check_memory,
    check_outside_planet,
    check_quadrature,
    check_scattering,
    check_steps,
    check_sun_direction,
    float_dtype,
    integrate_ray,
    is_real_array,
    origin_view_table,
    ray_bucket,
    rays_meet_sphere,
    view_positions,
    view_rays,
    view_shape,
)

from ._loss import check_loss, default_loss_scale, robust_residuals
from ._masks import auto_mask as make_auto_mask
from ._parameters import DEFAULT_FREE, EXPOSURE, NUISANCES, WHITE_BALANCE, FreeParameters, parameter_names

__all__ = ["FitImage", "FitProblem", "PreparedFit", "build_problem", "residuals", "residuals_and_radiance",
           "residuals_and_aux", "residuals_structs", "medium_radiance", "model_radiance", "predict_images",
           "check_response", "jacobian_and_residuals", "jacobian_residuals_and_radiance", "SOLVER_OPTIONS",
           "FIT_BYTES_PER_RAY"]

#: Peak memory of a fit per modelled ray [bytes], float64: 2.7 kB measured over the process
#: baseline for a 512×512 five-parameter fit (``benchmarks/cost.py``), rounded up. A fit
#: whose rays would need more than the available memory is refused before it starts.
FIT_BYTES_PER_RAY = 3072

#: Rays per tile of the residual function (a power of two, like the padded ray count).
FIT_TILE_SIZE = 1 << 12

#: The options every optimistix call on :func:`residuals_and_aux` takes: forward-mode
#: Jacobians (a handful of parameters against thousands of residuals).
SOLVER_OPTIONS = {"jac": "fwd"}


@dataclasses.dataclass(frozen=True)
class FitImage:
    """One image of a joint fit (:func:`fitting.fit_many`).

    Attributes
    ----------
    target
        (H, W, C) linear radiance matching ``camera``'s size, C the atmosphere's channels
        (extra channels are ignored); (n, C) for :class:`atmos.Rays`.
    camera, sun_direction
        The view the target was taken with: an :class:`atmos.Camera` or :class:`atmos.Rays`
        (the sun need not be a unit vector).
    mask
        (H, W) booleans ((n,) for rays), True where a pixel counts, or ``"auto"``
        (:func:`fitting.auto_mask` with its defaults); pixels outside
        :func:`atmos.pixel_mask` (a fisheye's circle) never count.
    weights
        (H, W) ((n,) for rays) non-negative weights (e.g. inverse variances); 0 drops a pixel.

    Examples
    --------
    >>> import numpy as np, atmos, fitting
    >>> camera = atmos.Camera([0, 0, 6360.5], [0, 1, 6360.6], up=[0, 0, 1], fov_deg=60, width=8, height=8)
    >>> image = fitting.FitImage(np.ones((8, 8, 3)), camera, [0, 1, 0.3], mask="auto")
    >>> image.mask, image.weights is None
    ('auto', True)
    """

    target: Any
    camera: atmos.Camera | atmos.Rays
    sun_direction: Any
    mask: Any = None
    weights: Any = None


class FitProblem(eqx.Module):
    """Everything the residual function needs, as a pytree (arrays are leaves).

    ``base`` is the fit's starting atmosphere (float64, what results are reported on) and
    ``medium`` the same atmosphere as the integrator takes it (:class:`atmos.internal.Medium`:
    the problem's precision, and the optional terms that the start and the free parameters
    need); the residuals replace the free parameters' values in it.

    :func:`fitting.fit_many` builds it (through ``fitting._problem.build_problem``, which
    benchmarks use to drive other solvers on the same residuals); the static fields are the
    compiled program's configuration, so problems that differ only in their arrays share one
    program.

    Examples
    --------
    >>> import jax, atmos, fitting
    >>> from fitting._problem import build_problem
    >>> truth = atmos.preset("earth")
    >>> camera = atmos.Camera([0, 0, 6360.5], [0, 1, 6360.6], up=[0, 0, 1], fov_deg=60, width=8, height=8)
    >>> image = fitting.FitImage(atmos.render(truth, camera, [0, 1, 0.3]), camera, [0, 1, 0.3])
    >>> with jax.enable_x64(True):
    ...     problem = build_problem([image], truth, free=("H_M",)).problem
    >>> problem.free.names, problem.target.shape, problem.quadrature  # 64 rays, padded to a bucket
    (('H_M',), (256, 3), 'midpoint')
    """

    free: FreeParameters
    base: atmos.Atmosphere
    medium: Medium
    response: jax.Array | None
    origins: jax.Array
    directions: jax.Array
    suns: jax.Array
    image: jax.Array
    target: jax.Array
    sqrt_weights: jax.Array
    exposures: jax.Array
    gains: jax.Array
    prior_mean: jax.Array
    prior_weight: jax.Array
    loss_scale: jax.Array
    view_steps: int = eqx.field(static=True)
    sun_steps: int = eqx.field(static=True)
    quadrature: str = eqx.field(static=True, default="midpoint")
    scattering: str = eqx.field(static=True, default="single")
    loss: str = eqx.field(static=True, default="linear")
    #: Every ray shares one origin and one sun, in a view large enough that its orders ≥ 2
    #: are looked up in that origin's view table (:func:`atmos.internal.origin_view_table`)
    #: rather than marched along each ray (:func:`view_table_worth_it`).
    view_table: bool = eqx.field(static=True, default=False)


def medium_radiance(problem: FitProblem, medium: Medium):
    """The model radiance of every ray of ``problem`` through ``medium`` (an atmosphere in the
    problem's precision and physics, as ``problem.medium``), before the nuisances: (rays,
    channels) linear radiance, in tiles of :data:`FIT_TILE_SIZE` rays."""
    return _rays_radiance(medium, problem.origins, problem.directions, problem.suns, problem.response,
                          problem.view_steps, problem.sun_steps, problem.quadrature, problem.scattering,
                          problem.view_table)


def view_table_worth_it(scattering: str, images) -> bool:
    """Whether a fit of ``images`` (:class:`FitImage`) takes its orders ≥ 2 from a view table:
    multiple scattering, one camera position and one sun for every image, and at least twice
    the table's nodes in pixels (the cameras', not the modelled rays', so that the fits of one
    batch, which share a camera, share the choice and their program)."""
    if scattering != "multiple":
        return False
    positions = np.concatenate([np.asarray(view_positions(image.camera), np.float64).reshape(-1, 3)
                                for image in images])
    suns = np.stack([_unit_sun(image.sun_direction) for image in images])
    pixels = sum(math.prod(view_shape(image.camera)) for image in images)
    return bool(np.all(positions == positions[0]) and np.all(suns == suns[0])
                and DEFAULT_VIEW_TABLE_SIZES.pays_for(pixels))


def _rays_radiance(medium, origins, directions, suns, response, view_steps, sun_steps, quadrature, scattering,
                   view_table=False):
    """:func:`medium_radiance` at the rays ``origins``, ``directions``, ``suns`` ((n, 3) each,
    n a power of two); with ``view_table`` (static), the rays share the first one's origin and
    sun."""
    # The multiple-scattering tables depend on the parameters: built once per evaluation
    # (and differentiated with them), shared by every ray (they do not depend on the sun).
    tables = atmosphere_tables(medium) if scattering == "multiple" else None
    if view_table:
        tables = origin_view_table(medium, tables, origins[0], suns[0], view_steps)

    def one(o, d, s):
        return integrate_ray(medium, o, d, s, view_steps, sun_steps, quadrature, tables)[0]

    # In tiles (the ray count is a power of two), so that the Jacobian's intermediates stay
    # bounded: tile × steps × free parameters, not rays × steps × free parameters.
    n = origins.shape[0]
    tile = min(n, FIT_TILE_SIZE)
    tiles = tuple(a.reshape(n // tile, tile, 3) for a in (origins, directions, suns))
    radiance = jax.lax.map(lambda ods: jax.vmap(one)(*ods), tiles).reshape(n, -1)
    # A spectral model of an RGB (or any K-channel) target: the spectrum seen through the
    # target's sensitivities, one (N, K) matrix (atmos.spectrum_to_rgb_matrix).
    return radiance if response is None else radiance @ response


_rays_radiance_jit = jax.jit(_rays_radiance, static_argnums=(5, 6, 7, 8, 9))


def model_radiance(problem: FitProblem, medium: Medium, origins, directions, suns) -> np.ndarray:
    """:func:`medium_radiance` of ``problem``'s model (its steps, scheme, scattering and
    response) through ``medium`` at other rays, eagerly, as float64: one compiled program per
    ray count, which is a power of two (:func:`atmos.internal.ray_bucket`), so that the
    start's closed-form exposure and the fitted prediction share it where their counts do."""
    dtype = problem.origins.dtype
    rays = (jnp.asarray(a, dtype) for a in (origins, directions, suns))
    return np.asarray(_rays_radiance_jit(medium, *rays, problem.response, problem.view_steps, problem.sun_steps,
                                         problem.quadrature, problem.scattering, problem.view_table), np.float64)


def _unit_sun(sun_direction) -> np.ndarray:
    """The checked sun direction of an image as a unit vector (float64)."""
    sun = check_sun_direction(sun_direction)
    return sun / np.linalg.norm(sun)


def _bucket_padded(indices: np.ndarray) -> np.ndarray:
    """``indices`` padded to their ray bucket (a power of two, :func:`atmos.internal.ray_bucket`)
    by repeating the last one, so that problems of similar size share one compiled program."""
    return np.pad(indices, (0, ray_bucket(indices.size) - indices.size), mode="edge")


def predict_images(problem: FitProblem, atmosphere: atmos.Atmosphere, exposures, gains, images,
                   solved=None) -> list[np.ndarray]:
    """Each image's model render through the fitted ``atmosphere``, its exposure and white
    balance applied: the fit's own model (:func:`model_radiance`, in the problem's physics)
    at every ray of the image that can meet the atmosphere, 0 elsewhere (as
    :func:`atmos.render`); an (H, W, C) array for a camera, (n, C) for rays.

    ``solved = (rows, radiance)``: each image's modelled pixels (:attr:`PreparedFit.rows`)
    and the problem's radiance at the solution, nuisances applied (the solver's aux,
    :func:`residuals_and_radiance`). Those pixels are taken from it, and only the rest (the
    masked ones) are rendered: an unmasked fit compiles no forward program for its prediction."""
    medium = Medium.of(atmosphere, problem.origins.dtype, problem.free.names)
    channels = problem.target.shape[-1]
    out, offset = [], 0
    for k, (image, exposure, gain) in enumerate(zip(images, exposures, gains)):
        origins, directions, valid = view_rays(image.camera)
        sun = _unit_sun(image.sun_direction)
        meets = np.asarray(rays_meet_sphere(origins, directions, float(atmosphere.atmosphere_radius)))
        active = np.flatnonzero(valid & meets)
        known, known_rows = np.zeros((0, channels)), np.zeros(0, np.int64)
        if solved is not None:
            known_rows = solved[0][k]
            known = np.asarray(solved[1][offset:offset + known_rows.size], np.float64)
            offset += known_rows.size
            active = np.setdiff1d(active, known_rows)
        model = np.zeros((origins.shape[0], channels))
        if active.size:
            padded = _bucket_padded(active)
            o, d = (np.asarray(a, np.float64)[padded] for a in (origins, directions))
            model[active] = model_radiance(problem, medium, o, d, np.broadcast_to(sun, o.shape))[:active.size]
        model *= float(exposure) * np.asarray(gain, np.float64)
        # A modelled ray that misses the fitted atmosphere (its radius free) is 0, as rendered.
        model[known_rows] = np.where(meets[known_rows, None], known, 0.0)
        out.append(model.reshape(view_shape(image.camera) + (channels,)))
    return out


def _radiance(problem: FitProblem, u):
    """The model radiance of every ray at ``u``, its image's exposure and white balance applied."""
    fields, exposures, gains = problem.free.split(u, problem.exposures, problem.gains)
    dtype = problem.origins.dtype
    medium = problem.medium.replace(**{k: jnp.asarray(v, dtype=dtype) for k, v in fields.items()})
    scale = exposures[:, None] * gains  # (images, channels)
    return scale[problem.image] * medium_radiance(problem, medium)


def residuals(u, problem: FitProblem):
    """The residual vector at ``u``: the weighted pixel residuals (ρ-residuals under a
    robust loss), one per channel of each modelled ray, then one prior residual per free component.

    Parameters
    ----------
    u
        (n,) unconstrained parameters (:class:`fitting.FreeParameters`).
    problem
        The :class:`FitProblem` (a pytree: the argument optimistix passes as ``args``).

    Returns
    -------
    (channels·rays + n,) residuals [radiance × √weight; the priors' in σ].
    """
    return residuals_and_radiance(u, problem)[0]


def residuals_and_radiance(u, problem: FitProblem):
    """:func:`residuals` and the model radiance they come from: (rays, channels), each ray's
    image's exposure and white balance applied (the problem's padded rays, in its order)."""
    radiance = _radiance(problem, u)
    data = (problem.sqrt_weights[:, None] * (radiance - problem.target)).reshape(-1)
    data = robust_residuals(data, problem.loss, problem.loss_scale)
    prior = problem.prior_weight * (problem.free.values(u) - problem.prior_mean)
    return jnp.concatenate([data, prior]), radiance


def jacobian_residuals_and_radiance(u, problem: FitProblem):
    """``(J, r, radiance)`` at ``u`` (:func:`residuals_and_radiance`) from one forward-mode
    pass: one compiled program, not two or three."""
    def with_copies(v):
        r, radiance = residuals_and_radiance(v, problem)
        return r, (r, radiance)

    jacobian, (r, radiance) = jax.jacfwd(with_copies, has_aux=True)(u)
    return jacobian, r, radiance


def jacobian_and_residuals(u, problem: FitProblem):
    """``(J, r)`` at ``u`` from one forward-mode pass: the statistics after a solve need both.
    The solvers hand over the ones their final state holds
    (:func:`fitting._result.solved_jacobian`), so this runs only where there are none (no
    step taken, or the start returned in place of non-finite parameters)."""
    return jacobian_residuals_and_radiance(u, problem)[:2]


# The rule's Jacobian is traced once per problem, not once per caller: optimistix's init
# linearises the residuals only for the structure of its state, and each step's program
# linearises them again. A jit with inline=True keeps its traced jaxpr in JAX's cache (the
# second caller reuses it) and is inlined into the caller's program, so XLA compiles the same
# program as without it (the fits' parameters bit for bit; a fit's first call −1 to −2.5 s).
_jacobian_residuals_and_radiance_traced_once = jax.jit(jacobian_residuals_and_radiance, inline=True)


@eqx.filter_custom_jvp
def _residuals_with_jacobian(u, problem: FitProblem):
    """:func:`residuals_and_radiance`, whose linearisation is the residuals' Jacobian,
    materialised (the radiance is an output the solver keeps, not differentiated).

    optimistix's Gauss–Newton steps take ``jax.linearize`` of the residuals and then apply
    the linear map several times (the Jacobian's matrix for the step, the trust region's
    predicted reduction, the state handed to :func:`fitting._result.solved_jacobian`). For
    a single-scattering model the map is cheap: a few products with the loop's carried
    partial sums. For ``scattering="multiple"`` it holds the tables' and the lookup
    march's linearised programs, and each application costs about as much as the
    Jacobian itself. Here the primal computes ``(J, r)`` in one forward-mode pass
    (:func:`jacobian_residuals_and_radiance`) and the tangent is ``J @ du``, a matrix product."""
    r, radiance = residuals_and_radiance(u, problem)
    return r, jax.lax.stop_gradient(radiance)


@_residuals_with_jacobian.def_jvp
def _residuals_with_jacobian_jvp(primals, tangents):
    u, problem = primals
    t_u, _ = tangents  # the problem is data, not differentiated
    jacobian, r, radiance = _jacobian_residuals_and_radiance_traced_once(u, problem)
    return (r, radiance), (jnp.zeros_like(r) if t_u is None else jacobian @ t_u, jnp.zeros_like(radiance))


def residuals_structs(problem: FitProblem):
    """The shapes of :func:`residuals_and_aux`'s two outputs (residuals, radiance), from the
    problem's arrays: ``jax.eval_shape`` of the function would trace the whole model once
    more for them (4–5 s of a multiple-scattering fit's first call)."""
    dtype = problem.target.dtype
    count = problem.target.size + problem.prior_weight.size
    return jax.ShapeDtypeStruct((count,), dtype), jax.ShapeDtypeStruct(problem.target.shape, dtype)


def residuals_and_aux(u, problem):
    """:func:`residuals` in optimistix's form ``fn(y, args) -> (residuals, aux)``, its
    linearisation the materialised Jacobian (:func:`_residuals_with_jacobian`). The aux is
    the model radiance (:func:`residuals_and_radiance`): the solver's state keeps it at its
    accepted iterate, so that a fit's start (its closed-form exposure) and its prediction
    need no compiled forward program of their own (:func:`fitting._solve.start_radiance`)."""
    return _residuals_with_jacobian(u, problem)


@dataclasses.dataclass(frozen=True)
class PreparedFit:
    """What :func:`build_problem` returns: the problem, the start, and the bookkeeping."""

    problem: FitProblem
    u0: np.ndarray
    constant_loss: float
    fitted: int
    mask_reports: list
    images: list
    #: Each image's modelled pixels (flat indices), whose rays are the problem's, in order.
    rows: tuple = ()


def build_problem(images, initial, *, free=DEFAULT_FREE, per_image=NUISANCES, view_steps=16, sun_steps=8,
                  quadrature="midpoint", scattering="single", exposure=None, bounds=None, priors=None, loss="linear",
                  loss_scale=None, auto_mask=False, response=None, start_radiance=None) -> PreparedFit:
    """The :class:`FitProblem` and start ``u0`` that :func:`fitting.fit_many` solves (arguments as
    there; for benchmarks that drive other solvers on the same residuals). Call it in the
    precision the problem should have (``jax.enable_x64``).

    ``start_radiance(problem, u)``, where the start's radiance is needed (a free exposure's
    closed-form start, a robust loss's scale): the radiance (:func:`residuals_and_radiance`)
    at ``u``, exposures and gains 1 — :func:`fitting._solve.start_radiance` takes it from the
    solver's own compiled step; ``None``: :func:`model_radiance`'s forward program."""
    if not isinstance(initial, atmos.Atmosphere):
        raise InputError("initial", f"must be an atmos.Atmosphere (atmos.preset or Atmosphere.from_dict), got {type(initial).__name__}")
    images = list(images)
    if not images:
        raise InputError("images", "must hold at least one FitImage")
    for k, image in enumerate(images):
        if not isinstance(image, FitImage):
            raise InputError("images", f"item {k} must be a fitting.FitImage, got {type(image).__name__}")
    count = len(images)
    suffix = (lambda k: "") if count == 1 else (lambda k: f"[{k}]")
    free_names = free.names if isinstance(free, FreeParameters) else FreeParameters(free).names
    per_image = parameter_names(per_image, "per_image")
    wavelengths = np.asarray(initial.wavelengths, np.float64)
    response = check_response(response, wavelengths)
    # The target's channels: the atmosphere's, or what the response projects them onto.
    channels = wavelengths.size if response is None else response.shape[1]
    if WHITE_BALANCE in free_names and channels != 3:
        raise InputError("free", f"white_balance needs an RGB target (3 channels), got {channels}")
    free = FreeParameters(free_names, per_image, count, channels=wavelengths.size)
    quadrature = check_quadrature(quadrature)
    scattering = check_scattering(scattering)
    view_steps, sun_steps = check_steps(view_steps, sun_steps, quadrature)
    exposures = _check_exposure(exposure, count)
    loss, loss_scale = check_loss(loss, loss_scale)

    # Rays of every image, those that can meet the atmosphere, concatenated.
    pieces, constant_loss, fitted, reports, modelled_pixels = [], 0.0, 0, [], []
    radii_free = bool({"atmosphere_radius", "planet_radius"} & set(free.names))
    for k, image in enumerate(images):
        sun = _unit_sun(image.sun_direction)
        automatic = isinstance(image.mask, str) and image.mask == "auto"
        if isinstance(image.mask, str) and not automatic:
            raise InputError("mask" + suffix(k), f"must be an (H, W) array or 'auto', got {image.mask!r}")
        report = make_auto_mask(image.target, image.camera, image.sun_direction, initial) if auto_mask or automatic else None
        reports.append(report)
        mask = report.mask if automatic else image.mask
        if report is not None and not automatic:
            # Both masks must agree to keep a pixel (a mask of the wrong shape is refused below).
            if mask is None:
                mask = report.mask
            elif np.shape(mask) == report.mask.shape:
                mask = np.asarray(mask, bool) & report.mask
        # In the caller's precision (fit_many: float64 unless told otherwise; planet-centred
        # float32 origins are 0.5 m off at Earth radius).
        origins, directions, valid = view_rays(image.camera)
        origins, directions = (np.asarray(a, dtype=np.float64) for a in (origins, directions))
        target, keep, w = _check_target(image.target, image.camera, valid, mask, image.weights, suffix(k),
                                        channels=channels)
        check_outside_planet(initial, view_positions(image.camera))
        keep = keep.reshape(-1)
        # Only rays that can meet the atmosphere depend on the parameters; the others add a
        # constant to the loss. (With a free radius every kept ray is modelled.)
        modelled = keep if radii_free else keep & np.asarray(rays_meet_sphere(origins, directions, float(initial.atmosphere_radius)))
        flat_target, flat_w = target.reshape(-1, target.shape[-1]), w.reshape(-1)
        constant = keep & ~modelled
        constant_loss += 0.5 * float(np.sum(flat_w[constant, None] * flat_target[constant] ** 2))
        fitted += int(keep.sum())
        index = np.flatnonzero(modelled)
        modelled_pixels.append(index)
        pieces.append((origins[index], directions[index], np.broadcast_to(sun, (index.size, 3)),
                       np.full(index.size, k, np.int32), flat_target[index], flat_w[index]))
    check_memory(ray_bucket(fitted) * FIT_BYTES_PER_RAY, "target",
                 f"a fit of {fitted} pixels (padded to {ray_bucket(fitted)} rays)")
    origins, directions, suns, image_index, flat_target, flat_w = (np.concatenate(a) for a in zip(*pieces))
    n_rays = origins.shape[0]
    if n_rays == 0:
        raise InputError("initial", "no unmasked pixel's ray meets its atmosphere: there is nothing to fit "
                         "(camera and atmosphere radii do not belong together?)")
    # Pad the modelled rays to a power of two (with weight 0) so that targets of similar
    # size share one compiled solver.
    padded = _bucket_padded(np.arange(n_rays))
    sqrt_w = np.sqrt(flat_w[padded])
    sqrt_w[n_rays:] = 0.0

    dtype = float_dtype()
    placeholder = free.bind(initial, np.ones(count), np.ones((count, channels)))
    problem = FitProblem(
        free=placeholder,
        base=initial,
        medium=Medium.of(initial, dtype, free.names),
        response=None if response is None else jnp.asarray(response, dtype),
        origins=jnp.asarray(origins[padded], dtype),
        directions=jnp.asarray(directions[padded], dtype),
        suns=jnp.asarray(suns[padded], dtype),
        image=jnp.asarray(image_index[padded]),
        target=jnp.asarray(flat_target[padded], dtype),
        sqrt_weights=jnp.asarray(sqrt_w, dtype),
        exposures=jnp.ones(count, dtype),
        gains=jnp.ones((count, channels), dtype),
        prior_mean=jnp.zeros(free.size, dtype),
        prior_weight=jnp.zeros(free.size, dtype),
        loss_scale=jnp.asarray(1.0 if loss_scale is None else loss_scale, dtype),
        view_steps=view_steps,
        sun_steps=sun_steps,
        quadrature=quadrature,
        scattering=scattering,
        loss=loss,
        view_table=view_table_worth_it(scattering, images),
    )
    gains = np.ones((count, channels))
    model = None

    def start_model():  # the start's radiance at the modelled rays
        if start_radiance is None:
            return model_radiance(problem, problem.medium, problem.origins, problem.directions, problem.suns)[:n_rays]
        u = placeholder.to_unconstrained(initial, np.ones(count), np.ones((count, channels)))
        return np.asarray(start_radiance(problem, jnp.asarray(u, dtype)), np.float64)[:n_rays]

    if (exposures is None and EXPOSURE in free.names) or WHITE_BALANCE in free.names:
        model = start_model()
        exposures, gains = _best_scales(model, flat_target, flat_w, image_index, count, free, exposures)
    exposures = np.ones(count) if exposures is None else exposures
    if loss != "linear" and loss_scale is None:
        # The start's raw residuals set the scale (outliers do not inflate a MAD).
        if model is None:
            model = start_model()
        scale = (exposures[:, None] * gains)[image_index]
        raw = np.sqrt(flat_w)[:, None] * (scale * model - flat_target)
        problem = eqx.tree_at(lambda p: p.loss_scale, problem, jnp.asarray(default_loss_scale(raw), dtype))
    bound = free.bind(initial, exposures, gains, bounds)
    prior_mean, prior_weight = bound.prior_arrays(priors)
    problem = eqx.tree_at(
        lambda p: (p.free, p.exposures, p.gains, p.prior_mean, p.prior_weight), problem,
        (bound, jnp.asarray(exposures, dtype), jnp.asarray(gains, dtype), jnp.asarray(prior_mean, dtype),
         jnp.asarray(prior_weight, dtype)),
    )
    u0 = bound.to_unconstrained(initial, exposures, gains)
    return PreparedFit(problem, u0, constant_loss, fitted, reports, images, tuple(modelled_pixels))


def _check_target(target, camera, valid, mask, weights, suffix="", *, channels: int):
    """``(target, keep, w)``: the target's first ``channels`` channels, which entries count
    (rays, in ``mask``, weight > 0) and the weights, each of the view's shape (:func:`view_shape`:
    (H, W) for a camera, (n,) for rays; ``valid`` is :func:`view_rays`' flat ray mask)."""
    if not is_real_array(target):
        raise InputError("target" + suffix, f"must be an array of real numbers, got {type(target).__name__}")
    target = np.asarray(target, dtype=np.float64)
    shape = view_shape(camera)
    expected = shape + (channels,)
    if target.ndim == len(expected) and target.shape[:-1] == shape and target.shape[-1] >= channels:
        target = target[..., :channels]
    if target.shape != expected:
        raise InputError("target" + suffix, f"must have shape {expected} to match the camera, got {target.shape}")
    if not np.all(np.isfinite(target)):
        raise InputError("target" + suffix, f"contains {int(np.sum(~np.isfinite(target)))} non-finite values (NaN or inf)")
    keep = np.asarray(valid, bool).reshape(shape)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != shape:
            raise InputError("mask" + suffix, f"must have shape {shape} to match the camera, got {mask.shape}")
        keep &= mask.astype(bool)
    w = np.ones(shape, np.float64)
    if weights is not None:
        if not is_real_array(weights):
            raise InputError("weights" + suffix, f"must be an array of real numbers ≥ 0, got {type(weights).__name__}")
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != shape:
            raise InputError("weights" + suffix, f"must have shape {shape} to match the camera, got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise InputError("weights" + suffix, "must be finite and >= 0")
    keep &= w > 0
    if not keep.any():
        raise InputError("mask" + suffix, "leaves no pixel to fit (everything is masked out)")
    return target, keep, w


def check_response(response, wavelengths: np.ndarray) -> np.ndarray | None:
    """The (N, K) spectral response of a fit's target for an atmosphere of N ``wavelengths``
    [µm]: ``None`` (the target is the spectrum itself), a colourspace name (the CIE 1931
    observer into its linear RGB: :func:`atmos.spectrum_to_rgb_matrix`) or an (N, K) array
    of finite weights (a camera's, say, ``atmos.spectrum_to_rgb_matrix(wavelengths,
    camera=...)``)."""
    if response is None:
        return None
    if isinstance(response, str):
        return np.asarray(atmos.spectrum_to_rgb_matrix(wavelengths, colourspace=response), np.float64)
    try:
        matrix = np.asarray(response, np.float64)
    except (TypeError, ValueError):
        matrix = None
    if matrix is None or matrix.ndim != 2 or matrix.shape[0] != wavelengths.size or matrix.shape[1] < 1 \
            or not np.all(np.isfinite(matrix)):
        raise InputError("response", f"must be a colourspace name or a finite ({wavelengths.size}, K) matrix, one row "
                                     f"per wavelength, got {np.shape(response)}")
    return matrix


def _check_exposure(exposure, count):
    if exposure is None:
        return None
    if not is_real_array(exposure):  # "1" or True would pass float() silently
        raise InputError("exposure", f"must be a number or one per image ({count}), got {exposure!r}")
    values = np.asarray(exposure, np.float64).reshape(-1) if np.ndim(exposure) else np.full(count, float(exposure))
    if values.shape != (count,):
        raise InputError("exposure", f"must be a number or one per image ({count}), got {np.shape(exposure)}")
    if not (np.all(np.isfinite(values)) and np.all(values > 0)):
        raise InputError("exposure", f"must be a finite number > 0, got {exposure}")
    return values


def _best_scales(model, target, w, image_index, count, free, exposures):
    """The nuisances' starts: the closed-form least-squares scale of the model rays against
    the target (per channel where the white balance is free), per image where per-image."""
    exposure_free = EXPOSURE in free.names
    wb_free = WHITE_BALANCE in free.names

    def groups(name):
        return [image_index == k for k in range(count)] if name in free.per_image else [np.ones_like(image_index, bool)] * count

    def scale(rows, channels):
        lt = float(np.sum(w[rows, None] * model[rows][:, channels] * target[rows][:, channels]))
        ll = float(np.sum(w[rows, None] * model[rows][:, channels] ** 2))
        c = lt / ll if ll > 0 else math.nan
        return c if math.isfinite(c) and c > 0 else 1.0  # a dark or negative target: no usable scale

    given = exposures
    exposures = np.ones(count) if given is None else np.asarray(given, np.float64)
    if given is None and exposure_free:
        channels = [1] if wb_free else list(range(model.shape[-1]))
        exposures = np.asarray([scale(rows, channels) for rows in groups(EXPOSURE)])
    gains = np.ones((count, model.shape[-1]))
    if wb_free:
        for k, rows in enumerate(groups(WHITE_BALANCE)):
            for c in (0, 2):
                gains[k, c] = scale(rows, [c]) / exposures[k]
    return exposures, gains
