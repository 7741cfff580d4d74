"""Where a test run's compiling goes: JAX's tracing, lowering and XLA compiles, per program and per test.

The suite is compile-bound (README, Tests). Run it with ``ATMOS_COMPILE_LOG=FOLDER`` (see
``tests/conftest.py``): every test process appends one line per JAX event to
``FOLDER/<pid>.tsv`` (test, event, program, seconds). This reads them and prints

* the seconds of each event kind (``trace``: Python tracing to a jaxpr; ``lower``: to
  StableHLO; ``compile``: XLA, which for a persistent-cache ``hit`` is the load);
* per program name: how many programs of that name were compiled (``compiles``, cache hits
  excluded) and loaded (``hits``), their seconds, and how many test files made them;
* per test file and per test: the seconds of all three.

Events in processes that a test starts (the command line, batch workers) are not in the log:
they do not load tests/conftest.py.

    ATMOS_COMPILE_LOG=/tmp/compiles python -m pytest -n 2 tests/...
    python benchmarks/suite_compiles.py /tmp/compiles [--top 25]
    python benchmarks/suite_compiles.py --smoke    # a log of its own: two programs compiled here
"""

from __future__ import annotations

import argparse
import collections
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _machine import cpu_model, git_revision, load_avg  # benchmarks/_machine.py

#: The kinds of event a log line holds.
EVENTS = ("trace", "lower", "compile", "hit")


def read_log(folder: Path) -> list[tuple[str, str, str, float]]:
    """Every ``(test, event, program, seconds)`` line of the ``*.tsv`` files in ``folder``."""
    lines = []
    for path in sorted(folder.glob("*.tsv")):
        for line in path.read_text().splitlines():
            fields = line.split("\t")
            if len(fields) == 4 and fields[1] in EVENTS:
                lines.append((fields[0], fields[1], fields[2], float(fields[3])))
    return lines


def by_program(lines) -> list[tuple[str, int, int, float, float, int]]:
    """Per program name: (name, compiles, hits, XLA seconds, trace + lower seconds, test files), the costliest first."""
    programs = collections.defaultdict(lambda: [0, 0, 0.0, 0.0, set()])
    for test, event, program, seconds in lines:
        entry = programs[program]
        entry[4].add(test.split("::")[0])
        if event == "hit":
            entry[1] += 1
        elif event == "compile":
            entry[0] += 1
            entry[2] += seconds
        else:
            entry[3] += seconds
    rows = [(name, compiles - hits, hits, xla, python, len(files))
            for name, (compiles, hits, xla, python, files) in programs.items()]
    return sorted(rows, key=lambda row: -(row[3] + row[4]))


def by_test(lines, level: str) -> list[tuple[str, float]]:
    """Seconds of tracing, lowering and compiling per test (``level="test"``) or test file (``"file"``)."""
    seconds = collections.Counter()
    for test, event, _, s in lines:
        if event != "hit":
            seconds[test if level == "test" else test.split("::")[0]] += s
    return seconds.most_common()


def report(folder: Path, top: int) -> None:
    """Print the tables for the log in ``folder``."""
    lines = read_log(folder)
    totals = collections.Counter()
    for _, event, _, seconds in lines:
        totals[event] += seconds
    print(f"# {len(lines)} events in {len(list(folder.glob('*.tsv')))} process logs ({folder})\n")
    print("| trace s | lower s | XLA compile s | all s | persistent-cache hits |")
    print("|---:|---:|---:|---:|---:|")
    hits = sum(1 for line in lines if line[1] == "hit")
    print(f"| {totals['trace']:.1f} | {totals['lower']:.1f} | {totals['compile']:.1f} | "
          f"{totals['trace'] + totals['lower'] + totals['compile']:.1f} | {hits} |\n")
    print("| program | compiles | hits | XLA s | trace + lower s | test files |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, compiles, hits, xla, python, files in by_program(lines)[:top]:
        print(f"| {name} | {compiles} | {hits} | {xla:.1f} | {python:.1f} | {files} |")
    for level in ("file", "test"):
        print(f"\n| {level} | trace + lower + compile s |")
        print("|---|---:|")
        for name, seconds in by_test(lines, level)[:top]:
            print(f"| {name} | {seconds:.1f} |")


SMOKE_SCRIPT = """
import jax, jax.numpy as jnp
import conftest  # noqa: F401  (installs the log handler)
jax.jit(lambda x: jnp.sin(x) * 2.0)(jnp.ones(3))
jax.jit(lambda x: jnp.cos(x) + 1.0)(jnp.ones(4))
"""


def main(argv: list[str] | None = None) -> None:
    """Print the tables for a log folder, or (``--smoke``) for a log made here of two small programs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", nargs="?", type=Path, help="the ATMOS_COMPILE_LOG folder of a test run")
    parser.add_argument("--top", type=int, default=25, help="rows per table")
    parser.add_argument("--smoke", action="store_true", help="log two programs compiled in a subprocess, and report them")
    args = parser.parse_args(argv)
    print(f"# suite_compiles.py  git {git_revision()}  {cpu_model()}  load {load_avg()}")
    if args.smoke:
        with tempfile.TemporaryDirectory() as folder:
            tests = Path(__file__).resolve().parents[1] / "tests"
            env = dict(os.environ, ATMOS_COMPILE_LOG=folder, JAX_ENABLE_COMPILATION_CACHE="false",
                       PYTHONPATH=os.pathsep.join([str(tests), os.environ.get("PYTHONPATH", "")]))
            env.pop("PYTEST_CURRENT_TEST", None)  # run from a test, the events would be that test's
            subprocess.run([sys.executable, "-c", SMOKE_SCRIPT], env=env, check=True)
            report(Path(folder), args.top)
        return
    if args.folder is None:
        parser.error("give the log folder, or --smoke")
    report(args.folder, args.top)


if __name__ == "__main__":
    main()
