"""Fits of sky images that atmos did not render: the Preetham et al. (1999) reference skies.

The targets are ``data_synthetic/reference_images/`` (``data_synthetic/make_reference_images.py``):
an analytic daylight model fitted to other simulations (Preetham, Shirley & Smits 1999),
implemented independently in ``data_synthetic/preetham.py``, evaluated on the rays of atmos
cameras — ten 96×64 ground frames (turbidity 2/3/5, sun at 10°/30°/60°, toward and away from
the sun), a 180° all-sky fisheye and an equirectangular panorama, below-horizon pixels masked.
There is no true atmosphere to recover: what is measured is whether the fit converges, how
well the best atmos image explains the target, and where the parameters go.

Every fit starts as a user would fit a photograph: from the ``earth`` preset, free K_R, K_M,
g, H_M and the exposure (plus the white balance where ``fitting`` has it), gauss 16×8
quadrature, the image's mask, ``max_steps`` 50, convergence tolerances ``rtol = atol =``
:data:`TOLERANCE` (1e-6: with a model that cannot match the image, Gauss–Newton converges only
linearly in the tail and the library's 1e-8 would crawl on to ``max_steps`` with the loss
unchanged to six digits), the library's defaults for everything else (the exposure's start,
the parameter bounds, the mirrored-g restart). Three variants:

``free``
    ``fitting.fit`` on each image alone, unit pixel weights, no priors.
``priors``
    The same with weak Gaussian priors of the kind a user would give for a real photograph,
    :data:`PRIORS`: H_M 1.2 ± 1.0 km (aerosol scale heights of a daytime boundary layer are
    0.5–2 km; the σ allows anything from a shallow haze to a 3 km layer, and rules out the
    60 km shell thickness where the free fits end) and g 0.75 ± 0.15 (the asymmetry of
    continental aerosol at 550 nm is 0.6–0.8; the σ keeps g forward-scattering, which the
    away-from-the-sun frames cannot decide alone). K_R and K_M get none: K_R absorbs the
    tristimulus-vs-spectral colour mismatch here and K_M spans decades with turbidity, so a
    Gaussian on either would be a strong, not a weak, statement. A prior only means something
    against a noise level of the pixels: the fit's ``weights`` are ``1/σ_pix²`` with
    σ_pix = :data:`PIXEL_NOISE` × the RMS sky radiance of the image (the 5–10 % residual
    floor of the free fits is model error, and that is what a prior competes with).
``joint``
    ``fitting.fit_many`` over the toward- and away-from-the-sun frames of the same turbidity
    and sun (5 pairs): one shared atmosphere, a per-image exposure and white balance, unit
    weights, no priors — the second view is the remedy for the single-view K_M–H_M and g
    degeneracies. Per pair: converged, steps, seconds; per image its relative RMS.

Printed per fit: converged, LM steps, wall seconds of the ``fit`` / ``fit_many`` call (the
first fit of each ray bucket, scattering and image count compiles: marked ``*``), the
relative RMS residual over the unmasked pixels ``sqrt(mean((prediction − target)²) /
mean(target²))`` and the fitted values; then per variant and scattering the convergence rate,
the median residual and how many fits end at a bound (``FitResult.at_bounds``; H_M also
counted within 1 km of its upper bound, the shell thickness).

    python benchmarks/fit_reference_images.py [--variant free,priors,joint] [--scattering single]
        [--max-steps 50] [--images NAME,...] [--pairs T3_sun30,...] [--pixel-noise 0.05] [--smoke]

``--pixel-noise`` sets the ``priors`` variant's σ_pix (a fraction of the RMS sky radiance):
against ~14 000 residuals of 5 % noise the priors above barely move a fit (the data count as
independent measurements, which model error is not); at 1 they hold H_M to 1–7 km.

Single scattering by default; ``--scattering multiple`` (or ``single,multiple``) opts in to
multiple scattering. Measured on two shared CPU cores (Intel Xeon, load average 2–6 from other
jobs), git 8184f72: the default run (12 free, 12 priors and 5 joint fits) 232 s, median warm
fit 4.7 s for one image and 9.0 s for a pair, first fits (compiling) 27–34 s; ``--variant
joint --scattering multiple`` 92–114 s per warm pair fit, 177 s for the first. ``--smoke`` runs
each variant once on tiny cameras re-evaluated from the model (free and priors on a 24×16
ground frame, one compile; joint on that frame and its away-from-the-sun twin, a second
compile), single scattering, 3 steps: 52 s under ``tests/test_benchmarks.py``. Timings are
wall-clock and suffer from whatever else runs on the machine: the header prints the load
average.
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
VARIANTS = ("free", "priors", "joint")
#: The ``priors`` variant's Gaussian priors {name: (mean, sigma)} [km for H_M] (see the module
#: docstring for why these and why only these).
PRIORS = {"H_M": (1.2, 1.0), "g": (0.75, 0.15)}
#: σ_pix of the ``priors`` variant as a fraction of the image's RMS sky radiance.
PIXEL_NOISE = 0.05
#: Smoke run: the single-image variants on one 24×16 frame, the joint one on it and its
#: away-from-the-sun twin (the same camera size, so the prediction render compiles once).
SMOKE_IMAGES = {"pinhole_T3_sun30_toward": (24, 16)}
SMOKE_PAIR = {"pinhole_T3_sun30_toward": (24, 16), "pinhole_T3_sun30_away": (24, 16)}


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


def relative_rms(prediction, target, mask) -> float:
    """sqrt(mean((prediction − target)²) / mean(target²)) over the unmasked pixels."""
    squared = np.mean((np.asarray(prediction, np.float64)[mask] - target[mask]) ** 2)
    return float(np.sqrt(squared / np.mean(target[mask] ** 2)))


def noise_weights(target, mask, pixel_noise: float = PIXEL_NOISE) -> np.ndarray:
    """(H, W) weights 1/σ_pix² on the mask (0 off it), σ_pix = ``pixel_noise`` × the RMS sky
    radiance of ``target``: the noise level the ``priors`` variant's priors compete with."""
    sigma = pixel_noise * float(np.sqrt(np.mean(target[mask] ** 2)))
    return np.where(mask, 1.0 / sigma**2, 0.0)


