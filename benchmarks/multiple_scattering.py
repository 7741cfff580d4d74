"""``scattering="multiple"`` against the brute-force reference, per view type, and its cost.

Accuracy. For each view type, rays with a fixed seed (``--rays`` per sun direction):

* ``space``: earth seen from the ``example_scene("space")`` camera, three quarters of the rays
  drawn from the disc and a quarter from the limb, sun (1, 0.3, 0.5);
* ``ground``: earth from 2 m, sun at the zenith and at mid-morning (44°); directions three
  quarters over the sky, a quarter within [−2°, 8°] of the horizon (rays that end on the
  ground included);
* ``twilight``: the same camera with the sun 2°, 0° and −3° high;
* ``hazy``: ``data_synthetic/hazy.truth.json`` (Mie ×8, g = 0.9, H_M = 2 km) from the ground,
  mid-morning;
* ``mars_thin``: ``data_synthetic/mars_thin.scene.json``'s atmosphere from its camera;
* ``earth_full``: Bruneton's Earth (absorption, ozone, ground albedo 0.1) from the ground,
  mid-morning — the lit ground and absorption in the same comparison;
* issue 23's three, where multiple scattering is most of the light (:data:`ISSUE_23`):
  ``hazy_g085`` (earth with K_M 5×, g = 0.85, H_M = 1.2 km) from the ground, mid-morning and
  with the sun 20° up; ``mars_dusty`` (R_p 3390 km, R_a 3490 km, H_R = H_M = 11 km, K_M 2e-3,
  vertical Mie depth 0.28, K_R 1e-5, g = 0.6, no absorption, albedo 0) from 2 m up,
  mid-morning and 20° up, and from space; ``thick`` (earth with a vertical Mie depth of 1,
  H_M 1.2 km, g = 0.75) from the ground, mid-morning.

``--only NAME,...`` runs those view types alone.

The reference is :func:`atmos.reference.radiance_by_order` (``--resolution``, default
``fine``; all orders, float64); its total is compared with ``render_rays(...,
scattering="multiple")``. The fast method's own error is isolated with a converged single
scattering (``gauss`` 64×32, float64); the default settings (``midpoint`` 16×8, float32) add
the midpoint sums' error. Relative error of one ray (RGB radiance I, reference R)::

    err = max_c |I_c − R_c| / max(max_c R_c, floor),   floor = 1e-3 · max over the view type

(rays deep in the planet's shadow, R ≈ 0, are measured against the floor). ``single`` shows
the deficit that multiple scattering removes (the same error for ``scattering="single"``).

Fits. Multiple-scattering renders (32×24) of earth_full from the ground and earth from space,
fitted for the five default parameters from a start 20–30% off with either model: the
multiple-scattering model recovers them; the single-scattering one shows the bias.

Cost. ``render`` of images of 128², 256² and 512² (earth, a ground and a space camera) with
``scattering="single"`` and ``"multiple"``, float32, best of ``--repeat`` after a warm-up,
and the tables' share of the multiple-scattering time.

    python benchmarks/multiple_scattering.py [--rays 24 --resolution fine --cache ms_reference.npz]
    python benchmarks/multiple_scattering.py --smoke

``--smoke`` (CI's check that the script runs): the space view type's 4 rays against a reference
on :data:`SMOKE_RESOLUTION`, the converged column at gauss 16×8, and the cost of 32² ground
views with the midpoint scheme only; no fits. Its numbers mean nothing.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import cpu_model, git_revision, load_avg  # noqa: E402 (benchmarks/_machine.py)
from accuracy import ground_directions, sun_at  # noqa: E402 (the same ray sets as benchmarks/accuracy.py)

import atmos  # noqa: E402
import atmos.reference  # noqa: E402
from atmos import example_scene  # noqa: E402
from atmos.internal import (  # noqa: E402
    Medium,
    atmosphere_tables,
    clear_table_cache,
    float_dtype,
    origin_view_table,
    ray_bucket,
    rays_meet_sphere,
)

DATA = Path(__file__).resolve().parents[1] / "data_synthetic"


MORNING = np.arctan2(0.6, 0.4)  # the mid-morning sun's azimuth
#: The converged fast method that isolates the multiple-scattering method's own error.
CONVERGED = ("gauss", 64, 32)
#: ``--smoke``'s reference grid: tests/test_reference.py's small one (cheap to compile).
SMOKE_RESOLUTION = dict(radii=8, sun_angles=32, sky_nodes=6, ground_nodes=4, azimuths=8, s_zeniths=12, s_azimuths=7,
                        grid_panels=2, view_panels=8, sun_panels=6, table=(64, 256))


def camera_pick(rng, camera, atmosphere, n: int):
    """n rays of a camera that meet the atmosphere: three quarters from the disc, a quarter
    from the limb (closest approach between R_p − 30 km and R_a)."""
    R_p, R_a = float(atmosphere.planet_radius), float(atmosphere.atmosphere_radius)
    origins, directions = (np.asarray(a, np.float64).reshape(-1, 3) for a in atmos.camera_rays(camera))
    b = np.einsum("ij,ij->i", origins, directions)
    impact = np.sqrt(np.maximum(np.einsum("ij,ij->i", origins, origins) - b * b, 0.0))
    disc = np.flatnonzero((b < 0) & (impact < R_a))
    limb = np.flatnonzero((b < 0) & (impact > R_p - 0.5 * (R_a - R_p)) & (impact < R_a))
    pick = np.concatenate([rng.choice(disc, n - n // 4, replace=False), rng.choice(limb, n // 4, replace=False)])
    return origins[pick], directions[pick]


def issue_23_atmospheres() -> dict[str, atmos.Atmosphere]:
    """The hazy, dusty Mars-like and optically thick atmospheres of issue 23."""
    earth = atmos.preset("earth")
    mars = earth.replace(planet_radius=3390.0, atmosphere_radius=3490.0, H_R=11.0, H_M=11.0, K_M=2e-3, K_R=1e-5, g=0.6)
    thick_H_M = 1.2
    return {
        "hazy_g085": earth.replace(K_M=5 * float(earth.K_M), g=0.85, H_M=1.2),
        "mars_dusty": mars,
        # Vertical Mie depth 1: 4π K_M H_M (1 − e^{−Δ/H_M}) with Δ = 60 km ≫ H_M.
        "thick": earth.replace(K_M=1.0 / (4 * np.pi * thick_H_M), H_M=thick_H_M, g=0.75),
    }


#: Issue 23's view types (see the module docstring).
ISSUE_23 = ("hazy_g085", "mars_dusty", "mars_dusty_space", "thick")


def view_types(n: int, seed: int):
    """[(view type, atmosphere, [(origins, directions, sun), ...]), ...]"""
    rng = np.random.default_rng(seed)
    earth = atmos.preset("earth")
    eye = np.array([0.0, 0.0, float(earth.planet_radius) + 0.002])

    def ground(atmosphere, suns):
        return [(np.tile(eye, (n, 1)), ground_directions(rng, n), sun) for sun in suns]

    space = example_scene("space", width=480, height=270)
    mars = atmos.load_scene(DATA / "mars_thin.scene.json")
    hazy = atmos.load_atmosphere(DATA / "hazy.truth.json")
    return [
        ("space", earth, [camera_pick(rng, space.camera, earth, n) + (space.sun_direction,)]),
        ("ground", earth, ground(earth, [sun_at(90.0, MORNING), np.array([0.4, 0.6, 0.7])])),
        ("twilight", earth, ground(earth, [sun_at(e, MORNING) for e in (2.0, 0.0, -3.0)])),
        ("hazy", hazy, ground(hazy, [np.array([0.4, 0.6, 0.7])])),
        ("mars_thin", mars.atmosphere, [camera_pick(rng, mars.camera, mars.atmosphere, n) + (mars.sun_direction,)]),
        ("earth_full", atmos.preset("earth_full"), ground(earth, [np.array([0.4, 0.6, 0.7])])),
        *issue_23_view_types(n, rng, ground),
    ]


def issue_23_view_types(n: int, rng, ground):
    """Issue 23's view types: hazy and thick from the ground, dusty Mars from its ground and from space."""
    found = issue_23_atmospheres()
    mars = found["mars_dusty"]
    mars_eye = np.array([0.0, 0.0, float(mars.planet_radius) + 0.002])
    mars_space = atmos.Camera([0.0, 0.0, 3.0 * float(mars.planet_radius)], [0.0, 0.0, 0.0], up=[0, 1, 0], fov_deg=45,
                              width=160, height=160)
    low_sun = sun_at(20.0, MORNING)
    return [
        ("hazy_g085", found["hazy_g085"], ground(found["hazy_g085"], [np.array([0.4, 0.6, 0.7]), low_sun])),
        ("mars_dusty", mars, [(np.tile(mars_eye, (n, 1)), ground_directions(rng, n), sun)
                              for sun in (np.array([0.4, 0.6, 0.7]), low_sun)]),
        ("mars_dusty_space", mars, [camera_pick(rng, mars_space, mars, n) + (np.array([1.0, 0.3, 0.5]),)]),
        ("thick", found["thick"], ground(found["thick"], [np.array([0.4, 0.6, 0.7])])),
    ]


