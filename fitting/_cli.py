"""``atmos fit``: fit a target image from the command line."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import atmos
from atmos import InputError

EXIT_NOT_CONVERGED = 1


MAX_FIT_STEPS = 10_000


def _step_budget(text: str) -> int:
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if not 1 <= value <= MAX_FIT_STEPS:
        raise argparse.ArgumentTypeError(f"must be between 1 and {MAX_FIT_STEPS}, got {value}")
    return value


def fit_limits() -> list[tuple[str, str, str]]:
    """The limits of ``atmos fit``, as rows like :func:`atmos._resources.limits`'s."""
    from ._fit import FIT_BYTES_PER_RAY

    return [
        ("memory of a fit", f"{FIT_BYTES_PER_RAY} bytes per fitted pixel (padded to a power of two) ≤ `MemAvailable`",
         "the fit's peak memory per modelled ray, float64 (`benchmarks/cost.py`); refused naming `target`"),
        ("fit target and mask", "the size of the scene's camera", "compared from the image headers before any pixel is decoded"),
        ("`atmos fit --max-steps`", f"1 to {MAX_FIT_STEPS}", "a fit converges in tens of steps"),
    ]


def add_fit_command(commands) -> None:
    """Register ``atmos fit`` on the CLI's subparsers."""
    from atmos.internal import positive_float

    p = commands.add_parser("fit", help="fit atmosphere parameters to a target image (Levenberg–Marquardt)")
    p.add_argument("target", help="target image: EXR/HDR (linear) or PNG/JPEG/TIFF (sRGB, decoded to linear)")
    p.add_argument("--scene", help="scene JSON giving camera, sun and the starting atmosphere (default: the target EXR's own scene)")
    p.add_argument("--initial", help="starting atmosphere: a parameter file (an existing file, or any name ending in .json) or a preset name (overrides the scene's)")
    p.add_argument("--free", default="K_R,K_M,g,H_R,H_M", help="comma-separated parameters to fit; 'exposure' adds a free image scale")
    p.add_argument("-o", "--output", required=True, help="FITTED.json: fitted atmosphere, uncertainties, convergence")
    p.add_argument("--report", help="folder for report.png (target | fit | residual | loss | table) and report.json (ΔE2000)")
    p.add_argument("--mask", help="mask image: pixels with value > 0.5 in the first channel are fitted")
    p.add_argument("--view-steps", type=int, help="model quadrature on view rays (default: the scene's)")
    p.add_argument("--sun-steps", type=int, help="model quadrature on sun rays (default: the scene's)")
    p.add_argument("--quadrature", help=f"model quadrature: {' or '.join(atmos.QUADRATURES)} (default: the scene's)")
    p.add_argument("--scattering", help=f"model scattering: {' or '.join(atmos.SCATTERINGS)} (default: the scene's)")
    p.add_argument("--max-steps", type=_step_budget, default=100, help=f"Levenberg–Marquardt iteration limit, 1 to {MAX_FIT_STEPS} (default 100)")
    p.add_argument("--exposure", type=positive_float, default=1.0, help="display exposure for the report and for PNG targets (default 1)")
    p.add_argument("--quiet", action="store_true", help="no per-iteration progress lines")
    p.set_defaults(run=cmd_fit)


def _initial_atmosphere(name: str):
    """``--initial``: a parameter file if it exists or is named like one, else a preset."""
    if Path(name).is_file() or Path(name).suffix.lower() == ".json":
        return atmos.load_atmosphere(name)
    return atmos.preset(name)


def _load_inputs(args):
    """Target, scene and the mask of fitted pixels. Every image's header is read and checked
    against the scene's camera before any pixels are decoded."""
    from atmos import read_image
    from atmos.internal import read_image_header

    header = read_image_header(args.target, "target")
    if args.scene is not None:
        scene = atmos.load_scene(args.scene)
    elif header.scene is not None:
        scene = header.scene
    else:
        raise InputError("--scene", "is required: the target carries no atmos scene in its header")
    if args.initial is not None:
        scene = scene.replace(atmosphere=_initial_atmosphere(args.initial))
    camera = scene.camera

    def check_size(field, image):
        if (image.width, image.height) != (camera.width, camera.height):
            raise InputError(field, f"must be {camera.width}×{camera.height} like the scene's camera, got {image.width}×{image.height}")

    check_size("target", header)
    if args.mask is not None:
        check_size("--mask", read_image_header(args.mask, "--mask"))
    if header.channels < 3:
        raise InputError("target", f"must have 3 colour channels, got {header.channels}")
    target, _ = read_image(args.target, "target")
    target = target[..., :3]
    keep = np.ones(target.shape[:2], bool)
    if header.integer:
        # Saturated 8-bit pixels only bound the radiance from below: leave them out.
        keep &= np.all(target < 1.0, axis=-1)
        target = target / args.exposure
    if args.mask is not None:
        mask, _ = read_image(args.mask, "--mask")
        keep &= mask[..., 0] > 0.5
    return target, scene, keep


def cmd_fit(args) -> int:
    import fitting
    from atmos.internal import check_output_folder, check_output_path

    # Every output is checked before any work, so that nothing is written when one is bad.
    output = check_output_path(args.output, "--output")
    if args.report is not None:
        check_output_folder(args.report, "--report")
    target, scene, keep = _load_inputs(args)
    view_steps = args.view_steps if args.view_steps is not None else scene.view_steps
    sun_steps = args.sun_steps if args.sun_steps is not None else scene.sun_steps
    quadrature = args.quadrature if args.quadrature is not None else scene.quadrature
    scattering = args.scattering if args.scattering is not None else scene.scattering
    free = fitting.FreeParameters(args.free)

    def progress(step):
        if not args.quiet:
            print(f"step {step.step:3d}  loss {step.loss:.6e}  {'accepted' if step.accepted else 'rejected'}", file=sys.stderr, flush=True)

    result = fitting.fit(
        target, scene.camera, scene.sun_direction, scene.atmosphere, free=free, view_steps=view_steps,
        sun_steps=sun_steps, quadrature=quadrature, scattering=scattering, mask=keep, max_steps=args.max_steps, progress=progress,
    )
    result.to_json(output, field="--output")
    print(result.table())
    if args.report is not None:
        from fitting._report import write_report

        fit_scene = scene.replace(view_steps=view_steps, sun_steps=sun_steps, quadrature=quadrature, scattering=scattering)
        summary = write_report(args.report, result, fit_scene, target, exposure=args.exposure, mask=keep)
        de = summary["delta_e_2000"]
        print(f"report: {Path(args.report) / 'report.png'} (ΔE2000 mean {de['mean']:.3g}, p95 {de['p95']:.3g})")
    if not result.success:
        print(f"atmos fit: did not converge after {result.steps} steps: {result.message}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    print(f"wrote {output} (converged in {result.steps} steps, {result.seconds:.2f} s)")
    return 0
