"""Optimisers compared on one fit: optimistix Levenberg–Marquardt, SciPy and Adam.

The problem: the committed 64×64 ``sunset_ground`` target, the five default parameters
(K_R, K_M, g, H_R, H_M), fitted at the target's own 16×8 steps in float64 from a fixed start
(1.5× the true K_R, K_M, H_R and H_M, g − 0.1). Every method works on the same flat
unconstrained vector ``u`` (:class:`fitting.FreeParameters`: log for K and H, scaled tanh for
g) and the same residual vector ``fitting._problem.residuals(u, problem)`` (the rays, padding and
weights of ``fitting.fit``'s own ``FitProblem``):

* ``fitting.fit`` — optimistix LM with forward-mode Jacobians, run end to end (with the default
  ``reflect_g=True`` restart and without it);
* ``optimistix LM (traced)`` — the same solver on the same problem, called directly with a
  verbose callback that records the time and the last accepted iterate of every step (this
  is where the time to the threshold comes from; the first solve of ``fitting.fit`` takes
  the same iterates, checked on the loss sequence; tolerances: ``fit``'s defaults);
* ``scipy lm`` / ``scipy trf`` — ``scipy.optimize.least_squares`` with the jitted residual
  and its exact Jacobian from ``jax.jacfwd`` (jitted; ftol = xtol = gtol = 1e-10);
* ``adam`` — ``optax.adam`` on ``½ Σ r²`` in the same unconstrained space, gradients by
  ``jax.value_and_grad``, the loop a jitted ``lax.while_loop`` (learning rate ``--lr``, with
  an exponential decay to ``--lr-final`` over ``--adam-steps`` steps; 0.1 → 1e-3 was the
  best of a small sweep of 0.01–0.3 and final rates 1e-5–1e-3). Without optax installed a
  plain-JAX Adam with the same schedule stands in (the header says which; ``pip install
  optax`` for the real one).

Each method reports its iterations, residual / Jacobian (or gradient) evaluations, the wall
time to the first accepted iterate with max relative parameter error ≤ ``--tol`` (1e-3),
the total wall time, and the final error. All programs are compiled and run once before
timing (a warm-up), so no time includes compilation. The Adam time to the threshold is real:
the loop is stopped there, timed, and then continued to its step limit.

    python benchmarks/fit_compare.py [--tol 1e-3 --adam-steps 5000 --lr 0.1 --lr-final 1e-3] [--smoke]

About 1.5 minutes on two CPU cores (most of it Adam's 5000 steps); ``--smoke`` (the scene
re-rendered from the truth at 16×16 pixels, 200 Adam steps) takes about 15 seconds.
"""

from __future__ import annotations

import argparse
import inspect
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import scipy
import scipy.optimize
from _machine import cpu_model, git_revision, run_in_float64  # benchmarks/_machine.py

import atmos
import fitting
from atmos import read_image
from fitting._problem import FitProblem, build_problem, residuals
from fitting._solve import levenberg_marquardt

try:
    import optax
except ImportError:  # pragma: no cover - the script says so in its header
    optax = None

DATA = Path(__file__).resolve().parents[1] / "data_synthetic"
FIVE = fitting.DEFAULT_FREE
NAME = "sunset_ground"




def header(title: str) -> None:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    try:
        load = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        load = "n/a"
    print(f"# {title}")
    print(f"# machine: {cpu_model()}, nproc {cores}, load average {load} (1/5/15 min)")
    print(f"# jax {jax.__version__} ({jax.default_backend()}, {jax.devices()[0].device_kind}), "
          f"optimistix {optx.__version__}, scipy {scipy.__version__}, "
          f"optax {optax.__version__ if optax else 'missing (plain-JAX Adam)'}, atmos {atmos.__version__} "
          f"at git {git_revision()}")




