"""Many same-size images fitted independently, in one compiled program.

:func:`fit_batch` fits N targets taken with one camera (a time-lapse, a stack of renders):
each image gets its own atmosphere, exactly as N calls of :func:`fitting.fit` would give,
but the N Levenberg–Marquardt solves run together as one ``jax.vmap`` of one compiled
while-loop, so the renderer's per-step work is batched (one program launch per batch, not
one per step per image).

Batching is correct per image: JAX batches a ``while_loop`` whose predicate differs per
element by running the body until every element is done and selecting, element by element,
the old carry for those already done, so a converged image's iterate, state and step count
stop where its own solve stops (``tests/test_fit_batch.py`` checks values, σ, steps and
results against :func:`fitting.fit`; ``benchmarks/fit_batch.py`` measures the same for
``optimistix.least_squares`` itself under ``jax.vmap``). The cost of that rule: a batch
takes as many iterations as its slowest image, and every element computes each iteration
(the finished ones' results are discarded), so batch images whose solves need similar step
counts.

The loop is the one of :func:`fitting._solve._solve` (optimistix's init / step / terminate,
the step that leaves non-finite parameters ending the solve, the mirrored-g restart's step
budget) written as a ``lax.while_loop`` that records every step's loss and acceptance, so
the history is the same; a solve's statistics, bounds and messages come from the same code
as :func:`fitting.fit`'s.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import atmos
from atmos import InputError
from atmos.internal import check_memory, is_real_array, view_shape

from ._arguments import check_solver_options
from ._parameters import DEFAULT_FREE
from ._problem import (
    FIT_BYTES_PER_RAY,
    SOLVER_OPTIONS,
    FitImage,
    build_problem,
    predict_images,
    residuals_and_aux,
    residuals_structs,
)
from ._result import FitResult, FitStep, finish_solve, solved_jacobian
from ._solve import RESTART_BUDGET, STALL_STEPS, after_restart, levenberg_marquardt, loss_stalled, mirrored_start

__all__ = ["fit_batch"]

#: The fields of :class:`fitting.FitProblem` that hold one row per modelled ray.
_RAY_FIELDS = ("origins", "directions", "suns", "image", "target", "sqrt_weights")


def _solve_loop(solver, u0, problem, active, give_up_step, give_up_loss, max_steps: int):
    """One Levenberg–Marquardt solve from ``u0`` as a ``while_loop`` (vmapped by the caller).

    ``active`` False: no step is taken. The solve stops when the solver's convergence test
    passes or its loss has stalled (:func:`fitting._solve.loss_stalled`, as in
    :func:`fitting.fit`), its result is not ``successful``, the iterate is non-finite, ``max_steps`` is
    reached, or after step ``give_up_step`` (1-based) unless its loss ``½Σr²`` is below
    ``give_up_loss`` (the loss without the constant of rays that miss the atmosphere).
    Returns ``(u, done, result, abandoned, steps, losses, accepted, (J, r))``, ``losses`` and
    ``accepted`` with one row per step (``max_steps`` rows, those past ``steps`` zero), ``(J, r)``
    at ``u`` (:func:`fitting._result.solved_jacobian`; meaningless if ``steps`` is 0).
    """
    dtype = u0.dtype
    f_struct, aux_struct = residuals_structs(problem)
    state = solver.init(residuals_and_aux, u0, problem, SOLVER_OPTIONS, f_struct, aux_struct, frozenset())
    # The loop carries the state's arrays; the rest (the linearised operator's jaxpr) is
    # static across steps, as in optimistix's own loop.
    dynamic_state, static_state = eqx.partition(state, eqx.is_array)
    carry = dict(
        step=jnp.asarray(0), u=u0, state=dynamic_state, done=jnp.asarray(False), result=optx.RESULTS.successful,
        stopped=~active, abandoned=jnp.asarray(False), losses=jnp.zeros(max_steps, dtype),
        accepted=jnp.zeros(max_steps, bool),
        # The losses after the last STALL_STEPS accepted steps (a ring: the n-th accepted at
        # (n − 1) mod STALL_STEPS), for fitting.fit's stalled-loss test.
        recent=jnp.zeros(STALL_STEPS, dtype), n_accepted=jnp.asarray(0),
    )

    def cond(c):
        return ~c["stopped"] & (c["step"] < max_steps)

    def body(c):
        before = eqx.combine(c["state"], static_state)
        u, state, _ = solver.step(residuals_and_aux, c["u"], problem, SOLVER_OPTIONS, before, frozenset())
        done, result = solver.terminate(residuals_and_aux, u, problem, SOLVER_OPTIONS, state, frozenset())
        result = optx.RESULTS.where(jnp.all(jnp.isfinite(u)), result, optx.RESULTS.nonfinite)
        loss = 0.5 * jnp.sum(state.f_info.residual**2)
        accepted = state.num_accepted_steps > before.num_accepted_steps
        recent, n_accepted, stalled = stall_ring(c["recent"], c["n_accepted"], loss, accepted, solver.rtol)
        done = done | (stalled & (result == optx.RESULTS.successful))
        stopped = done | (result != optx.RESULTS.successful)
        abandoned = ~stopped & (c["step"] + 1 == give_up_step) & (loss >= give_up_loss)
        return dict(
            step=c["step"] + 1, u=u, state=eqx.filter(state, eqx.is_array), done=done, result=result, stopped=stopped | abandoned,
            abandoned=abandoned, losses=c["losses"].at[c["step"]].set(loss),
            accepted=c["accepted"].at[c["step"]].set(accepted), recent=recent, n_accepted=n_accepted,
        )

    c = jax.lax.while_loop(cond, body, carry)
    # The statistics' (J, r) at the returned u, from the final state (as fitting.fit takes
    # them): one materialisation of its linearised operator in this program instead of a
    # second compiled derivative of the residuals. Garbage where no step ran (not active, or
    # max_steps 0): the caller uses it only after a step.
    jacobian = solved_jacobian(eqx.combine(c["state"], static_state))
    return c["u"], c["done"], c["result"], c["abandoned"], c["step"], c["losses"], c["accepted"], jacobian


def stall_ring(recent, n_accepted, loss, accepted, rtol):
    """One step of :func:`fitting.fit`'s stalled-loss test inside a traced loop: the losses
    of the last :data:`~fitting._solve.STALL_STEPS` accepted steps as a ring (the n-th
    accepted at (n − 1) mod STALL_STEPS, so the oldest is at n mod STALL_STEPS), the count
    of accepted steps, and whether this step is accepted and ends the solve
    (:func:`~fitting._solve.loss_stalled` against the loss STALL_STEPS − 1 accepted steps
    earlier) — what ``_solve``'s Python list decides, step for step."""
    n_accepted = n_accepted + accepted.astype(n_accepted.dtype)
    recent = jnp.where(accepted, recent.at[(n_accepted - 1) % STALL_STEPS].set(loss), recent)
    stalled = accepted & (n_accepted >= STALL_STEPS) & loss_stalled(recent[n_accepted % STALL_STEPS], loss, rtol)
    return recent, n_accepted, stalled


