"""``atmos fit``: fit a target image, or a measured sky scan, from the command line.

A target named ``*.csv`` is a sky scan (:func:`atmos.read_sky_scan`, the JSON beside it):
its rays and its sun replace a scene's camera and sun, and the fit starts from ``--initial``
or else the ``earth_full`` preset with the sun's spectral irradiance as ``sun_intensity``
(the scan's radiance is absolute), at ``--wavelengths`` (default: the start's).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import atmos
from atmos import InputError

from ._status_line import write_line

EXIT_NOT_CONVERGED = 1


MAX_FIT_STEPS = 10_000

#: The preset a sky scan's fit starts from without ``--initial``.
SCAN_START = "earth_full"
#: The bands a sky scan is fitted at without ``--wavelengths`` or ``--initial`` [µm]: 440 to
#: 680 nm by 40 (seven bands see the aerosol's spectral slope that three miss).
SCAN_WAVELENGTHS = tuple(round(0.44 + 0.04 * k, 2) for k in range(7))


def _step_budget(text: str) -> int:
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if not 1 <= value <= MAX_FIT_STEPS:
        raise argparse.ArgumentTypeError(f"must be between 1 and {MAX_FIT_STEPS}, got {value}")
    return value


def add_fit_command(commands) -> None:
    """Register ``atmos fit`` on the CLI's subparsers."""
    p = commands.add_parser("fit", help="fit atmosphere parameters to a target image (Levenberg–Marquardt)")
    p.add_argument("target", nargs="+", help="target image(s): EXR/HDR (linear) or PNG/JPEG/TIFF (sRGB, decoded to linear); "
                   "or measured sky scans (.csv, with their .json: rays, radiance and sun); "
                   "several are fitted jointly: one atmosphere, each image its own exposure and white balance")
    add_fit_options(p)
    p.add_argument("--wavelengths", help="sky scans: the channels [µm], comma-separated, e.g. 0.44,0.55,0.68 (the scan's "
                   "nearest columns; default: the starting atmosphere's wavelengths)")
    p.add_argument("--align-rings", action="store_true", help="sky scans: turn each elevation ring onto the sun's "
                   "vertical first (atmos.SkyScan.aligned: a scanner's per-ring azimuth lag)")
    p.add_argument("-o", "--output", required=True, help="FITTED.json: fitted atmosphere, uncertainties, convergence")
    p.add_argument("--report", help="folder for report.png (target | fit | residual | loss | table) and report.json (ΔE2000)")
    p.add_argument("--quiet", action="store_true", help="no per-iteration progress lines")
    p.set_defaults(run=cmd_fit)


def add_fit_options(p) -> None:
    """Add the options of ``atmos fit`` that say how one target is fitted (scene, start, free
    parameters, bounds, mask, loss, quadrature, step budget) to the parser ``p``; ``atmos
    fit-batch`` takes the same ones, as manifest columns and their defaults."""
    from atmos.internal import positive_float

    p.add_argument("--scene", help="scene JSON giving camera, sun and the starting atmosphere of every target "
                   "(default: each target EXR's own scene; the start and step counts are then the first target's)")
    p.add_argument("--initial", help="starting atmosphere: a parameter file (an existing file, or any name ending in .json) or a preset name (overrides the scene's)")
    p.add_argument("--free", default="K_R,K_M,g,H_R,H_M",
                   help="comma-separated parameters to fit; 'exposure' adds a free image scale, 'white_balance' free R and B gains")
    p.add_argument("--bound", action="append", default=[], metavar="NAME=LO,HI",
                   help="fit bounds of a free parameter in its unit (repeatable), e.g. H_M=0.1,20 (default: the schema's fit bounds)")
    p.add_argument("--prior", action="append", default=[], metavar="NAME=MEAN,SIGMA",
                   help="Gaussian prior on a free parameter in its unit (repeatable), e.g. H_M=1.2,0.5")
    p.add_argument("--mask", help="mask image: pixels with value > 0.5 in the first channel are fitted (in every target)")
    p.add_argument("--auto-mask", action="store_true",
                   help="also leave out saturated pixels, the sun disc, rays below the horizon and outside a fisheye's circle")
    p.add_argument("--loss", default="linear", help="linear (least squares), huber or cauchy (robust to clouds, buildings, flare)")
    p.add_argument("--loss-scale", type=float, help="residual size where a robust loss turns robust (default: 1.4826 × MAD of the start's residuals)")
    p.add_argument("--view-steps", type=int, help="model quadrature on view rays (default: the scene's)")
    p.add_argument("--sun-steps", type=int, help="model quadrature on sun rays (default: the scene's)")
    p.add_argument("--quadrature", help=f"model quadrature: {' or '.join(atmos.QUADRATURES)} (default: the scene's)")
    p.add_argument("--scattering", help=f"model scattering: {' or '.join(atmos.SCATTERINGS)} (default: the scene's)")
    p.add_argument("--max-steps", type=_step_budget, default=100, help=f"Levenberg–Marquardt iteration limit, 1 to {MAX_FIT_STEPS} (default 100)")
    p.add_argument("--exposure", type=positive_float, default=1.0, help="display exposure for the report and for PNG targets (default 1)")


