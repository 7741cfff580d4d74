"""What a fit returns: its outcome as data, and the statistics at the solution.

Failure is data in the :class:`FitResult` (its ``result`` one of :data:`RESULTS`, its
``message`` always ``RESULTS[result]`` plus the notes of components at a bound), never an
exception. :func:`finish_solve` turns the point where a solve stopped into that result,
for :func:`fitting.fit` and :func:`fitting.fit_batch` alike: loss, 1σ uncertainties from the
covariance (delta method through the reparameterisation), correlation, bounds reached and
the Jacobian's conditioning.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import atmos
from atmos.internal import dumps_json, finite_or_none, write_text_atomic

from ._parameters import AT_BOUND, FreeParameters, bound_note
from ._problem import FitProblem, jacobian_and_residuals

__all__ = ["RESULTS", "FitStep", "FitResult", "finish_solve", "solved_jacobian"]

_jacobian_and_residuals_jit = jax.jit(jacobian_and_residuals)


def _solution_eager(problem: FitProblem, u):
    """What a solution ``u`` means in physical terms: ``(atmosphere, exposures, gains, values,
    dx/du's diagonal, fractions)`` — the reparameterisation, its derivative and where each
    component sits in its bounds."""
    free = problem.free
    atmosphere, exposures, gains = free.from_unconstrained(u, problem.base, problem.exposures, problem.gains)
    # d x / d u of the reparameterisation is diagonal (each component has its own interval),
    # so one forward pass along (1, …, 1) gives it.
    values, dx_du = jax.jvp(free.values, (u,), (jnp.ones_like(u),))
    return atmosphere, exposures, gains, values, dx_du, free.fractions(u)


#: Compiled once per free set (and shapes): eagerly, these few dozen small operations cost a
#: fit ~15 ms of dispatch (``benchmarks/fit_overhead.py`` measures both).
_solution = jax.jit(_solution_eager)


class RESULTS(optx.RESULTS):  # type: ignore[misc]
    """optimistix's results, plus the two outcomes that only a fit has.

    Examples
    --------
    A result indexes its message (empty for success); compare results, not messages:

    >>> import fitting
    >>> fitting.RESULTS[fitting.RESULTS.successful]
    ''
    >>> fitting.RESULTS[fitting.RESULTS.restart_abandoned].split(":")[0]
    'abandoned'
    """

    restart_abandoned = "abandoned: no better than the solve it restarted from within the restart's step budget"
    nonfinite_parameters = "non-finite parameters: the solver left the finite numbers; the start is returned"


@dataclasses.dataclass(frozen=True)
class FitStep:
    """One Levenberg–Marquardt iteration: whether its trial step was accepted, and the loss
    ½Σr² of the iterate it leaves (so the loss never increases within a solve).

    :attr:`FitResult.history` holds one per iteration; :func:`fitting.fit`'s ``progress``
    callback is given each as it happens.

    Examples
    --------
    >>> import fitting
    >>> step = fitting.FitStep(step=0, loss=0.25, accepted=True)
    >>> step.accepted, step.loss
    (True, 0.25)
    """

    step: int
    loss: float
    accepted: bool


@dataclasses.dataclass(frozen=True)
class FitResult:
    """The outcome of :func:`fitting.fit` or :func:`fitting.fit_many`.

    Attributes
    ----------
    atmosphere
        The fitted atmosphere (the best accepted iterate; a valid :class:`atmos.Atmosphere`).
    exposure
        The fitted image scale (fixed at its given value, or 1, unless ``"exposure"`` was
        free); a list, one per image, from :func:`fitting.fit_many`.
    success
        Whether the solver reported convergence.
    result
        One of :data:`RESULTS`: compare this, not ``message``.
    message
        ``RESULTS[result]`` (empty on success); with components at a bound,
        ``"; ".join([RESULTS[result] or "converged", *bound_notes()])``, e.g.
        ``"converged; H_M at its upper bound 60 km"``.
    steps
        Solver iterations (accepted and rejected).
    loss
        Final ``½ Σ r²`` over all unmasked pixels of all images, plus the priors' ``½ Σ
        ((x − μ)/σ)²``.
    free
        The free parameters (with their bounds), and ``labels`` one per component.
    values, uncertainty
        Physical values and 1σ uncertainties (delta method on the covariance, see
        :func:`fitting.fit`), one per label.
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
        was free); a list per image from :func:`fitting.fit_many`.
    prediction
        The fitted model image, nuisances applied, shape (H, W, C) like the target ((n, C)
        for :class:`atmos.Rays`): every
        pixel is the model's, the masked ones included (pixels that are not rays, outside a
        fisheye's circle, are what :func:`atmos.render` gives them); a list per image from
        :func:`fitting.fit_many`.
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
        ``mask="auto"``), else None; a list per image from :func:`fitting.fit_many`.

    Examples
    --------
    The fit of :func:`fitting.fit`'s example (an 8 × 8 sky at half exposure, H_M from 2 km):
    one label per free component, its value and 1σ, and the loss falling step by step.

    >>> import atmos, fitting
    >>> truth = atmos.preset("earth")
    >>> camera = atmos.Camera([0, 0, 6360.5], [0, 1, 6360.6], up=[0, 0, 1], fov_deg=60, width=8, height=8)
    >>> target = 0.5 * atmos.render(truth, camera, [0, 1, 0.3])
    >>> result = fitting.fit(target, camera, [0, 1, 0.3], truth.replace(H_M=2.0), free="H_M,exposure")
    >>> result.labels, [round(float(v), 2) for v in result.values], result.uncertainty.shape
    (('H_M', 'exposure'), [1.2, 0.5], (2,))
    >>> result.history[-1].loss <= result.history[0].loss, result.message
    (True, '')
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


