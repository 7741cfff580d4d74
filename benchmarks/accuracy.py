"""Accuracy of ``atmos.render_rays`` against a converged float64 reference, by step count.

Rays (fixed seed, earth preset), in three groups of ``--rays`` each:

* ``space``: rays of the 1920×1080 ``example_scene("space")`` camera that meet the
  atmosphere, sun (1, 0.3, 0.5): three quarters drawn from the whole disc, one quarter from
  the limb (closest approach between R_p − 30 km and R_a: grazing the planet or only
  crossing the atmosphere).
* ``ground``: from 2 m above the ground, half at noon (sun at the zenith), half at
  mid-morning (sun (0.4, 0.6, 0.7), 44° high).
* ``twilight``: the same camera, thirds with the sun 2°, 0° and −3° high.

Ground and twilight directions: three quarters uniform over the sky hemisphere, one
quarter with elevations uniform in [−2°, 8°] (the horizon, and short rays that end on the
ground, which from 2 m starts 0.045° below the horizon). The ray set is rounded to float32
once and used, as float64, by every evaluation, so float32 errors measure the renderer's
arithmetic, not the rounding of its inputs.

Reference: the ``gauss`` scheme at 256 × 64 in float64; the header line compares midpoint sums
at 4096 × 2048 (an independent scheme) with it, an estimate of how far the reference itself is
from converged. Cost: the float32 ``render_rays`` time per ray on this machine.
Relative error of one ray (RGB radiance I, reference R)::

    err = max_c |I_c − R_c| / max(max_c R_c, floor),   floor = 1e-6 · max over the whole set of max_c R_c

so rays in the planet's shadow (R ≈ 0) are measured against the floor instead of blowing
up. Candidates are evaluated in float32 (the default) and in float64 (``jax.enable_x64``).
The reference runs in ``--workers`` processes (XLA on CPU uses one core per call).

    python benchmarks/accuracy.py [--rays 1000 --workers 2 --seed 0 --plot docs/accuracy.png]
    python benchmarks/accuracy.py --smoke

``--smoke`` (CI's check that the script runs) evaluates the two cheapest candidates on 4 rays
per group against a gauss 32×16 reference and a midpoint 512×256 check, timing chunks of 256
rays: every code path, a few compilations; its numbers mean nothing.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import jax
import numpy as np

import atmos
from atmos import example_scene

#: (quadrature, view_steps, sun_steps) evaluated in float32 and float64.
CANDIDATES = (
    ("midpoint", 8, 4), ("midpoint", 16, 8), ("midpoint", 32, 16), ("midpoint", 64, 32), ("midpoint", 128, 64),
    ("midpoint", 512, 128),
    ("gauss", 8, 4), ("gauss", 10, 4), ("gauss", 10, 5), ("gauss", 12, 6), ("gauss", 16, 8), ("gauss", 32, 16),
)
#: The converged reference, and an independent check of it by the other scheme.
REFERENCE, CHECK = ("gauss", 256, 64), ("midpoint", 4096, 2048)
#: ``--smoke``: (candidates, reference, check, timed chunk); the timed chunk is the evaluation
#: chunk, so timing compiles nothing more.
SMOKE = ((("midpoint", 8, 4), ("gauss", 8, 4)), ("gauss", 32, 16), ("midpoint", 512, 256), 256)
GROUPS = ("space", "ground", "twilight")


def sun_at(elevation_deg: float, azimuth: float) -> np.ndarray:
    e = np.radians(elevation_deg)
    return np.array([np.cos(e) * np.cos(azimuth), np.cos(e) * np.sin(azimuth), np.sin(e)])


def ground_directions(rng, n: int) -> np.ndarray:
    sky = n * 3 // 4
    sin_el = np.concatenate([rng.uniform(0.0, 1.0, sky), np.sin(np.radians(rng.uniform(-2.0, 8.0, n - sky)))])
    azimuth = rng.uniform(0.0, 2 * np.pi, n)
    cos_el = np.sqrt(1.0 - sin_el**2)
    return np.stack([cos_el * np.cos(azimuth), cos_el * np.sin(azimuth), sin_el], axis=1)


def ray_sets(n: int, seed: int) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(group, origins, directions, sun) batches, each batch sharing one sun."""
    rng = np.random.default_rng(seed)
    atmosphere = atmos.preset("earth")
    R_p, R_a = float(atmosphere.planet_radius), float(atmosphere.atmosphere_radius)
    space = example_scene("space", width=1920, height=1080)
    origins, directions = (np.asarray(a, np.float64).reshape(-1, 3) for a in atmos.camera_rays(space.camera))
    b = np.einsum("ij,ij->i", origins, directions)
    impact = np.sqrt(np.maximum(np.einsum("ij,ij->i", origins, origins) - b * b, 0.0))
    disc = np.flatnonzero((b < 0) & (impact < R_a))
    limb = np.flatnonzero((b < 0) & (impact > R_p - 30.0) & (impact < R_a))
    pick = np.concatenate([rng.choice(disc, n - n // 4, replace=False), rng.choice(limb, n // 4, replace=False)])
    batches = [("space", origins[pick], directions[pick], space.sun_direction)]
    eye = np.array([0.0, 0.0, R_p + 0.002])
    azimuth = np.arctan2(0.6, 0.4)  # the mid-morning sun's
    suns = [("ground", sun_at(90.0, azimuth)), ("ground", np.array([0.4, 0.6, 0.7]))]
    suns += [("twilight", sun_at(e, azimuth)) for e in (2.0, 0.0, -3.0)]
    for group, sun in suns:
        count = n // sum(g == group for g, _ in suns)
        batches.append((group, np.tile(eye, (count, 1)), ground_directions(rng, count), sun))
    # One set for every evaluation: exactly representable in float32.
    return [(g, o.astype(np.float32).astype(np.float64), d.astype(np.float32).astype(np.float64), s)
            for g, o, d, s in batches]


def render(origins, directions, sun, steps, x64: bool, chunk: int) -> np.ndarray:
    """render_rays in fixed-size chunks (the last padded: one compilation per step count);
    ``steps`` is (quadrature, view_steps, sun_steps)."""
    atmosphere = atmos.preset("earth")
    out = []
    with jax.enable_x64(x64):
        for start in range(0, len(origins), chunk):
            index = np.arange(start, start + chunk).clip(max=len(origins) - 1)
            radiance = atmos.render_rays(atmosphere, origins[index], directions[index], sun,
                                         quadrature=steps[0], view_steps=steps[1], sun_steps=steps[2])
            out.append(np.asarray(radiance, np.float64)[: len(origins) - start])
    return np.concatenate(out)


def reference_job(job):
    origins, directions, sun, steps = job
    return render(origins, directions, sun, steps, x64=True, chunk=1)  # one ray per call is fastest


def label(steps) -> str:
    return f"{steps[0]} {steps[1]}×{steps[2]}"


def plot(path, rows) -> None:
    """p99 error against cost, one line per quadrature and precision."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    for quadrature, colour in zip(atmos.QUADRATURES, ("tab:red", "tab:blue")):
        for x64, style in ((False, "o-"), (True, "s--")):
            pts = sorted((us, p99[x64], steps) for steps, us, p99 in rows if steps[0] == quadrature)
            ax.loglog([p[0] for p in pts], [p[1] for p in pts], style, color=colour, mfc="none" if x64 else colour,
                      label=f"{quadrature}, {'float64' if x64 else 'float32'}")
            if not x64:
                for us, err, steps in pts:
                    ax.annotate(f"{steps[1]}×{steps[2]}", (us, err), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.axhline(5e-3, color="grey", lw=0.8, ls=":")
    ax.text(ax.get_xlim()[0], 5.5e-3, " 0.5%", color="grey", fontsize=8)
    ax.set_xlabel("cost: µs per ray (float32, render_rays, this machine)")
    ax.set_ylabel("p99 relative error, all rays")
    ax.set_title("atmos accuracy per cost (earth: space, ground, twilight rays)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    fig.savefig(path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rays", type=int, default=1000, help="rays per group")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plot", help="write the error-against-cost figure here (PNG)")
    parser.add_argument("--smoke", action="store_true", help="a tiny run to check the script (see above)")
    args = parser.parse_args(argv)
    candidates, reference_steps, check_steps, timed_chunk = CANDIDATES, REFERENCE, CHECK, 1024
    if args.smoke:
        args.rays, args.workers = 4, 1
        candidates, reference_steps, check_steps, timed_chunk = SMOKE
    start, load = time.perf_counter(), os.getloadavg()[0]

    batches = ray_sets(args.rays, args.seed)
    group = np.concatenate([[g] * len(o) for g, o, _, _ in batches])
    R_p = float(atmos.preset("earth").planet_radius)
    b = np.concatenate([np.einsum("ij,ij->i", o, d) for _, o, d, _ in batches])
    c = np.concatenate([np.einsum("ij,ij->i", o, o) - R_p**2 for _, o, _, _ in batches])
    below = (group != "space") & (b < 0) & (b * b > c)  # ground-camera rays that end on the ground

    def evaluate(steps, x64, chunk=256):
        return np.concatenate([render(o, d, s, steps, x64, chunk) for _, o, d, s in batches])

    results, seconds = {}, {}
    for steps in candidates:
        for x64 in (False, True):
            results[steps, x64] = evaluate(steps, x64)
        evaluate(steps, False, chunk=timed_chunk)  # compile the timed chunk size
        t0 = time.perf_counter()
        evaluate(steps, False, chunk=timed_chunk)
        seconds[steps] = time.perf_counter() - t0
    reference = evaluate(reference_steps, True)
    t_candidates = time.perf_counter() - start
    print(f"# candidates and reference done after {t_candidates:.0f} s", file=sys.stderr)

    jobs = [(o[i], d[i], s, check_steps) for _, o, d, s in batches for i in np.array_split(np.arange(len(o)), max(1, len(o) // 25))]
    with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        check = np.concatenate(list(pool.map(reference_job, jobs)))
    print(f"# check done after {time.perf_counter() - start:.0f} s", file=sys.stderr)

    floor = 1e-6 * reference.max()

    def error(value):
        return np.max(np.abs(value - reference), axis=1) / np.maximum(reference.max(axis=1), floor)

    errors = {key: error(value) for key, value in results.items()}
    check_error = error(check)

    print(f"# atmos {atmos.__version__} accuracy of render_rays, earth preset — jax {jax.__version__}, "
          f"{jax.default_backend()}, nproc {os.cpu_count()}, load average at start {load:.2f}, seed {args.seed}")
    counts = ", ".join(f"{g} {np.sum(group == g)}" for g in GROUPS)
    print(f"# {len(group)} rays ({counts}; {below.sum()} of the ground and twilight rays end on the ground)")
    print(f"# reference: {label(reference_steps)} float64; {label(check_steps)} float64 differs from it by p99 "
          f"{np.percentile(check_error, 99):.1e}, max {check_error.max():.1e}; floor {floor:.3g}")
    print("# relative error per ray = max_c |I_c − I_ref,c| / max(max_c I_ref,c, floor); cost = float32 "
          f"render_rays time over all rays (chunks of {timed_chunk})" + (" — --smoke: numbers mean nothing" if args.smoke else ""))
    print()
    subsets = [(g, group == g) for g in GROUPS] + [("all", group == group), ("ends on ground", below)]
    print("| quadrature | steps | µs/ray | " + " | ".join(f"p99 {n} f32" for n, _ in subsets)
          + " | p99 all f64 | max all f32 |")
    print("|:---|---:|---:|" + "---:|" * (len(subsets) + 2))
    rows = []
    for steps in candidates:
        us = 1e6 * seconds[steps] / len(group)
        e32, e64 = errors[steps, False], errors[steps, True]
        cells = [f"{np.percentile(e32[m], 99):.1e}" for _, m in subsets]
        print(f"| {steps[0]} | {steps[1]}×{steps[2]} | {us:.2f} | " + " | ".join(cells)
              + f" | {np.percentile(e64, 99):.1e} | {e32.max():.1e} |")
        rows.append((steps, us, {False: np.percentile(e32, 99), True: np.percentile(e64, 99)}))
    if args.plot:
        plot(args.plot, rows)
        print(f"\n# figure: {args.plot}")
    print(f"\n# {time.perf_counter() - start:.0f} s in all")


if __name__ == "__main__":
    main()
