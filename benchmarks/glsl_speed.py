"""Frame time of the generated GLSL shader, headless (moderngl on EGL; Mesa llvmpipe on a CPU).

The scene is the reference framing of ``render_speed.py``: the earth preset seen from
(0, 0, 21 896) km, looking at the centre, up (0, 1, 0), 45° vertical field of view,
1920×1080, sun (1, 0.3, 0.5); about a quarter of the pixels meet the atmosphere (the others
leave the shader at once). For each view × sun step count it draws one warm-up frame, then
``--frames`` frames, each a full-screen triangle into two RGBA32F attachments ended by
``ctx.finish()``, and reports the median and minimum milliseconds per frame, frames per
second, million rays per second (all pixels) and the process CPU time per wall second over
the whole call (llvmpipe's threads run in this process: about the number of cores that were
free, so a loaded machine shows up here); the last column is the median with
``ATMOS_EXACT_FMA`` (the build the parity tests use: fused multiply-adds through doubles).

    python benchmarks/glsl_speed.py [--width 1920 --height 1080 --frames 5] [--smoke]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
from _machine import cpu_model  # benchmarks/_machine.py

import atmos
from atmos import _gl

#: (quadrature, view steps, sun steps); each quadrature is its own compiled program.
STEPS = (("midpoint", 2, 1), ("midpoint", 4, 2), ("midpoint", 8, 4), ("midpoint", 16, 8), ("midpoint", 32, 16),
         ("midpoint", 64, 32), ("gauss", 10, 5), ("gauss", 16, 8))
SMOKE_STEPS = (("midpoint", 16, 8), ("gauss", 8, 4))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1920)
    parser.add_argument("--height", type=int, default=1080)
    parser.add_argument("--frames", type=int, default=5, help="timed frames per step count (>= 1)")
    parser.add_argument("--smoke", action="store_true", help="a tiny run (192×108, 2 frames, two step counts) to check the script")
    args = parser.parse_args()
    steps = STEPS
    if args.smoke:
        args.width, args.height, args.frames, steps = 192, 108, 2, SMOKE_STEPS

    atmosphere = atmos.preset("earth")
    # The reference report's framing (disc ~800 px across at 1080p): atmos.example_scene("space").
    scene = atmos.example_scene("space", width=args.width, height=args.height, atmosphere=atmosphere)
    camera = scene.camera
    sun = scene.sun_direction
    info = _gl.gl_info()
    import moderngl

    _, directions = atmos.camera_rays(camera)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    o = np.asarray(camera.position, dtype=np.float64)
    b = d @ o
    n_all = d.shape[0]
    n_hit = int(np.sum((b < 0) & (o @ o - b * b < float(atmosphere.atmosphere_radius) ** 2)))
    fma_available = "GL_ARB_gpu_shader_fp64" in _gl.gl_context().extensions

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"# atmos {atmos.__version__} GLSL frame time — {cpu_model()}")
    print(f"# nproc {cores}, python {platform.python_version()}, moderngl {moderngl.__version__}, "
          f"{info['GL_RENDERER']}, {info['GL_VERSION']}, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'unset')}, "
          f"load average at start {os.getloadavg()[0]:.2f}")
    print(f"# {args.width}×{args.height} space view = {n_all:,} pixels, {n_hit:,} meet the atmosphere "
          f"({100 * n_hit / n_all:.1f}%); glsl target, uniforms, RGBA32F ×2; median of {args.frames} frames after 1 warm-up")
    print()
    header = ("quadrature", "steps", "median ms", "min ms", "fps", "Mrays/s", "CPU/wall", "median ms, exact FMA")
    print("| " + " | ".join(header) + " |")
    print("|:---|" + "|".join("---:" for _ in header[1:]) + "|")
    for quadrature, view_steps, sun_steps in steps:
        kwargs = dict(view_steps=view_steps, sun_steps=sun_steps, quadrature=quadrature, timed_frames=args.frames)
        wall, cpu = time.perf_counter(), time.process_time()
        _, times = _gl.render_glsl(atmosphere, camera, sun, exact_fma=False, **kwargs)
        cpu_per_wall = (time.process_time() - cpu) / (time.perf_counter() - wall)
        median = statistics.median(times)
        exact = "n/a"
        if fma_available:
            _, exact_times = _gl.render_glsl(atmosphere, camera, sun, exact_fma=True, **kwargs)
            exact = f"{1e3 * statistics.median(exact_times):.1f}"
        row = (quadrature, f"{view_steps}×{sun_steps}", f"{1e3 * median:.1f}", f"{1e3 * min(times):.1f}", f"{1 / median:.2f}",
               f"{n_all / median / 1e6:.1f}", f"{cpu_per_wall:.2f}", exact)
        print("| " + " | ".join(row) + " |")
    print()
    print("# Each frame: clear, one full-screen triangle, ctx.finish(); no read-back. Mrays/s counts every pixel.")


if __name__ == "__main__":
    main()