def reference(atmosphere, origins, directions, sun, resolution, cache: dict) -> np.ndarray:
    """(N, orders + 1, 3) radiance by order, from the cache when the same job ran before."""
    key = hashlib.sha256(json.dumps([atmosphere.to_dict(), origins.tolist(), directions.tolist(),
                                     np.asarray(sun).tolist(), resolution]).encode()).hexdigest()[:24]
    if key not in cache:
        cache[key] = np.asarray(atmos.reference.radiance_by_order(atmosphere, origins, directions, sun,
                                                                  resolution=resolution))
    return cache[key]


def fast(atmosphere, origins, directions, sun, scattering, quadrature, view_steps, sun_steps, x64,
         view_table=False) -> np.ndarray:
    """``render_rays``; with ``view_table``, the orders ≥ 2 looked up in the view table of the
    rays' shared origin (what ``render`` does for images), else marched per ray."""
    with jax.enable_x64(x64):
        tables = None
        if view_table:
            medium = Medium.of(atmosphere)
            dtype = float_dtype()
            tables = origin_view_table(medium, atmosphere_tables(medium), jnp.asarray(origins[0], dtype),
                                       jnp.asarray(sun, dtype), view_steps)
        return np.asarray(atmos.render_rays(atmosphere, origins, directions, sun, scattering=scattering,
                                            quadrature=quadrature, view_steps=view_steps, sun_steps=sun_steps,
                                            tables=tables), np.float64)


