"""The results table of a batch: one row per job, appended as jobs finish, crash-consistent.

Each row goes first to a journal beside the table, ``RESULTS.journal.jsonl`` (one JSON object
a line, written and flushed to the operating system before the next job's row, so that a
killed process loses none; ``fsync``-ed once a second and at the end, so that a power loss
loses at most the last second's rows, whose jobs then run again), which is the record of what
is finished; the table itself (Parquet through pyarrow, or CSV, by the suffix) is rewritten
from the journal atomically (a temporary file renamed into place) every few seconds and when
the batch ends. A crash or a kill therefore leaves a complete table of some earlier moment and
a journal of every finished job; a torn last journal line (a kill during its write) is dropped
on the next open, and that job runs again.

A rewrite costs time in the number of rows (about 30 µs a row as Parquet on one core), so the
interval between rewrites grows to ten times the last rewrite's duration: a table of 10⁶ rows
is rewritten every few minutes, and rewrites never take more than a tenth of the batch's
driver. An ``fsync`` per row would cap a batch at a few hundred rows a second (4.6 ms each on
the development machine, ``benchmarks/batch_scaling.py``).

Table layout: a row per key (the last row of a key wins, e.g. a retried failure), sorted by
key; the columns of the widest row in its order, then any others. A list value (an RGB
parameter) is a list column in Parquet and ``"a,b,c"`` in CSV (an empty field for a missing
channel); None is a null (an empty CSV cell); booleans are ``true``/``false`` in CSV.
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from pathlib import Path

from ..._errors import InputError
from ..._files import atomic_path, check_output_path, finite_or_none, write_text_atomic

__all__ = ["ResultsTable", "TABLE_SUFFIXES"]

#: Table formats by suffix.
TABLE_SUFFIXES = (".parquet", ".csv")
#: Seconds between ``fsync`` s of the journal [s] (rows are flushed to the OS as they come).
SYNC_INTERVAL = 1.0
#: A rewrite of the table waits at least this many times the last rewrite's duration.
REWRITE_FACTOR = 10.0
#: Columns that hold a row's key, tried in order (a fit's target, a render's key).
_KEY_COLUMNS = ("target", "key")


def _key_of(row: dict, key_column: str | None):
    if key_column is not None:
        return row.get(key_column)
    return next((row[c] for c in _KEY_COLUMNS if c in row), None)


class ResultsTable:
    """A batch's results table (see the module docstring); a context manager.

    Parameters
    ----------
    path
        ``.parquet`` (needs pyarrow) or ``.csv``; the journal is ``path`` + ``.journal.jsonl``.
    field
        The option naming it in errors (``-o``).
    interval
        Seconds between rewrites of the table while rows come in [s] (at least
        :data:`REWRITE_FACTOR` times the last rewrite's duration).
    key_column
        The column holding each row's key (default: ``target`` if the row has one, else ``key``).

    Only one batch at a time can hold a table: a second is refused (an exclusive lock on the
    journal).
    """

    def __init__(self, path: str | os.PathLike, *, field: str = "-o", interval: float = 5.0, key_column: str | None = None):
        path = Path(path)
        self.suffix = path.suffix.lower()
        if self.suffix not in TABLE_SUFFIXES:
            raise InputError(field, f"must end in {' or '.join(TABLE_SUFFIXES)} (the table's format), got {path.name!r}")
        if self.suffix == ".parquet":
            try:
                import pyarrow  # noqa: F401
            except ImportError:
                raise InputError(field, "a .parquet table needs pyarrow (pip install pyarrow), or name a .csv table") from None
        self.path = check_output_path(path, field)
        self.field = field
        self.interval = interval
        self.key_column = key_column
        self.journal_path = path.with_name(path.name + ".journal.jsonl")
        self._rows: dict = {}
        self._journal = None
        self._written = self._synced = time.monotonic()
        self._rewrite_seconds = 0.0
        self._dirty = False
        self._open()

    # -- journal ----------------------------------------------------------------------------

    def _open(self) -> None:
        import fcntl

        try:
            self._journal = open(self.journal_path, "a+b")
        except OSError as e:
            raise InputError(self.field, f"cannot write {self.journal_path}: {e.strerror}") from None
        try:
            fcntl.flock(self._journal.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._journal.close()
            raise InputError(self.field, f"{self.path} is in use by another batch (its journal {self.journal_path} is locked)") from None
        self._journal.seek(0)
        data = self._journal.read()
        complete = data.rfind(b"\n") + 1
        if complete < len(data):  # a torn last line: that job runs again
            self._journal.truncate(complete)
            data = data[:complete]
        for number, line in enumerate(data.decode("utf-8", "replace").splitlines(), 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as e:
                raise InputError(self.field, f"{self.journal_path} line {number} is not a JSON row ({e.msg}); move it away to start afresh") from None
            self._rows[_key_of(row, self.key_column)] = row
        if not self._rows and self.path.exists():
            self._rows = {_key_of(row, self.key_column): row for row in self._read_table()}
        self._journal.seek(0, os.SEEK_END)

    def _read_table(self) -> list[dict]:
        """The rows of an existing table that has no journal (CSV cells stay text)."""
        try:
            if self.suffix == ".parquet":
                import pyarrow.parquet as pq

                return pq.read_table(self.path).to_pylist()
            with open(self.path, newline="", encoding="utf-8") as f:
                return list(csv.DictReader(f))
        except Exception as e:  # an unreadable old table: refuse rather than overwrite it
            raise InputError(self.field, f"{self.path} exists but cannot be read as a results table ({type(e).__name__}: {e})") from None

    # -- public -----------------------------------------------------------------------------

    def finished(self, successful_only: bool = False) -> set[str]:
        """Keys already in the table (only those whose row has ``success`` true, if asked)."""
        if not successful_only:
            return set(self._rows)
        return {key for key, row in self._rows.items() if row.get("success") in (True, "true", "True")}

    def rows(self) -> list[dict]:
        """The table's rows, one per key, sorted by key."""
        return [self._rows[key] for key in sorted(self._rows, key=str)]

    def append(self, rows) -> None:
        """Record finished jobs' rows: each is in the journal, flushed to the operating
        system, before this returns (``fsync``-ed once :data:`SYNC_INTERVAL` has passed);
        the table is rewritten when ``interval`` seconds have passed since the last time."""
        for row in rows:
            row = finite_or_none(dict(row))
            line = (json.dumps(row, allow_nan=False, ensure_ascii=False) + "\n").encode("utf-8")
            try:
                self._journal.write(line)
                self._journal.flush()
            except OSError as e:
                raise InputError(self.field, f"cannot write {self.journal_path}: {e.strerror}") from None
            self._rows[_key_of(row, self.key_column)] = row
            self._dirty = True
        now = time.monotonic()
        if now - self._synced >= SYNC_INTERVAL:
            self._sync()
        if now - self._written >= max(self.interval, REWRITE_FACTOR * self._rewrite_seconds):
            self.write()

    def _sync(self) -> None:
        try:
            os.fsync(self._journal.fileno())
        except OSError as e:
            raise InputError(self.field, f"cannot write {self.journal_path}: {e.strerror}") from None
        self._synced = time.monotonic()

    def columns(self) -> list[str]:
        """The table's columns: the widest row's, in its order, then any others."""
        rows = self.rows()
        if not rows:
            return []
        widest = max(rows, key=len)
        names = list(widest)
        for row in rows:
            names += [name for name in row if name not in names]
        return names

    def write(self) -> None:
        """Rewrite the table from the rows so far, atomically."""
        start = time.monotonic()
        rows, names = self.rows(), self.columns()
        if self.suffix == ".parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.Table.from_pydict({name: [row.get(name) for row in rows] for name in names})
            with atomic_path(self.path, self.field) as temporary:
                pq.write_table(table, temporary)
        else:
            text = io.StringIO()
            writer = csv.writer(text, lineterminator="\n")
            writer.writerow(names)
            for row in rows:
                writer.writerow([_csv_cell(row.get(name)) for name in names])
            write_text_atomic(self.path, text.getvalue(), self.field)
        self._written = time.monotonic()
        self._rewrite_seconds = self._written - start
        self._dirty = False

    def close(self) -> None:
        """Write the table (if anything changed, or it does not exist yet) and release it."""
        if self._journal is None:
            return
        try:
            self._sync()
            if self._dirty or not self.path.exists():
                self.write()
        finally:
            self._journal.close()
            self._journal = None

    def __enter__(self) -> ResultsTable:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _csv_cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list):
        return ",".join(_csv_cell(v) for v in value)
    return str(value)
