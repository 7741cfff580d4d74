"""Forward rendering speed of ``atmos.render``: the earth preset seen from space.

The scene is the reference framing: a 1920×1080 camera at (0, 0, 21 896) km looking at
the planet's centre, up (0, 1, 0), 45° vertical field of view (the atmosphere's disc is
about 800 px across, so about a quarter of the pixels meet the atmosphere), sun from
(1, 0.3, 0.5). For each (quadrature, view × sun steps) of ``STEPS`` it reports

* the first call, compilation included (in this process; the first row also pays for
  JAX's start-up), then the median and minimum of ``--repeats`` warm calls, each ended by
  ``block_until_ready``;
* throughput in million rays per second, over all pixels and over the rays that meet the
  atmosphere (the only ones ``render`` integrates), and the process CPU time per wall second
  (how many cores the warm calls kept busy);
* where the time goes: one ``atmos.render_rays`` call on exactly the rays that meet the
  atmosphere, against the whole ``render`` (whose extra work is making the camera rays,
  the hit test, 16 384-ray tiles padded to full size, and copies to and from the host).

    python benchmarks/render_speed.py [--width 1920 --height 1080 --repeats 5] [--smoke]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import jax
import numpy as np
from _machine import cpu_model  # benchmarks/_machine.py

import atmos
from atmos.internal import DEFAULT_TILE_SIZE

STEPS = (("midpoint", 16, 8), ("midpoint", 32, 16), ("gauss", 10, 5), ("gauss", 16, 8))
#: ``--smoke``: one row per quadrature (each row compiles three programs).
SMOKE_STEPS = (("midpoint", 16, 8), ("gauss", 10, 5))


def timed(fn):
    """(wall seconds, CPU seconds) of one call of ``fn``, waiting for its result."""
    wall, cpu = time.perf_counter(), time.process_time()
    jax.block_until_ready(fn())
    return time.perf_counter() - wall, time.process_time() - cpu


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1920)
    parser.add_argument("--height", type=int, default=1080)
    parser.add_argument("--repeats", type=int, default=5, help="warm calls per measurement (>= 1)")
    parser.add_argument("--smoke", action="store_true",
                        help="a tiny run (192×108, 2 repeats, one step count per quadrature) to check the script")
    args = parser.parse_args(argv)
    steps_rows = STEPS
    if args.smoke:
        args.width, args.height, args.repeats = 192, 108, 2
        steps_rows = SMOKE_STEPS

    atmosphere = atmos.preset("earth")
    # The reference report's framing (disc ~800 px across at 1080p): atmos.example_scene("space").
    scene = atmos.example_scene("space", width=args.width, height=args.height, atmosphere=atmosphere)
    camera = scene.camera
    sun = scene.sun_direction

    # The rays that meet the atmosphere (closest approach below its radius, ahead of the camera).
    origins, directions = (np.asarray(a).reshape(-1, 3) for a in atmos.camera_rays(camera))
    o, d = origins.astype(np.float64), directions.astype(np.float64)
    b = np.einsum("ij,ij->i", o, d)
    hit = (b < 0) & (np.einsum("ij,ij->i", o, o) - b * b < float(atmosphere.atmosphere_radius) ** 2)
    hit_origins, hit_directions = jax.device_put(origins[hit]), jax.device_put(directions[hit])
    n_all, n_hit = origins.shape[0], int(hit.sum())
    # The same rays in render's tiles: DEFAULT_TILE_SIZE each, the last padded to full size.
    tiles = -(-n_hit // DEFAULT_TILE_SIZE)
    index = np.pad(np.flatnonzero(hit), (0, tiles * DEFAULT_TILE_SIZE - n_hit), mode="edge")
    tiled = [(jax.device_put(origins[i]), jax.device_put(directions[i])) for i in np.split(index, tiles)]

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"# atmos {atmos.__version__} render speed — {cpu_model()}")
    print(f"# nproc {cores}, python {platform.python_version()}, jax {jax.__version__}, "
          f"backend {jax.default_backend()} ({len(jax.devices())} × {jax.devices()[0].device_kind}: render deals "
          f"its tiles out to all of them), float32, load average at start {os.getloadavg()[0]:.2f}")
    print(f"# {args.width}×{args.height} space view = {n_all:,} rays, {n_hit:,} meet the atmosphere "
          f"({100 * n_hit / n_all:.1f}%, disc ≈ {2 * np.sqrt(n_hit / np.pi):.0f} px across); "
          f"{args.repeats} warm calls each")

    t_rays = statistics.median(timed(lambda: atmos.camera_rays(camera)[1].block_until_ready())[0] for _ in range(3))
    print(f"# render integrates {tiles} tiles × {DEFAULT_TILE_SIZE} = {tiles * DEFAULT_TILE_SIZE:,} rays "
          f"({tiles * DEFAULT_TILE_SIZE / n_hit:.2f}× the hitting rays); camera_rays alone: {1e3 * t_rays:.1f} ms")
    print()
    header = ("quadrature", "steps", "first call s", "median s", "min s", "Mrays/s all", "Mrays/s hit", "CPU/wall",
              "render_rays(hit) s", "tiled s", "share")
    print("| " + " | ".join(header) + " |")
    print("|:---|" + "|".join("---:" for _ in header[1:]) + "|")
    for quadrature, view_steps, sun_steps in steps_rows:
        steps = dict(view_steps=view_steps, sun_steps=sun_steps, quadrature=quadrature)

        def full(steps=steps):
            return atmos.render(atmosphere, camera, sun, **steps)

        def rays_only(steps=steps):
            return atmos.render_rays(atmosphere, hit_origins, hit_directions, sun, **steps)

        def rays_tiled(steps=steps):
            return [atmos.render_rays(atmosphere, o, d, sun, **steps) for o, d in tiled]

        first, _ = timed(full)
        warm = [timed(full) for _ in range(args.repeats)]
        walls = [w for w, _ in warm]
        median = statistics.median(walls)
        cpu_per_wall = sum(c for _, c in warm) / sum(walls)
        timed(rays_only)  # compile for this ray count
        rays_median = statistics.median(timed(rays_only)[0] for _ in range(args.repeats))
        timed(rays_tiled)
        tiled_median = statistics.median(timed(rays_tiled)[0] for _ in range(args.repeats))
        row = (quadrature, f"{view_steps}×{sun_steps}", f"{first:.2f}", f"{median:.3f}", f"{min(walls):.3f}",
               f"{n_all / median / 1e6:.2f}", f"{n_hit / median / 1e6:.2f}", f"{cpu_per_wall:.2f}",
               f"{rays_median:.3f}", f"{tiled_median:.3f}", f"{100 * tiled_median / median:.0f}%")
        print("| " + " | ".join(row) + " |")
    print()
    print("# render_rays(hit): one call on exactly the hitting rays, arrays already on the device;")
    print(f"# tiled: the same rays as render feeds them, {DEFAULT_TILE_SIZE}-ray tiles, the last padded, all on one device;")
    print("# share = tiled / median render: above 100% where render's spreading over the devices gains more than")
    print("# its own overhead (rays, hit test, copies) costs.")


if __name__ == "__main__":
    main()
