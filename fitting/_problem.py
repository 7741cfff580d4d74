"""Least-squares fitting of atmosphere parameters to one image or several.

The residuals are ``sqrt(w)·(e_i · b_i ⊙ render(atmosphere(u)) − target)`` over the unmasked
pixels of every image ``i`` (exposure ``e_i``, white-balance gains ``b_i = (b_R, 1, b_B)``),
followed by one prior residual ``(x_k − μ_k)/σ_k`` per free component (0 where it has no
prior); ``u`` is the flat unconstrained vector of :class:`FreeParameters`, which keeps every
component inside its bounds. The solver is optimistix's Levenberg–Marquardt with forward-mode
Jacobians (a handful of parameters against thousands of residuals), stepped through its
init/step/terminate API — the loop that ``optimistix.least_squares`` runs internally, here in
Python so that progress is live and a solve can be budgeted. Failure is data in the
:class:`FitResult` (its ``result`` one of :data:`RESULTS`), never an exception.

Compile once, fit many: the residual function is module-level and all data (rays, suns,
targets, weights, bounds, priors, the fixed parameters) travel in ``args`` as arrays, so a
second fit of the same ray bucket and free set reuses the compiled solver.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import atmos
from atmos import InputError
from atmos.internal import (
    FULL_PHYSICS,
    Physics,
    check_memory,
    check_outside_planet,
    check_quadrature,
    check_scattering,
    check_steps,
    check_sun_direction,
    dumps_json,
    finite_or_none,
    float_dtype,
    integrate_ray,
    physics_of,
    ray_bucket,
    rays_meet_sphere,
    tables_from_params,
    write_text_atomic,
)

from ._loss import check_loss, default_loss_scale, robust_residuals
from ._masks import auto_mask as make_auto_mask
from ._parameters import AT_BOUND, DEFAULT_FREE, EXPOSURE, NUISANCES, WHITE_BALANCE, FreeParameters, bound_note

#: Peak memory of a fit per modelled ray [bytes], float64: 2.7 kB measured over the process
#: baseline for a 512×512 five-parameter fit (``benchmarks/cost.py``), rounded up. A fit
#: whose rays would need more than the available memory is refused before it starts.
FIT_BYTES_PER_RAY = 3072

__all__ = ["fit", "fit_many", "FitImage", "FitResult", "FitProblem", "RESULTS", "RESTART_CONDITION_FACTOR"]

#: Rays per tile of the residual function (a power of two, like the padded ray count).
FIT_TILE_SIZE = 1 << 12

#: Steps within which the mirrored-g restart must reach a lower loss than the first solve.
RESTART_BUDGET = 8

#: The mirrored-g restart is kept only if its Jacobian's condition number (columns scaled to
#: unit norm) is at most this multiple of the first solve's (see :func:`prefer_restart`).
RESTART_CONDITION_FACTOR = 10.0


class RESULTS(optx.RESULTS):  # type: ignore[misc]
    """optimistix's results, plus the two outcomes that only a fit has."""

    restart_abandoned = "abandoned: no better than the solve it restarted from within the restart's step budget"
    nonfinite_parameters = "non-finite parameters: the solver left the finite numbers; the start is returned"


@dataclasses.dataclass(frozen=True)
class FitImage:
    """One image of a joint fit (:func:`fit_many`).

    Attributes
    ----------
    target
        (H, W, 3) linear radiance matching ``camera``'s size (extra channels are ignored).
    camera, sun_direction
        The view the target was taken with (the sun need not be a unit vector).
    mask
        (H, W) booleans, True where a pixel counts, or ``"auto"`` (:func:`fitting.auto_mask`
        with its defaults); pixels outside :func:`atmos.pixel_mask` (a fisheye's circle)
        never count.
    weights
        (H, W) non-negative weights (e.g. inverse variances); 0 drops a pixel.
    """

    target: Any
    camera: atmos.Camera
    sun_direction: Any
    mask: Any = None
    weights: Any = None


class FitProblem(eqx.Module):
    """Everything the residual function needs, as a pytree (arrays are leaves)."""

    free: FreeParameters
    base: atmos.Atmosphere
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
    physics: Physics = eqx.field(static=True, default=FULL_PHYSICS)
    loss: str = eqx.field(static=True, default="linear")


