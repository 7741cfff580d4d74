"""``atmos render``: its options, and the command.

:func:`add_render_options` defines the options that say how a scene is rendered; ``atmos
render`` takes them on the command line, and a render manifest of ``atmos render-batch`` as
columns (:func:`atmos._app._batch._manifest.render_options`), so both parse them alike.
"""

from __future__ import annotations

import sys
import time

from .._options import positive_float
from ._status_line import write_progress

__all__ = ["add_render_command", "add_render_options", "render_scene"]


def add_render_options(p) -> None:
    """Add the options of ``atmos render`` that say how its scene is rendered (an atmosphere,
    size, steps, quadrature, scattering, exposure, backend) to the parser ``p``."""
    from .._integrator import QUADRATURES, SCATTERINGS

    p.add_argument("--atmosphere", help="replace the scene's atmosphere by this parameter file")
    p.add_argument("--width", type=int, help="image width in pixels (keeps the vertical fov)")
    p.add_argument("--height", type=int, help="image height in pixels")
    p.add_argument("--view-steps", type=int, help="samples on each view ray (default: the scene's, 16)")
    p.add_argument("--sun-steps", type=int, help="samples on each sun ray (default: the scene's, 8)")
    p.add_argument("--quadrature", help=f"{' or '.join(QUADRATURES)} (default: the scene's, midpoint)")
    p.add_argument("--scattering", help=f"{' or '.join(SCATTERINGS)} (default: the scene's, single)")
    p.add_argument("--exposure", type=positive_float, default=1.0, help="radiance multiplier before sRGB encoding (default 1)")
    p.add_argument("--backend", choices=("jax", "glsl"), default="jax",
                   help="jax (default), or glsl: the generated shader, headless through moderngl/EGL")


def add_render_command(commands) -> None:
    """Register ``atmos render`` on the CLI's subparsers."""
    render = commands.add_parser("render", help="render a scene to EXR (linear, scene in the header) or PNG/JPEG (sRGB)")
    render.add_argument("scene", help="scene JSON, or an EXR written by atmos render")
    render.add_argument("-o", "--output", required=True, help="output image: .exr/.hdr (linear float) or .png/.jpg/.tif (sRGB)")
    add_render_options(render)
    render.set_defaults(run=_cmd_render)


def _progress_printer(label: str):
    """A ``progress(done, total)`` callback for stderr; silent for renders under a second."""
    tty = sys.stderr.isatty()
    start = time.perf_counter()
    shown = [False]

    def progress(done: int, total: int) -> None:
        elapsed = time.perf_counter() - start
        if total <= 1 or (elapsed < 1.0 and not shown[0]):
            return
        shown[0] = True
        line = f"{label}: {100 * done // total:3d}% ({done}/{total} tiles, {elapsed:.1f} s)"
        write_progress(line, done, total, in_place=tty)

    return progress


def render_scene(scene, label: str):
    """Render with progress; returns (radiance, seconds)."""
    start = time.perf_counter()
    radiance = scene.render(progress=_progress_printer(label))
    return radiance, time.perf_counter() - start


def _cmd_render(args) -> int:
    from .._atmosphere import load_atmosphere
    from .._files import check_output_path
    from .._image import check_image_format, write_image
    from .._scene import load_scene

    output = check_output_path(args.output, "--output")
    check_image_format(output, "--output")
    scene = load_scene(args.scene)
    changes = {}
    if args.atmosphere is not None:
        changes["atmosphere"] = load_atmosphere(args.atmosphere)
    if args.width is not None or args.height is not None:
        changes["camera"] = scene.camera.resized(args.width, args.height)
    if args.view_steps is not None:
        changes["view_steps"] = args.view_steps
    if args.sun_steps is not None:
        changes["sun_steps"] = args.sun_steps
    if args.quadrature is not None:
        changes["quadrature"] = args.quadrature
    if args.scattering is not None:
        changes["scattering"] = args.scattering
    scene = scene.replace(**changes) if changes else scene
    if args.backend == "glsl":
        from .._gl import render_scene_glsl

        start = time.perf_counter()
        radiance = render_scene_glsl(scene)
        seconds = time.perf_counter() - start
    else:
        radiance, seconds = render_scene(scene, "render")
    write_image(output, radiance, scene=scene, exposure=args.exposure, field="--output")
    cam = scene.camera
    print(f"wrote {output} ({cam.width}×{cam.height}, {scene.view_steps}×{scene.sun_steps} steps, {scene.quadrature} quadrature, {scene.scattering} scattering, {seconds:.2f} s)")
    return 0
