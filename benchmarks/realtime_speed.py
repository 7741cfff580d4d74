"""Frames per second of the GLSL tables mode against the direct mode, on llvmpipe.

The views are ``atmos.example_scene("space")`` (the earth preset from 21 896 km, about a quarter
of the pixels meeting the atmosphere) and ``atmos.example_scene("ground")`` (2 m above the
ground, every pixel in the atmosphere) at ``--width`` × ``--height`` (1280×720), single
scattering. Rows: ``tables`` (``atmos._gl.render_glsl(mode="tables")``, llvmpipe's split draws:
the sky-view pass of :data:`atmos._glsl.SKY_VIEW_SIZE` texels and its cells pass, then the
lookup of every pixel, by the hardware's bilinear filter, which flags the pixels on the planet's
shadow's edge in a depth buffer, then the direct integral of only those under the early depth
test; from space the lookup is scissored to the box around the atmosphere,
:func:`atmos._gl.atmosphere_scissor`, and a fill draw writes the rest; the table passes, none
for single scattering, run once and are not counted), ``tables, one draw`` (``split_draws=False``:
the viewer's shader on a GPU, the direct integral in a branch that llvmpipe runs for every pixel),
``tables, tiles`` (``direct_tiles=True``: the viewer's split draws on SwiftShader, the second draw over
only the screen tiles that hold a flagged pixel, found by a tiles pass),
``tables, lookup only`` (``direct_pixels=False``: one draw with ``SKY_VIEW_DIRECT 0``, less
accurate from space) and ``direct`` (the reference: midpoint quadrature, 16×8 steps, every
pixel marched). Each cell is the median of ``--frames`` frames
after one untimed frame, each ended by ``ctx.finish()`` (:func:`atmos._gl.frame_times`), as
milliseconds per frame and frames per second. For the tables mode the frame splits into its
passes: the sky-view pass (with the cells pass) is timed alone as the same frame with an 8×8
image (whose lookup costs nothing), the image pass is the rest. The modes of one view are timed interleaved, ``--repeats`` rounds of ``--frames`` frames each
(the median over all), so that a shared machine's load falls on all of them alike.

Mesa's EGL vendor library and ``LIBGL_ALWAYS_SOFTWARE=1`` are chosen before any context exists,
so that a machine with a GPU still measures llvmpipe (GL_RENDERER in the header says which).

    python benchmarks/realtime_speed.py [--width 1280 --height 720] [--frames 5] [--repeats 2] [--smoke]

The default run takes about a minute on two cores (``--smoke``: 160×90, two frames, a few seconds).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics

MESA_EGL = "/usr/share/glvnd/egl_vendor.d/50_mesa.json"
VIEWS = ("space", "ground")
DIRECT_STEPS = (16, 8)
#: The image size at which a tables frame costs its sky-view pass alone.
PASS_PROBE = 8


#: The timed variants: row label, render_glsl's mode and keywords, whether the sky-view pass is timed for it.
VARIANTS = (
    ("tables", "tables", {}, True),
    ("tables, tiles", "tables", {"direct_tiles": True}, True),
    ("tables, one draw", "tables", {"split_draws": False}, True),
    ("tables, lookup only", "tables", {"direct_pixels": False}, True),
    (f"direct {DIRECT_STEPS[0]}×{DIRECT_STEPS[1]}", "direct", {}, False),
)


def frame_seconds(atmos_gl, scene, mode: str, frames: int, camera=None, **kwargs) -> list[float]:
    """The wall-clock seconds of ``frames`` frames of ``scene`` in ``mode`` (render_glsl keywords ``kwargs``)."""
    view_steps, sun_steps = DIRECT_STEPS
    return atmos_gl.frame_times(scene.atmosphere, camera or scene.camera, scene.sun_direction, mode=mode,
                                frames=frames, view_steps=view_steps, sun_steps=sun_steps, **kwargs)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--frames", type=int, default=5, help="timed frames per cell and round")
    parser.add_argument("--repeats", type=int, default=2, help="interleaved rounds (the median over all frames)")
    parser.add_argument("--smoke", action="store_true", help="160×90, 2 frames: checks that the benchmark runs")
    args = parser.parse_args(argv)
    if args.smoke:
        args.width, args.height, args.frames, args.repeats = 160, 90, 2, 1
    if min(args.frames, args.repeats, args.width, args.height) < 1:
        parser.error("--width, --height, --frames and --repeats must be at least 1")

    # llvmpipe in this process: Mesa's EGL alone, in software, before any context exists.
    if os.path.exists(MESA_EGL):
        os.environ["__EGL_VENDOR_LIBRARY_FILENAMES"] = MESA_EGL
    os.environ["LIBGL_ALWAYS_SOFTWARE"] = "1"
    from _machine import cpu_model, git_revision, load_avg  # benchmarks/_machine.py

    import atmos
    from atmos import _gl, _glsl

    renderer = _gl.gl_info()["GL_RENDERER"]
    rows = []
    for view in VIEWS:
        scene = atmos.example_scene(view, width=args.width, height=args.height)
        probe = scene.camera.resized(PASS_PROBE, PASS_PROBE)
        times: dict = {}
        for _ in range(args.repeats):  # interleaved, so that the machine's load falls on every variant alike
            for label, mode, kwargs, _ in VARIANTS:
                times.setdefault(label, []).extend(frame_seconds(_gl, scene, mode, args.frames, **kwargs))
            times.setdefault("pass", []).extend(frame_seconds(_gl, scene, "tables", args.frames, probe))
        sky_view = statistics.median(times["pass"])
        for label, _, _, split in VARIANTS:
            rows.append((view, label, statistics.median(times[label]), sky_view if split else None))

    width, height = _glsl.SKY_VIEW_SIZE
    print(f"# atmos {atmos.__version__} GLSL tables vs direct, {args.width}×{args.height} — {cpu_model()}")
    print(f"# nproc {os.cpu_count()}, python {platform.python_version()}, git {git_revision()}, "
          f"load average {load_avg()}")
    print(f"# GL_RENDERER {renderer}; sky-view table {width}×{height} texels, "
          f"{_glsl.SKY_VIEW_STEPS}×{_glsl.SKY_VIEW_SUN_STEPS} gauss nodes a texel; "
          f"median of {args.repeats}×{args.frames} frames")
    print()
    print("| view | mode | ms / frame | fps | sky-view pass ms | image pass ms |")
    print("|:---|:---|---:|---:|---:|---:|")
    for view, mode, seconds, sky_view in rows:
        split = ("—", "—") if sky_view is None else (f"{1e3 * sky_view:.1f}", f"{1e3 * max(seconds - sky_view, 0.0):.1f}")
        print(f"| {view} | {mode} | {1e3 * seconds:.1f} | {1 / seconds:.1f} | {split[0]} | {split[1]} |")
    print()
    print(f"# Sky-view pass (with the cells pass): the tables frame at {PASS_PROBE}×{PASS_PROBE} (its lookup costs "
          "nothing); image pass: the rest.")


if __name__ == "__main__":
    main()
