"""The batch core (issue 15): manifests, the results table, resuming, failures as rows,
interrupts, the progress line and the command line's bad input.

Most tests run no fit and no render: the engine is :class:`ScriptedEngine`, which runs job
functions in this process (or yields scripted rows), or a :class:`atmos._app._batch.LocalPool`
of trivial job functions defined here (its spawned workers import this module). Two tests
run real tiny jobs: a fit of an 8×6 target stopped after one step (a fit that does not
converge is a row), and ``atmos render-batch`` of a two-image random sweep through one
worker (the whole command line, resumed). The engines' agreement on real fits, with a killed
worker, is tests/test_batch_engines.py.
"""

from __future__ import annotations

import csv
import json
import multiprocessing
import os
import signal
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

import atmos
from atmos import InputError
from atmos._app._batch import LocalPool, ResultsTable, read_manifest, run_batch
from atmos._app._batch import _run as batch_run
from atmos._app._batch._fit_job import FIT_JOB, fit_job, fit_job_spec, fit_row
from atmos._app._batch._pool import ATTEMPTS, import_function
from atmos._app._cli import main
from atmos.internal import dumps_json, write_text_atomic

DATA = Path(__file__).resolve().parents[1] / "data_synthetic"
#: Default free parameters of ``atmos fit`` (and so of a fit manifest without ``free``).
FIT_DEFAULT_FREE = "K_R,K_M,g,H_R,H_M"
#: This module as the pool's workers import it (pytest puts tests/ on sys.path).
HERE = __name__


# --- job functions for the engines (top level: the pool's workers import them by name) -------

def echo_job(spec: dict) -> dict:
    """A trivial job: its row is the spec's ``value``, successful."""
    return {"success": True, "message": "ok", "value": spec["value"], "pid": os.getpid()}


def raising_job(spec: dict) -> dict:
    """A job function that breaks the rule and raises."""
    raise ValueError(f"no good: {spec['value']}")


def dying_job(spec: dict) -> dict:
    """A job whose worker dies every time it runs it (SIGKILL, as the OOM killer does)."""
    os.kill(os.getpid(), signal.SIGKILL)


def dispatching_job(spec: dict) -> dict:
    """The job function named by the spec's ``function`` (one batch, several behaviours)."""
    return globals()[spec["function"]](spec)


def interrupting_job(spec: dict) -> dict:
    """Sends SIGINT to the batch's process (a Ctrl-C arriving while this job runs), then
    stays busy long enough that the interrupt finds it running."""
    os.kill(os.getppid(), signal.SIGINT)
    time.sleep(60)
    return echo_job(spec)


class ScriptedEngine:
    """An in-process engine: runs ``function`` on each spec in order (``rows`` given:
    yields those instead), recording what it was asked to run; ``interrupt_after`` raises
    KeyboardInterrupt (a Ctrl-C during the engine's wait) after that many rows; ``check``
    is called before each row is yielded with the number of rows yielded so far."""

    def __init__(self, interrupt_after: int | None = None, check=None):
        self.interrupt_after = interrupt_after
        self.check = check
        self.ran: list[dict] = []
        self.closed = False

    def run(self, function, specs):
        job = import_function(function)
        try:
            for index, spec in enumerate(specs):
                if index == self.interrupt_after:
                    raise KeyboardInterrupt
                if self.check is not None:
                    self.check(index)
                self.ran.append(spec)
                yield index, job(spec)
        finally:
            self.closed = True


def echo_jobs(n: int):
    """``n`` trivial render-kind jobs keyed ``job-00`` … (the table's key column is ``key``)."""
    return [atmos._app._batch.BatchJob(f"job-{i:02d}", "render", {"value": i}) for i in range(n)]


def table_keys(path: Path) -> list[str]:
    with open(path, newline="", encoding="utf-8") as f:
        return [row["key"] for row in csv.DictReader(f)]