def white_balance_text(result, gains) -> str:
    """"R/G,B/G" of one image's fitted white balance, or "—" where it was not fitted."""
    if not any(label.startswith("white_balance") for label in result.labels):
        return "—"
    gains = np.ravel(np.asarray(gains, np.float64))
    return f"{gains[0] / gains[1]:.3f},{gains[2] / gains[1]:.3f}"


def short_note(result) -> str:
    """Why a fit did not converge (first clause) and any bounds it ended at (shared
    parameters only: a per-image nuisance at a bound is rare and named by its label)."""
    parts = result.message.split("; ")
    notes = []
    if not result.success:
        notes.append("max_steps reached" if "maximum number of steps" in parts[0] else parts[0].split(".")[0][:48])
    return "; ".join([*notes, *(part for part in parts[1:] if "bound" in part)])


def pairs_of(names) -> dict[str, tuple[str, str]]:
    """{"T3_sun30": (toward, away)}: the ground frames of one turbidity and sun in both
    directions, among ``names``."""
    pairs = {}
    for name in names:
        if name.startswith("pinhole_") and name.endswith("_toward"):
            key = name[len("pinhole_") : -len("_toward")]
            away = f"pinhole_{key}_away"
            if away in names:
                pairs[key] = (name, away)
    return pairs




#: Levenberg–Marquardt ``rtol`` and ``atol`` of every fit (see the module docstring).
TOLERANCE = 1e-6


def fit_one(target, mask, scene, scattering, free, max_steps, priors=None, pixel_noise=PIXEL_NOISE):
    """``fitting.fit`` of one image (with the ``priors`` variant's weights where ``priors``)
    and the wall seconds of the call."""
    kwargs = {}
    if not exposure_is_automatic():
        kwargs["exposure"] = closed_form_exposure(target, mask, scene, scattering)
    if priors:
        kwargs.update(priors=priors, weights=noise_weights(target, mask, pixel_noise))
    start = time.perf_counter()
    result = fitting.fit(target, scene.camera, scene.sun_direction, atmos.preset("earth"), free=free,
                         quadrature=QUADRATURE, view_steps=VIEW_STEPS, sun_steps=SUN_STEPS, scattering=scattering,
                         mask=mask, max_steps=max_steps, rtol=TOLERANCE, atol=TOLERANCE, **kwargs)
    return result, time.perf_counter() - start


def fit_pair(loaded, scattering, free, max_steps):
    """``fitting.fit_many`` of several (target, mask, scene, info) with one shared atmosphere
    and per-image nuisances (fit_many's default ``per_image``), and the wall seconds."""
    images = [fitting.FitImage(target, scene.camera, scene.sun_direction, mask) for target, mask, scene, _ in loaded]
    start = time.perf_counter()
    result = fitting.fit_many(images, atmos.preset("earth"), free=free, quadrature=QUADRATURE, view_steps=VIEW_STEPS,
                              sun_steps=SUN_STEPS, scattering=scattering, max_steps=max_steps,
                              rtol=TOLERANCE, atol=TOLERANCE)
    return result, time.perf_counter() - start


