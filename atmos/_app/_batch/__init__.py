"""Batch fits and renders: manifests, a results table, engines (``atmos fit-batch``,
``atmos render-batch``).

A manifest (:func:`read_manifest`) becomes :class:`BatchJob` s; :func:`run_batch` runs the
ones a :class:`ResultsTable` does not have yet on an engine (:class:`LocalPool` here, or
``atmos._app._batch._ray.RayEngine`` on a Ray cluster), each job a call of a top-level function
``spec → row`` named by its import path (``atmos._app._batch._fit_job:fit_job``,
:data:`RENDER_JOB`), and appends each row as it comes.
"""

from ._manifest import KEY_COLUMNS, BatchJob, read_manifest
from ._pool import WORKER_ID_VARIABLE, LocalPool
from ._render_job import RENDER_JOB, render_job
from ._run import BatchSummary, run_batch
from ._table import ResultsTable

__all__ = [
    "KEY_COLUMNS",
    "RENDER_JOB",
    "WORKER_ID_VARIABLE",
    "BatchJob",
    "BatchSummary",
    "LocalPool",
    "ResultsTable",
    "read_manifest",
    "render_job",
    "run_batch",
]