# --- fixtures ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def frames(tmp_path_factory) -> Path:
    """A folder with three 8×6 EXRs of ``earth_limb_noon`` written by atmos (the scene in each
    header, K_R varied), a start parameter file and a scene file."""
    folder = tmp_path_factory.mktemp("frames")
    (folder / "frames").mkdir()
    scene = atmos.load_scene(DATA / "earth_limb_noon.scene.json")
    scene = scene.replace(camera=scene.camera.resized(8, 6))
    truth = scene.atmosphere
    for i in range(3):
        frame = scene.replace(atmosphere=truth.replace(K_R=truth.K_R * (0.9 + 0.1 * i)))
        atmos.write_image(folder / "frames" / f"frame_{i}.exr", frame.render(), scene=frame)
    write_text_atomic(folder / "start.json", dumps_json(truth.replace(K_R=truth.K_R * 1.3).to_dict()))
    write_text_atomic(folder / "scene.json", dumps_json(scene.to_dict()))
    return folder


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


# --- fit manifests ------------------------------------------------------------------------------

def test_csv_fit_manifest_resolves_paths_against_its_folder_and_defaults_the_rest(frames, tmp_path, monkeypatch):
    """Paths in a manifest are relative to the manifest, not to the working directory; a row
    with only a target (an atmos EXR, its scene in the header) takes ``atmos fit``'s defaults;
    a cell is parsed as its option is (``max_steps`` a whole number, ``initial`` a file)."""
    manifest = write(frames / "manifest.csv", "target,initial,max_steps\n"
                                               "frames/frame_0.exr,,\n"
                                               "frames/frame_1.exr,start.json,7\n")
    monkeypatch.chdir(tmp_path)  # somewhere else
    jobs = read_manifest(manifest, "fit", job_spec=fit_job_spec)
    assert [job.key for job in jobs] == ["frames/frame_0.exr", "frames/frame_1.exr"]
    first, second = (job.spec for job in jobs)
    assert first["target"] == str((frames / "frames/frame_0.exr").resolve())
    assert (first["scene"], first["initial"], first["free"], first["max_steps"]) == (None, None, FIT_DEFAULT_FREE, 100)
    assert second["initial"] == str((frames / "start.json").resolve())
    assert second["max_steps"] == 7
    assert all(job.kind == "fit" for job in jobs)
    json.dumps([job.spec for job in jobs])  # a spec travels to a worker as data


def test_json_lines_fit_manifest_makes_the_same_jobs_as_csv(frames):
    """The same rows as CSV and as JSON Lines (``free`` as a list, a number as a number)
    give the same jobs."""
    csv_manifest = write(frames / "same.csv", 'target,free,max_steps\nframes/frame_0.exr,"K_R,K_M",12\n'
                                               "frames/frame_2.exr,g,30\n")
    jsonl_manifest = write(frames / "same.jsonl", '{"target": "frames/frame_0.exr", "free": ["K_R", "K_M"], "max_steps": 12}\n'
                                                   "\n"
                                                   '{"target": "frames/frame_2.exr", "free": "g", "max_steps": "30"}\n')
    assert (read_manifest(csv_manifest, "fit", job_spec=fit_job_spec)
            == read_manifest(jsonl_manifest, "fit", job_spec=fit_job_spec))


BAD_FIT_ROWS = [
    # (manifest text, line, column, a fragment of the rule): one per kind of mistake.
    ("target,colour\nframes/frame_0.exr,red\n", 2, "colour", "is not a column of a fit manifest"),
    ("target,max_steps\nframes/frame_0.exr,10\nframes/frame_1.exr,many\n", 3, "max_steps", "whole number"),
    ("target,max_steps\n,10\n", 2, "target", "is required"),
    ("target,free\nframes/frame_0.exr,\"K_R,bogus\"\n", 2, "free", "bogus"),
    ("target\nframes/missing.exr\n", 2, "target", "file does not exist"),
    ("target\nframes/frame_0.exr\n./frames/frame_0.exr\n", 3, "target", "repeats line 2"),
    ("target\nframes/photo.png\n", 2, "target", "not an EXR written by atmos"),
    ("target,initial\nframes/frame_0.exr,no_such_preset\n", 2, "initial", "preset"),
]


