"""Fits of sky images that atmos did not render: the Preetham et al. (1999) reference skies.

The targets are ``data_synthetic/reference_images/`` (``data_synthetic/make_reference_images.py``):
an analytic daylight model fitted to other simulations (Preetham, Shirley & Smits 1999),
implemented independently in ``data_synthetic/preetham.py``, evaluated on the rays of atmos
cameras — ten 96×64 ground frames (turbidity 2/3/5, sun at 10°/30°/60°, toward and away from
the sun), a 180° all-sky fisheye and an equirectangular panorama, below-horizon pixels masked.
There is no true atmosphere to recover: what is measured is whether the fit converges, how
well the best atmos image explains the target, and where the parameters go.

Each image is fitted as a user would fit a photograph: ``fitting.fit`` from the ``earth``
preset, free K_R, K_M, g, H_M and the exposure (plus the white balance where ``fitting``
has it), gauss 16×8 quadrature, the image's mask, ``max_steps`` 50, with single and with
multiple scattering, the library's defaults for everything else (the exposure's start, the
parameter bounds, the mirrored-g restart). Printed per fit: converged, LM steps, wall
seconds of the ``fit`` call (the first fit of each ray bucket and scattering compiles: marked
``*``), the relative RMS residual over the unmasked pixels
``sqrt(mean((prediction − target)²) / mean(target²))`` and the fitted values; then per
scattering the convergence rate and the median residual.

    python benchmarks/fit_reference_images.py [--scattering single,multiple] [--max-steps 50]
        [--images NAME,...] [--smoke]

Measured on two shared CPU cores (load average 7–13 from other jobs): 28 min for the 24
fits (median warm fit 6.5 s single, 92 s multiple scattering; first fits 1.5–4.5 min, compiling);
``--smoke`` fits two images (a ground frame and the fisheye, re-evaluated from the model on
24×16 and 24×24 cameras: one ray bucket, one compile), single scattering, 3 steps: 55 s.
Timings are wall-clock and suffer from whatever else runs on the machine: the header prints
the load average.
"""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import json
import os
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np
import optimistix as optx
from _machine import cpu_model, git_revision, load_avg  # benchmarks/_machine.py

import atmos
import fitting
from atmos.internal import ray_bucket

DATA = Path(__file__).resolve().parents[1] / "data_synthetic"
REFERENCE = DATA / "reference_images"
PHYSICAL = ("K_R", "K_M", "g", "H_M")
QUADRATURE, VIEW_STEPS, SUN_STEPS = "gauss", 16, 8
# Both land in the 512-ray bucket (288 and 448 sky pixels), so the smoke run compiles once.
SMOKE_IMAGES = {"pinhole_T3_sun30_toward": (24, 16), "fisheye_T3_sun30_allsky": (24, 24)}