@eqx.filter_jit
def _batched_solve(solver, u0, problems, active, give_up_step, give_up_loss, max_steps):
    """:func:`_solve_loop` vmapped over the leading axis of everything but the solver."""
    one = functools.partial(_solve_loop, solver, max_steps=max_steps)
    return jax.vmap(one)(u0, problems, active, give_up_step, give_up_loss)


def _pad_rays(problem, rays: int):
    """``problem`` with its ray rows padded to ``rays`` (copies of the last row at weight 0,
    as :func:`fitting._problem.build_problem` pads to its power of two: residuals of exactly 0)."""
    extra = rays - problem.origins.shape[0]
    if extra == 0:
        return problem

    def pad(name):
        a = getattr(problem, name)
        if name == "sqrt_weights":
            return jnp.pad(a, (0, extra))
        return jnp.pad(a, [(0, extra)] + [(0, 0)] * (a.ndim - 1), mode="edge")

    return eqx.tree_at(lambda p: tuple(getattr(p, n) for n in _RAY_FIELDS), problem, tuple(pad(n) for n in _RAY_FIELDS))


def _per_image(value, count: int, name: str, item_ndim: int) -> list:
    """``value`` as a list of ``count`` items: one item for all (an array of ``item_ndim``
    dimensions, None or a string), a list or tuple of ``count`` items, or an array with a
    leading axis of ``count``."""
    if value is None or isinstance(value, str):
        return [value] * count
    if isinstance(value, (list, tuple)) and value:
        first = value[0]
        if first is None or isinstance(first, str) or np.ndim(first) == item_ndim:
            if len(value) != count:
                raise InputError(name, f"must be one value for all targets or one per target ({count}), got {len(value)}")
            return list(value)
    array = np.asarray(value)
    if array.ndim == item_ndim:
        return [value] * count
    if array.ndim == item_ndim + 1 and array.shape[0] == count:
        return list(array)
    raise InputError(name, f"must be one value for all targets or one per target ({count}), got shape {array.shape}")