@pytest.mark.parametrize(("text", "line", "column", "rule"), BAD_FIT_ROWS, ids=[r[3].split()[0] + f"-{r[2]}" for r in BAD_FIT_ROWS])
def test_a_bad_fit_manifest_row_is_an_input_error_naming_its_line_and_column(frames, text, line, column, rule):
    """Every row is checked before any job runs, and the error says where: the manifest, the
    line (as an editor counts them, the header being line 1) and the column."""
    write(frames / "frames" / "photo.png", "not even a PNG")  # exists; a PNG carries no scene
    manifest = write(frames / "bad.csv", text)
    with pytest.raises(InputError) as error:
        read_manifest(manifest, "fit", job_spec=fit_job_spec)
    assert error.value.field == f"{manifest} line {line}: {column}"
    assert rule in error.value.rule


@pytest.mark.parametrize(("name", "text", "rule"), [
    ("empty.csv", "target\n", "holds no jobs"),
    ("blank.csv", "", "is empty"),
    ("manifest.txt", "target\nframes/frame_0.exr\n", "must end in .csv, .jsonl"),
    ("list.jsonl", '["frames/frame_0.exr"]\n', "must be a JSON object"),
], ids=["no-jobs", "no-header", "suffix", "not-an-object"])
def test_a_bad_manifest_file_is_an_input_error_naming_it(frames, name, text, rule):
    """Whole-file mistakes name the file (a JSON Lines line also its line)."""
    manifest = write(frames / name, text)
    with pytest.raises(InputError) as error:
        read_manifest(manifest, "fit", job_spec=fit_job_spec)
    assert error.value.field.startswith(str(manifest))
    assert rule in error.value.rule


# --- render manifests and sweeps -------------------------------------------------------------

def test_render_manifest_rows_take_options_and_parameter_overrides(frames, tmp_path):
    """A render row: the scene relative to the manifest, the output inside the output folder,
    ``atmos render`` options parsed, schema keys checked (an RGB key as ``a,b,c``)."""
    manifest = write(frames / "renders.csv", "scene,output,width,K_R,sun_intensity\n"
                                              "scene.json,sky/a.png,4,0.0003,\"20,21,22\"\n"
                                              "frames/frame_0.exr,b.exr,,,\n")
    jobs = read_manifest(manifest, "render", output_folder=tmp_path / "out")
    assert [job.key for job in jobs] == ["sky/a.png", "b.exr"]
    a, b = (job.spec for job in jobs)
    assert a["scene"] == str((frames / "scene.json").resolve())
    assert a["output"] == str((tmp_path / "out" / "sky/a.png").resolve())
    assert a["options"]["width"] == 4
    assert a["parameters"]["K_R"] == pytest.approx(0.0003)
    assert a["parameters"]["sun_intensity"] == pytest.approx([20, 21, 22])
    assert b["parameters"] == {}


@pytest.mark.parametrize(("text", "column", "rule"), [
    ("scene,output\nscene.json,../escape.exr\n", "output", "inside the output folder"),
    ("scene,output,g\nscene.json,a.exr,1.5\n", "g", "g"),
    ("scene,output,width\nscene.json,a.exr,0\n", "width", "between 1 and 65536"),
    ("output\na.exr\n", "scene", "is required"),
], ids=["escaping-output", "invalid-g", "zero-width", "no-scene"])
def test_a_bad_render_row_names_its_line_and_column(frames, tmp_path, text, column, rule):
    manifest = write(frames / "bad_renders.csv", text)
    with pytest.raises(InputError) as error:
        read_manifest(manifest, "render", output_folder=tmp_path)
    assert error.value.field == f"{manifest} line 2: {column}"
    assert rule in error.value.rule