HEADER = (f"| {'image':<26} | {'T':>3} | {'sun':>4} | {'scattering':<8} | {'conv':<4} | {'steps':>5} | {'s':>7} "
          f"| {'rel RMS':>7} | {'K_R':>8} | {'K_M':>8} | {'g':>6} | {'H_M km':>7} | {'exposure':>8} | "
          f"{'wb R/G, B/G':>11} | note |")


def print_header(title: str) -> None:
    print(f"## {title}")
    print()
    print(HEADER)
    print("|" + "|".join("-" * len(cell) for cell in HEADER.split("|")[1:-1]) + "|")


def print_row(name, info, scattering, result, wall, first, rms, exposure, wb_text, shared_mark="") -> None:
    values = {k: float(getattr(result.atmosphere, k)) for k in PHYSICAL}
    print(f"| {name:<26} | {info['turbidity']:>3g} | {info['sun_elevation_deg']:>3g}° | {scattering:<10} "
          f"| {'yes' if result.success else 'no':<4} | {result.steps:>5} | {wall:>6.1f}{'*' if first else ' '} "
          f"| {rms:>7.2%} | {values['K_R']:>8.2e} | {values['K_M']:>8.2e} | {values['g']:>+6.3f} "
          f"| {values['H_M']:>7.3g} | {float(exposure):>8.3g} | {wb_text:>11} | {shared_mark}{short_note(result)} |",
          flush=True)


