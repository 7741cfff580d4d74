"""Least-squares fitting of atmosphere parameters to an image.

The residuals are ``sqrt(w)·(exposure · render(atmosphere(u)) − target)`` over the unmasked
pixels; ``u`` is the flat unconstrained vector of :class:`FreeParameters`. The solver is
optimistix's Levenberg–Marquardt with forward-mode Jacobians (a handful of parameters against
thousands of residuals), stepped through its init/step/terminate API — the loop that
``optimistix.least_squares`` runs internally, here in Python so that progress is live and a
solve can be budgeted. Failure is data in the :class:`FitResult`, never an exception.

Compile once, fit many: the residual function is module-level and all data (rays, target,
weights, the fixed parameters) travel in ``args`` as arrays, so a second fit of the same
shape and free set reuses the compiled solver.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable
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

from ._parameters import DEFAULT_FREE, FreeParameters

#: Peak memory of a fit per modelled ray [bytes], float64: 2.7 kB measured over the process
#: baseline for a 512×512 five-parameter fit (``benchmarks/cost.py``), rounded up. A fit
#: whose rays would need more than the available memory is refused before it starts.
FIT_BYTES_PER_RAY = 3072

__all__ = ["fit", "FitResult", "FitProblem"]

#: Rays per tile of the residual function (a power of two, like the padded ray count).
FIT_TILE_SIZE = 1 << 12

#: Steps within which the mirrored-g restart must reach a lower loss than the first solve.
RESTART_BUDGET = 8


class FitProblem(eqx.Module):
    """Everything the residual function needs, as a pytree (arrays are leaves)."""

    free: FreeParameters
    base: atmos.Atmosphere
    origins: jax.Array
    directions: jax.Array
    sun: jax.Array
    target: jax.Array
    sqrt_weights: jax.Array
    view_steps: int = eqx.field(static=True)
    sun_steps: int = eqx.field(static=True)
    quadrature: str = eqx.field(static=True, default="midpoint")
    scattering: str = eqx.field(static=True, default="single")
    physics: Physics = eqx.field(static=True, default=FULL_PHYSICS)


def _radiance(problem: FitProblem, u):
    atmosphere, exposure = problem.free.from_unconstrained(u, problem.base)
    params = {k: jnp.asarray(getattr(atmosphere, k), dtype=u.dtype) for k in atmos.PARAMETER_KEYS}
    # The multiple-scattering tables depend on the parameters: built once per evaluation
    # (and differentiated with them), shared by every ray.
    tables = tables_from_params(params, problem.physics) if problem.scattering == "multiple" else None

    def one(o, d):
        return integrate_ray(params, o, d, problem.sun, problem.view_steps, problem.sun_steps, problem.quadrature,
                             problem.physics, tables)[0]

    # In tiles (the ray count is a power of two), so that the Jacobian's intermediates stay
    # bounded: tile × steps × free parameters, not rays × steps × free parameters.
    n = problem.origins.shape[0]
    tile = min(n, FIT_TILE_SIZE)
    tiles = (problem.origins.reshape(n // tile, tile, 3), problem.directions.reshape(n // tile, tile, 3))
    radiance = jax.lax.map(lambda od: jax.vmap(one)(*od), tiles).reshape(n, 3)
    return exposure * radiance


def _residuals(u, problem: FitProblem):
    return (problem.sqrt_weights[:, None] * (_radiance(problem, u) - problem.target)).reshape(-1)


_residuals_jit = jax.jit(_residuals)
_jacobian_jit = jax.jit(jax.jacfwd(_residuals))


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
    """The outcome of :func:`fit`.

    Attributes
    ----------
    atmosphere
        The fitted atmosphere (the best accepted iterate; a valid :class:`atmos.Atmosphere`).
    exposure
        The fitted image scale (1 unless ``"exposure"`` was free).
    success
        Whether the solver reported convergence.
    result
        The optimistix result (``optimistix.RESULTS``); ``message`` is its text.
    steps
        Solver iterations (accepted and rejected).
    loss
        Final ``½ Σ r²`` over all unmasked pixels.
    free
        The free parameters, and ``labels`` one per component.
    values, uncertainty
        Physical values and 1σ uncertainties (delta method on ``s²(JᵀJ)⁻¹``), one per label.
    correlation
        Correlation matrix of the free components.
    history
        Every iteration's loss and acceptance (:class:`FitStep`), over all solves.
    restarts
        Indices into ``history`` where a restarted solve begins (the mirrored-g restart).
    seconds
        Wall time of the solve (including compilation on a first call).
    """

    atmosphere: atmos.Atmosphere
    exposure: float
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

    @property
    def labels(self) -> tuple[str, ...]:
        return self.free.labels

    def uncertainty_of(self, label: str) -> float:
        """1σ of one component, by label (``"K_R"``, ``"sun_intensity[2]"``)."""
        return float(self.uncertainty[self.labels.index(label)])

    def table(self) -> str:
        """A plain-text table of the free parameters with their 1σ uncertainties."""
        lines = [f"{'parameter':<18} {'value':>14} {'1σ':>12} {'1σ/value':>10}"]
        for label, value, sigma in zip(self.labels, self.values, self.uncertainty):
            rel = sigma / abs(value) if value != 0 else math.inf
            lines.append(f"{label:<18} {value:>14.6g} {sigma:>12.3g} {rel:>10.2e}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """The fitted atmosphere in the schema's format plus the fit's statistics."""
        return {
            "atmosphere": self.atmosphere.to_dict(),
            "fit": {
                "success": self.success,
                "message": self.message or "converged",
                "steps": self.steps,
                "loss": self.loss,
                "free": list(self.free.names),
                "exposure": self.exposure,
                "parameters": {
                    label: {"value": float(v), "sigma": float(s)}
                    for label, v, s in zip(self.labels, self.values, self.uncertainty)
                },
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


def _check_target(target, camera: atmos.Camera, mask, weights):
    target = np.asarray(target, dtype=np.float64)
    expected = (camera.height, camera.width, 3)
    if target.ndim == 3 and target.shape[:2] == expected[:2] and target.shape[2] >= 3:
        target = target[..., :3]
    if target.shape != expected:
        raise InputError("target", f"must have shape {expected} to match the camera, got {target.shape}")
    if not np.all(np.isfinite(target)):
        raise InputError("target", f"contains {int(np.sum(~np.isfinite(target)))} non-finite values (NaN or inf)")
    keep = np.ones(expected[:2], bool)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != expected[:2]:
            raise InputError("mask", f"must have shape {expected[:2]} to match the camera, got {mask.shape}")
        keep &= mask.astype(bool)
    w = np.ones(expected[:2], np.float64)
    if weights is not None:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != expected[:2]:
            raise InputError("weights", f"must have shape {expected[:2]} to match the camera, got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise InputError("weights", "must be finite and >= 0")
    keep &= w > 0
    if not keep.any():
        raise InputError("mask", "leaves no pixel to fit (everything is masked out)")
    return target, keep, w


def fit(
    target,
    camera: atmos.Camera,
    sun_direction,
    initial: atmos.Atmosphere,
    *,
    free=DEFAULT_FREE,
    view_steps: int = 16,
    sun_steps: int = 8,
    quadrature: str = "midpoint",
    scattering: str = "single",
    mask=None,
    weights=None,
    exposure: float = 1.0,
    max_steps: int = 200,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    float64: bool = True,
    reflect_g: bool = True,
    progress: Callable[[FitStep], None] | None = None,
) -> FitResult:
    """Fit free atmosphere parameters to a linear-radiance image by least squares.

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
        ``"exposure"``, a free global scale of the rendered image. A comma-separated string
        is accepted.
    view_steps, sun_steps, quadrature
        Quadrature of the model renders (as for :func:`atmos.render`; ``"gauss"`` models
        real or finely rendered images far better at the same step counts).
    scattering
        ``"single"`` or ``"multiple"`` (as for :func:`atmos.render`): the model's scattering
        orders. Fit images that contain multiple scattering (photographs, other engines'
        renders) with ``"multiple"``, or the deficit biases K_R, K_M and g.
    mask
        (H, W) booleans, True where a pixel counts.
    weights
        (H, W) non-negative weights (e.g. inverse variances); 0 drops a pixel.
    exposure
        Starting (or fixed) image scale.
    max_steps
        Solver iteration limit; running out is reported as ``success=False``.
    rtol, atol
        Levenberg–Marquardt convergence tolerances (on steps and on the loss).
    float64
        Solve in float64 (the default: float32 planet-centred heights are only good to
        ~0.5 m at Earth radius, visible against H_M = 1.2 km).
    reflect_g
        When g is free, restart once from the solution with g mirrored (−g) and keep the
        lower loss. The image constrains the phase function's shape, and a far start can
        settle in the basin of the mirrored asymmetry (seen from a 2× start on the limb
        target: g = −0.86 instead of 0.8); the restart costs one more solve, no compile.
    progress
        Called with each :class:`FitStep` as the solve proceeds.

    Returns
    -------
    FitResult
    """
    free = free if isinstance(free, FreeParameters) else FreeParameters(free)
    quadrature = check_quadrature(quadrature)
    scattering = check_scattering(scattering)
    view_steps, sun_steps = check_steps(view_steps, sun_steps, quadrature)
    sun = check_sun_direction(sun_direction)
    sun = sun / np.linalg.norm(sun)
    target, keep, w = _check_target(target, camera, mask, weights)
    fitted = int(keep.sum())
    check_memory(ray_bucket(fitted) * FIT_BYTES_PER_RAY, "target",
                 f"a fit of {fitted} pixels (padded to {ray_bucket(fitted)} rays)")
    if not (np.isfinite(exposure) and exposure > 0):
        raise InputError("exposure", f"must be a finite number > 0, got {exposure}")
    check_outside_planet(initial, camera.position[None])

    with jax.enable_x64(float64):
        solve = functools.partial(_solve, target, camera, sun, free=free, view_steps=view_steps, sun_steps=sun_steps,
                                  quadrature=quadrature, scattering=scattering, keep=keep, w=w, max_steps=max_steps, rtol=rtol, atol=atol, progress=progress)
        first = solve(initial, exposure)
        if not (reflect_g and "g" in free.names):
            return first
        # Restart from the solution with the asymmetry mirrored and keep the better fit
        # (same free set, so the same compiled solver).
        # It must beat the first solve within a few steps or it is abandoned.
        second = solve(first.atmosphere.replace(g=-float(first.atmosphere.g)), first.exposure,
                       give_up=(RESTART_BUDGET, first.loss))
    best = second if second.loss < first.loss else first
    return dataclasses.replace(
        best, steps=first.steps + second.steps, history=first.history + second.history,
        seconds=first.seconds + second.seconds, restarts=(len(first.history),),
    )


def _solve(target, camera, sun, initial, exposure, *, free, view_steps, sun_steps, quadrature, scattering, keep, w,
           max_steps, rtol, atol,
           progress, give_up=None):
    """One Levenberg–Marquardt solve. ``give_up = (k, loss)`` stops it after step k unless
    its loss is below ``loss`` by then."""
    dtype = float_dtype()
    origins, directions = (np.asarray(a, dtype=np.float64).reshape(-1, 3) for a in atmos.camera_rays(camera))
    keep = keep.reshape(-1)
    # Only rays that can meet the atmosphere depend on the parameters; the others add a
    # constant to the loss. (With a free radius every kept ray is modelled.)
    if {"atmosphere_radius", "planet_radius"} & set(free.names):
        modelled = keep
    else:
        modelled = keep & np.asarray(rays_meet_sphere(origins, directions, float(initial.atmosphere_radius)))
    constant = keep & ~modelled
    flat_target = target.reshape(-1, 3)
    flat_w = w.reshape(-1)
    constant_loss = 0.5 * float(np.sum(flat_w[constant, None] * (flat_target[constant]) ** 2))

    # Pad the modelled rays to a power of two (with weight 0) so that targets of similar
    # size share one compiled solver.
    index = np.flatnonzero(modelled)
    if index.size == 0:
        raise InputError("initial", "no unmasked pixel's ray meets its atmosphere: there is nothing to fit "
                         "(camera and atmosphere radii do not belong together?)")
    padded = np.pad(index, (0, ray_bucket(index.size) - index.size), mode="edge")
    sqrt_w = np.sqrt(flat_w[padded])
    sqrt_w[index.size :] = 0.0
    problem = FitProblem(
        free=free,
        base=initial,
        origins=jnp.asarray(origins[padded], dtype),
        directions=jnp.asarray(directions[padded], dtype),
        sun=jnp.asarray(sun, dtype),
        target=jnp.asarray(flat_target[padded], dtype),
        sqrt_weights=jnp.asarray(sqrt_w, dtype),
        view_steps=view_steps,
        sun_steps=sun_steps,
        quadrature=quadrature,
        scattering=scattering,
        physics=physics_of(initial, free.names),
    )
    u0 = jnp.asarray(free.to_unconstrained(initial, exposure), dtype)

    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    history: list[FitStep] = []
    start = time.perf_counter()
    u = u0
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
    if not bool(done) and bool(result == optx.RESULTS.successful):
        result = optx.RESULTS.nonlinear_max_steps_reached
    u = jax.block_until_ready(u)
    seconds = time.perf_counter() - start

    success = bool(done) and bool(result == optx.RESULTS.successful)
    if abandoned:
        message = f"abandoned after {len(history)} steps: no better than the solve it restarted from"
    else:
        message = "" if success else optx.RESULTS[result]
    u = np.asarray(u)
    if not np.all(np.isfinite(u)):
        # Never hand back NaN parameters: fall back to the start and say so.
        u, success, message = np.asarray(u0), False, message or "non-finite parameters"

    residuals = np.asarray(_residuals_jit(jnp.asarray(u, dtype), problem))
    loss = 0.5 * float(residuals @ residuals) + constant_loss
    jac_u = np.asarray(_jacobian_jit(jnp.asarray(u, dtype), problem), np.float64)
    atmosphere, fitted_exposure = free.from_unconstrained(jnp.asarray(u, dtype), initial)
    atmosphere = atmos.Atmosphere(**{k: np.asarray(getattr(atmosphere, k), np.float64) for k in atmos.PARAMETER_KEYS})
    values = np.asarray(free.physical(jnp.asarray(u, dtype), initial), np.float64)
    # d x / d u of the reparameterisation, for the delta method.
    dx_du = np.asarray(jax.jacfwd(free.physical)(jnp.asarray(u, dtype), initial), np.float64)
    m = int(keep.sum()) * 3
    dof = max(m - free.size, 1)
    covariance = _covariance(jac_u, 2.0 * loss / dof, dx_du)
    sigma = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = covariance / np.outer(sigma, sigma)
    return FitResult(
        atmosphere=atmosphere,
        exposure=float(fitted_exposure),
        success=success,
        result=result,
        message=message,
        steps=len(history),
        loss=loss,
        free=free,
        values=values,
        uncertainty=sigma,
        correlation=correlation,
        covariance=covariance,
        residual_dof=dof,
        history=tuple(history),
        seconds=seconds,
    )


def _covariance(jac_u: np.ndarray, s2: float, dx_du: np.ndarray) -> np.ndarray:
    """``D · s²(JᵀJ)⁻¹ · Dᵀ`` through a QR factorisation of J (never forming JᵀJ).

    A (numerically) rank-deficient J — parameters the image cannot tell apart — gives
    infinite variances along the unresolved directions rather than a silent wrong number.
    """
    _, r = np.linalg.qr(jac_u, mode="reduced")
    diag = np.abs(np.diag(r))
    if diag.size == 0 or diag.min() <= 1e-12 * max(diag.max(), 1e-300):
        n = jac_u.shape[1]
        return np.full((n, n), np.inf)
    r_inv = np.linalg.inv(r)  # n×n upper triangular, n = a handful of parameters
    cov_u = s2 * (r_inv @ r_inv.T)
    return dx_du @ cov_u @ dx_du.T