def sweep(frames: Path, name: str, **definition) -> Path:
    return write(frames / name, json.dumps({"scene": "scene.json", **definition}))


def test_grid_sweep_takes_every_combination_including_the_range_ends(frames, tmp_path):
    """A grid of 3 K_R values (the range's ends and middle) × 2 listed g values is 6 images,
    named by the pattern, each with its own parameters; every combination once."""
    path = sweep(frames, "grid.json", sweep="grid", parameters={"K_R": [1e-4, 3e-4], "g": {"values": [0.7, 0.8]}},
                 steps=3, output="grid_{index}.exr", width=4, height=3)
    jobs = read_manifest(path, "render", output_folder=tmp_path)
    assert [job.key for job in jobs] == [f"grid_{i}.exr" for i in range(6)]
    combos = {(job.spec["parameters"]["K_R"], job.spec["parameters"]["g"]) for job in jobs}
    assert sorted({k for k, _ in combos}) == pytest.approx([1e-4, 2e-4, 3e-4])
    assert len(combos) == 6 and {g for _, g in combos} == {0.7, 0.8}
    assert all(job.spec["options"]["width"] == 4 for job in jobs)


def test_random_sweep_is_reproducible_from_its_seed_and_stays_in_its_ranges(frames, tmp_path):
    """The same seed gives the same draws, another seed others; every draw lies in its range
    (a ``"slider"`` range is the schema's slider range, each RGB channel drawn on its own)."""
    definition = dict(sweep="random", parameters={"g": [0.5, 0.9], "sun_intensity": "slider"}, count=5)
    one = read_manifest(sweep(frames, "r3.json", seed=3, **definition), "render", output_folder=tmp_path)
    again = read_manifest(sweep(frames, "r3b.json", seed=3, **definition), "render", output_folder=tmp_path)
    other = read_manifest(sweep(frames, "r4.json", seed=4, **definition), "render", output_folder=tmp_path)
    draws = [job.spec["parameters"] for job in one]
    assert draws == [job.spec["parameters"] for job in again]
    assert draws != [job.spec["parameters"] for job in other]
    lo, hi = atmos._schema.parameter("sun_intensity").slider
    for d in draws:
        assert 0.5 <= d["g"] <= 0.9
        assert len(d["sun_intensity"]) == 3 and all(lo <= v <= hi for v in d["sun_intensity"])
        assert len(set(d["sun_intensity"])) == 3  # channels drawn independently
    assert len({d["g"] for d in draws}) == 5


@pytest.mark.parametrize(("definition", "field", "rule"), [
    (dict(sweep="grid", parameters={"g": [0.5, 1.5]}, steps=2), "parameters.g", "leaves the valid range"),
    (dict(sweep="grid", parameters={"g": [0.5, 0.9]}), "steps", "is required"),
    (dict(sweep="random", parameters={"g": {"values": [0.5]}}, count=2), "parameters.g", "not values"),
    (dict(sweep="random", parameters={"g": [0.5, 0.9]}), "count", "is required"),
    (dict(sweep="grid", parameters={"g": [0.5, 0.9]}, steps=2, output="same.exr"), "output", "put {index} in it"),
    (dict(sweep="spiral", parameters={"g": [0.5, 0.9]}), "sweep", "grid or random"),
    (dict(sweep="grid", parameters={"gee": [0.5, 0.9]}, steps=2), "parameters.gee", "is not a parameter"),
], ids=["outside-schema", "grid-without-steps", "random-values", "random-without-count", "one-name", "kind",
        "unknown-key"])
