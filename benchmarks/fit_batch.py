"""Many same-size fits in one compiled program: does optimistix batch under ``jax.vmap``, and
what does batching buy?

N targets of one camera (32×24, earth preset scene, the sun 17° up ahead), each rendered in
float64 at the fit's 16×8 steps from its own truth (K_M × 0.7–1.4, H_M 1.0–1.6 km) with 0.5%
Gaussian noise (seed 0), fitted for the five parameters from its own start (K_M × 1.5, H_M × 1.4
of its truth), float64, ``rtol = atol = 1e-6`` (``--tol``; see ``TOLERANCE``):

a. **optimistix.least_squares under vmap.** ``optx.least_squares`` with
   ``LevenbergMarquardt`` on ``fitting``'s residuals (forward-mode Jacobian, ``throw=False``),
   jitted once for one problem and called N times (the compiled program reused), against
   ``jax.jit(jax.vmap(...))`` of the same over the N problems stacked: whether every batch
   element's solution, result and step count equal its own solve's, and the warm wall times
   (each program run once first; its first-call time, compilation included, is printed too).
b. **fitting.fit_batch against fitting.fit.** The same N targets through
   ``fitting.fit_batch`` (one vmapped while-loop) and N calls of ``fitting.fit``
   (``reflect_g=False`` in both, so one solve each): equality of values, 1σ, steps and results,
   and warm wall times (statistics and predictions included in both).

    python benchmarks/fit_batch.py [--sizes 1,4,16] [--size 32x24] [--tol 1e-6] [--only ab] [--smoke]

A few minutes on two CPU cores; ``--smoke`` (16×12, N = 2, 30 steps at most) about 45 s of
CPU. Timings are wall-clock and suffer from whatever else runs on the machine: the header
prints the load average.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from _machine import cpu_model, git_revision, load_avg, run_in_float64  # benchmarks/_machine.py

import atmos
import fitting
from fitting._problem import SOLVER_OPTIONS, build_problem, residuals

SUN = (0.0, 1.0, 0.3)
#: The solver tolerance (rtol = atol) unless --tol says otherwise: at fitting.fit's default
#: 1e-8 the last accept and stop tests of these noisy fits compare float64 loss changes at
#: rounding level, so two programs that round differently stop after different numbers of
#: (mostly rejected) steps — up to 13–17 apart on the 32×24 targets — and the timings would
#: compare different amounts of work; at 1e-6 every stop is decided above rounding.
TOLERANCE = 1e-6


def header() -> None:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print("# fit_batch: N same-size five-parameter fits, vmapped in one program against N sequential solves")
    print(f"# machine: {cpu_model()}, nproc {cores}, load average {load_avg()} (1/5/15 min)")
    print(f"# jax {jax.__version__} ({jax.default_backend()}, {jax.devices()[0].device_kind}), "
          f"optimistix {optx.__version__}, atmos {atmos.__version__} at git {git_revision()}")


def scenes(count: int, width: int, height: int):
    """``count`` (target, start, truth) triples for one camera (see the module docstring)."""
    camera = atmos.Camera([0, 0, 6360.5], [0, 1, 6360.6], up=[0, 0, 1], fov_deg=60, width=width, height=height)
    earth = atmos.preset("earth")
    rng = np.random.default_rng(0)
    out = []
    for k in range(count):
        f = k / max(count - 1, 1)
        truth = earth.replace(K_M=float(earth.K_M) * (0.7 + 0.7 * f), H_M=1.0 + 0.6 * f)
        clean = np.asarray(atmos.render(truth, camera, SUN), np.float64)
        target = clean + 0.005 * float(clean.mean()) * rng.standard_normal(clean.shape)
        start = truth.replace(K_M=1.5 * float(truth.K_M), H_M=1.4 * float(truth.H_M))
        out.append((target, start, truth))
    return camera, out


#: Warm timings are the best of this many runs (other work on the machine only ever adds time).
REPEATS = 2


def timed(f, *args, **kwargs):
    """``(f(*args, **kwargs), wall seconds)``, JAX arrays waited for."""
    start = time.perf_counter()
    out = f(*args, **kwargs)
    if not isinstance(out, list):
        out = jax.block_until_ready(out)
    return out, time.perf_counter() - start


def best(f, *args, **kwargs):
    """``timed``'s output of the last of REPEATS runs, and the least of their times."""
    runs = [timed(f, *args, **kwargs) for _ in range(REPEATS)]
    return runs[-1][0], min(t for _, t in runs)