def _atmosphere_radiance(problem: FitProblem, atmosphere: atmos.Atmosphere):
    """The model radiance of every ray, before the nuisances."""
    dtype = problem.origins.dtype
    params = {k: jnp.asarray(getattr(atmosphere, k), dtype=dtype) for k in atmos.PARAMETER_KEYS}
    # The multiple-scattering tables depend on the parameters: built once per evaluation
    # (and differentiated with them), shared by every ray (they do not depend on the sun).
    tables = tables_from_params(params, problem.physics) if problem.scattering == "multiple" else None

    def one(o, d, s):
        return integrate_ray(params, o, d, s, problem.view_steps, problem.sun_steps, problem.quadrature,
                             problem.physics, tables)[0]

    # In tiles (the ray count is a power of two), so that the Jacobian's intermediates stay
    # bounded: tile × steps × free parameters, not rays × steps × free parameters.
    n = problem.origins.shape[0]
    tile = min(n, FIT_TILE_SIZE)
    tiles = tuple(a.reshape(n // tile, tile, 3) for a in (problem.origins, problem.directions, problem.suns))
    return jax.lax.map(lambda ods: jax.vmap(one)(*ods), tiles).reshape(n, 3)


def _radiance(problem: FitProblem, u):
    atmosphere, exposures, gains = problem.free.from_unconstrained(u, problem.base, problem.exposures, problem.gains)
    scale = exposures[:, None] * gains  # (images, 3)
    return scale[problem.image] * _atmosphere_radiance(problem, atmosphere)


def _residuals(u, problem: FitProblem):
    data = (problem.sqrt_weights[:, None] * (_radiance(problem, u) - problem.target)).reshape(-1)
    data = robust_residuals(data, problem.loss, problem.loss_scale)
    prior = problem.prior_weight * (problem.free.values(u) - problem.prior_mean)
    return jnp.concatenate([data, prior])


def _jacobian_and_residuals(u, problem: FitProblem):
    """``(J, r)`` at ``u`` from one forward-mode pass: the statistics after a solve need
    both, and one compiled program instead of two halves the compile time they add to a
    first fit."""
    r_twice = lambda v: (_residuals(v, problem),) * 2  # noqa: E731
    return jax.jacfwd(r_twice, has_aux=True)(u)


_jacobian_and_residuals_jit = jax.jit(_jacobian_and_residuals)
_atmosphere_radiance_jit = jax.jit(_atmosphere_radiance)


# -- the solver loop --------------------------------------------------------------------
# optimistix's step API (init / step / terminate), driven from Python one jitted step at a
# time: progress is reported as it happens, and a solve can be given a step budget or be
# abandoned without compiling another program (max_steps of optx.least_squares is static).

_OPTIONS = {"jac": "fwd"}


def _residuals_and_aux(u, problem):
    return _residuals(u, problem), None


@eqx.filter_jit
def _lm_init(solver, u, problem):
    f_struct = jax.eval_shape(_residuals, u, problem)
    return solver.init(_residuals_and_aux, u, problem, _OPTIONS, f_struct, None, frozenset())


@eqx.filter_jit
def _lm_step(solver, u, problem, state):
    u, state, _ = solver.step(_residuals_and_aux, u, problem, _OPTIONS, state, frozenset())
    done, result = solver.terminate(_residuals_and_aux, u, problem, _OPTIONS, state, frozenset())
    result = optx.RESULTS.where(jnp.all(jnp.isfinite(u)), result, optx.RESULTS.nonfinite)
    loss = 0.5 * jnp.sum(state.f_info.residual**2)
    return u, state, done, result, loss, state.num_accepted_steps


@dataclasses.dataclass(frozen=True)
class FitStep:
    """One Levenberg–Marquardt iteration: whether its trial step was accepted, and the loss
    ½Σr² of the iterate it leaves (so the loss never increases within a solve)."""

    step: int
    loss: float
    accepted: bool


@dataclasses.dataclass(frozen=True)
class FitResult:
    """The outcome of :func:`fit` or :func:`fit_many`.

    Attributes
    ----------
    atmosphere
        The fitted atmosphere (the best accepted iterate; a valid :class:`atmos.Atmosphere`).
    exposure
        The fitted image scale (fixed at its given value, or 1, unless ``"exposure"`` was
        free); a list, one per image, from :func:`fit_many`.
    success
        Whether the solver reported convergence.
    result
        One of :data:`RESULTS`; ``message`` is ``RESULTS[result]`` (empty on success), with
        ``"; H_M at its upper bound 60 km"`` appended for each component at a bound.
    steps
        Solver iterations (accepted and rejected).
    loss
        Final ``½ Σ r²`` over all unmasked pixels of all images, plus the priors' ``½ Σ
        ((x − μ)/σ)²``.
    free
        The free parameters (with their bounds), and ``labels`` one per component.
    values, uncertainty
        Physical values and 1σ uncertainties (delta method on the covariance, see
        :func:`fit`), one per label.
    correlation
        Correlation matrix of the free components.
    history
        Every iteration's loss and acceptance (:class:`FitStep`), over all solves.
    restarts
        Indices into ``history`` where a restarted solve begins (the mirrored-g restart).
    seconds
        Wall time of the solve (including compilation on a first call).
    white_balance
        The (3,) gains ``(b_R, 1, b_B)`` relative to green (ones unless ``"white_balance"``
        was free); a list per image from :func:`fit_many`.
    prediction
        The fitted model image, nuisances applied, shape (H, W, 3) like the target: every
        pixel is the model's, the masked ones included (pixels that are not rays, outside a
        fisheye's circle, are what :func:`atmos.render` gives them); a list per image from
        :func:`fit_many`.
    at_bounds
        Labels of the components that ended within ``AT_BOUND`` (1e-3, as a fraction of the
        interval in u-space's logistic coordinate) of a fit bound.
    bounds
        ``{label: (lower, upper)}``: the fit bounds each component was held to.
    condition
        Condition number of the final Jacobian with its columns scaled to unit norm (∞ when
        the image cannot tell some parameters apart): the restart rule compares it.
    mask_report
        The :class:`fitting.MaskReport` of an automatic mask (``auto_mask=True`` or
        ``mask="auto"``), else None; a list per image from :func:`fit_many`.
    """

    atmosphere: atmos.Atmosphere
    exposure: Any
    success: bool
    result: Any
    message: str
    steps: int
    loss: float
    free: FreeParameters
    values: np.ndarray
    uncertainty: np.ndarray
    correlation: np.ndarray
    covariance: np.ndarray
    residual_dof: int
    history: tuple[FitStep, ...]
    seconds: float
    restarts: tuple[int, ...] = ()
    white_balance: Any = None
    prediction: Any = None
    at_bounds: tuple[str, ...] = ()
    bounds: dict = dataclasses.field(default_factory=dict)
    condition: float = math.nan
    mask_report: Any = None

    @property
    def labels(self) -> tuple[str, ...]:
        return self.free.labels

    def uncertainty_of(self, label: str) -> float:
        """1σ of one component, by label (``"K_R"``, ``"sun_intensity[2]"``)."""
        return float(self.uncertainty[self.labels.index(label)])

    def bound_notes(self) -> tuple[str, ...]:
        """One line per component at a bound: ``"H_M at its upper bound 60 km"``."""
        notes = []
        for label in self.at_bounds:
            value = float(self.values[self.labels.index(label)])
            lo, hi = self.bounds[label]
            side, bound = ("lower", lo) if abs(value - lo) <= abs(value - hi) else ("upper", hi)
            notes.append(bound_note(label, side, bound))
        return tuple(notes)

    def table(self) -> str:
        """A plain-text table of the free parameters with their 1σ uncertainties (and a mark
        on those at a bound)."""
        lines = [f"{'parameter':<18} {'value':>14} {'1σ':>12} {'1σ/value':>10}"]
        for label, value, sigma in zip(self.labels, self.values, self.uncertainty):
            rel = sigma / abs(value) if value != 0 else math.inf
            mark = "  at bound" if label in self.at_bounds else ""
            lines.append(f"{label:<18} {value:>14.6g} {sigma:>12.3g} {rel:>10.2e}{mark}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """The fitted atmosphere in the schema's format plus the fit's statistics."""
        wb = self.white_balance
        wb = None if wb is None else (np.asarray(wb, np.float64).tolist())
        return {
            "atmosphere": self.atmosphere.to_dict(),
            "fit": {
                "success": self.success,
                "message": self.message or "converged",
                "steps": self.steps,
                "loss": self.loss,
                "free": list(self.free.names),
                "exposure": self.exposure,
                "white_balance": wb,
                "parameters": {
                    label: {"value": float(v), "sigma": float(s), "bounds": [float(b) for b in self.bounds.get(label, (math.nan, math.nan))]}
                    for label, v, s in zip(self.labels, self.values, self.uncertainty)
                },
                "at_bounds": list(self.at_bounds),
                "correlation": {"labels": list(self.labels), "matrix": [[float(c) for c in row] for row in self.correlation]},
                "residual_dof": self.residual_dof,
                "loss_history": [h.loss for h in self.history],
                "seconds": self.seconds,
            },
        }

    def to_json(self, path=None, *, field: str = "output") -> str:
        """JSON of :meth:`to_dict`; also written atomically to ``path`` if given (``field`` names it in errors)."""
        text = dumps_json(finite_or_none(self.to_dict()))
        if path is not None:
            write_text_atomic(path, text, field)
        return text


def _check_target(target, camera: atmos.Camera, mask, weights, suffix=""):
    target = np.asarray(target, dtype=np.float64)
    expected = (camera.height, camera.width, 3)
    if target.ndim == 3 and target.shape[:2] == expected[:2] and target.shape[2] >= 3:
        target = target[..., :3]
    if target.shape != expected:
        raise InputError("target" + suffix, f"must have shape {expected} to match the camera, got {target.shape}")
    if not np.all(np.isfinite(target)):
        raise InputError("target" + suffix, f"contains {int(np.sum(~np.isfinite(target)))} non-finite values (NaN or inf)")
    pixel_mask = getattr(atmos, "pixel_mask", None)
    keep = np.ones(expected[:2], bool) if pixel_mask is None else np.asarray(pixel_mask(camera), bool)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != expected[:2]:
            raise InputError("mask" + suffix, f"must have shape {expected[:2]} to match the camera, got {mask.shape}")
        keep &= mask.astype(bool)
    w = np.ones(expected[:2], np.float64)
    if weights is not None:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != expected[:2]:
            raise InputError("weights" + suffix, f"must have shape {expected[:2]} to match the camera, got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise InputError("weights" + suffix, "must be finite and >= 0")
    keep &= w > 0
    if not keep.any():
        raise InputError("mask" + suffix, "leaves no pixel to fit (everything is masked out)")
    return target, keep, w


def fit(
    target,
    camera: atmos.Camera,
    sun_direction,
    initial: atmos.Atmosphere,
    *,
    free=DEFAULT_FREE,
    mask=None,
    weights=None,
    exposure: float | None = None,
    **options,
) -> FitResult:
    """Fit free atmosphere parameters to a linear-radiance image by least squares.

    A thin wrapper of :func:`fit_many` for one image: its exposure and white balance come
    back as a number and a (3,) array, its prediction as an (H, W, 3) array.

    Parameters
    ----------
    target
        (H, W, 3) linear radiance matching ``camera``'s size (extra channels are ignored).
    camera, sun_direction
        The view the target was taken with.
    initial
        Starting atmosphere; parameters not in ``free`` stay at its values.
    free
        Schema keys to fit (any of them; RGB keys fit all three channels), plus optionally
        the nuisances ``"exposure"`` (a global image scale) and ``"white_balance"`` (R and B
        gains relative to green). A comma-separated string is accepted.
    mask
        (H, W) booleans, True where a pixel counts, or ``"auto"``: see :func:`fit_many`'s
        ``auto_mask``.
    weights
        (H, W) non-negative weights (e.g. inverse variances); 0 drops a pixel.
    exposure
        ``None`` (the default, "auto"): a free exposure starts at the closed-form best scale
        of the initial render, ``Σ w L·T / Σ w L²`` (per channel with a free white balance,
        which then starts at the channels' scales over green's); a fixed one is 1. A number
        starts a free exposure there, or fixes it.
    **options
        As for :func:`fit_many` (``view_steps``, ``sun_steps``, ``quadrature``,
        ``scattering``, ``bounds``, ``priors``, ``max_steps``, ``rtol``, ``atol``,
        ``float64``, ``reflect_g``, ``progress``).

    Returns
    -------
    FitResult

    Examples
    --------
    >>> import atmos, fitting
    >>> truth = atmos.preset("earth")
    >>> camera = atmos.Camera([0, 0, 6360.5], [0, 1, 6360.6], up=[0, 0, 1], fov_deg=60, width=8, height=8)
    >>> target = 0.5 * atmos.render(truth, camera, [0, 1, 0.3])
    >>> result = fitting.fit(target, camera, [0, 1, 0.3], truth.replace(H_M=2.0), free="H_M,exposure")
    >>> result.success, round(float(result.atmosphere.H_M), 2), round(result.exposure, 2)
    (True, 1.2, 0.5)
    """
    result = fit_many([FitImage(target, camera, sun_direction, mask, weights)], initial, free=free,
                      exposure=exposure, **options)
    return dataclasses.replace(result, exposure=result.exposure[0], white_balance=result.white_balance[0],
                               prediction=result.prediction[0], mask_report=result.mask_report[0])


def fit_many(
    images: Sequence[FitImage],
    initial: atmos.Atmosphere,
    *,
    free=DEFAULT_FREE,
    per_image=NUISANCES,
    view_steps: int = 16,
    sun_steps: int = 8,
    quadrature: str = "midpoint",
    scattering: str = "single",
    exposure=None,
    bounds: dict | None = None,
    priors: dict | None = None,
    loss: str = "linear",
    loss_scale: float | None = None,
    auto_mask: bool = False,
    max_steps: int = 200,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    float64: bool = True,
    reflect_g: bool = True,
    progress: Callable[[FitStep], None] | None = None,
) -> FitResult:
    """Fit one atmosphere to several images at once (a time-lapse, views at several sun angles).

    The rays of all images form one least-squares problem (each ray with its image's sun);
    the atmosphere is shared, the names of ``free`` that are in ``per_image`` get one value
    per image. Several views constrain what one cannot (K_M against H_M from space).

    Parameters
    ----------
    images
        :class:`FitImage` s (target, camera, sun, mask, weights), at least one.
    initial
        Starting atmosphere; parameters not in ``free`` stay at its values.
    free
        As for :func:`fit`.
    per_image
        Which free names are per image (default both nuisances: each image its own
        exposure and white balance); free names not listed are shared.
    view_steps, sun_steps, quadrature
        Quadrature of the model renders (as for :func:`atmos.render`; ``"gauss"`` models
        real or finely rendered images far better at the same step counts).
    scattering
        ``"single"`` or ``"multiple"`` (as for :func:`atmos.render`): the model's scattering
        orders. Fit images that contain multiple scattering (photographs, other engines'
        renders) with ``"multiple"``, or the deficit biases K_R, K_M and g.
    exposure
        ``None`` ("auto", see :func:`fit`), a number, or one number per image.
    bounds
        ``{name: (lower, upper)}`` in physical units (scalars, or per channel for RGB keys
        and ``white_balance``'s R and B), replacing the default fit bounds: the schema's
        ``fit_bounds`` (H_R, H_M within the shell R_a − R_p of ``initial``, |g| ≤ 0.98,
        constants within 1e±3 of the start) and ``fitting.NUISANCE_BOUNDS``. A start not
        strictly inside its bounds is an :class:`atmos.InputError` naming the parameter.
    priors
        ``{name: (mean, sigma)}``, Gaussian priors in physical units (scalars or per
        channel), on free names only: each adds the residual ``(x − mean)/sigma``. The
        covariance is ``D (Jdᵀ Jd / s² + Jpᵀ Jp)⁻¹ Dᵀ``: the image rows ``Jd`` are scaled by
        the noise variance ``s² = 2·(image loss)/dof`` estimated from the image residuals
        (dof = fitted values − free components), the prior rows ``Jp`` are not (their σ
        is absolute); without priors this is the usual ``s²(JᵀJ)⁻¹``. The solve weighs image
        and prior residuals as they stand, so give ``weights`` as the pixels' inverse noise
        variances for a prior to count as one more measurement (then s² ≈ 1); with unit
        weights the image's residuals count as if their noise were 1 radiance unit.
    loss, loss_scale
        ``"linear"`` (least squares), ``"huber"`` or ``"cauchy"`` (robust to pixels the model
        cannot explain: clouds, buildings, flare; see :mod:`fitting._loss`), and the residual
        size [radiance × √weight] where the loss turns robust; ``None``: 1.4826 × the median
        absolute deviation of the start's residuals. With a robust loss ``loss`` and the
        covariance are those of the ρ-residuals (a Gauss–Newton approximation).
    auto_mask
        Also leave out what :func:`fitting.auto_mask` flags in each image (saturated pixels,
        the sun disc, below-horizon rays, outside a fisheye's circle), combined (and) with
        the image's own mask; an image's ``mask="auto"`` means its auto mask alone.
    max_steps
        Solver iteration limit; running out is reported as ``success=False``.
    rtol, atol
        Levenberg–Marquardt convergence tolerances (on steps and on the loss).
    float64
        Solve in float64 (the default: float32 planet-centred heights are only good to
        ~0.5 m at Earth radius, visible against H_M = 1.2 km).
    reflect_g
        When g is free, restart once from the solution with g mirrored (−g, if inside its
        bounds). The image constrains the phase function's shape, and a far start can settle
        in the basin of the mirrored asymmetry (seen from a 2× start on the limb target:
        g = −0.86 instead of 0.8); the restart costs one more solve, no compile. Its result
        is kept only under the rule of :func:`prefer_restart`.
    progress
        Called with each :class:`FitStep` as the solve proceeds.

    Returns
    -------
    FitResult
        With ``exposure``, ``white_balance`` and ``prediction`` as lists, one per image.
    """
    with jax.enable_x64(float64):
        prepared = build_problem(images, initial, free=free, per_image=per_image, view_steps=view_steps, sun_steps=sun_steps,
                                 quadrature=quadrature, scattering=scattering, exposure=exposure, bounds=bounds,
                                 priors=priors, loss=loss, loss_scale=loss_scale, auto_mask=auto_mask)
        problem, u0, bound = prepared.problem, prepared.u0, prepared.problem.free
        constant_loss, fitted, reports = prepared.constant_loss, prepared.fitted, prepared.mask_reports
        view_steps, sun_steps, quadrature, scattering = problem.view_steps, problem.sun_steps, problem.quadrature, problem.scattering
        images = prepared.images
        options = dict(max_steps=max_steps, rtol=rtol, atol=atol, progress=progress, constant_loss=constant_loss,
                       fitted=fitted)
        first = _solve(problem, u0, **options)
        chosen, restarts, steps, history, seconds = first, (), first.steps, first.history, first.seconds
        mirrored = _mirrored_start(first, bound)
        if reflect_g and mirrored is not None:
            # Restart from the solution with the asymmetry mirrored (same free set, so the
            # same compiled solver); it must beat the first solve within a few steps or it
            # is abandoned, and is kept only under prefer_restart's rule.
            second = _solve(problem, mirrored, give_up=(RESTART_BUDGET, first.loss), **options)
            chosen, restarts, steps, history, seconds = _after_restart(first, second)
        predictions = _predictions(chosen, images, view_steps, sun_steps, quadrature, scattering)
    return dataclasses.replace(chosen, steps=steps, history=history, seconds=seconds, restarts=restarts,
                               prediction=predictions, mask_report=reports)


def _after_restart(first: FitResult, second: FitResult):
    """``(chosen, restarts, steps, history, seconds)`` of a solve and its mirrored-g restart:
    the result :func:`prefer_restart` keeps, with both solves' steps, history and time."""
    chosen = second if prefer_restart(first, second) else first
    restarts, steps = (len(first.history),), first.steps + second.steps
    history, seconds = first.history + second.history, first.seconds + second.seconds
    return chosen, restarts, steps, history, seconds


@dataclasses.dataclass(frozen=True)
class PreparedFit:
    """What :func:`build_problem` returns: the problem, the start, and the bookkeeping."""

    problem: FitProblem
    u0: np.ndarray
    constant_loss: float
    fitted: int
    mask_reports: list
    images: list


def build_problem(images, initial, *, free=DEFAULT_FREE, per_image=NUISANCES, view_steps=16, sun_steps=8,
                  quadrature="midpoint", scattering="single", exposure=None, bounds=None, priors=None, loss="linear",
                  loss_scale=None, auto_mask=False) -> PreparedFit:
    """The :class:`FitProblem` and start ``u0`` that :func:`fit_many` solves (arguments as
    there; for benchmarks that drive other solvers on the same residuals). Call it in the
    precision the problem should have (``jax.enable_x64``)."""
    images = list(images)
    if not images:
        raise InputError("images", "must hold at least one FitImage")
    for k, image in enumerate(images):
        if not isinstance(image, FitImage):
            raise InputError("images", f"item {k} must be a fitting.FitImage, got {type(image).__name__}")
    count = len(images)
    suffix = (lambda k: "") if count == 1 else (lambda k: f"[{k}]")
    free_names = free.names if isinstance(free, FreeParameters) else FreeParameters(free).names
    per_image = tuple(per_image) if not isinstance(per_image, str) else tuple(n.strip() for n in per_image.split(",") if n.strip())
    free = FreeParameters(free_names, per_image, count)
    quadrature = check_quadrature(quadrature)
    scattering = check_scattering(scattering)
    view_steps, sun_steps = check_steps(view_steps, sun_steps, quadrature)
    exposures = _check_exposure(exposure, count)
    loss, loss_scale = check_loss(loss, loss_scale)

    # Rays of every image, those that can meet the atmosphere, concatenated.
    pieces, constant_loss, fitted, reports = [], 0.0, 0, []
    radii_free = bool({"atmosphere_radius", "planet_radius"} & set(free.names))
    for k, image in enumerate(images):
        sun = check_sun_direction(image.sun_direction)
        sun = sun / np.linalg.norm(sun)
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
        target, keep, w = _check_target(image.target, image.camera, mask, image.weights, suffix(k))
        check_outside_planet(initial, image.camera.position[None])
        # In the caller's precision (fit_many: float64 unless told otherwise; planet-centred
        # float32 origins are 0.5 m off at Earth radius).
        origins, directions = (np.asarray(a, dtype=np.float64).reshape(-1, 3) for a in atmos.camera_rays(image.camera))
        keep = keep.reshape(-1)
        # Only rays that can meet the atmosphere depend on the parameters; the others add a
        # constant to the loss. (With a free radius every kept ray is modelled.)
        modelled = keep if radii_free else keep & np.asarray(rays_meet_sphere(origins, directions, float(initial.atmosphere_radius)))
        flat_target, flat_w = target.reshape(-1, 3), w.reshape(-1)
        constant = keep & ~modelled
        constant_loss += 0.5 * float(np.sum(flat_w[constant, None] * flat_target[constant] ** 2))
        fitted += int(keep.sum())
        index = np.flatnonzero(modelled)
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
    padded = np.pad(np.arange(n_rays), (0, ray_bucket(n_rays) - n_rays), mode="edge")
    sqrt_w = np.sqrt(flat_w[padded])
    sqrt_w[n_rays:] = 0.0

    dtype = float_dtype()
    placeholder = free.bind(initial, np.ones(count), np.ones((count, 3)))
    problem = FitProblem(
        free=placeholder,
        base=initial,
        origins=jnp.asarray(origins[padded], dtype),
        directions=jnp.asarray(directions[padded], dtype),
        suns=jnp.asarray(suns[padded], dtype),
        image=jnp.asarray(image_index[padded]),
        target=jnp.asarray(flat_target[padded], dtype),
        sqrt_weights=jnp.asarray(sqrt_w, dtype),
        exposures=jnp.ones(count, dtype),
        gains=jnp.ones((count, 3), dtype),
        prior_mean=jnp.zeros(free.size, dtype),
        prior_weight=jnp.zeros(free.size, dtype),
        loss_scale=jnp.asarray(1.0 if loss_scale is None else loss_scale, dtype),
        view_steps=view_steps,
        sun_steps=sun_steps,
        quadrature=quadrature,
        scattering=scattering,
        physics=physics_of(initial, free.names),
        loss=loss,
    )
    gains = np.ones((count, 3))
    model = None
    if (exposures is None and EXPOSURE in free.names) or WHITE_BALANCE in free.names:
        model = np.asarray(_atmosphere_radiance_jit(problem, initial), np.float64)[:n_rays]
        exposures, gains = _best_scales(model, flat_target, flat_w, image_index, count, free, exposures)
    exposures = np.ones(count) if exposures is None else exposures
    if loss != "linear" and loss_scale is None:
        # The start's raw residuals set the scale (outliers do not inflate a MAD).
        if model is None:
            model = np.asarray(_atmosphere_radiance_jit(problem, initial), np.float64)[:n_rays]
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
    return PreparedFit(problem, u0, constant_loss, fitted, reports, images)


def prefer_restart(first: FitResult, second: FitResult) -> bool:
    """Whether the mirrored-g restart's result replaces the first solve's.

    Only when all of these hold: its loss is finite and lower; it was not abandoned; its
    Jacobian's condition number (columns at unit norm) is at most
    :data:`RESTART_CONDITION_FACTOR` × the first's (a finite one always beats an infinite
    one); and no component is at a bound where the first had none there. So the restart
    never returns a worse-conditioned or less physical solution than the first solve.
    """
    if not (math.isfinite(second.loss) and second.loss < first.loss):
        return False
    if second.result == RESULTS.restart_abandoned or second.result == RESULTS.nonfinite_parameters:
        return False
    if math.isfinite(first.condition) and not second.condition <= RESTART_CONDITION_FACTOR * first.condition:
        return False
    return set(second.at_bounds) <= set(first.at_bounds)


def _mirrored_start(first: FitResult, bound: FreeParameters):
    """``u`` of the first solution with g mirrored, or None (g not free, or −g out of bounds)."""
    if "g" not in bound.names:
        return None
    mirrored = first.atmosphere.replace(g=-float(first.atmosphere.g))
    exposures = np.asarray(first.exposure, np.float64)
    try:
        return bound.to_unconstrained(mirrored, exposures, np.asarray(first.white_balance, np.float64))
    except InputError:
        return None


def _check_exposure(exposure, count):
    if exposure is None:
        return None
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
        channels = [1] if wb_free else [0, 1, 2]
        exposures = np.asarray([scale(rows, channels) for rows in groups(EXPOSURE)])
    gains = np.ones((count, 3))
    if wb_free:
        for k, rows in enumerate(groups(WHITE_BALANCE)):
            for c in (0, 2):
                gains[k, c] = scale(rows, [c]) / exposures[k]
    return exposures, gains


def _solve(problem, u0, *, max_steps, rtol, atol, progress, constant_loss, fitted, give_up=None) -> FitResult:
    """One Levenberg–Marquardt solve from ``u0``. ``give_up = (k, loss)`` stops it after step
    k unless its loss is below ``loss`` by then."""
    dtype = problem.origins.dtype
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    history: list[FitStep] = []
    start = time.perf_counter()
    u = jnp.asarray(u0, dtype)
    state = _lm_init(solver, u, problem)
    accepted_before = 0
    done, abandoned = False, False
    result = optx.RESULTS.successful
    for step in range(max_steps):
        u, state, done, result, loss, accepted = _lm_step(solver, u, problem, state)
        record = FitStep(step, float(loss) + constant_loss, int(accepted) > accepted_before)
        accepted_before = int(accepted)
        history.append(record)
        if progress is not None:
            progress(record)
        if bool(done) or bool(result != optx.RESULTS.successful):
            break
        if give_up is not None and step + 1 == give_up[0] and record.loss >= give_up[1]:
            abandoned = True
            break
    u = jax.block_until_ready(u)
    seconds = time.perf_counter() - start
    return _finish_solve(problem, u0, u, done=bool(done), result=result, abandoned=abandoned, history=tuple(history),
                         seconds=seconds, constant_loss=constant_loss, fitted=fitted)


def _finish_solve(problem, u0, u, *, done: bool, result, abandoned: bool, history: tuple, seconds: float,
                  constant_loss: float, fitted: int) -> FitResult:
    """The :class:`FitResult` of a solve that stopped at ``u`` (``done``: its convergence test
    passed; ``result``: the solver's last result; ``abandoned``: stopped by its step budget)
    — shared by :func:`_solve` and the batched solves of :mod:`fitting._batched`."""
    dtype = problem.origins.dtype
    if not done and bool(result == optx.RESULTS.successful):
        result = optx.RESULTS.nonlinear_max_steps_reached
    result = RESULTS.promote(result)
    success = done and bool(result == RESULTS.successful)
    if abandoned:
        result = RESULTS.restart_abandoned
    u = np.asarray(u)
    if not np.all(np.isfinite(u)):
        # Never hand back NaN parameters: fall back to the start and say so.
        u, success, result = np.asarray(u0), False, RESULTS.nonfinite_parameters
    stats = _statistics(problem, jnp.asarray(u, dtype), constant_loss, fitted)
    message = RESULTS[result]
    result_without_notes = FitResult(success=success, result=result, message=message, steps=len(history),
                                     history=tuple(history), seconds=seconds, **stats)
    notes = result_without_notes.bound_notes()
    if notes:
        message = "; ".join([message or "converged", *notes])
    return dataclasses.replace(result_without_notes, message=message)


def _statistics(problem: FitProblem, u, constant_loss: float, fitted: int) -> dict:
    """Loss, values, covariance, bounds and conditioning at ``u``."""
    free = problem.free
    jac_u, residuals = (np.asarray(a, np.float64) for a in _jacobian_and_residuals_jit(u, problem))
    n = free.size
    data_r, prior_r = residuals[:-n], residuals[-n:]
    data_loss = 0.5 * float(data_r @ data_r) + constant_loss
    loss = data_loss + 0.5 * float(prior_r @ prior_r)
    atmosphere, exposures, gains = free.from_unconstrained(u, problem.base, problem.exposures, problem.gains)
    atmosphere = atmos.Atmosphere(**{k: np.asarray(getattr(atmosphere, k), np.float64) for k in atmos.PARAMETER_KEYS})
    values = np.asarray(free.values(u), np.float64)
    # d x / d u of the reparameterisation (diagonal: each component has its own interval).
    dx_du = np.diag(np.asarray(jax.jacfwd(free.values)(u), np.float64).diagonal())
    dof = max(fitted * 3 - n, 1)
    s2 = 2.0 * data_loss / dof
    scaled = np.concatenate([jac_u[:-n] / math.sqrt(s2) if s2 > 0 else jac_u[:-n], jac_u[-n:]])
    covariance = _covariance(scaled, dx_du)
    sigma = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = covariance / np.outer(sigma, sigma)
    fractions = np.asarray(free.fractions(u), np.float64)
    labels = free.labels
    at_bounds = tuple(label for label, f in zip(labels, fractions) if f < AT_BOUND or f > 1 - AT_BOUND)
    lower, upper = np.asarray(free.lower, np.float64), np.asarray(free.upper, np.float64)
    return dict(
        atmosphere=atmosphere,
        exposure=[float(e) for e in np.asarray(exposures)],
        white_balance=[np.asarray(g, np.float64) for g in np.asarray(gains)],
        loss=loss,
        free=free,
        values=values,
        uncertainty=sigma,
        correlation=correlation,
        covariance=covariance,
        residual_dof=dof,
        at_bounds=at_bounds,
        bounds={label: (float(lo), float(hi)) for label, lo, hi in zip(labels, lower, upper)},
        condition=_condition(jac_u),
    )


def _condition(jac: np.ndarray) -> float:
    """Condition number of ``jac`` with its columns scaled to unit norm (∞ if a column is 0
    or the columns are dependent): how well the image separates the free parameters,
    independent of their units and reparameterisation."""
    norms = np.linalg.norm(jac, axis=0)
    if jac.size == 0 or np.any(~(norms > 0)):
        return math.inf
    singular = np.linalg.svd(jac / norms, compute_uv=False)
    return float(singular[0] / singular[-1]) if singular[-1] > 1e-15 * singular[0] else math.inf


def _covariance(jac_u: np.ndarray, dx_du: np.ndarray) -> np.ndarray:
    """``D · (JᵀJ)⁻¹ · Dᵀ`` through a QR factorisation of J (never forming JᵀJ); J's rows
    are already scaled by their noise (image rows by 1/s, prior rows by 1/σ).

    A (numerically) rank-deficient J — parameters the image cannot tell apart — gives
    infinite variances along the unresolved directions rather than a silent wrong number.
    """
    _, r = np.linalg.qr(jac_u, mode="reduced")
    diag = np.abs(np.diag(r))
    if diag.size == 0 or diag.min() <= 1e-12 * max(diag.max(), 1e-300):
        n = jac_u.shape[1]
        return np.full((n, n), np.inf)
    r_inv = np.linalg.inv(r)  # n×n upper triangular, n = a handful of parameters
    cov_u = r_inv @ r_inv.T
    return dx_du @ cov_u @ dx_du.T


def _predictions(result: FitResult, images, view_steps, sun_steps, quadrature, scattering) -> list[np.ndarray]:
    """Each image's fitted model render, its exposure and white balance applied."""
    out = []
    for image, exposure, gains in zip(images, result.exposure, result.white_balance):
        render = atmos.render(result.atmosphere, image.camera, image.sun_direction, view_steps=view_steps,
                              sun_steps=sun_steps, quadrature=quadrature, scattering=scattering)
        out.append(exposure * np.asarray(gains, np.float64) * np.asarray(render, np.float64))
    return out