def test_a_bad_sweep_is_an_input_error_naming_its_key(frames, tmp_path, definition, field, rule):
    path = sweep(frames, "bad_sweep.json", **definition)
    with pytest.raises(InputError) as error:
        read_manifest(path, "render", output_folder=tmp_path)
    assert error.value.field == f"{path}: {field}"
    assert rule in error.value.rule


# --- the results table --------------------------------------------------------------------------

ROWS = [
    {"key": "b", "success": True, "message": "ok", "loss": 0.25, "rgb": [1.0, 2.0, 3.0], "steps": 4},
    {"key": "a", "success": False, "message": "failed, badly", "loss": None, "rgb": None, "steps": None},
]


def test_table_format_follows_the_suffix(tmp_path):
    """``.parquet``: a real Parquet file (lists stay lists, nulls null); ``.csv``: text with
    ``a,b,c`` lists, ``true``/``false`` and empty cells for missing values; rows sorted by key.
    Any other suffix is refused naming ``-o``."""
    for suffix in (".parquet", ".csv"):
        with ResultsTable(tmp_path / f"t{suffix}") as table:
            table.append(ROWS)
    parquet = pq.read_table(tmp_path / "t.parquet").to_pylist()
    assert parquet == sorted(ROWS, key=lambda row: row["key"])
    with open(tmp_path / "t.csv", newline="", encoding="utf-8") as f:
        text_rows = list(csv.DictReader(f))
    assert [row["key"] for row in text_rows] == ["a", "b"]
    assert text_rows[1] == {"key": "b", "success": "true", "message": "ok", "loss": "0.25", "rgb": "1.0,2.0,3.0", "steps": "4"}
    assert text_rows[0]["rgb"] == text_rows[0]["loss"] == "" and text_rows[0]["message"] == "failed, badly"
    with pytest.raises(InputError) as error:
        ResultsTable(tmp_path / "t.txt")
    assert error.value.field == "-o" and ".parquet or .csv" in error.value.rule


def test_a_fit_row_has_every_fitted_key_with_its_sigma_and_the_outcome_columns(tmp_path):
    """A failed fit's row (here: a target replaced by garbage after the manifest was read)
    has every column a successful one has: ``target``, each schema key and ``<key>_sigma``,
    ``success``, ``message``, ``steps``, ``loss``, ``seconds``; only success and message are set."""
    broken = write(tmp_path / "broken.exr", "not an EXR")
    row = fit_job({"key": "broken.exr", "target": str(broken)})
    expected = {"target", "success", "message", "steps", "loss", "seconds"}
    expected |= {*atmos.PARAMETER_KEYS, *(f"{key}_sigma" for key in atmos.PARAMETER_KEYS)}
    assert expected <= set(row)
    assert set(row) == set(fit_row("x", message="m")) | {"seconds", "worker"}
    assert row["target"] == "broken.exr" and row["success"] is False
    assert row["message"] and "\n" not in row["message"] and row["seconds"] >= 0
    assert row["K_R"] is None and row["steps"] is None


def test_rows_are_on_disk_as_each_job_finishes(tmp_path, monkeypatch):
    """Before the engine hands over job k's row, the journal holds the k rows before it,
    and (with a rewrite interval of 0, not stretched by the rewrites' duration) the table
    itself holds them too."""
    path = tmp_path / "results.csv"
    monkeypatch.setattr(atmos._app._batch._table, "REWRITE_FACTOR", 0.0)
    seen = []

    def check(k):
        journal = path.with_name(path.name + ".journal.jsonl").read_text().splitlines()
        seen.append((len(journal), len(table_keys(path)) if path.exists() else 0))

    with ResultsTable(path, interval=0.0) as table:
        run_batch(echo_jobs(4), table, ScriptedEngine(check=check), f"{HERE}:echo_job", progress=False)
    assert seen == [(0, 0), (1, 1), (2, 2), (3, 3)]
    assert table_keys(path) == [f"job-{i:02d}" for i in range(4)]


