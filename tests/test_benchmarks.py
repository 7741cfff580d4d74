"""Every benchmark still runs: each in its tiny smoke configuration (the numbers are not
checked here; benchmarks are measurements, not tests).

The selected scripts are started together when the first of these tests runs, at most
:data:`SMOKE_WORKERS` at a time, longest first, and each test then waits for its own script.
Each is a separate Python process that spends most of its time compiling (XLA compiles on
one core), so on the two-core CI machine two of them take little longer than one.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"

pytestmark = pytest.mark.slow

#: The smoke commands, roughly the longest first (the order they are started in).
COMMANDS = [
    ["fit_speed.py", "--smoke"],
    ["fit_reference_images.py", "--smoke"],
    ["cost.py", "--smoke"],
    ["multiple_scattering.py", "--smoke"],
    ["accuracy.py", "--smoke"],
    ["render_speed.py", "--smoke"],
    ["fit_compare.py", "--smoke"],
    ["glsl_speed.py", "--smoke"],
    ["native_vs_jax.py", "--smoke"],
    ["viewer_load.py", "--smoke"],
]
#: Scripts running at once: two where there are two cores (one compiling while the other
#: compiles or renders), one on a single core.
SMOKE_WORKERS = max(1, min(2, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1))
#: Seconds one script may run (its own clock starts when it starts, not when it is queued).
TIMEOUT = 600


def run_script(command: list[str], cwd: Path) -> tuple[subprocess.CompletedProcess, float]:
    """Run one benchmark script in ``cwd``: its completed process and wall seconds."""
    start = time.perf_counter()
    result = subprocess.run([sys.executable, str(BENCHMARKS / command[0]), *command[1:]], cwd=cwd,
                            capture_output=True, text=True, timeout=TIMEOUT)
    return result, time.perf_counter() - start


@pytest.fixture(scope="module")
def smoke_runs(request, tmp_path_factory) -> dict[str, Future]:
    """The selected scripts' runs, started in COMMANDS order on SMOKE_WORKERS threads; keyed
    by script name."""
    selected = {item.callspec.params["command"][0] for item in request.session.items
                if getattr(item, "originalname", None) == "test_benchmark_smoke_run_prints_a_table"}
    pool = ThreadPoolExecutor(SMOKE_WORKERS)
    runs = {command[0]: pool.submit(run_script, command, tmp_path_factory.mktemp(Path(command[0]).stem))
            for command in COMMANDS if command[0] in selected}
    yield runs
    pool.shutdown(wait=True, cancel_futures=True)


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: c[0])
def test_benchmark_smoke_run_prints_a_table(command, smoke_runs, record_property):
    """The script exits 0 and prints a markdown or plain-text table with its machine header."""
    result, seconds = smoke_runs[command[0]].result()
    record_property("script_seconds", round(seconds, 1))
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert result.stdout.startswith("#") and ("|" in result.stdout or "---" in result.stdout)
