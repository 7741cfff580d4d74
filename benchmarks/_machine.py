"""What every benchmark prints about the machine and the code it measured."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name (Linux), else what platform knows."""
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def load_avg() -> str:
    """The 1/5/15-minute load averages: other work on the machine inflates timings."""
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def git_revision() -> str:
    """Short HEAD, flagged when atmos/ or fitting/ differ from it."""
    try:
        root = Path(__file__).resolve().parents[1]
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "atmos", "fitting"],
                               cwd=root, capture_output=True, text=True, check=True).stdout.strip()
        return head + (" (atmos/ or fitting/ modified)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_in_float64(run, argv: list[str] | None) -> None:
    """``run(argv)`` under ``jax.enable_x64`` for the run only, so that an importer keeps its own
    precision (tests/test_benchmarks.py runs the benchmarks in the test process)."""
    import jax

    with jax.enable_x64(True):
        run(argv)
