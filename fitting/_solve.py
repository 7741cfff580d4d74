"""Solving a fit: Levenberg–Marquardt on the residuals of a :class:`fitting.FitProblem`.

The solver is optimistix's Levenberg–Marquardt with forward-mode Jacobians, stepped through
its init/step/terminate API — the loop that ``optimistix.least_squares`` runs internally,
here in Python so that progress is live and a solve can be budgeted. When g is free a second
solve restarts from the solution with g mirrored (:func:`mirrored_start`), within
:data:`RESTART_BUDGET` steps, and is kept only under :func:`prefer_restart`'s rule.
:func:`fit` and :func:`fit_many` are the public entry points.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import math
import time
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import atmos
from atmos import InputError

from ._arguments import check_solver_options
from ._parameters import DEFAULT_FREE, NUISANCES, FreeParameters
from ._problem import SOLVER_OPTIONS, FitImage, build_problem, predict_images, residuals_and_aux, residuals_structs
from ._result import RESULTS, FitResult, FitStep, finish_solve, solved_jacobian

__all__ = ["fit", "fit_many", "prefer_restart", "mirrored_start", "after_restart", "levenberg_marquardt", "RESTART_BUDGET",
           "RESTART_CONDITION_FACTOR", "STALL_STEPS", "loss_stalled"]

#: Steps within which the mirrored-g restart must reach a lower loss than the first solve.
RESTART_BUDGET = 8

#: The mirrored-g restart is kept only if its Jacobian's condition number (columns scaled to
#: unit norm) is at most this multiple of the first solve's (see :func:`prefer_restart`).
RESTART_CONDITION_FACTOR = 10.0

#: A solve also ends as converged once its loss has stopped falling: over its last
#: ``STALL_STEPS`` accepted steps the loss fell by at most ``rtol`` × the loss
#: (:func:`loss_stalled`). optimistix's own test asks the step to shrink as well, which it
#: never does along a valley the data cannot resolve: on the Kider 13:20 scan the loss is
#: flat to 2e-7 from step 20 to 200 while H_M wanders from 14 to 26 km, and the solve ran to
#: its step limit. That parameter's spread is then the covariance's to report. The window
#: (MINPACK's ftol test is per step) keeps one slow stretch from ending a solve.
STALL_STEPS = 10


#: The trust region grows (by optimistix's factor 3.5) after a step whose actual reduction of
#: the loss is above this fraction of the one its linear model predicted: MINPACK's 3/4, not
#: optimistix's 0.99, which along a curved valley (K_M against H_M) keeps the region where it
#: is while every step is accepted (``benchmarks/fit_speed.py`` part b measures the steps).
TRUST_REGION_GROWTH_CUTOFF = 0.75


def levenberg_marquardt(rtol: float, atol: float, **options) -> optx.LevenbergMarquardt:
    """optimistix's Levenberg–Marquardt (``options``: its other arguments) with the trust
    region's growth rule of :data:`TRUST_REGION_GROWTH_CUTOFF`: every fit's solver, one and
    batched."""
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol, **options)
    return eqx.tree_at(lambda s: s.search, solver, optx.ClassicalTrustRegion(high_cutoff=TRUST_REGION_GROWTH_CUTOFF))


def loss_stalled(window_start, loss, rtol):
    """Whether the loss fell by at most ``rtol`` × ``loss`` since ``window_start``, the loss
    :data:`STALL_STEPS` − 1 accepted steps earlier (Python floats or JAX scalars alike)."""
    return window_start - loss <= rtol * loss


def fit(
    target,
    camera: atmos.Camera | atmos.Rays,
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
    back as a number and a (3,) array, its prediction as an (H, W, C) array ((n, C) for rays).

    Parameters
    ----------
    target
        (H, W, C) linear radiance matching ``camera``'s size, C the atmosphere's channels
        (extra channels are ignored); (n, C) for :class:`atmos.Rays` (a measured sky scan,
        :func:`atmos.read_sky_scan`).
    camera, sun_direction
        The view the target was taken with: an :class:`atmos.Camera` or :class:`atmos.Rays`.
    initial
        Starting atmosphere; parameters not in ``free`` stay at its values.
    free
        Schema keys to fit (any of them; RGB keys fit all three channels), plus optionally
        the nuisances ``"exposure"`` (a global image scale) and ``"white_balance"`` (R and B
        gains relative to green). A comma-separated string is accepted.
    mask
        (H, W) booleans ((n,) for rays), True where a pixel counts, or ``"auto"``: see
        :func:`fit_many`'s ``auto_mask``.
    weights
        (H, W) ((n,) for rays) non-negative weights (e.g. inverse variances); 0 drops a pixel.
    exposure
        ``None`` (the default, "auto"): a free exposure starts at the closed-form best scale
        of the initial render, ``Σ w L·T / Σ w L²`` (per channel with a free white balance,
        which then starts at the channels' scales over green's); a fixed one is 1. A number
        starts a free exposure there, or fixes it.
    **options
        As for :func:`fit_many` (``view_steps``, ``sun_steps``, ``quadrature``,
        ``scattering``, ``bounds``, ``priors``, ``response``, ``max_steps``, ``rtol``, ``atol``,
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
    response=None,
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
    response
        A spectral atmosphere's view of a target with other channels (an RGB photograph or a
        render of another engine, fitted with N wavelengths): a colourspace name (``"sRGB"``:
        the spectrum through the CIE 1931 observer into that linear RGB,
        :func:`atmos.spectrum_to_rgb_matrix`) or an (N, K) matrix (a camera's sensitivities,
        ``atmos.spectrum_to_rgb_matrix(wavelengths, camera=...)``). The targets then have K
        channels and the prediction is the projected spectrum; ``None`` (the default): the
        targets are the atmosphere's own N channels.
    auto_mask
        Also leave out what :func:`fitting.auto_mask` flags in each image (saturated pixels,
        the sun disc, below-horizon rays, outside a fisheye's circle), combined (and) with
        the image's own mask; an image's ``mask="auto"`` means its auto mask alone.
    max_steps
        Solver iteration limit; running out is reported as ``success=False``.
    rtol, atol
        Levenberg–Marquardt convergence tolerances (on steps and on the loss). A solve also
        ends, converged, once its loss has fallen by at most ``rtol`` × itself over the
        last :data:`STALL_STEPS` accepted steps: a direction the data cannot resolve (H_M
        from the ground) then stops the solve instead of the step limit, and shows as that
        parameter's large uncertainty.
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

    Examples
    --------
    Two views of one sky at exposures 0.5 and 2 (:func:`fit`'s example twice, the second
    with the sun higher): one H_M, an exposure each.

    >>> import atmos, fitting
    >>> truth = atmos.preset("earth")
    >>> camera = atmos.Camera([0, 0, 6360.5], [0, 1, 6360.6], up=[0, 0, 1], fov_deg=60, width=8, height=8)
    >>> images = [fitting.FitImage(scale * atmos.render(truth, camera, sun), camera, sun)
    ...           for scale, sun in ((0.5, [0, 1, 0.3]), (2.0, [0, 1, 0.8]))]
    >>> result = fitting.fit_many(images, truth.replace(H_M=2.0), free="H_M,exposure")
    >>> result.success, round(float(result.atmosphere.H_M), 2), [round(e, 2) for e in result.exposure]
    (True, 1.2, [0.5, 2.0])
    """
    check_solver_options(max_steps=max_steps, rtol=rtol, atol=atol, float64=float64, reflect_g=reflect_g,
                         progress=progress, auto_mask=auto_mask)
    with jax.enable_x64(float64):
        prepared = build_problem(images, initial, free=free, per_image=per_image, view_steps=view_steps, sun_steps=sun_steps,
                                 quadrature=quadrature, scattering=scattering, exposure=exposure, bounds=bounds,
                                 priors=priors, loss=loss, loss_scale=loss_scale, auto_mask=auto_mask,
                                 response=response, start_radiance=functools.partial(start_radiance, rtol=rtol, atol=atol))
        problem, u0, bound = prepared.problem, prepared.u0, prepared.problem.free
        constant_loss, fitted, reports = prepared.constant_loss, prepared.fitted, prepared.mask_reports
        images = prepared.images
        options = dict(max_steps=max_steps, rtol=rtol, atol=atol, progress=progress, constant_loss=constant_loss,
                       fitted=fitted)
        first, radiance = _solve(problem, u0, **options)
        chosen, restarts, steps, history, seconds = first, (), first.steps, first.history, first.seconds
        mirrored = mirrored_start(first, bound)
        if reflect_g and mirrored is not None:
            # Restart from the solution with the asymmetry mirrored (same free set, so the
            # same compiled solver); it must beat the first solve within a few steps or it
            # is abandoned, and is kept only under prefer_restart's rule.
            second, second_radiance = _solve(problem, mirrored, give_up=(RESTART_BUDGET, first.loss), **options)
            chosen, restarts, steps, history, seconds = after_restart(first, second)
            radiance = second_radiance if chosen is second else radiance
        solved = None if radiance is None else (prepared.rows, radiance)
        predictions = predict_images(problem, chosen.atmosphere, chosen.exposure, chosen.white_balance, images, solved)
    return dataclasses.replace(chosen, steps=steps, history=history, seconds=seconds, restarts=restarts,
                               prediction=predictions, mask_report=reports)