def _initial_atmosphere(name: str):
    """``--initial``: a parameter file if it exists or is named like one, else a preset."""
    if Path(name).is_file() or Path(name).suffix.lower() == ".json":
        return atmos.load_atmosphere(name)
    return atmos.preset(name)


def _pairs(items, flag: str, what: str) -> dict:
    """``--bound``/``--prior`` items ``NAME=A,B`` as ``{NAME: (A, B)}``."""
    out = {}
    for item in items:
        name, sep, rest = item.partition("=")
        values = rest.split(",")
        try:
            pair = tuple(float(v) for v in values)
        except ValueError:
            pair = ()
        if not sep or not name.strip() or len(pair) != 2:
            raise InputError(flag, f"must be NAME={what}, got {item!r}")
        if name.strip() in out:
            raise InputError(flag, f"names {name.strip()} twice")
        out[name.strip()] = pair
    return out


def _with_photo_metadata(scene_path, target_path, field):
    """The scene of a photo whose scene file leaves out the sun or the camera's fov: those
    from the photo's EXIF (time and GPS position, 35 mm equivalent focal length), the notes
    printed; None when the scene file gives both or the target is not such a photo."""
    from atmos.internal import read_json

    if Path(scene_path).suffix.lower() == ".exr":
        return None
    data = read_json(scene_path)
    camera = data.get("camera") if isinstance(data, dict) else None
    if not isinstance(camera, dict) or ("sun" in data or "sun_direction" in data) and "fov_deg" in camera:
        return None
    info = atmos.photo_metadata(target_path)
    filled = atmos.apply_photo_metadata(data, info)
    taken = [what for what, key in (("the sun from its time and GPS position", "sun"),) if key in filled and key not in data]
    taken += ["the fov from its 35 mm focal length"] if "fov_deg" in filled["camera"] and "fov_deg" not in camera else []
    if taken:
        print(f"atmos fit: {field}: {' and '.join(taken)} (EXIF)", file=sys.stderr)
    elif info.notes:
        print(f"atmos fit: {field}: no EXIF sun or fov ({'; '.join(info.notes)})", file=sys.stderr)
    return atmos.Scene.from_dict(filled)


def _load_inputs(args):
    """Targets, scenes and the masks of fitted pixels. Every image's header is read and
    checked against its scene's camera before any pixels are decoded."""
    from atmos import read_image
    from atmos.internal import read_image_header

    several = len(args.target) > 1
    headers = []
    for k, path in enumerate(args.target):
        field = f"target[{k}]" if several else "target"
        headers.append((field, read_image_header(path, field)))
    scenes = []
    shared = None
    for (field, header), path in zip(headers, args.target):
        if args.scene is not None:
            # An sRGB photo may leave its sun and fov to its EXIF header.
            photo = _with_photo_metadata(args.scene, path, field) if header.integer else None
            if photo is None and shared is None:
                shared = atmos.load_scene(args.scene)
            scenes.append(photo if photo is not None else shared)
        elif header.scene is not None:
            scenes.append(header.scene)
        else:
            raise InputError("--scene", f"is required: {field} carries no atmos scene in its header")
    if args.initial is not None:
        scenes = [scene.replace(atmosphere=_initial_atmosphere(args.initial)) for scene in scenes]

    def check_size(field, image, camera):
        if (image.width, image.height) != (camera.width, camera.height):
            raise InputError(field, f"must be {camera.width}×{camera.height} like the scene's camera, got {image.width}×{image.height}")

    for (field, header), scene in zip(headers, scenes):
        check_size(field, header, scene.camera)
        if header.channels < 3:
            raise InputError(field, f"must have 3 colour channels, got {header.channels}")
    if args.mask is not None:
        mask_header = read_image_header(args.mask, "--mask")
        for scene in scenes:
            check_size("--mask", mask_header, scene.camera)
    mask = None if args.mask is None else read_image(args.mask, "--mask")[0][..., 0] > 0.5
    targets, keeps = [], []
    for (field, header), path in zip(headers, args.target):
        target, _ = read_image(path, field)
        target = target[..., :3]
        keep = np.ones(target.shape[:2], bool)
        if header.integer:
            # Saturated 8-bit pixels only bound the radiance from below: leave them out.
            keep &= np.all(target < 1.0, axis=-1)
            target = target / args.exposure
        if mask is not None:
            keep &= mask
        targets.append(target)
        keeps.append(keep)
    return targets, scenes, keeps