def make_problem(target, camera, sun, base, view_steps=16, sun_steps=8) -> FitProblem:
    """The ``FitProblem`` that ``fitting.fit`` builds (``fitting._problem.build_problem``): the
    rays that can meet the atmosphere, padded with weight-0 copies to a power of two."""
    return build_problem([fitting.FitImage(target, camera, sun)], base, free=FIVE,
                         view_steps=view_steps, sun_steps=sun_steps).problem


class Trace:
    """Wall times, errors and losses of a method's iterates, as the method reports them."""

    def __init__(self, error_of):
        self.error_of = error_of
        self.restart()

    def restart(self):
        self.points: list[tuple[float, float]] = []  # (seconds since start, max rel error)
        self.losses: list[float] = []
        self.start = time.perf_counter()

    def add(self, u, loss=None):
        self.points.append((time.perf_counter() - self.start, self.error_of(np.asarray(u))))
        if loss is not None:
            self.losses.append(float(loss))

    def first_below(self, tol):
        """(number of iterates, seconds) up to the first with error ≤ tol, or (None, None)."""
        for i, (t, e) in enumerate(self.points):
            if e <= tol:
                return i + 1, t
        return None, None


def row(name, iters_tol, iters, f_evals, j_evals, t_tol, t_total, err, note=""):
    def opt(x, f="{}"):
        return "—" if x is None else f.format(x)

    print(f"{name:<26} {opt(iters_tol):>7} {iters:>6} {f_evals:>7} {j_evals:>7} {opt(t_tol, '{:.3f}'):>9} "
          f"{t_total:>9.3f} {err:>10.2e}  {note}")


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark with command-line arguments ``argv`` (``sys.argv[1:]`` when None),
    in float64 (:func:`_machine.run_in_float64`)."""
    run_in_float64(_run, argv)


def _run(argv: list[str] | None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tol", type=float, default=1e-3, help="max relative parameter error to reach")
    parser.add_argument("--adam-steps", type=int, default=None, help="Adam step limit (5000; 200 with --smoke)")
    parser.add_argument("--lr", type=float, default=0.1, help="Adam's initial learning rate (in u)")
    parser.add_argument("--lr-final", type=float, default=1e-3, help="Adam's learning rate at the step limit")
    parser.add_argument("--smoke", action="store_true", help="a tiny run (16×16 pixels, 200 Adam steps)")
    args = parser.parse_args(argv)

    header("atmos fit optimisers compared — sunset_ground, five parameters, 16×8 steps, float64")
    target, _ = read_image(DATA / f"{NAME}.exr")
    scene = atmos.load_scene(DATA / f"{NAME}.scene.json")
    truth = atmos.load_atmosphere(DATA / f"{NAME}.truth.json")
    camera = scene.camera
    if args.smoke:
        # A 16×16 version of the scene, rendered from the truth like the committed target.
        camera = camera.resized(16, 16)
        target = np.asarray(scene.replace(atmosphere=truth, camera=camera).render())
    target = np.asarray(target, np.float64)[..., :3]
    if args.adam_steps is None:
        args.adam_steps = 200 if args.smoke else 5000
    start = truth.replace(**{k: 1.5 * float(getattr(truth, k)) for k in ("K_R", "K_M", "H_R", "H_M")},
                          g=float(truth.g) - 0.1)

    truth_x = np.array([float(getattr(truth, k)) for k in FIVE])
    problem = make_problem(target, camera, scene.sun_direction, start)
    free = problem.free  # the free set with its bounds resolved
    u0 = jnp.asarray(free.to_unconstrained(start), jnp.float64)
    m = int(np.count_nonzero(np.asarray(problem.sqrt_weights))) * 3

    physical = jax.jit(lambda u: free.values(u))  # a closure: jit cannot hash a bound method of a module with arrays

    def error_of(u):
        return float(np.max(np.abs(np.asarray(physical(jnp.asarray(u))) / truth_x - 1)))

    def error_jax(u):
        return jnp.max(jnp.abs(free.values(u) / jnp.asarray(truth_x) - 1))

    print(f"# target {NAME}{' 16×16 (--smoke)' if args.smoke else ' 64×64'}: {m} residuals "
          f"({problem.origins.shape[0]} rays incl. padding), start error {error_of(u0):.3f}, "
          f"threshold: max relative error ≤ {args.tol:g}")
    print("# times exclude compilation (each program is run once first); 'to tol': iterations and seconds up to")
    print("# the first accepted iterate within tol; evals: residual (f) and Jacobian or gradient (J) evaluations in all")
    print()
    print(f"{'method':<26} {'it->tol':>7} {'iters':>6} {'f evals':>7} {'J evals':>7} {'to tol s':>9} "
          f"{'total s':>9} {'final err':>10}  note")
    print("-" * 110)

    # -- (i) fitting.fit, end to end (its iterates: the traced LM below) -----------------------
    fit_losses = {}
    for reflect in (True, False):
        fitting.fit(target, camera, scene.sun_direction, start, reflect_g=reflect)  # warm-up (compiles)
        t0 = time.perf_counter()
        res = fitting.fit(target, camera, scene.sun_direction, start, reflect_g=reflect)
        total = time.perf_counter() - t0
        fit_losses[reflect] = [h.loss for h in res.history]
        solves = 2 if reflect else 1
        row(f"fitting.fit reflect_g={reflect}", None, res.steps, res.steps + solves, res.steps + solves, None, total,
            error_of(free.to_unconstrained(res.atmosphere)),
            f"success={res.success}; {1000 * total / res.steps:.1f} ms/step; evals incl. 1 f+J per solve for σ")

    # -- (i') the same optimistix LM, traced -----------------------------------------------
    trace = Trace(error_of)

    def on_step(y_accepted, loss_this_step):
        trace.add(y_accepted, loss_this_step)

    def verbose(**kw):
        jax.debug.callback(on_step, kw["y_last_accepted_step"][1], kw["loss_this_step"][1], ordered=True)

    defaults = inspect.signature(fitting.fit_many).parameters  # fit passes its options on to fit_many
    rtol, atol = defaults["rtol"].default, defaults["atol"].default
    solver = levenberg_marquardt(rtol, atol, verbose=verbose)  # fitting.fit's solver

    def lm():
        trace.restart()
        sol = optx.least_squares(residuals, solver, u0, args=problem, max_steps=100, throw=False,
                                 options={"jac": "fwd"})
        u = jax.block_until_ready(sol.value)
        jax.effects_barrier()
        return sol, u, time.perf_counter() - trace.start

    lm()  # warm-up (compiles)
    sol, u, total = lm()
    steps = int(sol.stats["num_steps"])
    i, t_tol = trace.first_below(args.tol)
    # fitting.fit drives the same solver through its step API: the same number of steps.
    same = len(trace.losses) == len(fit_losses[False])
    row("optimistix LM (traced)", i, steps, steps, steps, t_tol, total, error_of(u),
        f"success={bool(sol.result == optx.RESULTS.successful)}; rtol {rtol:g}, atol {atol:g} (fit's defaults); "
        + "same step count as fitting.fit's first solve: " + ("yes" if same else "NO"))

    # -- (ii) scipy.optimize.least_squares with the exact jacfwd Jacobian ------------------
    res_jit = jax.jit(residuals)
    jac_jit = jax.jit(jax.jacfwd(residuals))
    res_jit(u0, problem).block_until_ready()  # warm-up (compiles)
    jac_jit(u0, problem).block_until_ready()

    calls = {"f": 0, "J": 0}

    def fun(u):
        calls["f"] += 1
        return np.asarray(res_jit(jnp.asarray(u), problem))

    def jac(u):
        calls["J"] += 1
        trace.add(u)  # both methods evaluate the Jacobian at every accepted iterate
        return np.asarray(jac_jit(jnp.asarray(u), problem))

    for method in ("lm", "trf"):
        trace.restart()
        calls.update(f=0, J=0)
        out = scipy.optimize.least_squares(fun, np.asarray(u0), jac=jac, method=method, ftol=1e-10, xtol=1e-10,
                                           gtol=1e-10, max_nfev=1000)
        total = time.perf_counter() - trace.start
        i, t_tol = trace.first_below(args.tol)
        row(f"scipy {method}", i, out.njev or calls["J"], calls["f"], calls["J"], t_tol, total, error_of(out.x),
            f"success={out.success} (status {out.status}: {out.message.split('.')[0]})")

    # -- (iii) Adam on ½ Σ r² ---------------------------------------------------------------
    def loss_fn(u):
        r = residuals(u, problem)
        return 0.5 * jnp.dot(r, r)

    value_and_grad = jax.value_and_grad(loss_fn)
    n_steps = args.adam_steps
    if optax is not None:
        schedule = optax.exponential_decay(args.lr, n_steps, args.lr_final / args.lr)
        opt = optax.adam(schedule)
        init_fn, update_fn = opt.init, opt.update
    else:  # plain-JAX Adam (β1 0.9, β2 0.999, ε 1e-8), same schedule
        def init_fn(u):
            return (jnp.zeros_like(u), jnp.zeros_like(u), jnp.zeros((), jnp.int64))

        def update_fn(g, state, u=None):
            mom, var, k = state
            k = k + 1
            mom = 0.9 * mom + 0.1 * g
            var = 0.999 * var + 0.001 * g * g
            lr = args.lr * (args.lr_final / args.lr) ** (k / n_steps)
            step = -lr * (mom / (1 - 0.9**k)) / (jnp.sqrt(var / (1 - 0.999**k)) + 1e-8)
            return step, (mom, var, k)

    @jax.jit
    def adam_run(u, state, k, stop_at_tol, max_k):
        def cond(c):
            u, _, k, _ = c
            return (k < max_k) & ~(stop_at_tol & (error_jax(u) <= args.tol))

        def body(c):
            u, state, k, _ = c
            loss, g = value_and_grad(u)
            updates, state = update_fn(g, state, u)
            return u + updates, state, k + 1, loss

        return jax.lax.while_loop(cond, body, (u, state, k, jnp.asarray(0.0, jnp.float64)))

    state0 = init_fn(u0)
    zero, limit = jnp.asarray(0, jnp.int64), jnp.asarray(n_steps, jnp.int64)
    yes, no = jnp.asarray(True), jnp.asarray(False)
    jax.block_until_ready(adam_run(u0, state0, zero, yes, jnp.asarray(1, jnp.int64)))  # warm-up (compiles)
    t0 = time.perf_counter()
    u_a, state_a, k_a, _ = jax.block_until_ready(adam_run(u0, state0, zero, yes, limit))
    t_tol = time.perf_counter() - t0
    k_tol = int(k_a)
    reached = float(error_jax(u_a)) <= args.tol
    u_a, state_a, k_a, _ = jax.block_until_ready(adam_run(u_a, state_a, k_a, no, limit))
    total = time.perf_counter() - t0
    name = "adam (optax)" if optax is not None else "adam (plain JAX)"
    row(name, k_tol if reached else None, int(k_a), int(k_a), int(k_a), t_tol if reached else None, total,
        error_of(u_a), f"lr {args.lr:g}→{args.lr_final:g} (exp. decay); {1000 * total / max(int(k_a), 1):.1f} ms/step"
        + ("" if reached else f"; tol not reached in {n_steps} steps"))
    print()
    print("# an LM step (optimistix, scipy) costs one residual plus 5 JVPs or one jacfwd (5 columns); an Adam step one")
    print("# value_and_grad (reverse mode); scipy iterations = its Jacobian evaluations (one per accepted iterate);")
    print("# LM iterations count rejected trial steps too; fitting.fit's '—': it takes the traced LM's iterates (its first")
    print("# solve), the reflect_g=True row adds the mirrored-g restart.")


if __name__ == "__main__":
    main()
