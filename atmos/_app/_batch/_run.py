"""Running a batch: skip what the table has, run the rest on an engine, record rows as they come."""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable, Sequence

from .._status_line import write_progress
from ._manifest import KEY_COLUMNS, BatchJob
from ._table import ResultsTable

__all__ = ["BatchSummary", "groups_of", "run_batch"]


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

    def update(self, done: int, failed: int) -> None:
        if self.total == 0:
            return
        elapsed = time.perf_counter() - self.start
        rate = elapsed / done if done else float("nan")
        left = round(rate * (self.total - done)) if done else None
        eta = "?" if left is None else f"{left // 3600}:{left // 60 % 60:02d}:{left % 60:02d}"
        skipped = f" ({self.skipped} done before)" if self.skipped else ""
        line = f"{self.label}: {done}/{self.total} jobs{skipped}, {failed} failed, {elapsed:.0f} s, ETA {eta}"
        write_progress(line, done, self.total, in_place=self.tty)


def groups_of(specs: Sequence[dict], key: Callable[[dict], str], size: int, slots: int = 1) -> list[list[int]]:
    """Indices of ``specs`` in groups of at most ``size`` with one ``key`` each (first-seen
    order of the keys, the specs' order within a key), filled evenly: as few groups as
    ``size`` allows, but at least ``slots`` (the engine's parallel jobs) where there are as
    many specs, so that no slot idles while one fits a big group.

    Examples
    --------
    >>> groups_of([{"a": 1}, {"a": 2}, {"a": 1}, {"a": 1}], key=lambda s: s["a"], size=2)
    [[0, 2], [3], [1]]
    >>> groups_of([{}] * 8, key=str, size=16, slots=2)
    [[0, 1, 2, 3], [4, 5, 6, 7]]
    """
    by_key: dict[str, list[int]] = {}
    for index, spec in enumerate(specs):
        by_key.setdefault(key(spec), []).append(index)
    groups = []
    for indices in by_key.values():
        count = max(-(-len(indices) // size), min(slots, len(indices)))  # -(-a // b): ceil
        per = -(-len(indices) // count)
        groups.extend(indices[i:i + per] for i in range(0, len(indices), per))
    return groups


def _grouped(engine, function: str, specs: list[dict], groups: list[list[int]]):
    """``engine.run`` over groups: ``function({"jobs": [spec, ...]})`` returns ``{"rows": [...]}``
    for its jobs; yields ``(index, row)`` per job. A group whose call failed as a whole (its
    worker died on every attempt, a task error) gives each of its jobs that failure's row."""
    rows = engine.run(function, [{"jobs": [specs[i] for i in group]} for group in groups])
    try:
        for index, group_row in rows:
            members = groups[index]
            job_rows = group_row.get("rows")
            if not isinstance(job_rows, list) or len(job_rows) != len(members):
                job_rows = [{k: v for k, v in group_row.items() if k != "rows"}] * len(members)
            yield from zip(members, job_rows)
    finally:
        close = getattr(rows, "close", None)
        if close is not None:
            close()


def run_batch(jobs: Sequence[BatchJob], table: ResultsTable, engine, function: str, progress=True,
              retry_failed: bool = False, label: str = "batch", group_function: str | None = None,
              group_key: Callable[[dict], str] | None = None, group_size: int = 1) -> BatchSummary:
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
    group_function, group_key, group_size
        With ``group_size`` > 1: the jobs of one ``group_key(spec)`` go in groups of at most
        ``group_size``, at least as many groups as the engine's ``slots()`` (:func:`groups_of`), to ``group_function`` (``"module:name"`` of a
        function ``{"jobs": [spec, ...]} -> {"rows": [row, ...]}``, e.g. one
        ``fitting.fit_batch`` for all), one engine call per group; rows are still recorded
        per job, when its group finishes.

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
    specs = [job.spec for job in todo]
    if not todo:
        rows = iter(())
    elif group_size > 1 and group_function is not None and group_key is not None:
        slots = engine.slots() if hasattr(engine, "slots") else 1
        rows = _grouped(engine, group_function, specs, groups_of(specs, group_key, group_size, slots))
    else:
        rows = engine.run(function, specs)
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
