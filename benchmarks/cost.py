"""What derivatives, big images and more samples cost in ``atmos``: time and peak memory.

Three measurements on the ``earth`` preset, float32 renders (the fit solves in float64):

1. **Jacobian vs forward.** The 256×256 space view (``atmos.example_scene("space")``) at
   16×8 steps, as a function of the five-vector (K_R, K_M, g, H_R, H_M): the warm median of
   ``jax.jit(f)`` (the image) against ``jax.jit(jax.jacfwd(f))`` (its (256, 256, 3, 5)
   Jacobian), for ``quadrature="midpoint"`` and ``"gauss"``, and their ratio. Both go
   through ``render``'s traced path, which integrates every pixel (no hit test), so they do
   the same rays; the first call (compilation included) is shown too.
2. **Peak memory.** The peak resident set size (VmHWM) of a fresh Python process that
   (a) renders the 3840×2160 space view at 16×8 (the concrete path, tiled), (b) runs a 512×512
   five-parameter ``fitting.fit`` of the ``earth_limb_noon`` scene (target rendered from
   its truth, fitted from the scene's earth-preset start, ``max_steps`` 10,
   ``reflect_g=False``, default midpoint quadrature), and, as the baseline, (c) only imports
   jax and atmos and renders an 8×8 image. Each runs in its own subprocess so the numbers do
   not mix.
3. **Cost growth.** The warm median render time of the space view (``atmos.render``,
   concrete path) against the pixel count (128² … 1024² at 16×8), against ``view_steps``
   (8 … 64, sun 8) and against ``sun_steps`` (4 … 32, view 16) at 256², with the exponent
   k of time ∝ N^k fitted by least squares on log–log axes.

Times are wall-clock medians of 3 warm calls (each waited for with ``block_until_ready``)
and suffer from whatever else runs on the machine: the header prints the load average.

    python benchmarks/cost.py [--smoke]

``--smoke`` shrinks everything (a 32² Jacobian at 8×4 steps, a 64×64 stand-in for 4K, a 32² fit
of 2 steps, small sweeps) to check the script in under a minute.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _machine import cpu_model, git_revision, load_avg  # benchmarks/_machine.py

import atmos

ROOT = Path(__file__).resolve().parents[1]
FIVE = ("K_R", "K_M", "g", "H_R", "H_M")
QUADRATURES = ("midpoint", "gauss")
REPEATS = 3

FULL = dict(jac_size=256, jac_steps=(16, 8), big=(3840, 2160), fit_size=512, fit_steps=10,
            pixels=(128, 256, 512, 1024), sweep_size=256, view_steps=(8, 16, 32, 64), sun_steps=(4, 8, 16, 32))
SMOKE = dict(jac_size=32, jac_steps=(8, 4), big=(64, 64), fit_size=32, fit_steps=2,
             pixels=(16, 32, 64), sweep_size=32, view_steps=(8, 16), sun_steps=(4, 8))


def timed(fn, *args, **kwargs) -> float:
    """Wall seconds of one call ``fn(*args, **kwargs)``, waiting for its result."""
    t = time.perf_counter()
    jax.block_until_ready(fn(*args, **kwargs))
    return time.perf_counter() - t


def first_and_warm(fn, *args, **kwargs) -> tuple[float, float]:
    """(first call, median of REPEATS warm calls) of ``fn(*args, **kwargs)`` in seconds."""
    first = timed(fn, *args, **kwargs)
    return first, statistics.median(timed(fn, *args, **kwargs) for _ in range(REPEATS))


def table(header, rows) -> None:
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join(":---" if i == 0 else "---:" for i in range(len(header))) + "|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print()


# 1. Jacobian vs forward -------------------------------------------------------------


def image_of_parameters(size: int, steps: tuple[int, int], quadrature: str):
    """f(x) = the size² space view rendered with (K_R, K_M, g, H_R, H_M) = x, and x at the preset."""
    scene = atmos.example_scene("space", width=size, height=size)
    base, camera, sun = scene.atmosphere, scene.camera, scene.sun_direction

    def f(x):
        atmosphere = base.replace(**{k: x[i] for i, k in enumerate(FIVE)})
        return atmos.render(atmosphere, camera, sun, view_steps=steps[0], sun_steps=steps[1], quadrature=quadrature)

    return f, jnp.asarray([float(getattr(base, k)) for k in FIVE])


def part_jacobian(size: int, steps: tuple[int, int]) -> None:
    print(f"## 1. Jacobian vs forward: {size}×{size} space view, {steps[0]}×{steps[1]} steps, "
          f"five parameters {', '.join(FIVE)}")
    print("##    forward = jax.jit(f), jacobian = jax.jit(jax.jacfwd(f)); both integrate every pixel")
    rows = []
    for quadrature in QUADRATURES:
        f, x0 = image_of_parameters(size, steps, quadrature)
        forward, jacobian = jax.jit(f), jax.jit(jax.jacfwd(f))
        f_first, f_warm = first_and_warm(forward, x0)
        j_first, j_warm = first_and_warm(jacobian, x0)
        rows.append((quadrature, f"{f_first:.2f}", f"{f_warm:.3f}", f"{j_first:.2f}", f"{j_warm:.3f}",
                     f"{j_warm / f_warm:.2f}"))
    table(("quadrature", "forward first s", "forward warm s", "jacobian first s", "jacobian warm s",
           "jacobian / forward"), rows)


# 2. Peak memory ---------------------------------------------------------------------

_PROLOGUE = """\
import json, resource, time
import jax, numpy as np
import atmos
t0 = time.perf_counter()
"""
# VmHWM is the peak RSS of this process's own address space. ru_maxrss is not: Linux carries
# it over fork and exec, so a child's starts at its parent's RSS at the fork (this script's,
# JAX and compiled programs included), which would hide every job below that.
_EPILOGUE = """
hwm = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print(json.dumps({"vmhwm_kib": hwm, "maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "seconds": time.perf_counter() - t0, **extra}))
"""

RENDER_CODE = """\
scene = atmos.example_scene("space", width={width}, height={height})
image = scene.render(view_steps=16, sun_steps=8)
extra = {{"note": f"radiance + transmittance {{2 * image.nbytes / 2**20:.0f}} MiB"}}
"""

FIT_CODE = """\
import fitting
scene = atmos.load_scene("data_synthetic/earth_limb_noon.scene.json")
truth = atmos.load_atmosphere("data_synthetic/earth_limb_noon.truth.json")
camera = scene.camera.resized({size}, {size})
with jax.enable_x64(True):
    target = np.asarray(scene.replace(atmosphere=truth, camera=camera).render(), np.float64)
result = fitting.fit(target, camera, scene.sun_direction, scene.atmosphere, max_steps={steps}, reflect_g=False)
extra = {{"note": f"{{result.steps}} LM steps"}}
"""


def own_rss_mib() -> float:
    """This process's resident set size now (Linux)."""
    return next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmRSS:")) / 1024


def peak_rss(body: str) -> dict:
    """Run ``body`` in a fresh interpreter: its peak RSS and ru_maxrss (KiB), the job's wall seconds, a note."""
    code = _PROLOGUE + textwrap.dedent(body) + _EPILOGUE
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"memory subprocess failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def part_memory(big: tuple[int, int], fit_size: int, fit_steps: int) -> None:
    width, height = big
    print("## 2. Peak memory: peak RSS (VmHWM) of a fresh process for each job; ru_maxrss for comparison")
    print(f"##    (ru_maxrss starts at the parent's RSS at the fork, here {own_rss_mib():.0f} MiB)")
    jobs = (
        ("baseline: import jax + atmos, 8×8 render", RENDER_CODE.format(width=8, height=8)),
        (f"render {width}×{height} space view, 16×8", RENDER_CODE.format(width=width, height=height)),
        (f"fit {fit_size}×{fit_size} earth_limb_noon, 5 parameters, max_steps {fit_steps}",
         FIT_CODE.format(size=fit_size, steps=fit_steps)),
    )
    rows, baseline = [], None
    for label, body in jobs:
        r = peak_rss(body)
        mib = r["vmhwm_kib"] / 1024
        baseline = mib if baseline is None else baseline
        rows.append((label, f"{mib:.0f}", f"{mib - baseline:+.0f}", f"{r['maxrss_kib'] / 1024:.0f}",
                     f"{r['seconds']:.1f}", r["note"]))
    table(("job", "peak RSS MiB", "over baseline MiB", "ru_maxrss MiB", "job s", "note"), rows)


# 3. Cost growth ---------------------------------------------------------------------


def render_time(size: int, view_steps: int, sun_steps: int) -> float:
    """Warm median seconds of ``atmos.render`` of the size² space view."""
    scene = atmos.example_scene("space", width=size, height=size)
    return first_and_warm(scene.render, view_steps=view_steps, sun_steps=sun_steps)[1]


def exponent(n, t) -> float:
    """k of t ∝ n^k, least squares on log–log axes."""
    return float(np.polyfit(np.log(n), np.log(t), 1)[0])


def part_growth(pixels, sweep_size: int, view_steps, sun_steps) -> None:
    print("## 3. Cost growth: warm median atmos.render of the space view (concrete path: only the ~25% of")
    print("##    rays that meet the atmosphere are integrated); k fitted to time ∝ N^k on log–log axes")
    sweeps = (
        ("pixels, 16×8 steps", [s * s for s in pixels], [f"{s}²" for s in pixels],
         [render_time(s, 16, 8) for s in pixels]),
        (f"view_steps, sun 8, {sweep_size}²", list(view_steps), [str(v) for v in view_steps],
         [render_time(sweep_size, v, 8) for v in view_steps]),
        (f"sun_steps, view 16, {sweep_size}²", list(sun_steps), [str(s) for s in sun_steps],
         [render_time(sweep_size, 16, s) for s in sun_steps]),
    )
    rows = [(name, ", ".join(labels), ", ".join(f"{1e3 * t:.1f}" for t in times), f"{exponent(n, times):.2f}")
            for name, n, labels, times in sweeps]
    table(("N", "values", "median ms", "k"), rows)
    # Times below a few ms are mostly fixed overhead (dispatch, camera rays, hit test,
    # copies), which flattens k; small images are also padded to a power-of-two tile.
    print("# times below a few ms are dominated by fixed per-call overhead (dispatch, camera rays, hit test,")
    print("# copies) and flatten k; the rays are padded to a power-of-two tile (at least 256, at most 16 384)")
    print()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="tiny sizes, to check the script (< 1 min)")
    args = parser.parse_args(argv)
    config = SMOKE if args.smoke else FULL

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"# atmos {atmos.__version__} cost benchmark{' (--smoke)' if args.smoke else ''}, git {git_revision()}")
    print(f"# machine: {cpu_model()}, nproc {cores}, load average {load_avg()} (1/5/15 min)")
    print(f"# python {platform.python_version()}, jax {jax.__version__}, backend {jax.default_backend()} "
          f"({jax.devices()[0].device_kind}); renders float32, fit float64; median of {REPEATS} warm calls")
    print()
    t0 = time.perf_counter()
    part_jacobian(config["jac_size"], config["jac_steps"])
    part_memory(config["big"], config["fit_size"], config["fit_steps"])
    part_growth(config["pixels"], config["sweep_size"], config["view_steps"], config["sun_steps"])
    print(f"# total {time.perf_counter() - t0:.0f} s; load average at the end {load_avg()}")


if __name__ == "__main__":
    main()