def errors(radiance: np.ndarray, ref: np.ndarray) -> np.ndarray:
    floor = 1e-3 * ref.max()
    return np.abs(radiance - ref).max(axis=1) / np.maximum(ref.max(axis=1), floor)


def accuracy_table(n: int, seed: int, resolution, cache_path: str | None, only=None,
                   converged=CONVERGED) -> list[str]:
    cache = {}
    if cache_path and os.path.exists(cache_path):
        with np.load(cache_path) as stored:
            cache = {k: stored[k] for k in stored.files}
    rows = ["| view type | rays | multiple-scattering share (median) | single: median / p95 "
            f"| multiple, {converged[0]} {converged[1]}×{converged[2]} float64: median / p95 | the same, view table "
            "| multiple, midpoint 16×8 float32: median / p95 | the same, view table | reference s |",
            "|---|---|---|---|---|---|---|---|---|"]
    types = view_types(n, seed)
    types = types[:only] if only is None or isinstance(only, int) else [t for t in types if t[0] in only]
    for name, atmosphere, batches in types:
        refs, share, single, exact, exact_view, default, default_view = [], [], [], [], [], [], []
        start = time.perf_counter()
        for origins, directions, sun in batches:
            by_order = reference(atmosphere, origins, directions, sun, resolution, cache)
            total = by_order.sum(axis=1)
            refs.append(total)
            share.append(by_order[:, 2:].sum(axis=(1, 2)) / np.maximum(total.sum(axis=1), 1e-300))
            single.append(fast(atmosphere, origins, directions, sun, "single", *converged, True))
            exact.append(fast(atmosphere, origins, directions, sun, "multiple", *converged, True))
            exact_view.append(fast(atmosphere, origins, directions, sun, "multiple", *converged, True, True))
            default.append(fast(atmosphere, origins, directions, sun, "multiple", "midpoint", 16, 8, False))
            default_view.append(fast(atmosphere, origins, directions, sun, "multiple", "midpoint", 16, 8, False, True))
        seconds = time.perf_counter() - start
        ref = np.concatenate(refs)
        cells = [f"{np.median(np.concatenate(share)):.3f}"]
        for candidate in (single, exact, exact_view, default, default_view):
            err = errors(np.concatenate(candidate), ref)
            cells.append(f"{100 * np.median(err):.2f}% / {100 * np.percentile(err, 95):.2f}%")
        rows.append(f"| {name} | {len(ref)} | " + " | ".join(cells) + f" | {seconds:.0f} |")
        print(rows[-1], file=sys.stderr, flush=True)
    if cache_path:
        np.savez(cache_path, **cache)
    return rows


