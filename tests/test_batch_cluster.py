"""A batch on a multi-node Ray cluster that loses a node, and a driver killed and restarted
(issue 24).

``ray.cluster_utils.Cluster`` starts a real three-node cluster on this machine (loopback
only): a head and two worker nodes of one CPU each, each its own raylet, object store and
worker processes. Twelve fits of 8×6 targets run through :class:`RayEngine` connected to
it, and one worker node is killed (``remove_node(allow_graceful=False)``: its raylet and
workers SIGKILLed, as when a machine drops off the network) once the fourth row is in. Ray
reruns the tasks that were on it (``max_retries``); the table must have every job's row
exactly once, and the same values, bit for bit, as the local pool's table of the same
manifest (both run each fit in a one-thread worker process: the same program on the same
bytes). Then ``atmos fit-batch --ray ADDRESS`` is started as its own process, SIGKILLed once
its journal holds three rows, and started again: the rerun skips what the journal kept and
completes the table, each key once.

What happens when the *head* dies is documented in docs/batch.md rather than tested: the
head holds the cluster's control store (GCS), and without Ray's GCS fault tolerance (an
external Redis) the cluster ends with it; a driver's Ray calls then fail, the batch stops with
its journal intact, and rerunning the command against a new cluster resumes it.

Every process shares one fresh JAX persistent compilation cache (this module's), so a
worker's first fit loads the program the first one compiled.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from batch_cases import shared_compilation_cache, write_fit_manifest  # noqa: F401 (a fixture)
from conftest import ATMOS_WITH_DEFAULT_SIGNALS, require_module

import atmos
from atmos._app._batch import LocalPool, ResultsTable, read_manifest, run_batch
from atmos._app._batch._fit_job import FIT_JOB, fit_job_spec

pytestmark = [pytest.mark.slow, pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")]

FRAMES = 12
#: Columns that legitimately differ between runs: the job's wall time and its worker's name.
PER_RUN = ("seconds", "worker")


@pytest.fixture(scope="module")
def batch_folder(tmp_path_factory) -> Path:
    """A manifest of 12 fits: 8×6 renders of ``earth_limb_noon`` with K_R and K_M varied, each
    fitted for K_R and K_M from one start 30% off; the scene is in each EXR."""
    return write_fit_manifest(tmp_path_factory.mktemp("cluster-batch"), FRAMES, 8, 6)


@pytest.fixture(scope="module")
def cluster():
    """A head and two worker nodes of one CPU each, on loopback."""
    require_module("ray", "the Ray batch engine (dev extra ray)")
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    workers = [cluster.add_node(num_cpus=1) for _ in range(2)]
    cluster.wait_for_nodes()
    yield cluster, workers
    cluster.shutdown()


@pytest.fixture(scope="module")
def pooled(batch_folder) -> list[dict]:
    """The manifest's table from the local pool (2 one-thread workers): the reference."""
    with LocalPool(2, threads=1) as pool:
        return _table(pool, _copy(batch_folder, "pool"), "pool")


class LosingANode:
    """The engine, except that it kills ``node`` once ``after`` rows have come back."""

    def __init__(self, engine, cluster, node, after: int):
        self.engine, self.cluster, self.node, self.after = engine, cluster, node, after
        self.removed_at = None

    def slots(self) -> int:
        return self.engine.slots()

    def run(self, function, specs):
        for count, item in enumerate(self.engine.run(function, specs), start=1):
            yield item
            if count == self.after:
                self.cluster.remove_node(self.node, allow_graceful=False)
                self.removed_at = count


def _copy(batch_folder: Path, name: str) -> Path:
    folder = batch_folder.parent / f"{batch_folder.name}-{name}"
    shutil.copytree(batch_folder, folder)
    return folder


def _table(engine, folder: Path, name: str, **grouping) -> list[dict]:
    jobs = read_manifest(folder / "manifest.csv", "fit", job_spec=fit_job_spec)
    with ResultsTable(folder / f"{name}.parquet") as table:
        summary = run_batch(jobs, table, engine, FIT_JOB, progress=False, **grouping)
    assert (summary.done, summary.failed, summary.skipped) == (FRAMES, 0, 0)
    return pq.read_table(folder / f"{name}.parquet").to_pylist()


