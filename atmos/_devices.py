"""One JAX CPU device per core, so that a render can keep every core busy.

XLA on CPU runs one compiled program on essentially one core; the renderer's work is a
batch of independent rays, so :func:`atmos.render` deals its tiles out to several CPU
devices instead (``benchmarks/native_vs_jax.py``: 1.8× on 2 cores). JAX fixes the number of
CPU devices when its backend starts, so this is requested when atmos is imported — only if
JAX has not run anything yet and nobody chose a count already (``jax_num_cpu_devices``, or
``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``). ``ATMOS_CPU_DEVICES=1`` (or any
count) overrides the default of one device per available core (at most 16).
"""

from __future__ import annotations

import os

import jax

__all__ = ["request_cpu_devices", "render_devices"]


def _available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def request_cpu_devices() -> None:
    """Ask JAX for one CPU device per core (see the module docstring); never raises."""
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    if jax.config.jax_num_cpu_devices != -1:
        return
    requested = os.environ.get("ATMOS_CPU_DEVICES", "")
    count = int(requested) if requested.isdigit() and int(requested) > 0 else min(_available_cores(), 16)
    try:
        jax.config.update("jax_num_cpu_devices", count)
    except Exception:  # the backend already started: keep what it has
        pass


def render_devices() -> list:
    """The devices that :func:`atmos.render` spreads its tiles over: every device of the
    default backend when it is the CPU, else the default device alone."""
    if jax.default_backend() == "cpu":
        return jax.devices()
    return [jax.devices()[0]]