def _module(name: str):
    """A script of data_synthetic/ as a module (that folder is not a package; its scripts
    import each other as neighbours)."""
    if str(DATA) not in sys.path:
        sys.path.append(str(DATA))
    spec = importlib.util.spec_from_file_location(name, DATA / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def has_white_balance() -> bool:
    """Whether this ``fitting`` offers the per-channel white-balance nuisance."""
    return "white_balance" in getattr(fitting, "NUISANCES", ())


def exposure_is_automatic() -> bool:
    """Whether ``fitting.fit`` starts a free exposure at its own closed-form best scale."""
    return inspect.signature(fitting.fit).parameters["exposure"].default is None


def load(name: str, size: tuple[int, int] | None):
    """(target, mask, scene, model parameters): the committed files, or with ``size`` the
    model re-evaluated on the scene's camera resized to (width, height)."""
    scene = atmos.load_scene(REFERENCE / f"{name}.scene.json")
    info = json.loads((REFERENCE / f"{name}.preetham.json").read_text(encoding="utf-8"))
    if size is None:
        target, _ = atmos.read_image(REFERENCE / f"{name}.exr")
        mask, _ = atmos.read_image(REFERENCE / f"{name}.mask.png")
        return np.asarray(target[..., :3], np.float64), mask[..., 0] > 0.5, scene, info
    scene = scene.replace(camera=scene.camera.resized(*size))
    target, mask = _module("make_reference_images").render(scene.camera, scene.sun_direction, info["turbidity"])
    return target * info["scale"], mask, scene, info


def closed_form_exposure(target, mask, scene, scattering) -> float:
    """The scale s minimising Σ (s·model − target)² over the mask, for the start atmosphere
    (for a ``fitting`` that starts the exposure at 1)."""
    with jax.enable_x64(True):
        model = np.asarray(scene.render(quadrature=QUADRATURE, view_steps=VIEW_STEPS, sun_steps=SUN_STEPS,
                                        scattering=scattering), np.float64)
    return float(np.sum(model[mask] * target[mask]) / np.sum(model[mask] ** 2))


def relative_rms(result, target, mask) -> float:
    """sqrt(mean((prediction − target)²) / mean(target²)) over the unmasked pixels: from
    the result's prediction where ``fitting`` returns one, else from its loss
    (½ Σ r², unit weights, no priors)."""
    prediction = getattr(result, "prediction", None)
    if prediction is not None:
        squared = np.mean((np.asarray(prediction, np.float64)[mask] - target[mask]) ** 2)
    else:
        squared = 2.0 * result.loss / (3 * int(mask.sum()))
    return float(np.sqrt(squared / np.mean(target[mask] ** 2)))


def white_balance_ratios(result):
    """(R/G, B/G) of the fitted white balance, or ``None`` where it was not fitted."""
    if not any(label.startswith("white_balance") for label in result.labels):
        return None
    gains = np.ravel(np.asarray(result.white_balance, np.float64))
    return gains[0] / gains[1], gains[2] / gains[1]


def short_note(result) -> str:
    """Why a fit did not converge (first clause) and any bounds it ended at."""
    parts = result.message.split("; ")
    reason = ""
    if not result.success:
        reason = "max_steps reached" if "maximum number of steps" in parts[0] else parts[0].split(".")[0][:48]
    return "; ".join([*filter(None, [reason]), *(part for part in parts[1:] if "bound" in part)])


def fit_one(target, mask, scene, scattering, free, max_steps):
    kwargs = {}
    if not exposure_is_automatic():
        kwargs["exposure"] = closed_form_exposure(target, mask, scene, scattering)
    start = time.perf_counter()
    result = fitting.fit(target, scene.camera, scene.sun_direction, atmos.preset("earth"), free=free,
                         quadrature=QUADRATURE, view_steps=VIEW_STEPS, sun_steps=SUN_STEPS, scattering=scattering,
                         mask=mask, max_steps=max_steps, **kwargs)
    return result, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scattering", default="single,multiple", help="comma-separated: single, multiple")
    parser.add_argument("--max-steps", type=int, default=50, help="LM step limit per solve")
    parser.add_argument("--images", help="comma-separated image names (default: all in reference_images/)")
    parser.add_argument("--smoke", action="store_true",
                        help="two images on tiny cameras, single scattering, 3 steps")
    args = parser.parse_args()
    names = sorted(p.name[: -len(".preetham.json")] for p in REFERENCE.glob("*.preetham.json"))
    sizes: dict[str, tuple[int, int] | None] = dict.fromkeys(names)
    scatterings = [s.strip() for s in args.scattering.split(",") if s.strip()]
    if args.images:
        names = [n.strip() for n in args.images.split(",") if n.strip()]
    if args.smoke:
        sizes, names, scatterings, args.max_steps = dict(SMOKE_IMAGES), list(SMOKE_IMAGES), ["single"], 3
    free = (*PHYSICAL, "exposure", *(("white_balance",) if has_white_balance() else ()))

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"# atmos {atmos.__version__} fits of the Preetham reference images{' (--smoke)' if args.smoke else ''}, "
          f"git {git_revision()}")
    print(f"# machine: {cpu_model()}, nproc {cores}, load average {load_avg()} (1/5/15 min)")
    print(f"# jax {jax.__version__}, backend {jax.default_backend()} ({jax.devices()[0].device_kind}), "
          f"optimistix {optx.__version__}; float64; {QUADRATURE} {VIEW_STEPS}×{SUN_STEPS}, max_steps {args.max_steps}")
    print(f"# start: the earth preset; free: {', '.join(free)}; exposure start: "
          f"{'fitting.fit auto' if exposure_is_automatic() else 'closed-form best scale of the start render'}")
    print()
    header = (f"| {'image':<26} | {'T':>3} | {'sun':>4} | {'scattering':<8} | {'conv':<4} | {'steps':>5} | {'s':>7} "
              f"| {'rel RMS':>7} | {'K_R':>8} | {'K_M':>8} | {'g':>6} | {'H_M km':>7} | {'exposure':>8} | "
              f"{'wb R/G, B/G':>11} | note |")
    print(header)
    print("|" + "|".join("-" * len(cell) for cell in header.split("|")[1:-1]) + "|")
    summary: dict[str, list] = {s: [] for s in scatterings}
    compiled = set()
    t0 = time.perf_counter()
    for scattering in scatterings:
        for name in names:
            target, mask, scene, info = load(name, sizes.get(name))
            result, wall = fit_one(target, mask, scene, scattering, free, args.max_steps)
            bucket = (ray_bucket(int(mask.sum())), scattering)
            first = bucket not in compiled
            compiled.add(bucket)
            rms = relative_rms(result, target, mask)
            summary[scattering].append((result.success, rms, wall, result.steps, first))
            wb = white_balance_ratios(result)
            wb_text = "—" if wb is None else f"{wb[0]:.3f},{wb[1]:.3f}"
            values = {k: float(getattr(result.atmosphere, k)) for k in PHYSICAL}
            note = short_note(result)
            print(f"| {name:<26} | {info['turbidity']:>3g} | {info['sun_elevation_deg']:>3g}° | {scattering:<10} "
                  f"| {'yes' if result.success else 'no':<4} | {result.steps:>5} | {wall:>6.1f}{'*' if first else ' '} "
                  f"| {rms:>7.2%} | {values['K_R']:>8.2e} | {values['K_M']:>8.2e} | {values['g']:>+6.3f} "
                  f"| {values['H_M']:>7.3g} | {float(np.ravel(result.exposure)[0]):>8.3g} | {wb_text:>11} | {note} |",
                  flush=True)
    print()
    for scattering, rows in summary.items():
        if not rows:
            continue
        converged = sum(r[0] for r in rows)
        warm = [r[2] for r in rows if not r[4]]
        print(f"# {scattering}: converged {converged}/{len(rows)} ({converged / len(rows):.0%}), median rel RMS "
              f"{statistics.median(r[1] for r in rows):.2%} (min {min(r[1] for r in rows):.2%}, max "
              f"{max(r[1] for r in rows):.2%}), median steps {statistics.median(r[3] for r in rows):.0f}, "
              f"median s per fit {statistics.median(warm) if warm else float('nan'):.1f} (fits that did not compile)")
    print("# s: wall time of the fitting.fit call; * the first fit of its ray bucket and scattering (includes"
          " compilation)")
    print(f"# total {time.perf_counter() - t0:.0f} s; load average at the end {load_avg()}")


if __name__ == "__main__":
    main()