def part_a(camera, triples, sizes, max_steps, tol):
    """optimistix.least_squares: N sequential calls of one compiled solve against one vmapped call."""
    prepared = [build_problem([fitting.FitImage(t, camera, SUN)], s) for t, s, _ in triples]

    def lsq(u0, problem):
        solution = optx.least_squares(residuals, optx.LevenbergMarquardt(rtol=tol, atol=tol), u0, args=problem,
                                      options=SOLVER_OPTIONS, max_steps=max_steps, throw=False)
        return solution.value, solution.result._value, solution.stats["num_steps"]

    one, many = jax.jit(lsq), jax.jit(jax.vmap(lsq))
    print()
    print("## a. optimistix.least_squares(LevenbergMarquardt) under jax.vmap")
    print()
    print(f"| {'N':>3} | {'vmapped img/s':>13} | {'sequential img/s':>16} | {'speed-up':>8} | {'1st vmapped s':>13} | "
          f"{'steps (each)':<28} | {'Σ/(N·max)':>9} | {'Δsteps':>6} | {'results':<7} | {'max Δx/x':>8} |")
    print("|----:|--------------:|-----------------:|---------:|--------------:|:-----------------------------|----------:|"
          "-------:|:--------|---------:|")
    _, first_one = timed(one, jnp.asarray(prepared[0].u0), prepared[0].problem)
    for n in sizes:
        items = prepared[:n]
        stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), *[p.problem for p in items])
        u0 = jnp.stack([jnp.asarray(p.u0) for p in items])
        _, first_many = timed(many, u0, stacked)
        (value_b, result_b, steps_b), t_many = best(many, u0, stacked)
        singles, t_seq = best(lambda items=items: [jax.block_until_ready(one(jnp.asarray(p.u0), p.problem)) for p in items])
        diffs, dsteps, same = [], [], True
        for k, (p, (value, result, steps)) in enumerate(zip(items, singles)):
            x, xb = (np.asarray(p.problem.free.values(v)) for v in (value, value_b[k]))
            diffs.append(float(np.max(np.abs(xb / x - 1))))
            dsteps.append(abs(int(steps) - int(steps_b[k])))
            same &= int(result) == int(result_b[k])
        steps_text = ",".join(str(int(s)) for s in steps_b)
        useful = float(np.sum(steps_b)) / (n * float(np.max(steps_b)))
        print(f"| {n:>3} | {n / t_many:>13.1f} | {n / t_seq:>16.1f} | {t_seq / t_many:>8.2f} | {first_many:>13.2f} | "
              f"{steps_text[:28]:<28} | {useful:>9.2f} | {max(dsteps):>6} | {'same' if same else 'DIFFER':<7} | {max(diffs):>8.1e} |")
    print()
    print(f"First call of the unbatched solve (compilation included): {first_one:.2f} s.")


