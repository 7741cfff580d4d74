"""The multiple-scattering tables' settings (:class:`atmos.internal.TableSizes`) against the
brute-force reference, and what each costs to build: how ``DEFAULT_TABLE_SIZES`` was chosen.

For every configuration (``--configs``, ``;``-separated, each a comma-separated list of
``TableSizes`` fields as ``name=value``; ``multiple=32x32``) and every view type of
``benchmarks/multiple_scattering.py`` (``--only``), the relative error of
``render_rays(..., scattering="multiple", tables=scattering_tables(medium, sizes))`` against
:func:`atmos.reference.radiance_by_order` (median / p95, as that script measures it), with the
single scattering converged (gauss 64×32, float64) so that the error is the tables' own; and
the time to build the tables of ``earth_full`` (float32, jit, best of ``--repeat``), beside
that of a 256² ground render's single scattering (midpoint 16×8) for scale.

    python benchmarks/multiple_scattering_tables.py --rays 12 --resolution coarse --cache ms_reference.npz \\
        --configs "degree=2,orders=1,ground_directions=4,sky_directions=6,azimuths=4;orders=4" \\
        --only space,ground,hazy_g085,mars_dusty,thick
    python benchmarks/multiple_scattering_tables.py --smoke

``--by-order`` adds a table of each configuration's second order and orders ≥ 3, each
against the reference's (what located the previous defaults' errors on the dusty planet).

``--smoke``: two small configurations (8×8 texels, few directions, degree 2; one order and two),
the space view type's 4 rays against the small reference grid, a 32² render for scale.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import multiple_scattering as ms  # noqa: E402 (benchmarks/: the view types, the reference and the error)
from _machine import cpu_model, git_revision, load_avg  # noqa: E402

import atmos  # noqa: E402
from atmos import example_scene  # noqa: E402
from atmos._integrator._multiple import HigherOrders  # noqa: E402
from atmos.internal import DEFAULT_TABLE_SIZES, Medium, TableSizes, scattering_tables  # noqa: E402


def parse_config(text: str) -> TableSizes:
    """``"degree=4,orders=3,multiple=32x32,higher.texels=8x16"`` → the defaults with those
    fields replaced (``higher.<name>``: a field of the orders ≥ 3's :class:`HigherOrders`)."""
    fields, higher = {}, {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, value = item.split("=")
        target, key, known = (higher, name[len("higher."):], HigherOrders._fields) if name.startswith("higher.") \
            else (fields, name, TableSizes._fields)
        if key not in known or key == "higher":
            raise SystemExit(f"--configs: unknown field {name!r} (one of {', '.join(TableSizes._fields)} or "
                             f"higher.{{{', '.join(HigherOrders._fields)}}})")
        target[key] = tuple(int(v) for v in value.split("x")) if "x" in value else int(value)
    return DEFAULT_TABLE_SIZES._replace(**fields, higher=DEFAULT_TABLE_SIZES.higher._replace(**higher))


def label(sizes: TableSizes) -> str:
    text = (f"degree {sizes.degree}, orders {sizes.orders}, directions {sizes.ground_directions}+{sizes.sky_directions}"
            f"×{sizes.azimuths}, steps {sizes.steps}, texels {sizes.multiple[0]}×{sizes.multiple[1]}")
    if sizes.orders > 1:
        h = sizes.higher
        text += (f"; orders ≥ 3 at degree {sizes.of_higher_orders().degree}, directions {h.ground_directions}+"
                 f"{h.sky_directions}×{h.azimuths}, steps {h.steps}, texels {h.texels[0]}×{h.texels[1]}, "
                 "third order from the second " + ("resampled" if h.resampled_second else "itself"))
    return text


def build_seconds(sizes: TableSizes, repeat: int) -> float:
    medium = Medium.of(atmos.preset("earth_full"))
    build = jax.jit(lambda m: scattering_tables(m, sizes))
    return ms.best_time(lambda: build(medium), repeat)


def single_render_seconds(repeat: int, size: int = 256) -> float:
    scene = example_scene("ground", width=size, height=size)
    earth = atmos.preset("earth_full")
    return ms.best_time(lambda: atmos.render(earth, scene.camera, scene.sun_direction), repeat)


def accuracy(sizes: TableSizes, types, resolution, cache, converged) -> list[str]:
    cells = []
    for _, atmosphere, batches in types:
        refs, got = [], []
        with jax.enable_x64(True):
            medium = Medium.of(atmosphere)
            tables = jax.jit(lambda m: scattering_tables(m, sizes))(medium)
            for origins, directions, sun in batches:
                refs.append(ms.reference(atmosphere, origins, directions, sun, resolution, cache).sum(axis=1))
                got.append(np.asarray(atmos.render_rays(atmosphere, origins, directions, sun, scattering="multiple",
                                                        quadrature=converged[0], view_steps=converged[1],
                                                        sun_steps=converged[2], tables=tables), np.float64))
        err = ms.errors(np.concatenate(got), np.concatenate(refs))
        cells.append(f"{100 * np.median(err):.2f}% / {100 * np.percentile(err, 95):.2f}%")
    return cells


def by_order(sizes: TableSizes, types, resolution, cache, converged) -> list[str]:
    """Per view type, the second order and the orders ≥ 3 of these tables against the
    reference's (each rendered alone, ``scattering_tables(..., part=...)``, minus the single
    scattering): median / max over rays of the error of :func:`multiple_scattering.errors`
    with the part in place of the total, |ours − reference| / max(reference, 1e-3 × the view
    type's brightest total), its largest channel (the ground's share of each order is
    compared only where the albedo is 0)."""
    cells = []
    for _, atmosphere, batches in types:
        worst = {"second": [], "higher": []}
        with jax.enable_x64(True):
            medium = Medium.of(atmosphere)
            parts = {part: jax.jit(lambda m, part=part: scattering_tables(m, sizes, part))(medium) for part in worst}
            refs = [ms.reference(atmosphere, o, d, s, resolution, cache) for o, d, s in batches]
            floor = 1e-3 * max(ref.sum(axis=1).max() for ref in refs)
            for (origins, directions, sun), ref in zip(batches, refs):
                kw = dict(quadrature=converged[0], view_steps=converged[1], sun_steps=converged[2])
                single = np.asarray(atmos.render_rays(atmosphere, origins, directions, sun, **kw), np.float64)
                for part, table in parts.items():
                    ours = np.asarray(atmos.render_rays(atmosphere, origins, directions, sun, scattering="multiple",
                                                        tables=table, **kw), np.float64) - single
                    theirs = ref[:, 2] if part == "second" else ref[:, 3:].sum(axis=1)
                    worst[part].append((np.abs(ours - theirs) / np.maximum(theirs, floor)).max(axis=1))
        for part in worst:
            err = np.concatenate(worst[part])
            cells.append(f"{100 * np.median(err):.1f}% / {100 * err.max():.1f}%")
    return cells


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="degree=2,orders=1,ground_directions=4,sky_directions=6,azimuths=4;"
                                             "degree=2,orders=4;degree=4,orders=1;")
    parser.add_argument("--only", default="space,ground,hazy,hazy_g085,mars_dusty,mars_dusty_space,thick")
    parser.add_argument("--rays", type=int, default=12)
    parser.add_argument("--resolution", default="coarse")
    parser.add_argument("--cache", help="an .npz of reference results to reuse and extend (as multiple_scattering.py's)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--by-order", action="store_true",
                        help="also each configuration's second order and orders ≥ 3 against the reference's")
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args(argv)
    converged = ms.CONVERGED
    if args.smoke:
        small = "multiple=8x8,ground_directions=2,sky_directions=3,azimuths=3,steps=6,higher.texels=4x8"
        args.configs, args.only, args.rays, args.resolution, args.repeat = \
            f"degree=2,orders=1,{small};degree=2,orders=2,{small}", "space", 4, ms.SMOKE_RESOLUTION, 1
        args.by_order = True
        converged = ("gauss", 16, 8)
    configs = [parse_config(text) for text in args.configs.split(";")]
    names = [name.strip() for name in args.only.split(",") if name.strip()]
    types = [t for t in ms.view_types(args.rays, 0) if t[0] in names]
    cache = {}
    if args.cache and os.path.exists(args.cache):
        with np.load(args.cache) as stored:
            cache = {k: stored[k] for k in stored.files}
    print(f"# multiple-scattering tables: settings against atmos.reference ({'smoke' if args.smoke else args.resolution}"
          f", {args.rays} rays per sun) — {cpu_model()}, {os.cpu_count()} CPUs, load {load_avg()}, "
          f"atmos {git_revision()}, jax {jax.__version__}\n")
    size = 32 if args.smoke else 256
    print(f"A {size}² ground render's single scattering (earth_full, midpoint 16×8, float32): "
          f"{single_render_seconds(args.repeat, size):.3f} s\n")
    print("| tables | build s (earth_full, f32) | " + " | ".join(t[0] for t in types) + " |")
    print("|---|---|" + "---|" * len(types))
    for sizes in configs:
        seconds = build_seconds(sizes, args.repeat)
        cells = accuracy(sizes, types, args.resolution, cache, converged)
        print(f"| {label(sizes)}{' (default)' if sizes == DEFAULT_TABLE_SIZES else ''} | {seconds:.3f} | "
              + " | ".join(cells) + " |", flush=True)
    if args.by_order:
        print("\nOrder by order (the error of each part against the reference's, median / max over rays; second "
              "order, then orders ≥ 3):\n")
        print("| tables | " + " | ".join(f"{t[0]}: 2nd | {t[0]}: ≥ 3rd" for t in types) + " |")
        print("|---|" + "---|" * (2 * len(types)))
        for sizes in (c for c in configs if c.orders > 1):  # orders 1 has no separate orders ≥ 3
            print(f"| {label(sizes)} | " + " | ".join(by_order(sizes, types, args.resolution, cache, converged)) + " |",
                  flush=True)
    if args.cache:
        np.savez(args.cache, **cache)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