def test_table_rewrites_wait_ten_times_the_last_rewrite(tmp_path, monkeypatch):
    """A large table is not rewritten at every interval: the wait is at least REWRITE_FACTOR
    times the last rewrite's duration (here made huge), while the journal has every row."""
    path = tmp_path / "results.csv"
    monkeypatch.setattr(atmos._app._batch._table, "REWRITE_FACTOR", 1e9)
    with ResultsTable(path, interval=0.0) as table:
        table.append([ROWS[0]])  # the first rewrite: nothing to wait for
        table.append([ROWS[1]])  # within 1e9 × the first rewrite's duration
        assert table_keys(path) == ["b"]
        assert len(table.journal_path.read_text().splitlines()) == 2
    assert table_keys(path) == ["a", "b"]  # closing writes it


def test_rerunning_skips_finished_jobs_and_retry_failed_reruns_failures(tmp_path):
    """A rerun over the same table runs only the jobs it lacks (here one added to the
    manifest); ``retry_failed`` also runs those whose row failed, the new row replacing it."""
    path = tmp_path / "results.csv"
    jobs = echo_jobs(3)
    with ResultsTable(path) as table:
        first = run_batch(jobs, table, ScriptedEngine(), f"{HERE}:echo_job", progress=False)
    assert (first.done, first.failed, first.skipped) == (3, 0, 0)
    more = [*jobs, atmos._app._batch.BatchJob("job-03", "render", {"value": 3})]
    engine = ScriptedEngine()
    with ResultsTable(path) as table:
        second = run_batch(more, table, engine, f"{HERE}:echo_job", progress=False)
    assert [spec["value"] for spec in engine.ran] == [3]
    assert (second.done, second.skipped) == (1, 3)
    assert table_keys(path) == [f"job-{i:02d}" for i in range(4)]
    # A failure, then its retry.
    with ResultsTable(path) as table:
        table.append([{"key": "job-01", "success": False, "message": "it broke"}])
    engine = ScriptedEngine()
    with ResultsTable(path) as table:
        retried = run_batch(more, table, engine, f"{HERE}:echo_job", progress=False, retry_failed=True)
        assert table.rows()[1]["success"] is True
    assert [spec["value"] for spec in engine.ran] == [1] and retried.skipped == 3


def test_a_torn_last_journal_line_is_dropped_and_its_job_runs_again(tmp_path):
    """A kill during a journal write leaves half a line: the next open drops it, keeps the
    complete rows, and the job of the torn row runs again."""
    path = tmp_path / "results.csv"
    journal = path.with_name(path.name + ".journal.jsonl")
    journal.write_text(json.dumps({"key": "job-00", "success": True, "message": "ok"}) + "\n" + '{"key": "job-01", "succ')
    engine = ScriptedEngine()
    with ResultsTable(path) as table:
        summary = run_batch(echo_jobs(2), table, engine, f"{HERE}:echo_job", progress=False)
    assert [spec["value"] for spec in engine.ran] == [1] and summary.skipped == 1
    assert [json.loads(line)["key"] for line in journal.read_text().splitlines()] == ["job-00", "job-01"]


def test_a_table_held_by_one_batch_is_refused_to_another(tmp_path):
    """Two batches appending to one table would interleave; the second is an InputError."""
    with ResultsTable(tmp_path / "results.parquet"):
        with pytest.raises(InputError) as error:
            ResultsTable(tmp_path / "results.parquet")
    assert "in use by another batch" in error.value.rule


# --- failures and interrupts on the local pool --------------------------------------------------