def solved_jacobian(state):
    """``(J, r)`` of a Levenberg–Marquardt state after at least one step: the Jacobian
    (materialised from the linearised operator) and the residuals at the ``y`` that step
    returned.

    optimistix's Gauss–Newton step evaluates ``(r, J)`` at its trial point and keeps them in
    ``state.f_info`` only if it accepts that point, which it then returns; a rejected step
    keeps the previous accepted point's and returns that point (the first step is always
    accepted). So after any step the state's ``f_info`` belongs to the returned iterate.
    """
    return state.f_info.jac.as_matrix(), state.f_info.residual


def finish_solve(problem, u0, u, *, done: bool, result, abandoned: bool, history: tuple, seconds: float,
                  constant_loss: float, fitted: int, jacobian=None) -> FitResult:
    """The :class:`FitResult` of a solve that stopped at ``u`` (``done``: its convergence test
    passed; ``result``: the solver's last result; ``abandoned``: stopped by its step budget)
    — shared by :func:`fitting._solve._solve` and the batched solves of :mod:`fitting._batched`.
    ``jacobian``: ``(J, r)`` at ``u`` if the solver already has them (:func:`solved_jacobian`),
    else None and they are computed here (one more compiled program on a first fit)."""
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
        u, success, result, jacobian = np.asarray(u0), False, RESULTS.nonfinite_parameters, None
    stats = _statistics(problem, jnp.asarray(u, dtype), constant_loss, fitted, jacobian)
    message = RESULTS[result]
    result_without_notes = FitResult(success=success, result=result, message=message, steps=len(history),
                                     history=tuple(history), seconds=seconds, **stats)
    notes = result_without_notes.bound_notes()
    if notes:
        message = "; ".join([message or "converged", *notes])
    return dataclasses.replace(result_without_notes, message=message)


def _statistics(problem: FitProblem, u, constant_loss: float, fitted: int, jacobian=None) -> dict:
    """Loss, values, covariance, bounds and conditioning at ``u`` (``jacobian``: ``(J, r)``
    there, or None to compute them)."""
    free = problem.free
    if jacobian is None:
        jacobian = _jacobian_and_residuals_jit(u, problem)
    jac_u, residuals = (np.asarray(a, np.float64) for a in jacobian)
    n = free.size
    data_r, prior_r = residuals[:-n], residuals[-n:]
    data_loss = 0.5 * float(data_r @ data_r) + constant_loss
    loss = data_loss + 0.5 * float(prior_r @ prior_r)
    atmosphere, exposures, gains, values, dx_du, fractions = jax.device_get(_solution(problem, u))
    atmosphere = atmos.Atmosphere(**{k: np.asarray(getattr(atmosphere, k), np.float64) for k in atmos.PARAMETER_KEYS})
    values = np.asarray(values, np.float64)
    dx_du = np.diag(np.asarray(dx_du, np.float64))
    dof = max(fitted * problem.target.shape[-1] - n, 1)  # a residual per channel of each fitted pixel
    s2 = 2.0 * data_loss / dof
    scaled = np.concatenate([jac_u[:-n] / math.sqrt(s2) if s2 > 0 else jac_u[:-n], jac_u[-n:]])
    covariance = _covariance(scaled, dx_du)
    sigma = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = covariance / np.outer(sigma, sigma)
    fractions = np.asarray(fractions, np.float64)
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