def after_restart(first: FitResult, second: FitResult):
    """``(chosen, restarts, steps, history, seconds)`` of a solve and its mirrored-g restart:
    the result :func:`prefer_restart` keeps, with both solves' steps, history and time."""
    chosen = second if prefer_restart(first, second) else first
    restarts, steps = (len(first.history),), first.steps + second.steps
    history, seconds = first.history + second.history, first.seconds + second.seconds
    return chosen, restarts, steps, history, seconds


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


def mirrored_start(first: FitResult, bound: FreeParameters):
    """``u`` of the first solution with g mirrored, or None (g not free, or −g out of bounds)."""
    if "g" not in bound.names:
        return None
    mirrored = first.atmosphere.replace(g=-float(first.atmosphere.g))
    exposures = np.asarray(first.exposure, np.float64)
    try:
        return bound.to_unconstrained(mirrored, exposures, np.asarray(first.white_balance, np.float64))
    except InputError:
        return None


# -- the solver loop --------------------------------------------------------------------
# optimistix's step API (init / step / terminate), driven from Python one jitted step at a
# time: progress is reported as it happens, and a solve can be given a step budget or be
# abandoned without compiling another program (max_steps of optx.least_squares is static).


@eqx.filter_jit
def _lm_init(solver, u, problem):
    f_struct, aux_struct = residuals_structs(problem)
    return solver.init(residuals_and_aux, u, problem, SOLVER_OPTIONS, f_struct, aux_struct, frozenset())