def test_a_raising_job_and_a_dying_worker_become_rows_and_the_batch_goes_on(tmp_path):
    """On the local pool, one batch: a job function that raises gives a row with its error;
    a job that kills its worker on every attempt gives a row saying so once ATTEMPTS workers
    died; the jobs before and after it succeed, on the remaining or replacement workers."""
    path = tmp_path / "results.csv"
    functions = ["echo_job", "raising_job", "dying_job", "echo_job"]
    jobs = [atmos._app._batch.BatchJob(f"job-{i}", "render", {"value": i, "function": f}) for i, f in enumerate(functions)]
    with ResultsTable(path) as table, LocalPool(2, threads=1) as pool:
        summary = run_batch(jobs, table, pool, f"{HERE}:dispatching_job", progress=False)
        rows = table.rows()
    assert (summary.done, summary.failed) == (2, 2)
    assert [row["key"] for row in rows] == ["job-0", "job-1", "job-2", "job-3"]
    assert rows[0]["success"] and rows[3]["success"]
    assert rows[1] == {"key": "job-1", "success": False, "message": "ValueError: no good: 1"}
    assert rows[2]["success"] is False
    assert f"died on each of {ATTEMPTS} attempts" in rows[2]["message"] and "SIGKILL" in rows[2]["message"]


def test_ctrl_c_leaves_a_consistent_table_that_a_rerun_completes(tmp_path):
    """An interrupt after two of five rows: the KeyboardInterrupt reaches the caller, the
    engine is closed, the table on disk holds exactly the two finished rows, and the rerun
    runs the other three only."""
    path = tmp_path / "results.parquet"
    engine = ScriptedEngine(interrupt_after=2)
    with pytest.raises(KeyboardInterrupt), ResultsTable(path, interval=3600) as table:
        run_batch(echo_jobs(5), table, engine, f"{HERE}:echo_job", progress=False)
    assert engine.closed
    assert [row["key"] for row in pq.read_table(path).to_pylist()] == ["job-00", "job-01"]
    engine = ScriptedEngine()
    with ResultsTable(path) as table:
        summary = run_batch(echo_jobs(5), table, engine, f"{HERE}:echo_job", progress=False)
    assert [spec["value"] for spec in engine.ran] == [2, 3, 4] and summary.skipped == 2
    assert [row["value"] for row in pq.read_table(path).to_pylist()] == [0, 1, 2, 3, 4]


def test_ctrl_c_during_a_pool_batch_stops_its_workers(tmp_path, signals_not_ignored):
    """A real SIGINT to the batch's process while a pool worker runs a job: the batch raises
    KeyboardInterrupt, the busy worker is stopped (no child process outlives the pool), and
    the table holds the rows finished before (none here) and is a valid table."""
    path = tmp_path / "results.csv"
    jobs = [atmos._app._batch.BatchJob("job-0", "render", {"value": 0})]
    before = set(multiprocessing.active_children())
    with pytest.raises(KeyboardInterrupt), ResultsTable(path) as table, LocalPool(1, threads=1) as pool:
        run_batch(jobs, table, pool, f"{HERE}:interrupting_job", progress=False)
    assert set(multiprocessing.active_children()) <= before
    assert path.read_text() == "\n"  # a table of no rows yet: the interrupted job will run again


# --- a fit that does not converge --------------------------------------------------------------

def test_a_fit_that_does_not_converge_is_a_row_with_its_message(frames):
    """One Levenberg–Marquardt step from a start 30% off: no convergence, a row with
    ``success`` False, the solver's message, one step, the values reached and a loss."""
    manifest = write(frames / "one_step.csv", "target,initial,free,max_steps\nframes/frame_0.exr,start.json,K_R,1\n")
    (job,) = read_manifest(manifest, "fit", job_spec=fit_job_spec)
    row = import_function(FIT_JOB)(job.spec)
    assert row["success"] is False, row
    assert row["message"] and row["message"] != "converged"
    assert row["steps"] == 1 and np.isfinite(row["loss"]) and np.isfinite(row["K_R"])


# --- the progress line ---------------------------------------------------------------------------

