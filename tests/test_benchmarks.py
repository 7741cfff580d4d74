"""Every benchmark still runs: each in its tiny smoke configuration (the numbers are not
checked here; benchmarks are measurements, not tests)."""

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"

pytestmark = pytest.mark.slow


@pytest.mark.parametrize(
    "command",
    [
        ["render_speed.py", "--smoke"],
        ["glsl_speed.py", "--smoke"],
        ["accuracy.py", "--smoke"],
        ["fit_speed.py", "--smoke"],
        ["fit_compare.py", "--smoke"],
        ["fit_reference_images.py", "--smoke"],
        ["native_vs_jax.py", "--smoke"],
        ["cost.py", "--smoke"],
        ["viewer_load.py", "--smoke"],
        ["multiple_scattering.py", "--smoke"],
        ["realtime_speed.py", "--smoke"],
        ["fit_batch.py", "--smoke"],
        ["batch_scaling.py", "--smoke"],
    ],
    ids=lambda c: c[0],
)
def test_benchmark_smoke_run_prints_a_table(command, tmp_path):
    """The script exits 0 and prints a markdown or plain-text table with its machine header."""
    result = subprocess.run([sys.executable, str(BENCHMARKS / command[0]), *command[1:]], cwd=tmp_path,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert result.stdout.startswith("#") and ("|" in result.stdout or "---" in result.stdout)