def part_b(camera, triples, sizes, max_steps, tol):
    """fitting.fit_batch against N calls of fitting.fit."""
    options = dict(max_steps=max_steps, rtol=tol, atol=tol, reflect_g=False)
    print()
    print("## b. fitting.fit_batch against N calls of fitting.fit (reflect_g=False)")
    print()
    print(f"| {'N':>3} | {'fit_batch img/s':>15} | {'fit img/s':>9} | {'speed-up':>8} | {'1st batch s':>11} | "
          f"{'solve share':>11} | {'steps (each)':<28} | {'Δsteps':>6} | {'results':<7} | {'max Δx/x':>8} | "
          f"{'max Δσ/σ':>8} |")
    print("|----:|----------------:|----------:|---------:|------------:|------------:|:-----------------------------|"
          "-------:|:--------|---------:|---------:|")
    fitting.fit(triples[0][0], camera, SUN, triples[0][1], **options)  # compiles fit's programs
    for n in sizes:
        items = triples[:n]
        targets = np.stack([t for t, _, _ in items])
        starts = [s for _, s, _ in items]
        _, first = timed(fitting.fit_batch, targets, camera, SUN, starts, **options)
        batch, t_batch = best(fitting.fit_batch, targets, camera, SUN, starts, **options)
        singles, t_seq = best(lambda items=items: [fitting.fit(t, camera, SUN, s, **options) for t, s, _ in items])
        dx = max(float(np.max(np.abs(b.values / s.values - 1))) for b, s in zip(batch, singles))
        ds = max(float(np.max(np.abs(b.uncertainty / s.uncertainty - 1))) for b, s in zip(batch, singles))
        same = all(b.result == s.result and b.success == s.success for b, s in zip(batch, singles))
        dsteps = max(abs(b.steps - s.steps) for b, s in zip(batch, singles))
        steps_text = ",".join(str(b.steps) for b in batch)
        share = sum(b.seconds for b in batch) / t_batch  # the vmapped solve's part of fit_batch's time
        print(f"| {n:>3} | {n / t_batch:>15.1f} | {n / t_seq:>9.1f} | {t_seq / t_batch:>8.2f} | {first:>11.2f} | "
              f"{share:>11.2f} | {steps_text[:28]:<28} | {dsteps:>6} | {'same' if same else 'DIFFER':<7} | {dx:>8.1e} | {ds:>8.1e} |")


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark with command-line arguments ``argv`` (``sys.argv[1:]`` when None),
    in float64 (:func:`_machine.run_in_float64`)."""
    run_in_float64(_run, argv)


def _run(argv: list[str] | None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="1,4,16", help="batch sizes N, comma-separated")
    parser.add_argument("--size", default="32x24", help="target width x height [px]")
    parser.add_argument("--tol", type=float, default=TOLERANCE, help="rtol = atol of the solves")
    parser.add_argument("--only", default="ab", help="parts to run (a, b)")
    parser.add_argument("--smoke", action="store_true", help="16×12, N = 2, 30 steps at most")
    args = parser.parse_args(argv)
    sizes = [2] if args.smoke else [int(s) for s in args.sizes.split(",")]
    width, height = (int(n) for n in args.size.lower().split("x"))
    width, height, max_steps = (16, 12, 30) if args.smoke else (width, height, 200)
    header()
    camera, triples = scenes(max(sizes), width, height)
    print(f"# {width}×{height} targets, free {','.join(fitting.DEFAULT_FREE)}, float64, rtol = atol = {args.tol:g}, "
          f"max_steps {max_steps}; "
          "times are warm (each program run once first) unless marked 1st")
    if "a" in args.only:
        part_a(camera, triples, sizes, max_steps, args.tol)
    if "b" in args.only:
        part_b(camera, triples, sizes, max_steps, args.tol)
    print()
    print("# Σ/(N·max): the share of the vmapped loop's element-iterations that are some element's own steps.")
    print("# solve share: the part of fit_batch's time spent in the vmapped solve (the rest: building each image's")
    print("# problem, its statistics and prediction, one image at a time).")
    print("# steps: LM iterations (accepted and rejected) of each batch element; Δsteps: the most any element's count")
    print("# differs from its own solve's; results: the same optimistix / fitting result codes; Δx, Δσ: relative")
    print("# differences of the values and 1σ. A vmapped loop runs as long as its slowest element, every element")
    print("# computing each iteration (the finished ones' results are discarded). The last iterations' accept and stop")
    print("# tests compare loss changes at rounding level where rtol, atol are that tight (--tol 1e-8), and the")
    print("# batched program rounds differently (other reduction order): counts then differ, values agree to ~1e-10.")


if __name__ == "__main__":
    main()