def _blank_dropped(target, mask, weights, shape):
    """``target`` with non-finite values set to 0 where an array ``mask`` or zero ``weights``
    drop the pixel (a dead region of a real image; those pixels never count), unchanged
    elsewhere (a non-finite pixel that counts is refused as by :func:`fitting.fit`).
    ``shape`` is the view's (:func:`atmos.internal.view_shape`), the mask's and the weights'."""
    target = np.asarray(target)
    if np.all(np.isfinite(target)) or target.shape[:-1] != shape:
        return target
    dropped = np.zeros(shape, bool)
    if mask is not None and not isinstance(mask, str) and np.shape(mask) == shape:
        dropped |= ~np.asarray(mask, bool)
    if weights is not None and np.shape(weights) == shape:
        dropped |= np.asarray(weights) == 0
    return np.where(dropped[..., None] & ~np.isfinite(target), 0.0, target)


def fit_batch(
    targets,
    camera: atmos.Camera | atmos.Rays,
    sun_direction,
    initial,
    *,
    free=DEFAULT_FREE,
    mask=None,
    weights=None,
    exposure=None,
    max_steps: int = 200,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    float64: bool = True,
    reflect_g: bool = True,
    **options,
) -> list[FitResult]:
    """Fit each of many same-size images on its own, all in one compiled program.

    The result for image ``k`` is :func:`fitting.fit`'s for ``targets[k]`` (to rounding:
    the batch pads every image's modelled rays to the largest count with zero-weight rows),
    with the same values, 1σ uncertainties, correlation, steps, history, ``success`` and
    ``result``; failure is data per image, as there, and one image's failure or slow solve
    changes no other's result. (With ``rtol``, ``atol`` so tight that the last accept and
    stop tests compare loss changes at rounding level — the default 1e-8 in float64 on
    noisy targets — the batched program, which rounds differently, may take a step or two
    more or fewer than :func:`fitting.fit` near the end; the values still agree to ~1e-11.) The solves run as one ``jax.vmap`` of a
    compiled while-loop (see :mod:`fitting._batched`): compiled once per batch size, ray
    bucket and free set, and a batch takes as many iterations as its slowest image.

    Parameters
    ----------
    targets
        (N, H, W, C) linear radiance, or a sequence of N (H, W, C) images, all matching
        ``camera``'s size (extra channels are ignored); (N, n, C) or N (n, C) for rays.
    camera
        The camera every target was taken with, or :class:`atmos.Rays`.
    sun_direction
        (3,) for all targets, or (N, 3): one per target (need not be unit vectors).
    initial
        The starting :class:`atmos.Atmosphere`, or a sequence of N (one per target; they
        must agree in which physics they switch on, as one compiled program serves all).
    free
        As for :func:`fitting.fit`.
    mask, weights
        As for :func:`fitting.fit`, one (H, W) for all targets or (N, H, W) / a sequence of
        N (a mask item may be None or ``"auto"``); (n,) and (N, n) for rays. Unlike :func:`fitting.fit`, a target may
        hold non-finite values (NaN, inf) where its array mask is False or its weight 0.
    exposure
        As for :func:`fitting.fit`: None, a number, or N numbers (one per target).
    max_steps, rtol, atol, float64, reflect_g
        As for :func:`fitting.fit_many`; the mirrored-g restart runs as a second batched
        solve of the images whose start can be mirrored.
    **options
        ``view_steps``, ``sun_steps``, ``quadrature``, ``scattering``, ``bounds``,
        ``priors``, ``loss``, ``loss_scale``, ``auto_mask``: as for :func:`fitting.fit_many`,
        the same for every target. (No ``progress``: the steps run inside one program.)

    Returns
    -------
    list of FitResult
        One per target, in order; ``seconds`` is each image's share of the batch's wall
        time (the batch's solve time over N, compilation included on a first call).

    Raises
    ------
    InputError
        As :func:`fitting.fit` for each target (the field suffixed ``[k]``), or for
        per-target arguments of the wrong length, or initial atmospheres whose physics differ.

    Examples
    --------
    >>> import numpy as np, atmos, fitting
    >>> truth = atmos.preset("earth")
    >>> camera = atmos.Camera([0, 0, 6360.5], [0, 1, 6360.6], up=[0, 0, 1], fov_deg=60, width=8, height=8)
    >>> targets = np.stack([e * np.asarray(atmos.render(truth, camera, [0, 1, 0.3])) for e in (0.5, 2.0)])
    >>> results = fitting.fit_batch(targets, camera, [0, 1, 0.3], truth.replace(H_M=2.0), free="H_M,exposure")
    >>> [(r.success, round(float(r.atmosphere.H_M), 2), round(r.exposure, 2)) for r in results]
    [(True, 1.2, 0.5), (True, 1.2, 2.0)]
    """
    if "progress" in options:
        raise InputError("progress", "is not available in fit_batch: the solves' steps run inside one compiled program")
    check_solver_options(max_steps=max_steps, rtol=rtol, atol=atol, float64=float64, reflect_g=reflect_g,
                         auto_mask=options.get("auto_mask", False))
    shape = view_shape(camera)
    if isinstance(targets, np.ndarray) or hasattr(targets, "shape"):
        targets = np.asarray(targets)
        if targets.ndim != len(shape) + 2:
            axes = "H, W" if len(shape) == 2 else "n"
            raise InputError("targets", f"must be (N, {axes}, C) or a sequence of ({axes}, C) targets, got shape {targets.shape}")
        targets = list(targets)
    else:
        targets = list(targets)
    count = len(targets)
    if count == 0:
        raise InputError("targets", "must hold at least one image")
    for k, target in enumerate(targets):
        if not is_real_array(target):
            raise InputError(f"target[{k}]", f"must be an array of real numbers, got {type(target).__name__}")
    suns = _per_image(sun_direction, count, "sun_direction", 1)
    masks = _per_image(mask, count, "mask", len(shape))
    weight_list = _per_image(weights, count, "weights", len(shape))
    exposures = _per_image(exposure, count, "exposure", 0)
    initials = list(initial) if isinstance(initial, (list, tuple)) else [initial] * count
    if len(initials) != count:
        raise InputError("initial", f"must be one atmosphere or one per target ({count}), got {len(initials)}")

    targets = [_blank_dropped(t, m, w, shape) for t, m, w in zip(targets, masks, weight_list)]

    with jax.enable_x64(float64):
        prepared = []
        for k in range(count):
            try:
                prepared.append(build_problem([FitImage(targets[k], camera, suns[k], masks[k], weight_list[k])],
                                              initials[k], free=free, exposure=exposures[k], **options))
            except InputError as error:
                field = error.field if count == 1 or error.field.endswith("]") else f"{error.field}[{k}]"
                raise type(error)(field, error.rule) from None
        rays = max(p.problem.origins.shape[0] for p in prepared)
        check_memory(count * rays * FIT_BYTES_PER_RAY, "targets",
                     f"a batch of {count} fits of {rays} rays each (fit fewer targets per call)")
        padded = [_pad_rays(p.problem, rays) for p in prepared]
        structure = jax.tree.structure(padded[0])
        for k, problem in enumerate(padded):
            if jax.tree.structure(problem) != structure:
                raise InputError(f"initial[{k}]", "must switch on the same physics and bounds kinds as initial[0] "
                                 "(one compiled program serves the batch)")
        problems = jax.tree.map(lambda *leaves: jnp.stack(leaves), *padded)
        dtype = padded[0].origins.dtype
        solver = levenberg_marquardt(rtol, atol)

        def solve(starts, active, give_up_step, give_up_loss):
            start = time.perf_counter()
            out = _batched_solve(solver, jnp.asarray(np.stack(starts), dtype), problems, jnp.asarray(active),
                                 jnp.asarray(give_up_step), jnp.asarray(give_up_loss, dtype), max_steps)
            u, done, result, abandoned, steps, losses, accepted, (jac, res) = jax.block_until_ready(out)
            seconds = (time.perf_counter() - start) / count
            results = []
            for k, p in enumerate(prepared):
                if not active[k]:
                    results.append(None)
                    continue
                n = int(steps[k])
                history = tuple(FitStep(i, float(losses[k, i]) + p.constant_loss, bool(accepted[k, i])) for i in range(n))
                result_k = jax.tree.map(lambda r, k=k: r[k], result)  # an optx.RESULTS item of image k
                # (J, r) of the padded problem: its extra rays' rows are zeros, which change
                # neither the loss nor the covariance nor the condition number.
                results.append(finish_solve(
                    p.problem, starts[k], u[k], done=bool(done[k]), result=result_k, abandoned=bool(abandoned[k]),
                    history=history, seconds=seconds, constant_loss=p.constant_loss, fitted=p.fitted,
                    jacobian=(jac[k], res[k]) if n > 0 else None))
            return results

        never = max_steps + 1
        starts = [np.asarray(p.u0, np.float64) for p in prepared]
        firsts = solve(starts, np.ones(count, bool), np.full(count, never), np.full(count, np.inf))
        mirrored = [mirrored_start(first, p.problem.free) if reflect_g else None for first, p in zip(firsts, prepared)]
        restarted = [None] * count
        if any(m is not None for m in mirrored):
            active = np.asarray([m is not None for m in mirrored])
            restart_starts = [m if m is not None else s for m, s in zip(mirrored, starts)]
            thresholds = [first.loss - p.constant_loss for first, p in zip(firsts, prepared)]
            restarted = solve(restart_starts, active, np.full(count, RESTART_BUDGET), thresholds)

        results = []
        for first, second, p in zip(firsts, restarted, prepared):
            chosen, restarts, steps, history, seconds = first, (), first.steps, first.history, first.seconds
            if second is not None:
                chosen, restarts, steps, history, seconds = after_restart(first, second)
            problem = p.problem
            prediction = predict_images(problem, chosen.atmosphere, chosen.exposure, chosen.white_balance, p.images)
            results.append(dataclasses.replace(
                chosen, steps=steps, history=history, seconds=seconds, restarts=restarts,
                exposure=chosen.exposure[0], white_balance=chosen.white_balance[0], prediction=prediction[0],
                mask_report=p.mask_reports[0]))
    return results
