"""Running a batch: skip what the table has, run the rest on an engine, record rows as they come."""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Sequence

from ._manifest import KEY_COLUMNS, BatchJob
from ._table import ResultsTable

__all__ = ["BatchSummary", "run_batch"]


@dataclasses.dataclass(frozen=True)
class BatchSummary:
    """What :func:`run_batch` did.

    Attributes
    ----------
    done
        Jobs that ran and succeeded (``success`` true in their row).
    failed
        Jobs that ran and failed: their rows say why.
    skipped
        Jobs already in the table, not run again.
    seconds
        Wall time of the run [s].
    """

    done: int
    failed: int
    skipped: int
    seconds: float


class _ProgressLine:
    """``LABEL: 12/100 jobs (5 done before), 1 failed, 30 s, ETA 0:03:40`` on stderr: the jobs
    finished of those this run runs, those the table had already, the failures, the time so far
    and the time left at the mean time per job so far; rewritten in place on a terminal, else a
    line every tenth of the jobs (and at the end)."""

    def __init__(self, label: str, total: int, skipped: int):
        self.label, self.total, self.skipped = label, total, skipped
        self.start = time.perf_counter()
        self.tty = sys.stderr.isatty()
        self.step = max(1, total // 10)

    def update(self, done: int, failed: int) -> None:
        if self.total == 0:
            return
        elapsed = time.perf_counter() - self.start
        rate = elapsed / done if done else float("nan")
        left = round(rate * (self.total - done)) if done else None
        eta = "?" if left is None else f"{left // 3600}:{left // 60 % 60:02d}:{left % 60:02d}"
        skipped = f" ({self.skipped} done before)" if self.skipped else ""
        line = f"{self.label}: {done}/{self.total} jobs{skipped}, {failed} failed, {elapsed:.0f} s, ETA {eta}"
        if self.tty:
            print("\r" + line + "\033[K", end="\n" if done == self.total else "", file=sys.stderr, flush=True)
        elif done == self.total or done % self.step == 0:
            print(line, file=sys.stderr, flush=True)


def run_batch(jobs: Sequence[BatchJob], table: ResultsTable, engine, function: str, progress=True,
              retry_failed: bool = False, label: str = "batch") -> BatchSummary:
    """Run the jobs that ``table`` does not have yet on ``engine``, appending each row as it comes.

    Parameters
    ----------
    jobs
        From :func:`atmos._app._batch.read_manifest`; keys unique.
    table
        The :class:`ResultsTable`; rows are in its journal as soon as each job finishes, and
        the table is written when this returns, also on an interrupt (then re-raised).
    engine
        An object with ``run(function, specs)`` yielding ``(index, row)`` in completion order
        (:class:`atmos._app._batch.LocalPool`, ``atmos._app._batch._ray.RayEngine``).
    function
        The job function, ``"module:name"``.
    progress
        Show a progress line on stderr (jobs done/total, failures, ETA).
    retry_failed
        Run again the jobs whose row in the table failed (the new row replaces it).
    label
        The progress line's prefix.

    Returns
    -------
    BatchSummary
    """
    start = time.perf_counter()
    finished = table.finished(successful_only=retry_failed)
    todo = [job for job in jobs if job.key not in finished]
    skipped = len(jobs) - len(todo)
    line = _ProgressLine(label, len(todo), skipped) if progress else None
    done = failed = 0
    rows = engine.run(function, [job.spec for job in todo]) if todo else iter(())
    try:
        for index, row in rows:
            job = todo[index]
            key_column = KEY_COLUMNS[job.kind]
            row = {key_column: job.key, **{k: v for k, v in row.items() if k != key_column}}
            table.append([row])
            if row.get("success"):
                done += 1
            else:
                failed += 1
            if line is not None:
                line.update(done + failed, failed)
    finally:
        close = getattr(rows, "close", None)
        if close is not None:
            close()  # an interrupt: stop the engine's running jobs
        table.write()
    return BatchSummary(done=done, failed=failed, skipped=skipped, seconds=time.perf_counter() - start)