def _wavelengths(text: str) -> list[float]:
    """``--wavelengths``: comma-separated wavelengths [µm]."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values:
        raise InputError("--wavelengths", f"must be comma-separated wavelengths in µm, e.g. 0.44,0.55,0.68, got {text!r}")
    return values


def is_sky_scan(path) -> bool:
    """Whether a target path names a sky scan (a ``.csv`` file) rather than an image."""
    return Path(path).suffix.lower() == ".csv"


def _load_scans(args):
    """The sky scans named by ``args.target`` as ``(scans, start)``: every scan read at the
    same wavelengths (``--wavelengths``, else the start's), and the starting atmosphere at
    the scans' wavelengths."""
    for flag, value, why in (("--scene", args.scene, "a sky scan carries its own rays and sun"),
                             ("--mask", args.mask, "a mask image has no rays to match a sky scan's")):
        if value is not None:
            raise InputError(flag, f"is for image targets: {why}")
    start = _initial_atmosphere(args.initial) if args.initial is not None else None
    text = getattr(args, "wavelengths", None)
    if text is not None:
        asked = _wavelengths(text)
    else:
        asked = SCAN_WAVELENGTHS if start is None else np.asarray(start.wavelengths, np.float64)
    several = len(args.target) > 1
    planet_radius = atmos.parameter("planet_radius").default if start is None else float(start.planet_radius)
    scans = []
    for k, path in enumerate(args.target):
        scan = atmos.read_sky_scan(path, asked, planet_radius=planet_radius)
        if getattr(args, "align_rings", False):
            scan = scan.aligned()
        if scans and not np.array_equal(scan.wavelengths, scans[0].wavelengths):
            raise InputError(f"target[{k}]" if several else "target",
                             f"has its nearest columns at {scan.wavelengths.tolist()} µm, not at the first scan's "
                             f"{scans[0].wavelengths.tolist()}")
        scans.append(scan)
    wavelengths = scans[0].wavelengths
    if start is None:
        # The preset at the scan's bands with the sun above the atmosphere: an absolute
        # radiance, so the fitted exposure is the instrument's calibration error.
        return scans, atmos.preset(SCAN_START, wavelengths=wavelengths,
                                   sun_intensity=atmos.solar_irradiance(wavelengths))
    if np.size(start.wavelengths) != np.size(wavelengths):
        raise InputError("--initial", f"has {np.size(start.wavelengths)} wavelengths, the scan's bands "
                         f"{wavelengths.tolist()} µm are {np.size(wavelengths)}: give --wavelengths to match")
    return scans, start.replace(wavelengths=wavelengths)


def _fit_defaults() -> dict:
    """``fitting.fit_many``'s model options (step counts, quadrature, scattering): a sky scan has
    no scene to take them from."""
    import inspect

    import fitting

    parameters = inspect.signature(fitting.fit_many).parameters
    return {name: parameters[name].default for name in ("view_steps", "sun_steps", "quadrature", "scattering")}


def prepare_fit(args, progress=None):
    """Load the targets named by the ``atmos fit`` options in ``args`` and say how to fit them:
    ``(images, start, options, inputs, model)``, ``images`` the :class:`fitting.FitImage` s,
    ``options`` the keyword arguments of :func:`fitting.fit_many` (and so of ``fitting.fit``
    and, less ``progress``, ``fitting.fit_batch``), ``inputs`` and ``model`` as
    :func:`run_fit` returns them."""
    import fitting

    bounds = _pairs(args.bound, "--bound", "LO,HI")
    priors = _pairs(args.prior, "--prior", "MEAN,SIGMA")
    scans = [is_sky_scan(path) for path in args.target]
    if any(scans) and not all(scans):
        raise InputError("target", "must be all images or all sky scans (.csv), not both")
    if all(scans):
        loaded, start = _load_scans(args)
        targets, scenes, keeps = [s.target for s in loaded], [None] * len(loaded), [np.ones(len(s), bool) for s in loaded]
        views = [(s.camera, s.sun_direction) for s in loaded]
        model = _fit_defaults()
    else:
        if getattr(args, "align_rings", False):
            raise InputError("--align-rings", "is for sky scans (.csv targets): an image has no elevation rings")
        targets, scenes, keeps = _load_inputs(args)
        start = scenes[0].atmosphere
        views = [(s.camera, s.sun_direction) for s in scenes]
        model = {name: getattr(scenes[0], name) for name in ("view_steps", "sun_steps", "quadrature", "scattering")}
    view_steps = args.view_steps if args.view_steps is not None else model["view_steps"]
    sun_steps = args.sun_steps if args.sun_steps is not None else model["sun_steps"]
    quadrature = args.quadrature if args.quadrature is not None else model["quadrature"]
    scattering = args.scattering if args.scattering is not None else model["scattering"]
    free = fitting.FreeParameters(args.free)
    images = [fitting.FitImage(t, camera, sun, mask=k) for t, (camera, sun), k in zip(targets, views, keeps)]
    options = dict(free=free.names, view_steps=view_steps, sun_steps=sun_steps, quadrature=quadrature, scattering=scattering,
                   bounds=bounds, priors=priors, loss=args.loss, loss_scale=args.loss_scale, auto_mask=args.auto_mask,
                   max_steps=args.max_steps, progress=progress)
    return images, start, options, (targets, scenes, keeps), (view_steps, sun_steps, quadrature, scattering)


def run_fit(args, progress=None):
    """Load the targets named by the ``atmos fit`` options in ``args`` and fit them.

    Parameters
    ----------
    args
        An :class:`argparse.Namespace` with the attributes :func:`add_fit_options` defines
        and ``target``, a list of image paths (several: a joint fit).
    progress
        Called with each :class:`fitting.FitStep`, or None.

    Returns
    -------
    result : fitting.FitResult
    inputs : tuple
        ``(targets, scenes, keeps)`` as :func:`_load_inputs` gives them; for sky scans the
        scans' radiance, None for each scene and all-True masks.
    model : tuple
        ``(view_steps, sun_steps, quadrature, scattering)`` of the fit's model.
    """
    import fitting

    images, start, options, inputs, model = prepare_fit(args, progress)
    if len(images) == 1:  # fitting.fit is fit_many of one image, with its results unwrapped
        one = images[0]
        result = fitting.fit(one.target, one.camera, one.sun_direction, start, mask=one.mask, **options)
    else:
        result = fitting.fit_many(images, start, **options)
    return result, inputs, model


def cmd_fit(args) -> int:
    import dataclasses

    from atmos.internal import check_output_folder, check_output_path

    # Every output is checked before any work, so that nothing is written when one is bad.
    output = check_output_path(args.output, "--output")
    if args.report is not None:
        check_output_folder(args.report, "--report")

    def progress(step):
        if not args.quiet:
            write_line(f"step {step.step:3d}  loss {step.loss:.6e}  {'accepted' if step.accepted else 'rejected'}")

    result, (targets, scenes, keeps), (view_steps, sun_steps, quadrature, scattering) = run_fit(args, progress)
    images = targets
    reports = result.mask_report if len(images) > 1 else [result.mask_report]
    for report in reports:
        if report is not None and not args.quiet:
            print(report.summary(), file=sys.stderr)
    if result.mask_report is not None and len(images) == 1:
        keeps = [keeps[0] & result.mask_report.mask]
    elif len(images) > 1:
        keeps = [k if r is None else k & r.mask for k, r in zip(keeps, result.mask_report)]
    result.to_json(output, field="--output")
    print(result.table())
    for note in result.bound_notes():
        print(f"note: {note}", file=sys.stderr)
    if args.report is not None:
        from fitting._report import write_report

        for k, (target, image_scene, keep) in enumerate(zip(targets, scenes, keeps)):
            folder = Path(args.report) if len(images) == 1 else Path(args.report) / f"image_{k}"
            one = result if len(images) == 1 else dataclasses.replace(
                result, exposure=result.exposure[k], white_balance=result.white_balance[k], prediction=result.prediction[k],
                mask_report=result.mask_report[k])
            fit_scene = None if image_scene is None else image_scene.replace(
                view_steps=view_steps, sun_steps=sun_steps, quadrature=quadrature, scattering=scattering)
            summary = write_report(folder, one, fit_scene, target, exposure=args.exposure, mask=keep)
            de = summary["delta_e_2000"]
            quality = (f"ΔE2000 mean {de['mean']:.3g}, p95 {de['p95']:.3g}" if de is not None
                       else f"RMS residual {summary['rms_residual']:.3g}")
            print(f"report: {folder / 'report.png'} ({quality})")
    if not result.success:
        print(f"atmos fit: did not converge after {result.steps} steps: {result.message}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    print(f"wrote {output} (converged in {result.steps} steps, {result.seconds:.2f} s)")
    return 0