@eqx.filter_jit
def _lm_step(solver, u, problem, state):
    u, state, _ = solver.step(residuals_and_aux, u, problem, SOLVER_OPTIONS, state, frozenset())
    done, result = solver.terminate(residuals_and_aux, u, problem, SOLVER_OPTIONS, state, frozenset())
    result = optx.RESULTS.where(jnp.all(jnp.isfinite(u)), result, optx.RESULTS.nonfinite)
    loss = 0.5 * jnp.sum(state.f_info.residual**2)
    return u, state, done, result, loss, state.num_accepted_steps


def start_radiance(problem, u, *, rtol: float, atol: float):
    """The model radiance (rays, channels) of ``problem`` at ``u``, from the first step of the
    solver that will solve it (the step's state keeps the radiance of its start, the
    residuals' aux), for :func:`fitting._problem.build_problem`'s closed-form exposure and
    loss scale. The step is thrown away; its program is the solve's, compiled once for both,
    where a forward program of its own would cost a second compilation of the model (9 s of
    a multiple-scattering fit's first call at 128²)."""
    solver = levenberg_marquardt(rtol, atol)
    _, state, *_ = _lm_step(solver, u, problem, _lm_init(solver, u, problem))
    return state.aux


# After the loop, not in _lm_step: materialising the state's linearised operator compiles
# in a fraction of a second (the tangent's jaxpr is already there) and runs once per solve,
# while in the step it would run on every step for the one the loop stops at.
_solved_jacobian_jit = eqx.filter_jit(solved_jacobian)


def _solve(problem, u0, *, max_steps, rtol, atol, progress, constant_loss, fitted, give_up=None):
    """One Levenberg–Marquardt solve from ``u0``: its :class:`FitResult` and the model radiance
    at its solution (the solver's aux, :func:`fitting._problem.residuals_and_radiance`; None
    without a step or with the start returned). ``give_up = (k, loss)`` stops it after step
    k unless its loss is below ``loss`` by then."""
    dtype = problem.origins.dtype
    solver = levenberg_marquardt(rtol, atol)
    history: list[FitStep] = []
    start = time.perf_counter()
    u = jnp.asarray(u0, dtype)
    state = _lm_init(solver, u, problem)
    accepted_before = 0
    # The raw loss ½Σr² after each of the last STALL_STEPS accepted steps (fit_batch's ring).
    accepted_losses: collections.deque[float] = collections.deque(maxlen=STALL_STEPS)
    done, abandoned = False, False
    result = optx.RESULTS.successful
    for step in range(max_steps):
        u, state, done, result, loss, accepted = _lm_step(solver, u, problem, state)
        record = FitStep(step, float(loss) + constant_loss, int(accepted) > accepted_before)
        accepted_before = int(accepted)
        history.append(record)
        if progress is not None:
            progress(record)
        if record.accepted:
            accepted_losses.append(float(loss))
            if len(accepted_losses) == STALL_STEPS and bool(result == optx.RESULTS.successful):
                done = bool(done) or loss_stalled(accepted_losses[0], accepted_losses[-1], solver.rtol)
        if bool(done) or bool(result != optx.RESULTS.successful):
            break
        if give_up is not None and step + 1 == give_up[0] and record.loss >= give_up[1]:
            abandoned = True
            break
    # The statistics' (J, r) at the returned u, from the last step's state (see
    # solved_jacobian) rather than a second compiled derivative of the residuals; without a
    # step (max_steps 0) the state holds none and finish_solve computes them.
    u = jax.block_until_ready(u)
    seconds = time.perf_counter() - start
    jacobian = _solved_jacobian_jit(state) if history else None
    radiance = np.asarray(state.aux) if history and bool(jnp.all(jnp.isfinite(u))) else None
    solved = finish_solve(problem, u0, u, done=bool(done), result=result, abandoned=abandoned, history=tuple(history),
                          seconds=seconds, constant_loss=constant_loss, fitted=fitted, jacobian=jacobian)
    return solved, radiance