def view_table_cases(size: int):
    """[(case, atmosphere, camera, sun)]: every atmosphere of the accuracy table from the
    ground (mid-morning, at sunset, and 3° after it, all towards the sun's azimuth), from
    an all-sky fisheye, and from space."""
    found = {"earth": atmos.preset("earth"), "earth_full": atmos.preset("earth_full"), **issue_23_atmospheres()}
    cases = []
    for name, atmosphere in found.items():
        ground = example_scene("ground", width=size, height=size, atmosphere=atmosphere)
        R_p = float(atmosphere.planet_radius)
        eye = [0.0, 0.0, R_p + 2e-3 * R_p / 6360.0]
        sky = atmos.Camera(eye, [0.0, 0.0, 2 * R_p], up=[0, 1, 0], fov_deg=180.0, width=size, height=size,
                           projection="fisheye")
        space = example_scene("space", width=size, height=size, atmosphere=atmosphere)
        cases += [(f"{name} ground", atmosphere, ground.camera, ground.sun_direction),
                  (f"{name} sunset", atmosphere, ground.camera, np.array([0.0, 1.0, 0.02])),
                  (f"{name} twilight −3°", atmosphere, ground.camera, sun_at(-3.0, np.pi / 2)),
                  (f"{name} all-sky", atmosphere, sky, ground.sun_direction),
                  (f"{name} space", atmosphere, space.camera, space.sun_direction)]
    return cases


def view_table_error_table(size: int, limit: int | None = None) -> list[str]:
    """The view table's own error: images rendered with the orders ≥ 2 looked up in it
    against the same images with them marched per ray (midpoint 16×8, float32, every pixel
    that meets the atmosphere; error as the accuracy table's, against the marched total)."""
    rows = ["| case | pixels | median | p95 | p99 | max |", "|---|---|---|---|---|---|"]
    for name, atmosphere, camera, sun in view_table_cases(size)[:limit]:
        origins, directions = (np.asarray(a, np.float32).reshape(-1, 3) for a in atmos.camera_rays(camera))
        keep = np.flatnonzero(np.asarray(atmos.pixel_mask(camera)).reshape(-1) & np.asarray(
            rays_meet_sphere(origins, directions, float(atmosphere.atmosphere_radius))))
        # Padded to a power of two (repeating the last ray): one compiled program per size.
        padded = np.pad(keep, (0, ray_bucket(keep.size) - keep.size), mode="edge")
        origins, directions = origins[padded], directions[padded]
        march = fast(atmosphere, origins, directions, sun, "multiple", "midpoint", 16, 8, False)[:keep.size]
        looked_up = fast(atmosphere, origins, directions, sun, "multiple", "midpoint", 16, 8, False, True)[:keep.size]
        err = errors(looked_up, march)
        rows.append(f"| {name} | {len(err)} | " + " | ".join(f"{100 * v:.3f}%" for v in np.percentile(
            err, [50, 95, 99, 100])) + " |")
        print(rows[-1], file=sys.stderr, flush=True)
    return rows


def best_time(fn, repeat: int) -> float:
    jax.block_until_ready(fn())
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return min(times)


def cost_table(sizes, repeat: int, views=("ground", "space"), quadratures=atmos.QUADRATURES) -> list[str]:
    """Render times: single scattering; multiple with the atmosphere's tables kept from the
    render before (``tables_for``'s cache: a sequence of renders of one atmosphere); multiple
    with the tables built in every render (the first render of an atmosphere)."""
    earth = atmos.preset("earth")
    rows = ["| view | image | quadrature | single s | multiple s, tables kept | ratio | multiple s, tables built "
            "| ratio | tables s |", "|---|---|---|---|---|---|---|---|---|"]
    tables = best_time(lambda: atmosphere_tables(Medium.of(earth)), repeat)
    for view in views:
        for size in sizes:
            scene = example_scene(view, width=size, height=size)
            for quadrature in quadratures:
                def run(scattering, scene=scene, quadrature=quadrature, fresh=False):
                    if fresh:
                        clear_table_cache()
                    return atmos.render(earth, scene.camera, scene.sun_direction, quadrature=quadrature,
                                        scattering=scattering)

                single = best_time(lambda: run("single"), repeat)
                kept = best_time(lambda: run("multiple"), repeat)
                built = best_time(lambda: run("multiple", fresh=True), repeat)
                rows.append(f"| {view} | {size}² | {quadrature} 16×8 | {single:.3f} | {kept:.3f} | "
                            f"{kept / single:.2f}× | {built:.3f} | {built / single:.2f}× | {tables:.3f} |")
                print(rows[-1], file=sys.stderr, flush=True)
    return rows