def summary_line(variant, scattering, fits, unit="fits") -> str:
    """One line per variant and scattering: fits is a list of (result, wall, first, [rel RMS])."""
    converged = sum(result.success for result, *_ in fits)
    rms = [r for *_, per_image in fits for r in per_image]
    warm = [wall for _, wall, first, _ in fits if not first]
    bounded = sum(bool(result.at_bounds) for result, *_ in fits)
    by_label = {}
    for result, *_ in fits:
        for label in result.at_bounds:
            by_label[label] = by_label.get(label, 0) + 1
    shell = float(atmos.preset("earth").atmosphere_radius - atmos.preset("earth").planet_radius)
    high_h = sum(float(result.atmosphere.H_M) >= shell - 1.0 for result, *_ in fits)
    labels = ", ".join(f"{label} {count}" for label, count in sorted(by_label.items())) or "none"
    n = len(fits)
    return (f"# {variant}, {scattering}: converged {converged}/{n} {unit} ({converged / n:.0%}), median rel RMS "
            f"{statistics.median(rms):.2%} (min {min(rms):.2%}, max {max(rms):.2%}; {len(rms)} images), median steps "
            f"{statistics.median(result.steps for result, *_ in fits):.0f}, median s per fit "
            f"{statistics.median(warm) if warm else float('nan'):.1f} (fits that did not compile); at a bound: "
            f"{bounded}/{n} ({labels}); H_M within 1 km of {shell:g} km: {high_h}/{n}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", action="append",
                        help="comma-separated, may repeat: free, priors, joint (default: all three)")
    parser.add_argument("--scattering", default="single", help="comma-separated: single, multiple")
    parser.add_argument("--max-steps", type=int, default=50, help="LM step limit per solve")
    parser.add_argument("--images", help="comma-separated image names for free/priors "
                        "(default: all in reference_images/)")
    parser.add_argument("--pairs", help="comma-separated pairs for joint, e.g. T3_sun30 (default: all five)")
    parser.add_argument("--pixel-noise", type=float, default=PIXEL_NOISE,
                        help="priors variant: σ_pix as a fraction of the RMS sky radiance (larger: stronger priors)")
    parser.add_argument("--smoke", action="store_true",
                        help="tiny cameras (one frame; one pair for joint), single scattering, 3 steps")
    args = parser.parse_args(argv)
    variants = [v.strip() for arg in (args.variant or [",".join(VARIANTS)]) for v in arg.split(",") if v.strip()]
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        parser.error(f"--variant: unknown {', '.join(unknown)} (choose from {', '.join(VARIANTS)})")
    all_names = sorted(p.name[: -len(".preetham.json")] for p in REFERENCE.glob("*.preetham.json"))
    sizes: dict[str, tuple[int, int] | None] = dict.fromkeys(all_names)
    scatterings = [s.strip() for s in args.scattering.split(",") if s.strip()]
    names = [n.strip() for n in args.images.split(",") if n.strip()] if args.images else all_names
    pairs = pairs_of(all_names)
    if args.pairs:
        wanted = [p.strip() for p in args.pairs.split(",") if p.strip()]
        missing = [p for p in wanted if p not in pairs]
        if missing:
            parser.error(f"--pairs: no toward/away frames for {', '.join(missing)} (have {', '.join(pairs)})")
        pairs = {p: pairs[p] for p in wanted}
    pair_sizes = sizes
    if args.smoke:
        sizes, names, scatterings, args.max_steps = dict(SMOKE_IMAGES), list(SMOKE_IMAGES), ["single"], 3
        pair_sizes, pairs = dict(SMOKE_PAIR), {"T3_sun30": tuple(SMOKE_PAIR)}
    free = (*PHYSICAL, "exposure", *(("white_balance",) if has_white_balance() else ()))

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"# atmos {atmos.__version__} fits of the Preetham reference images{' (--smoke)' if args.smoke else ''}, "
          f"git {git_revision()}")
    print(f"# machine: {cpu_model()}, nproc {cores}, load average {load_avg()} (1/5/15 min)")
    print(f"# jax {jax.__version__}, backend {jax.default_backend()} ({jax.devices()[0].device_kind}), "
          f"optimistix {optx.__version__}; float64; {QUADRATURE} {VIEW_STEPS}×{SUN_STEPS}, max_steps {args.max_steps}, "
          f"rtol = atol = {TOLERANCE:g}")
    print(f"# start: the earth preset; free: {', '.join(free)}; exposure start: "
          f"{'fitting.fit auto' if exposure_is_automatic() else 'closed-form best scale of the start render'}")
    print(f"# variants: {', '.join(variants)}; priors: "
          + ", ".join(f"{k} {m:g} ± {s:g}" for k, (m, s) in PRIORS.items())
          + f" with weights 1/σ_pix², σ_pix = {args.pixel_noise:g} × RMS sky radiance")
    print()
    compiled = set()
    summaries = []
    t0 = time.perf_counter()
    for variant in variants:
        for scattering in scatterings:
            fits = []
            if variant in ("free", "priors"):
                print_header(f"{variant}, {scattering} scattering: fitting.fit per image")
                for name in names:
                    target, mask, scene, info = load(name, sizes.get(name))
                    priors = PRIORS if variant == "priors" else None
                    result, wall = fit_one(target, mask, scene, scattering, free, args.max_steps, priors, args.pixel_noise)
                    # free and priors share a compiled solver (weights and priors are data).
                    key = (1, ray_bucket(int(mask.sum())), scattering)
                    first = key not in compiled
                    compiled.add(key)
                    rms = relative_rms(result.prediction, target, mask)
                    fits.append((result, wall, first, [rms]))
                    print_row(name, info, scattering, result, wall, first, rms, result.exposure,
                              white_balance_text(result, result.white_balance))
                summaries.append(summary_line(variant, scattering, fits))
            else:
                print_header(f"joint, {scattering} scattering: fitting.fit_many per toward/away pair "
                             "(one atmosphere; conv, steps, s and the atmosphere are the pair's)")
                for images in pairs.values():
                    loaded = [load(name, pair_sizes.get(name)) for name in images]
                    result, wall = fit_pair(loaded, scattering, free, args.max_steps)
                    key = (len(loaded), ray_bucket(sum(int(mask.sum()) for _, mask, _, _ in loaded)), scattering)
                    first = key not in compiled
                    compiled.add(key)
                    rms = [relative_rms(p, target, mask) for p, (target, mask, _, _) in zip(result.prediction, loaded)]
                    fits.append((result, wall, first, rms))
                    for k, (name, (_, _, _, info)) in enumerate(zip(images, loaded)):
                        print_row(name, info, scattering, result, wall, first, rms[k], result.exposure[k],
                                  white_balance_text(result, result.white_balance[k]), "" if k == 0 else "″ ")
                summaries.append(summary_line(variant, scattering, fits, unit="pairs"))
            print()
    for line in summaries:
        print(line)
    print("# s: wall time of the fitting.fit / fit_many call; * the first fit of its ray bucket, image count and "
          "scattering (includes compilation); ″ the pair's second image (same fit)")
    print(f"# total {time.perf_counter() - t0:.0f} s; load average at the end {load_avg()}")


if __name__ == "__main__":
    main()
