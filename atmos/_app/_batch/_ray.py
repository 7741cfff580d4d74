"""The Ray engine: the jobs of a batch as Ray tasks, on this machine or on a cluster.

:class:`RayEngine` has the local pool's interface, ``run(function, specs)`` yielding
``(index, row)`` pairs in completion order, so :func:`atmos._app._batch._run.run_batch` and the
``--ray ADDRESS`` option of ``atmos fit-batch`` / ``atmos render-batch`` use either alike.
Everything a scheduler does is Ray's: each job is one task (``num_cpus=1``, plus a GPU where
the cluster has them), Ray places it on a node with free resources, and a task whose worker
process dies (killed, out of memory, its node lost) is run again by Ray up to ``max_retries``
times; only a job that still has no result after that becomes a failed row here. The driver
only keeps a bounded number of tasks in flight (Ray's "limit pending tasks" pattern), so a
manifest of 10⁶ jobs does not become 10⁶ task specifications at once.

Compiled programs are reused: Ray keeps a task's worker process alive for later tasks of
the same job with the same runtime environment (``max_calls=0``, Ray's default for CPU
tasks), so the second fit of a given image size on a worker skips XLA's compilation like
the local pool's workers do. Each worker gets the thread limits of a one-thread pool worker
(:func:`task_environment`, through ``runtime_env["env_vars"]``, set before the worker
imports JAX), so N tasks on N cores do not oversubscribe them.

GPU tasks are the exception: Ray gives each task its GPU through ``CUDA_VISIBLE_DEVICES``
and, by default, retires a GPU task's worker after one call (``max_calls=1``) so that its
device memory is freed; a JAX process that stayed would keep the device it first saw. We
keep that default and point JAX's persistent compilation cache at a folder on each node
(:data:`GPU_COMPILATION_CACHE`), so a fresh worker loads the compiled program from disk
instead of compiling it again.

Starting a cluster
------------------
The same Python environment (``pip install 'atmos[ray]'``, the same atmos version) on every
node; then, on the head node::

    ray start --head --port=6379 --num-cpus=16

and on each other node::

    ray start --address=HEAD_HOST:6379

Submit a batch from any node of the cluster (paths in the manifest must be readable, and
the results folder writable, where the tasks run: a shared file system)::

    atmos fit-batch frames.csv -o results.parquet --ray HEAD_HOST:6379

``--ray local`` starts a private Ray instance on this machine for the batch (one CPU slot
per core, or ``--workers N``) and stops it afterwards. ``ray status`` shows the cluster's
nodes and use; ``ray stop`` on each node ends it.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from collections.abc import Iterable, Iterator

from ..._errors import InputError
from ._pool import WORKER_ID_VARIABLE, _worker_environment, import_function

#: JAX's persistent compilation cache for GPU tasks, one folder per node (under its temp dir).
GPU_COMPILATION_CACHE = os.path.join(tempfile.gettempdir(), "atmos-jax-cache")

#: Environment variables of JAX's persistent compilation cache (its folder, its thresholds):
#: a local instance's tasks get the driver's, so that they share compiled programs with it.
JAX_CACHE_VARIABLES = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_")

#: Default number of retries Ray makes of a task whose worker died (not of one that raised).
DEFAULT_MAX_RETRIES = 2


def task_environment() -> dict[str, str]:
    """Environment of every task's worker: the local pool's for a worker of one thread (one
    XLA/OpenMP/BLAS thread, one JAX CPU device; a task holds one CPU slot), without its worker id."""
    environment = _worker_environment(0, 1)
    environment.pop(WORKER_ID_VARIABLE)
    return environment


def _ray():
    """The ``ray`` module, or the one-line error of ``--ray`` without the extra."""
    try:
        import ray
    except ImportError:
        raise InputError("--ray", "needs the ray extra: pip install 'atmos[ray]'") from None
    return ray


def _run_job(function: str, spec: dict) -> dict:
    """Body of one Ray task: import ``function`` by path and apply it to ``spec``.

    The job function never raises (its own failures are rows); the worker's id (the first
    12 hex digits of Ray's) goes in ``ATMOS_BATCH_WORKER_ID`` as the local pool's workers have it.
    """
    import ray

    os.environ[WORKER_ID_VARIABLE] = ray.get_runtime_context().get_worker_id()[:12]
    return import_function(function)(spec)


def failed_row(message: str) -> dict:
    """The row of a job that produced none (its task failed past Ray's retries)."""
    return {"success": False, "message": message}


class RayEngine:
    """Run batch jobs as Ray tasks: locally (``"local"``) or on a running cluster.

    Parameters
    ----------
    address
        ``"local"``: start a private Ray instance on this machine (stopped by :meth:`close`);
        ``"auto"``, ``"HOST:PORT"`` (a head started with ``ray start --head``) or
        ``"ray://HOST:10001"`` (Ray Client): connect to that cluster. If this process is already
        connected to Ray (``ray.init`` was called), that connection is used whatever the address.
    workers
        CPU slots of a ``"local"`` instance (default: every core); ignored for a cluster,
        whose size is its nodes' ``--num-cpus``.
    gpus_per_job
        GPUs each task reserves (may be a fraction, e.g. 0.25 to share one GPU between four
        fits). ``None``: 1 when the cluster has any GPU, else 0.
    max_retries
        How often Ray reruns a task whose worker died; a task whose function raised is not
        rerun (job functions report failures as rows).
    in_flight
        Most tasks submitted and not yet collected; ``None``: four per CPU slot in the
        cluster, at least 16.

    Examples
    --------
    With ``specs`` a list of job specs; an illustration, not a doctest, since it starts a Ray
    cluster (``tests/test_batch_engines.py`` runs the engine)::

        engine = RayEngine("local", workers=2)
        rows = dict(engine.run("atmos._app._batch._fit_job:fit_job", specs))
        engine.close()
    """

    def __init__(self, address: str = "local", *, workers: int | None = None, gpus_per_job: float | None = None,
                 max_retries: int = DEFAULT_MAX_RETRIES, in_flight: int | None = None):
        if not isinstance(address, str) or not address.strip():
            raise InputError("--ray", f"must be 'local', 'auto' or HOST:PORT, got {address!r}")
        if workers is not None and workers < 1:
            raise InputError("--workers", f"must be ≥ 1, got {workers}")
        if gpus_per_job is not None and not gpus_per_job >= 0:
            raise InputError("gpus_per_job", f"must be ≥ 0, got {gpus_per_job}")
        if max_retries < 0:
            raise InputError("max_retries", f"must be ≥ 0, got {max_retries}")
        self.address = address.strip()
        self.workers = workers
        self.gpus_per_job = gpus_per_job
        self.max_retries = max_retries
        self.in_flight = in_flight
        self._owns_ray = False
        self._task = None
        self.gpus: float | None = None  # GPUs per task, once connected

    # -- connection ------------------------------------------------------------------------
    def _connect(self):
        """Start or join Ray once; the remote function with this engine's resources."""
        ray = _ray()
        if self._task is not None:
            return ray, self._task
        if not ray.is_initialized():
            options = dict(include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
            try:
                if self.address == "local":
                    ray.init(address="local", num_cpus=self.workers or os.cpu_count() or 1, **options)
                else:
                    ray.init(address=self.address, **options)
            except (ConnectionError, RuntimeError, ValueError) as error:
                raise InputError("--ray", f"cannot start or reach Ray at {self.address!r}: "
                                 f"{str(error).splitlines()[0] if str(error) else type(error).__name__}") from None
            self._owns_ray = True
        gpus = self.gpus_per_job
        if gpus is None:
            gpus = 1 if ray.cluster_resources().get("GPU", 0) > 0 else 0
        environment = task_environment()
        options = dict(num_cpus=1, num_gpus=gpus, max_retries=self.max_retries, retry_exceptions=False)
        if gpus:
            # A fresh worker per GPU task (Ray's default for GPUs); compiled programs from disk.
            environment.update(XLA_PYTHON_CLIENT_PREALLOCATE="false", JAX_COMPILATION_CACHE_DIR=GPU_COMPILATION_CACHE,
                               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
        else:
            # A CPU task on a GPU node must not take a device it did not reserve.
            environment["JAX_PLATFORMS"] = "cpu"
            options["max_calls"] = 0
        if self.address == "local":
            # Like multiprocessing's spawn: what the driver imports, a local worker imports.
            environment["PYTHONPATH"] = os.pathsep.join(_driver_path())
            # ... and, as a pool worker would, the driver's persistent compilation cache.
            environment.update({name: value for name, value in os.environ.items() if name.startswith(JAX_CACHE_VARIABLES)})
        self._task = ray.remote(runtime_env={"env_vars": environment}, **options)(_run_job)
        self.gpus = gpus
        return ray, self._task

    def slots(self) -> int:
        """CPU slots of the cluster (tasks it can run at once with no GPU limit)."""
        ray, _ = self._connect()
        return max(1, int(ray.cluster_resources().get("CPU", 1)))

    # -- the engine interface -----------------------------------------------------------------
    def run(self, function: str, specs: Iterable[dict]) -> Iterator[tuple[int, dict]]:
        """Run ``function(spec)`` as one Ray task per spec; ``(index, row)`` as tasks finish.

        Parameters
        ----------
        function
            ``"module:name"`` of a top-level function ``spec -> row`` importable on every node.
        specs
            JSON-serialisable job descriptions.

        Yields
        ------
        (int, dict)
            Index into ``specs`` and the row, in completion order. A task that failed past
            Ray's retries (or whose function raised) yields :func:`failed_row` with Ray's
            error in ``message``. Closing the iterator early (an interrupted batch) cancels
            the tasks still pending.
        """
        ray, task = self._connect()
        specs = list(specs)
        window = self.in_flight or max(16, 4 * self.slots())
        pending: dict = {}
        submitted = 0
        try:
            while submitted < len(specs) or pending:
                while submitted < len(specs) and len(pending) < window:
                    pending[task.remote(function, specs[submitted])] = submitted
                    submitted += 1
                ready, _ = ray.wait(list(pending), num_returns=1)
                ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=0) if len(pending) > 1 \
                    else (ready, None)
                for ref in ready:
                    index = pending.pop(ref)
                    try:
                        row = ray.get(ref)
                    except ray.exceptions.RayError as error:
                        row = failed_row(_error_line(error))
                    yield index, row
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        """Stop the Ray instance this engine started (a joined cluster keeps running)."""
        if self._owns_ray:
            _ray().shutdown()
            self._owns_ray = False
        self._task = None

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()


def _driver_path() -> list[str]:
    """This process's import path less the interpreter's own folders (a worker has those)."""
    own = {os.path.realpath(p) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix)}
    folders = []
    for entry in sys.path:
        folder = os.path.realpath(entry or os.getcwd())
        if os.path.isdir(folder) and not any(folder == p or folder.startswith(p + os.sep) for p in own):
            folders.append(folder)
    return list(dict.fromkeys(folders))


def _error_line(error: BaseException) -> str:
    """One line for the table: what failed, the exception's class and its first line.

    A task whose function raised carries the original exception as ``cause`` (job functions
    should not raise: an import error of ``function`` is the usual case).
    """
    cause = getattr(error, "cause", None)
    if isinstance(cause, BaseException):
        prefix, error = "job function raised", cause
    else:
        prefix = "ray"
    text = str(error).strip().splitlines()
    return f"{prefix}: {type(error).__name__}: {text[0] if text else ''}".rstrip(": ")