def _keys() -> list[str]:
    return [f"frames/frame_{i:02d}.exr" for i in range(FRAMES)]


def _without_per_run(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in PER_RUN} for row in rows]


def test_a_batch_survives_losing_a_node_with_every_row_once_and_the_pools_values(cluster, batch_folder, pooled):
    """Twelve fits on the three-node cluster, a worker node killed after the fourth row:
    every key has exactly one row, every fit converged, the node's processes are dead, and the table equals the local pool's (2 one-thread workers) but for seconds and worker."""
    from atmos._app._batch._ray import RayEngine

    ray_cluster, workers = cluster
    with RayEngine(ray_cluster.address) as engine:
        assert engine.slots() == 3
        losing = LosingANode(engine, ray_cluster, workers[0], after=4)
        rows = _table(losing, _copy(batch_folder, "cluster"), "cluster")
    # Its raylet, object store and workers are gone (the control store notices only after its
    # health checks time out, ~15 s later: not waited for).
    assert losing.removed_at == 4 and workers[0] not in ray_cluster.list_all_nodes()
    assert not workers[0].any_processes_alive()
    assert [row["target"] for row in rows] == _keys()  # each job once, sorted by key
    assert all(row["success"] for row in rows), [row["message"] for row in rows]
    assert _without_per_run(rows) == _without_per_run(pooled)


def test_grouped_jobs_on_the_cluster_give_the_one_at_a_time_values(cluster, batch_folder, pooled):
    """The same twelve fits as three groups of four (one per CPU slot of the two nodes left),
    each a Ray task of fit_group_job (one fitting.fit_batch): every key once, every fit
    converged, the values those of one fit at a time on the local pool to 1e-8 relative."""
    import numpy as np

    from atmos._app._batch._fit_job import FIT_GROUP_JOB, group_key
    from atmos._app._batch._ray import RayEngine

    ray_cluster, _ = cluster
    with RayEngine(ray_cluster.address) as engine:
        rows = _table(engine, _copy(batch_folder, "groups"), "groups", group_function=FIT_GROUP_JOB,
                      group_key=group_key, group_size=4)
    assert [row["target"] for row in rows] == _keys()
    assert all(row["success"] for row in rows), [row["message"] for row in rows]
    for mine, theirs in zip(rows, pooled, strict=True):
        for key in atmos.PARAMETER_KEYS:
            np.testing.assert_allclose(mine[key], theirs[key], rtol=1e-8, err_msg=key)


def test_a_killed_driver_resumes_from_its_journal(cluster, batch_folder):
    """``atmos fit-batch --ray ADDRESS`` SIGKILLed once its journal holds two rows, then run
    again: the second run skips the journaled jobs, fits the rest, and the table has every key
    exactly once, every fit converged.

    The journal is polled every 10 ms: with the cluster's workers warm (their programs loaded
    by the tests before), the twelve fits on two slots took under the 0.2 s of the earlier
    poll once, and the driver was killed after its last row."""
    ray_cluster, _ = cluster
    folder = _copy(batch_folder, "driver")
    table = folder / "fits.parquet"
    journal = table.with_name(table.name + ".journal.jsonl")
    command = [sys.executable, "-c", ATMOS_WITH_DEFAULT_SIGNALS, "fit-batch", str(folder / "manifest.csv"), "-o", str(table),
               "--ray", ray_cluster.address, "--group-size", "1", "--quiet"]
    driver = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and driver.poll() is None:
            if journal.is_file() and journal.read_bytes().count(b"\n") >= 2:
                break
            time.sleep(0.01)
        assert driver.poll() is None, driver.communicate()
        driver.send_signal(signal.SIGKILL)
        driver.wait(timeout=30)
    finally:
        if driver.poll() is None:
            driver.kill()
    kept = journal.read_bytes().count(b"\n")
    assert 2 <= kept < FRAMES
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{kept} already in the table" in rerun.stdout, rerun.stdout
    rows = pq.read_table(table).to_pylist()
    assert [row["target"] for row in rows] == _keys()
    assert all(row["success"] for row in rows), [row["message"] for row in rows]
