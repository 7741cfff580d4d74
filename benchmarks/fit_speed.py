"""Speed, robustness and honesty of ``fitting.fit`` on the synthetic targets.

Five measurements of the five-parameter fit (K_R, K_M, g, H_R, H_M), all in float64:

a. **Speed at 128×128.** The ``earth_limb_noon`` scene with its camera resized to 128×128,
   the target rendered from the truth at the fit's own 16×8 steps, fitted from the scene's
   start atmosphere (earth-preset values): wall time of a first call (JAX's caches are
   cleared before it, so it includes compilation) and of a second identical call, LM steps
   and the final max relative parameter error — with ``reflect_g=True`` (the default: a
   second solve from the mirrored g) and ``reflect_g=False``.
b. **Random starts.** For the committed 64×64 ``earth_limb_noon``, ``sunset_ground`` and
   ``terminator_dusk`` targets, ``--starts`` (30) random starts each (K_R, K_M, H_R, H_M
   log-uniform in 0.5×–2× of the truth, g = truth + U(−0.2, 0.2) clipped to ±0.95), default ``fit`` options;
   success = ``result.success`` and max relative error ≤ 1e-4. Prints the rate, the median
   wall time and steps per fit (one untimed warm-up fit per target first, so no time in the
   median includes compilation) and how the failures failed.
c. **Noise coverage.** ``sunset_ground`` plus Gaussian noise of σ = 1% of the mean target
   radiance, ``--noise-fits`` (50) noise draws, each fitted from the truth; the fraction of
   (fit, parameter) pairs with |value − truth| ≤ 2σ and ≤ 1σ (σ: the fit's own 1σ
   uncertainty), per parameter and overall (ideal: 95.4% and 68.3%), and the spread of the
   pulls (value − truth)/σ (ideal 1). These fits use ``reflect_g=False``: they start at the
   truth, where the mirrored-g restart can only confirm the first solve and would more
   than double the time.
d. **Model-mismatch bias.** The same three scenes at 64×64, rendered from the truth by a
   different, converged renderer — the midpoint scheme at 1024×512 steps (float64; p99 error
   ~2e-4) — and fitted from the truth with each quadrature at the step counts of
   ``MISMATCH_FITS`` (``reflect_g=False``, as in c, and ``max_steps=400``: in the K_M–H_M
   valley of the disc view LM can crawl for more than the default 100 steps): the relative
   bias value/truth − 1 of each parameter. This is the error a fit of a real image inherits
   from the renderer's quadrature.
e. **Jacobian against forward pass, per quadrature.** The rays of a's 128×128
   ``earth_limb_noon`` camera that meet the atmosphere (padded to the fit's power of two),
   float64, 16×8 steps, as a function of the five-vector: the warm median of
   ``jax.jit(f)`` (the radiances) and of ``jax.jit(jax.jacfwd(f))`` (what each LM step
   computes), their ratio and the first calls (compilation included); then the 128×128
   fit with ``quadrature="gauss"`` (``reflect_g=True``), first call after
   ``jax.clear_caches()`` and second call.

    python benchmarks/fit_speed.py [--starts 30 --noise-fits 50] [--smoke]

About 8–10 minutes on two CPU cores (b is most of it); ``--smoke`` (a and e at 32×32, 1
start per target, 3 noise fits, d at 16×16 with the two 16×8 models only, e's fit at 16×16 with d's compiled solver) takes
two to three minutes. ``--only ac`` runs
some parts. Timings are wall-clock and suffer
from whatever else runs on the machine: the header prints the load average.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from _machine import cpu_model, git_revision, load_avg  # benchmarks/_machine.py

import atmos
import fitting
from atmos import read_image
from atmos.internal import Medium, integrate_ray, ray_bucket, rays_meet_sphere

DATA = Path(__file__).resolve().parents[1] / "data_synthetic"
FIVE = fitting.DEFAULT_FREE
SCENES = ("earth_limb_noon", "sunset_ground", "terminator_dusk")
TOL = 1e-4








def load(name):
    target, _ = read_image(DATA / f"{name}.exr")
    scene = atmos.load_scene(DATA / f"{name}.scene.json")
    truth = atmos.load_atmosphere(DATA / f"{name}.truth.json")
    return np.asarray(target, np.float64)[..., :3], scene, truth


def render64(scene, truth, camera, view_steps=16, sun_steps=8):
    """The truth rendered in float64 with the given camera and steps."""
    with jax.enable_x64(True):
        return np.asarray(scene.replace(atmosphere=truth, camera=camera, view_steps=view_steps,
                                        sun_steps=sun_steps).render(), np.float64)


def max_rel_error(fitted, truth):
    return max(abs(float(getattr(fitted, k)) / float(getattr(truth, k)) - 1) for k in FIVE)


def timed_fit(*args, **kwargs):
    t = time.perf_counter()
    result = fitting.fit(*args, **kwargs)
    return result, time.perf_counter() - t


def part_a(size: int) -> None:
    print(f"## a. speed: earth_limb_noon at {size}×{size}, target rendered from the truth at 16×8 (float64),")
    print("##    fitted from the scene's start; 'first' after jax.clear_caches() (includes compilation)")
    _, scene, truth = load("earth_limb_noon")
    camera = scene.camera.resized(size, size)
    target = render64(scene, truth, camera)
    print(f"{'reflect_g':<10} {'call':<7} {'wall s':>8} {'solve s':>8} {'steps':>6} {'success':>8} {'max rel err':>12}")
    for reflect in (True, False):
        jax.clear_caches()
        for call in ("first", "second"):
            result, wall = timed_fit(target, camera, scene.sun_direction, scene.atmosphere, reflect_g=reflect)
            print(f"{reflect!s:<10} {call:<7} {wall:>8.2f} {result.seconds:>8.2f} {result.steps:>6} "
                  f"{result.success!s:>8} {max_rel_error(result.atmosphere, truth):>12.2e}")
    print("# wall: the whole fit() call (ray set-up, solve(s), covariance); solve: FitResult.seconds")
    print()


def random_start(truth, rng):
    return truth.replace(
        **{k: float(getattr(truth, k)) * 2 ** rng.uniform(-1, 1) for k in ("K_R", "K_M", "H_R", "H_M")},
        # Clipped to ±0.95: inside the default fit bounds (|g| ≤ 0.98) with room to move.
        g=float(np.clip(float(truth.g) + rng.uniform(-0.2, 0.2), -0.95, 0.95)),
    )


def part_b(starts: int) -> None:
    print(f"## b. random starts: {starts} per target (K, H log-uniform 0.5×–2×, g ± U(0.2)), default fit options;")
    print(f"##    success = result.success and max rel error ≤ {TOL:g}; times after one untimed warm-up fit")
    print(f"{'target':<16} {'success':>9} {'rate':>7} {'median s':>9} {'min s':>7} {'max s':>7} {'med steps':>9}  failures")
    for seed, name in enumerate(SCENES):
        target, scene, truth = load(name)
        fitting.fit(target, scene.camera, scene.sun_direction, scene.atmosphere)  # warm-up (compiles)
        rng = np.random.default_rng(100 + seed)
        ok, times, steps, failures = 0, [], [], []
        for _ in range(starts):
            start = random_start(truth, rng)
            result, wall = timed_fit(target, scene.camera, scene.sun_direction, start)
            err = max_rel_error(result.atmosphere, truth)
            good = result.success and err <= TOL
            ok += good
            times.append(wall)
            steps.append(result.steps)
            if not good:
                failures.append(f"{'not converged' if not result.success else 'converged'}, err {err:.1e}"
                                f" (g {float(result.atmosphere.g):+.3f})")
        print(f"{name:<16} {ok:>4}/{starts:<4} {ok / starts:>7.1%} {statistics.median(times):>9.2f} "
              f"{min(times):>7.2f} {max(times):>7.2f} {statistics.median(steps):>9.0f}  "
              + ("; ".join(failures) if failures else "none"))
    print()


def part_c(fits: int) -> None:
    print(f"## c. noise coverage: sunset_ground + N(0, σ = 1% of mean radiance), {fits} fits from the truth")
    print("##    (reflect_g=False); covered: |value − truth| ≤ kσ with σ the fit's own 1σ uncertainty")
    target, scene, truth = load("sunset_ground")
    noise = 0.01 * float(np.mean(target))
    rng = np.random.default_rng(7)
    pulls, rel_sigma, n_success, times = [], [], 0, []
    for _ in range(fits):
        noisy = target + rng.normal(0.0, noise, target.shape)
        result, wall = timed_fit(noisy, scene.camera, scene.sun_direction, truth, reflect_g=False)
        n_success += result.success
        times.append(wall)
        t = np.array([float(getattr(truth, k)) for k in result.labels])
        pulls.append((result.values - t) / result.uncertainty)
        rel_sigma.append(result.uncertainty / np.abs(t))
    signed = np.array(pulls)
    pulls = np.abs(signed)
    print(f"{'parameter':<10} {'≤1σ':>7} {'≤2σ':>7} {'pull mean':>9} {'pull rms':>9} {'median σ/value':>15}")
    for j, label in enumerate(FIVE):
        print(f"{label:<10} {np.mean(pulls[:, j] <= 1):>7.1%} {np.mean(pulls[:, j] <= 2):>7.1%} "
              f"{np.mean(signed[:, j]):>+9.2f} {np.sqrt(np.mean(signed[:, j] ** 2)):>9.2f} "
              f"{np.median(np.array(rel_sigma)[:, j]):>15.2e}")
    print(f"{'overall':<10} {np.mean(pulls <= 1):>7.1%} {np.mean(pulls <= 2):>7.1%} {np.mean(signed):>+9.2f} "
          f"{np.sqrt(np.mean(signed ** 2)):>9.2f}")
    print(f"# ideal: 68.3% / 95.4%, pull rms 1; {n_success}/{fits} fits reported success; "
          f"noise σ = {noise:.3g}; median {statistics.median(times):.2f} s per fit")
    print()


#: (quadrature, view_steps, sun_steps) of the model in part d.
MISMATCH_FITS = (("midpoint", 16, 8), ("midpoint", 64, 32), ("gauss", 12, 6), ("gauss", 16, 8))
#: The smoke run's models in d: the fit's default steps in each scheme (each model compiles
#: its own solver, most of d's time).
SMOKE_MISMATCH_FITS = (("midpoint", 16, 8), ("gauss", 16, 8))
MISMATCH_TARGET = ("midpoint", 1024, 512)


def part_d(size: int | None, models=MISMATCH_FITS) -> None:
    quadrature, view, sun = MISMATCH_TARGET
    print(f"## d. model-mismatch bias: targets rendered from the truth by {quadrature} {view}×{sun} (float64),")
    print("##    fitted from the truth (reflect_g=False, max_steps=400); relative bias value/truth − 1")
    print(f"{'target':<16} {'model':>14} " + " ".join(f"{k:>10}" for k in FIVE)
          + f" {'max |bias|':>10} {'LM steps':>8} {'s':>6}")
    for name in SCENES:
        _, scene, truth = load(name)
        camera = scene.camera if size is None else scene.camera.resized(size, size)
        target = render64(scene.replace(quadrature=quadrature), truth, camera, view, sun)
        for model in models:
            result, wall = timed_fit(target, camera, scene.sun_direction, truth, quadrature=model[0],
                                     view_steps=model[1], sun_steps=model[2], reflect_g=False, max_steps=400)
            bias = [float(getattr(result.atmosphere, k)) / float(getattr(truth, k)) - 1 for k in FIVE]
            flag = "" if result.success else "  (not converged)"
            print(f"{name:<16} {f'{model[0]} {model[1]}×{model[2]}':>14} " + " ".join(f"{b:>+10.2e}" for b in bias)
                  + f" {max(map(abs, bias)):>10.2e} {result.steps:>8} {wall:>6.1f}{flag}")
    print(f"# camera {'as committed (64×64)' if size is None else f'{size}×{size}'}; "
          "s: wall time of the fit (the first fit of each model compiles)")
    print()


REPEATS = 3


def timed(fn, *args) -> float:
    """Wall seconds of one call, waiting for its result."""
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - t


def fit_rays_function(size: int, quadrature: str):
    """f(x): the float64 radiances of the fit's rays of a's size×size ``earth_limb_noon``
    camera (those meeting the atmosphere, padded to a power of two as ``fit`` does), with
    the five parameters x, as ``fitting.fit`` models them at 16×8 steps; and x at the start."""
    _, scene, _ = load("earth_limb_noon")
    camera = scene.camera.resized(size, size)
    origins, directions = (np.asarray(a, np.float64).reshape(-1, 3) for a in atmos.camera_rays(camera))
    index = np.flatnonzero(rays_meet_sphere(origins, directions, float(scene.atmosphere.atmosphere_radius)))
    index = np.pad(index, (0, ray_bucket(index.size) - index.size), mode="edge")
    origins, directions = jnp.asarray(origins[index]), jnp.asarray(directions[index])
    sun = np.asarray(scene.sun_direction, np.float64)
    sun = jnp.asarray(sun / np.linalg.norm(sun))
    start = scene.atmosphere
    medium = Medium.of(start, jnp.float64, FIVE)

    def f(x):
        m = medium.replace(**{k: x[i] for i, k in enumerate(FIVE)})
        return jax.vmap(lambda o, d: integrate_ray(m, o, d, sun, 16, 8, quadrature)[0])(origins, directions)

    return f, jnp.asarray([medium[k] for k in FIVE]), origins.shape[0]


def part_e(size: int, smoke: bool = False) -> None:
    print(f"## e. Jacobian vs forward: the fit's rays of earth_limb_noon at {size}×{size} (float64, 16×8 steps),")
    print("##    f = radiances of the five-vector; forward = jax.jit(f), jacobian = jax.jit(jax.jacfwd(f))")
    print(f"{'quadrature':<10} {'rays':>6} {'fwd first s':>11} {'fwd warm s':>10} {'jac first s':>11} "
          f"{'jac warm s':>10} {'jac/fwd':>8}")
    with jax.enable_x64(True):
        for quadrature in atmos.QUADRATURES:
            f, x0, rays = fit_rays_function(size, quadrature)
            forward, jacobian = jax.jit(f), jax.jit(jax.jacfwd(f))
            f_first = timed(forward, x0)
            f_warm = statistics.median(timed(forward, x0) for _ in range(REPEATS))
            j_first = timed(jacobian, x0)
            j_warm = statistics.median(timed(jacobian, x0) for _ in range(REPEATS))
            print(f"{quadrature:<10} {rays:>6} {f_first:>11.2f} {f_warm:>10.3f} {j_first:>11.2f} {j_warm:>10.3f} "
                  f"{j_warm / f_warm:>8.2f}")
    print(f"# warm: median of {REPEATS} calls; first: includes compilation")
    # The smoke run fits at d's 16×16 and keeps JAX's caches: d has compiled that solver
    # already, and a second compilation would double the smoke run's time.
    fit_size = 16 if smoke else size
    _, scene, truth = load("earth_limb_noon")
    camera = scene.camera.resized(fit_size, fit_size)
    print(f"{'quadrature':<10} {'scattering':<10} {'call':<7} {'wall s':>8} {'solve s':>8} {'steps':>6} {'success':>8} "
          f"{'max rel err':>12}")
    # The smoke run leaves the multiple-scattering fit out (tests/test_fit_multiple.py fits one).
    for scattering in ("single",) if smoke else ("single", "multiple"):
        # Each target is its model's own render (a speed measurement: the fit must land on
        # the truth to rounding), so the multiple-scattering fit solves the same problem.
        target = render64(scene.replace(quadrature="gauss", scattering=scattering), truth, camera)
        if not smoke:
            jax.clear_caches()
        for call in ("first", "second"):
            result, wall = timed_fit(target, camera, scene.sun_direction, scene.atmosphere, quadrature="gauss",
                                     scattering=scattering)
            print(f"{'gauss':<10} {scattering:<10} {call:<7} {wall:>8.2f} {result.seconds:>8.2f} {result.steps:>6} "
                  f"{result.success!s:>8} {max_rel_error(result.atmosphere, truth):>12.2e}")
    print(f"# the gauss 16×8 fits of a {fit_size}×{fit_size} target rendered by gauss 16×8 from the truth (single, "
          "then multiple scattering, each fitted with its own), from the scene's start (reflect_g=True); 'first' "
          + ("with d's caches kept (smoke)" if smoke else "after jax.clear_caches()"))
    print()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=30, help="random starts per target in b")
    parser.add_argument("--noise-fits", type=int, default=50, help="noise draws in c")
    parser.add_argument("--only", default="abcde", help="which parts to run, e.g. 'ac'")
    parser.add_argument("--smoke", action="store_true",
                        help="a tiny run: a and e at 32×32, 1 start per target, 3 noise fits, d at 16×16 with the 16×8 models")
    args = parser.parse_args(argv)
    size_a, size_d = 128, None
    if args.smoke:
        size_a, size_d, args.starts, args.noise_fits = 32, 16, 1, 3

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"# atmos {atmos.__version__} fit benchmark{' (--smoke)' if args.smoke else ''}, git {git_revision()}")
    print(f"# machine: {cpu_model()}, nproc {cores}, load average {load_avg()} (1/5/15 min)")
    print(f"# jax {jax.__version__}, backend {jax.default_backend()} ({jax.devices()[0].device_kind}), "
          f"optimistix {optx.__version__}; float64; five free parameters {', '.join(FIVE)}")
    print()
    t0 = time.perf_counter()
    for part, fn, arg in (("a", part_a, size_a), ("b", part_b, args.starts), ("c", part_c, args.noise_fits)):
        if part in args.only:
            fn(arg)
    if "d" in args.only:
        part_d(size_d, SMOKE_MISMATCH_FITS if args.smoke else MISMATCH_FITS)
    if "e" in args.only:
        part_e(size_a, smoke=args.smoke)
    print(f"# total {time.perf_counter() - t0:.0f} s; load average at the end {load_avg()}")


if __name__ == "__main__":
    main()
