"""Where a cold program's time goes: JAX's tracing and lowering (Python) against XLA's compile.

The suite is compile-bound (README, Tests): a fresh clone compiles hundreds of programs. For
renders of ``earth_full`` on a small ground view (8×6 pixels, gauss 16×8, the camera 0.5 km
up, sun (0.2, 0.6, 0.4)), in single and multiple scattering, forward and its derivative with
respect to K_M (``jax.jacfwd``), this times, with the persistent compilation cache off:

* ``trace + lower``: ``jax.jit(f).trace(x).lower()`` (tracing to a jaxpr, lowering to StableHLO);
* ``XLA compile``: ``lowered.compile()`` (XLA's passes and LLVM's code generation);
* ``run``: the first call of the compiled program;
* ``equations``: the program's size, the equations of its jaxpr counted into every nested
  one (loop bodies, branches, inner ``jit`` s), each loop body once however often it runs.

It tells whether the suite's time is to be won in Python (fewer, smaller traced programs)
or in XLA (fewer distinct programs; ``XLA_FLAGS=--xla_backend_optimization_level=0`` won 5%
in the suite's slowest files, README).

    python benchmarks/compile_time.py [--smoke]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.extend.core
import jax.numpy as jnp
from _machine import cpu_model, git_revision, load_avg  # benchmarks/_machine.py

import atmos


def equations(jaxpr) -> int:
    """How many equations ``jaxpr`` holds, those of the jaxprs nested in its equations' parameters included."""
    total = 0
    for eqn in jaxpr.eqns:
        total += 1
        for value in eqn.params.values():
            for inner in value if isinstance(value, (list, tuple)) else (value,):
                if isinstance(inner, jax.extend.core.ClosedJaxpr):
                    total += equations(inner.jaxpr)
                elif isinstance(inner, jax.extend.core.Jaxpr):
                    total += equations(inner)
    return total


def timings(scattering: str, derivative: bool) -> tuple[float, float, float, int]:
    """(trace + lower, XLA compile, first run) [s] of one render program, uncached, and its equations."""
    atmosphere = atmos.preset("earth_full")
    camera = atmos.Camera(position=[0.0, 0.0, 6360.5], look_at=[0.0, 1.0, 6360.75], up=[0, 0, 1],
                          width=8, height=6, fov_deg=80)

    def radiance_sum(K_M):
        return atmos.render(atmosphere.replace(K_M=K_M), camera, [0.2, 0.6, 0.4], scattering=scattering,
                            quadrature="gauss").sum()

    program = jax.jit(jax.jacfwd(radiance_sum) if derivative else radiance_sum)
    x = jnp.float32(atmosphere.K_M)
    start = time.perf_counter()
    traced_program = program.trace(x)  # its jaxpr is also the program's size
    lowered = traced_program.lower()
    traced = time.perf_counter()
    compiled = lowered.compile()
    built = time.perf_counter()
    jax.block_until_ready(compiled(x))
    run = time.perf_counter() - built
    return traced - start, built - traced, run, equations(traced_program.jaxpr.jaxpr)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="single scattering only (for the test suite)")
    args = parser.parse_args(argv)
    cache_was_on = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        print(f"# atmos {atmos.__version__} compile time{' (--smoke)' if args.smoke else ''}, git {git_revision()} "
              f"— {cpu_model()}")
        print(f"# nproc {os.cpu_count()}, python {platform.python_version()}, jax {jax.__version__}, "
              f"load average {load_avg()}; persistent compilation cache off")
        print()
        print("| scattering | program | trace + lower s | XLA compile s | run s | XLA share | equations |")
        print("|---|---|---:|---:|---:|---:|---:|")
        for scattering in ("single",) if args.smoke else ("single", "multiple"):
            for derivative in (False, True):
                trace, compile_, run, size = timings(scattering, derivative)
                print(f"| {scattering} | {'jacfwd (K_M)' if derivative else 'forward'} | {trace:.2f} | {compile_:.2f} "
                      f"| {run:.3f} | {100 * compile_ / (trace + compile_):.0f}% | {size} |", flush=True)
    finally:
        jax.config.update("jax_enable_compilation_cache", cache_was_on)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
