"""``atmos fit``: fit a target image from the command line."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import atmos
from atmos import InputError

EXIT_NOT_CONVERGED = 1


def add_fit_command(commands) -> None:
    """Register ``atmos fit`` on the CLI's subparsers."""
    p = commands.add_parser("fit", help="fit atmosphere parameters to a target image (Levenberg–Marquardt)")
    p.add_argument("target", help="target image: EXR/HDR (linear) or PNG/JPEG/TIFF (sRGB, decoded to linear)")
    p.add_argument("--scene", help="scene JSON giving camera, sun and the starting atmosphere (default: the target EXR's own scene)")
    p.add_argument("--initial", help="starting atmosphere: a preset name or a parameter file (overrides the scene's)")
    p.add_argument("--free", default="K_R,K_M,g,H_R,H_M", help="comma-separated parameters to fit; 'exposure' adds a free image scale")
    p.add_argument("-o", "--output", required=True, help="FITTED.json: fitted atmosphere, uncertainties, convergence")
    p.add_argument("--report", help="folder for report.png (target | fit | residual | loss | table) and report.json (ΔE2000)")
    p.add_argument("--mask", help="mask image: pixels with value > 0.5 in the first channel are fitted")
    p.add_argument("--view-steps", type=int, help="model quadrature on view rays (default: the scene's)")
    p.add_argument("--sun-steps", type=int, help="model quadrature on sun rays (default: the scene's)")
    p.add_argument("--quadrature", help=f"model quadrature: {' or '.join(atmos.QUADRATURES)} (default: the scene's)")
    p.add_argument("--max-steps", type=int, default=100, help="Levenberg–Marquardt iteration limit (default 100)")
    p.add_argument("--exposure", type=float, default=1.0, help="display exposure for the report and for PNG targets (default 1)")
    p.add_argument("--quiet", action="store_true", help="no per-iteration progress lines")
    p.set_defaults(run=cmd_fit)


def _load_inputs(args):
    from atmos import load_atmosphere, preset
    from atmos._image import read_image
    from atmos._scene import load_scene

    target, header_scene = read_image(args.target, "target")
    if target.shape[2] < 3:
        raise InputError("target", f"must have 3 colour channels, got {target.shape[2]}")
    target = target[..., :3]
    integer_format = Path(args.target).suffix.lower() not in (".exr", ".hdr")
    keep = np.ones(target.shape[:2], bool)
    if integer_format:
        # Saturated 8-bit pixels only bound the radiance from below: leave them out.
        keep &= np.all(target < 1.0, axis=-1)
        target = target / args.exposure
    if args.scene is not None:
        scene = load_scene(args.scene)
    elif header_scene is not None:
        scene = header_scene
    else:
        raise InputError("--scene", "is required: the target carries no atmos scene in its header")
    if args.initial is not None:
        initial = preset(args.initial) if not args.initial.endswith(".json") else load_atmosphere(args.initial)
        scene = scene.replace(atmosphere=initial)
    if args.mask is not None:
        mask, _ = read_image(args.mask, "--mask")
        if mask.shape[:2] != target.shape[:2]:
            raise InputError("--mask", f"must be {target.shape[1]}×{target.shape[0]} like the target, got {mask.shape[1]}×{mask.shape[0]}")
        keep &= mask[..., 0] > 0.5
    return target, scene, keep


def cmd_fit(args) -> int:
    import fitting
    from atmos._files import check_output_path

    output = check_output_path(args.output, "--output")
    if args.report is not None and Path(args.report).exists() and not Path(args.report).is_dir():
        raise InputError("--report", f"{args.report} exists and is not a folder")
    target, scene, keep = _load_inputs(args)
    view_steps = args.view_steps if args.view_steps is not None else scene.view_steps
    sun_steps = args.sun_steps if args.sun_steps is not None else scene.sun_steps
    quadrature = args.quadrature if args.quadrature is not None else scene.quadrature
    free = fitting.FreeParameters(args.free)

    def progress(step):
        if not args.quiet:
            print(f"step {step.step:3d}  loss {step.loss:.6e}  {'accepted' if step.accepted else 'rejected'}", file=sys.stderr, flush=True)

    result = fitting.fit(
        target, scene.camera, scene.sun_direction, scene.atmosphere, free=free, view_steps=view_steps,
        sun_steps=sun_steps, quadrature=quadrature, mask=keep, max_steps=args.max_steps, progress=progress,
    )
    result.to_json(output)
    print(result.table())
    if args.report is not None:
        from fitting._report import write_report

        fit_scene = scene.replace(view_steps=view_steps, sun_steps=sun_steps, quadrature=quadrature)
        summary = write_report(args.report, result, fit_scene, target, exposure=args.exposure, mask=keep)
        de = summary["delta_e_2000"]
        print(f"report: {Path(args.report) / 'report.png'} (ΔE2000 mean {de['mean']:.3g}, p95 {de['p95']:.3g})")
    if not result.success:
        print(f"atmos fit: did not converge after {result.steps} steps: {result.message}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    print(f"wrote {output} (converged in {result.steps} steps, {result.seconds:.2f} s)")
    return 0