def test_progress_line_shows_jobs_done_failures_and_eta(monkeypatch, capsys):
    """3 of 10 jobs in 30 s is 10 s a job, so 70 s are left: ``ETA 0:01:10``; jobs done
    before the run are said apart. Without a terminal, a line every tenth of the jobs; on a
    terminal the line is rewritten in place."""
    clock = iter([0.0, 30.0, 45.0])
    monkeypatch.setattr(batch_run.time, "perf_counter", lambda: next(clock))
    line = batch_run._ProgressLine("atmos fit-batch", 10, skipped=4)
    line.tty = False
    line.update(3, 1)
    assert capsys.readouterr().err == "atmos fit-batch: 3/10 jobs (4 done before), 1 failed, 30 s, ETA 0:01:10\n"
    line.tty = True
    line.update(4, 1)
    err = capsys.readouterr().err
    assert err.startswith("\r") and err.endswith("\033[K") and "4/10 jobs" in err and "ETA 0:01:08" in err


def test_progress_line_without_a_terminal_prints_every_tenth_and_the_end(capsys):
    line = batch_run._ProgressLine("batch", 100, skipped=0)
    line.tty = False
    for done in range(1, 101):
        line.update(done, 0)
    lines = capsys.readouterr().err.splitlines()
    assert [entry.split()[1] for entry in lines] == [f"{k}/100" for k in range(10, 101, 10)]


# --- the command line ------------------------------------------------------------------------------

@pytest.mark.parametrize(("argv", "field"), [
    (["fit-batch", "{folder}/cli_bad.csv", "-o", "{tmp}/r.csv"], "{folder}/cli_bad.csv line 2: colour"),
    (["fit-batch", "{folder}/manifest.csv", "-o", "{tmp}/r.xlsx"], "-o"),
    (["fit-batch", "{folder}/manifest.csv", "-o", "{tmp}/r.csv", "--ray", "127.0.0.1:1", "--workers", "2"], "--workers"),
    (["render-batch", "{folder}/missing.json", "-o", "{tmp}/out"], "{folder}/missing.json"),
], ids=["bad-column", "table-suffix", "workers-with-ray", "missing-manifest"])
def test_cli_bad_input_exits_2_with_one_line_naming_the_field(frames, tmp_path, capsys, argv, field):
    write(frames / "cli_bad.csv", "target,colour\nframes/frame_0.exr,red\n")
    write(frames / "manifest.csv", "target\nframes/frame_0.exr\n")
    argv = [a.format(folder=frames, tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f": error: {field.format(folder=frames)}: " in err
    assert not list(tmp_path.iterdir())  # nothing written


@pytest.mark.slow
def test_cli_render_batch_writes_images_and_a_table_and_resumes(frames, tmp_path, capsys):
    """``atmos render-batch`` of a seeded two-image random sweep through one pool worker:
    both images and a two-row table, the progress line on stderr; the same command again
    finds both in the table and runs nothing."""
    path = sweep(frames, "two.json", sweep="random", parameters={"g": [0.6, 0.8]}, count=2, seed=1, width=4, height=3)
    argv = ["render-batch", str(path), "-o", str(tmp_path / "out"), "--table", str(tmp_path / "r.csv"), "--workers", "1"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "atmos render-batch: 2/2 jobs, 0 failed" in captured.err
    assert "2 done, 0 failed, 0 already in the table" in captured.out
    images = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert images == ["000000.exr", "000001.exr"]
    _, scene = atmos.read_image(tmp_path / "out" / "000001.exr")
    draws = [job.spec["parameters"]["g"] for job in read_manifest(path, "render", output_folder=tmp_path / "out")]
    assert scene.atmosphere.g == pytest.approx(draws[1], rel=1e-6)
    with open(tmp_path / "r.csv", newline="", encoding="utf-8") as f:
        assert [(row["key"], row["success"]) for row in csv.DictReader(f)] == [("000000.exr", "true"), ("000001.exr", "true")]
    assert main(argv) == 0
    assert "0 done, 0 failed, 2 already in the table" in capsys.readouterr().out