def fit_table(size: tuple[int, int]) -> list[str]:
    """Fits of multiple-scattering renders (the five default parameters from a start 20–30%
    off), with either model: the relative error of each fitted parameter."""
    import fitting

    rows = ["| target | model | converged | steps | s | " + " | ".join(fitting.DEFAULT_FREE) + " |",
            "|---|---|---|---|---|" + "---|" * len(fitting.DEFAULT_FREE)]
    width, height = size
    views = {
        "earth_full, ground": (atmos.preset("earth_full"),
                               atmos.Camera(position=[0, 0, 6360.5], look_at=[0, 1, 6360.75], up=[0, 0, 1],
                                            width=width, height=height, fov_deg=80), [0.2, 0.6, 0.4]),
        "earth, space": (atmos.preset("earth"), example_scene("space", width=width, height=height).camera,
                         example_scene("space").sun_direction),
    }
    for name, (truth, camera, sun) in views.items():
        target = np.asarray(atmos.render(truth, camera, sun, scattering="multiple"))
        start = truth.replace(K_R=float(truth.K_R) * 1.3, K_M=float(truth.K_M) * 0.7, g=0.7, H_R=7.0, H_M=1.5)
        for model in ("multiple", "single"):
            result = fitting.fit(target, camera, sun, start, scattering=model, max_steps=100)
            errors = [float(getattr(result.atmosphere, k)) / float(getattr(truth, k)) - 1 for k in fitting.DEFAULT_FREE]
            rows.append(f"| {name} | {model} | {result.success} | {result.steps} | {result.seconds:.1f} | "
                        + " | ".join(f"{100 * e:+.3f}%" for e in errors) + " |")
            print(rows[-1], file=sys.stderr, flush=True)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rays", type=int, default=24, help="rays per sun direction and view type")
    parser.add_argument("--resolution", default="fine", help="the reference's resolution")
    parser.add_argument("--cache", help="an .npz of reference results to reuse and extend")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--sizes", default="128,256,512")
    parser.add_argument("--skip-accuracy", action="store_true")
    parser.add_argument("--skip-fits", action="store_true")
    parser.add_argument("--skip-view-table", action="store_true")
    parser.add_argument("--skip-cost", action="store_true")
    parser.add_argument("--view-table-size", type=int, default=128, help="the view table's images' side [px]")
    parser.add_argument("--fit-size", default="32x24", help="fit targets' width×height")
    parser.add_argument("--only", help="comma-separated view types (default: all)")
    parser.add_argument("--smoke", action="store_true", help="a tiny run to check the script (see above)")
    args = parser.parse_args(argv)
    only = None if not args.only else [name.strip() for name in args.only.split(",") if name.strip()]
    converged, cost_options = CONVERGED, {}
    if args.smoke:  # CI's check that the script runs: one view type, no fits
        args.rays, args.resolution, args.sizes, args.repeat, args.skip_fits = 4, SMOKE_RESOLUTION, "32", 1, True
        args.view_table_size = 16
        converged, cost_options = ("gauss", 16, 8), dict(views=("ground",), quadratures=("midpoint",))
    print(f"# multiple scattering: accuracy against atmos.reference and cost — {cpu_model()}, "
          f"{os.cpu_count()} CPUs, load {load_avg()}, atmos {git_revision()}, jax {jax.__version__}")
    if not args.skip_accuracy:
        resolution = "smoke (tests/test_reference.py's SMALL)" if args.smoke else repr(args.resolution)
        print(f"\nAccuracy (reference resolution {resolution}, error relative to the reference's total):\n")
        print("\n".join(accuracy_table(args.rays, args.seed, args.resolution, args.cache, 1 if args.smoke else only,
                                       converged)))
    if not args.skip_view_table:
        print(f"\nThe view table against the per-ray march ({args.view_table_size}² images, midpoint 16×8, "
              "float32):\n")
        print("\n".join(view_table_error_table(args.view_table_size, 1 if args.smoke else None)))
    if not args.skip_cost:
        print(f"\nCost (render, earth, float32, best of {args.repeat}):\n")
        print("\n".join(cost_table([int(s) for s in args.sizes.split(",")], args.repeat, **cost_options)))
    if not args.skip_fits:
        size = tuple(int(v) for v in args.fit_size.split("x"))
        print(f"\nFits of {size[0]}×{size[1]} multiple-scattering renders (float64, seconds include compilation):\n")
        print("\n".join(fit_table(size)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
