"""Every benchmark still runs and still measures what it says: each in its tiny smoke
configuration, in this process (through the script's ``main(argv)``, so that JAX's compiled
programs and caches are shared with the rest of the suite), with one number of its output
asserted — an error against a reference, a count, or a ratio that a broken benchmark (or a
broken renderer under it) would get wrong. Timings themselves are not checked: they are
measurements, not tests."""

from __future__ import annotations

import importlib.util
import os
import re
import sys
from pathlib import Path
from unittest import mock

import jax
import numpy as np
import pytest
from conftest import require_gl, require_module, require_tool

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"

pytestmark = pytest.mark.slow


@pytest.fixture
def run_benchmark(tmp_path, capsys, monkeypatch):
    """``run_benchmark(name, *args)``: ``benchmarks/<name>``'s ``main(["--smoke", *args])`` in
    this process (working folder ``tmp_path``; environment variables it sets are undone
    afterwards); returns its stdout, after checking that it starts with the machine header."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [str(BENCHMARKS), *sys.path])  # their shared benchmarks/_machine.py

    def run(name: str, *args: str) -> str:
        # Under its own name, which benchmarks/ on sys.path also resolves: the process pools
        # of accuracy.py and batch_scaling.py spawn workers that import it to find their jobs.
        spec = importlib.util.spec_from_file_location(Path(name).stem, BENCHMARKS / name)
        module = importlib.util.module_from_spec(spec)
        monkeypatch.setitem(sys.modules, spec.name, module)
        with mock.patch.dict(os.environ):
            spec.loader.exec_module(module)
            capsys.readouterr()
            module.main(["--smoke", *args])
        stdout = capsys.readouterr().out
        assert stdout.startswith("#"), stdout[:2000]
        assert not jax.config.jax_enable_x64  # float64 was scoped to the run, not left switched on
        return stdout

    return run


def tables(stdout: str, column: str) -> list[list[dict[str, str]]]:
    """Every markdown table in ``stdout`` with a column ``column``: its rows as {header: cell}
    dicts."""
    found, lines = [], stdout.splitlines()
    for i, line in enumerate(lines):
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.lstrip().startswith("|") and column in cells:
            rows = []
            for body in lines[i + 2:]:
                if not body.lstrip().startswith("|"):
                    break
                rows.append(dict(zip(cells, (c.strip() for c in body.strip().strip("|").split("|")))))
            found.append(rows)
    assert found, f"no table with a column {column!r} in:\n{stdout[:3000]}"
    return found


def table(stdout: str, column: str) -> list[dict[str, str]]:
    """The rows of the first markdown table in ``stdout`` with a column ``column``."""
    return tables(stdout, column)[0]


def number(text: str) -> float:
    """The first number in ``text`` (a table cell such as ``1.2e-05``, ``+0.31%`` or ``3.4×``)."""
    match = re.search(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?", text)
    assert match, text
    return float(match.group(0))


def test_render_speed(run_benchmark):
    """render_speed.py: about a quarter of the 192×108 space view's rays meet the atmosphere (the
    disc of atmos.example_scene("space")), render's tiles hold them with less than one tile of
    padding, and both quadratures' rows are there."""
    stdout = run_benchmark("render_speed.py")
    match = re.search(r"= ([\d,]+) rays, ([\d,]+) meet the atmosphere", stdout)
    n_all, n_hit = (int(g.replace(",", "")) for g in match.groups())
    assert n_all == 192 * 108 and 0.2 < n_hit / n_all < 0.3
    tiles, tile = (int(g) for g in re.search(r"render integrates (\d+) tiles × (\d+) =", stdout).groups())
    assert tiles * tile - tile < n_hit <= tiles * tile
    rows = table(stdout, "Mrays/s all")
    assert [row["quadrature"] for row in rows] == ["midpoint", "gauss"]
    assert all(number(row["median s"]) > 0 for row in rows)


def test_spectral_export(run_benchmark):
    """spectral_export.py: the three-channel render of a 16-wavelength earth_full is a small colour error from the
    spectral one by day (median ΔE2000 0.5–3 on the ground view; 0 would mean the two renders are one) and a larger one
    at sunset, whose long paths three wavelengths follow worst."""
    rows = {row["view"]: row for row in table(run_benchmark("spectral_export.py"), "median ΔE")}
    assert list(rows) == ["ground, mid-morning", "sunset", "every view"]
    day, sunset = number(rows["ground, mid-morning"]["median ΔE"]), number(rows["sunset"]["median ΔE"])
    assert 0.5 < day < 3 and sunset > 2 * day
    assert number(rows["every view"]["max ΔE"]) >= number(rows["sunset"]["max ΔE"])


def test_native_vs_jax(run_benchmark):
    """native_vs_jax.py: the C double build agrees with atmos.render_rays float64 to rounding
    (the same physics in two languages), and every float32 implementation to float32's
    accuracy."""
    require_tool("gcc", "compiles the native C baseline (Debian package gcc)")
    stdout = run_benchmark("native_vs_jax.py")
    errors = {row["implementation"]: number(row["p99 rel. diff"]) for row in table(stdout, "p99 rel. diff")}
    assert len(errors) == 5
    assert errors.pop("C double (-DATMOS_DOUBLE, -ffast-math)") < 1e-10
    assert all(0 < error < 1e-3 for error in errors.values()), errors


def test_accuracy(run_benchmark):
    """accuracy.py: its two converged rules (gauss 32×16 and midpoint 512×256, float64) agree to
    2e-4, and at the same 8×4 steps gauss is more than 10× closer to the reference than
    midpoint, in float32 as in float64."""
    stdout = run_benchmark("accuracy.py")
    check = re.search(r"differs from it by p99 ([0-9.e+-]+), max ([0-9.e+-]+)", stdout)
    assert 0 < float(check.group(1)) <= float(check.group(2)) < 2e-4
    rows = {row["quadrature"]: row for row in table(stdout, "p99 all f64")}
    for column in ("p99 all f32", "p99 all f64"):
        gauss, midpoint = number(rows["gauss"][column]), number(rows["midpoint"][column])
        assert 0 < 10 * gauss < midpoint < 0.5, (column, gauss, midpoint)


def test_compile_time(run_benchmark):
    """compile_time.py --smoke: both single-scattering programs were traced, compiled and run
    uncached (every time positive), each XLA share is compile / (trace + compile), and the
    persistent compilation cache is on again afterwards."""
    rows = table(run_benchmark("compile_time.py"), "XLA share")
    assert [row["program"] for row in rows] == ["forward", "jacfwd (K_M)"]
    for row in rows:
        trace, compile_ = number(row["trace + lower s"]), number(row["XLA compile s"])
        assert trace > 0 and compile_ > 0 and number(row["run s"]) >= 0
        assert number(row["XLA share"]) == pytest.approx(100 * compile_ / (trace + compile_), abs=2)
    forward, derivative = (int(row["equations"]) for row in rows)
    assert 1000 < forward < derivative  # the derivative's program holds the forward one's and more
    assert jax.config.jax_enable_compilation_cache


def test_bitwise_renders(run_benchmark, tmp_path):
    """bitwise_renders.py: a render saved and compared in one process is the same bits (0
    different), and a file with one value moved by an ulp is caught, by that ulp."""
    saved = tmp_path / "saved.npz"
    run_benchmark("bitwise_renders.py", "save", str(saved))
    assert re.search(r"^compared 1, different 0$", run_benchmark("bitwise_renders.py", "compare", str(saved)), re.MULTILINE)
    with np.load(saved) as file:
        arrays = {name: file[name].copy() for name in file.files}
    (name,) = arrays
    arrays[name].flat[0] = np.nextafter(arrays[name].flat[0], np.inf)
    np.savez(saved, **arrays)
    stdout = run_benchmark("bitwise_renders.py", "compare", str(saved))
    (row,) = table(stdout, "largest relative difference")
    assert row["case"] == name and 0 < number(row["largest relative difference"]) < 1e-6
    assert re.search(r"^compared 1, different 1$", stdout, re.MULTILINE)


def test_suite_compiles(run_benchmark):
    """suite_compiles.py --smoke: the log of a process that compiled two jitted lambdas (and
    the array constants they needed) holds both, each compiled once and none from the cache,
    and its one test row (no test was running: "-") holds the events' total."""
    stdout = run_benchmark("suite_compiles.py")
    (totals,) = table(stdout, "all s")
    assert number(totals["persistent-cache hits"]) == 0
    programs = {row["program"]: row for row in table(stdout, "compiles")}
    assert programs["<lambda>"]["compiles"] == "2" and programs["<lambda>"]["hits"] == "0"
    assert all(row["test files"] == "1" for row in programs.values())  # no test ran: one "-" file
    (outside,) = table(stdout, "file")
    assert outside["file"] == "-" and number(outside["trace + lower + compile s"]) > 0
    assert number(outside["trace + lower + compile s"]) == pytest.approx(number(totals["all s"]), abs=0.1)


def test_cost(run_benchmark):
    """cost.py: both quadratures' Jacobian rows are there (their timing ratio is not checked:
    at 32×32 a loaded machine has measured it below 1), the peak-memory jobs measure a fresh
    interpreter's RSS (hundreds of MiB, the fit above the bare import), the fit job took the
    2 LM steps it was allowed, and each growth sweep timed every size it lists."""
    stdout = run_benchmark("cost.py")
    ratios = {row["quadrature"]: number(row["jacobian / forward"]) for row in table(stdout, "jacobian / forward")}
    assert set(ratios) == {"midpoint", "gauss"} and all(ratio > 0 for ratio in ratios.values()), ratios
    baseline, _, fit = table(stdout, "peak RSS MiB")
    assert 100 < number(baseline["peak RSS MiB"]) < 4000
    assert number(fit["peak RSS MiB"]) > number(baseline["peak RSS MiB"])
    assert fit["note"] == "2 LM steps"
    growth = table(stdout, "k")
    assert len(growth) == 3
    assert all(len(row["median ms"].split(",")) == len(row["values"].split(",")) >= 2 for row in growth)


def test_viewer_load(run_benchmark):
    """viewer_load.py: every fast client gets a 200 and the whole body, with or without slow
    clients at once, and the server closes every slow (slow-loris) client itself, after its
    request timeout (seconds, not the benchmark's 30 s limit)."""
    stdout = run_benchmark("viewer_load.py")
    rows = {row["scenario"]: row for row in table(stdout, "200 + full body")}
    assert list(rows) == ["fast only", "fast + slow at once", "slow only (slow loris)"]
    for row in rows.values():
        assert row["200 + full body"] == row["fast clients"]
        assert row["closed by server"] == row["slow clients"]
    assert int(rows["fast + slow at once"]["slow clients"]) == 10
    for name in ("fast + slow at once", "slow only (slow loris)"):
        assert 1 < number(rows[name]["closed after s"].split("–")[-1]) < 30


def test_multiple_scattering(run_benchmark):
    """multiple_scattering.py: against the brute-force reference, multiple scattering is a
    tenth to a half of the space view's light, single scattering misses it (error ≈ its
    share), and the converged multiple-scattering render is within 3% (the float32 default
    within 5%); the multiple-scattering render costs more than the single one."""
    stdout = run_benchmark("multiple_scattering.py")
    (row,) = table(stdout, "rays")
    share, single, converged, default = (number(cell) for cell in list(row.values())[2:6])
    assert row["view type"] == "space" and 0.1 < share < 0.5
    assert single > 10 * converged and converged < 3 and default < 5, (single, converged, default)
    (cost,) = table(stdout, "ratio")
    assert number(cost["ratio"]) > 1


def test_multiple_scattering_tables(run_benchmark):
    """multiple_scattering_tables.py: one row per configuration asked for, in order, each with a
    build time and a finite error on the space view, and the order-by-order table's row. (Which configuration builds faster is
    the benchmark's to say: the smoke run's builds take a few milliseconds, timed once.)"""
    stdout = run_benchmark("multiple_scattering_tables.py")
    rows = table(stdout, "build s (earth_full, f32)")
    assert [row["tables"].split(",")[1].strip() for row in rows] == ["orders 1", "orders 2"]
    for row in rows:
        median, p95 = (number(part) for part in row["space"].split("/"))
        assert 0 <= median <= p95 < 20, row
    assert all(number(row["build s (earth_full, f32)"]) > 0 for row in rows)
    # Order by order (the configurations with orders ≥ 3 only): both parts measured, finite.
    (ordered,) = table(stdout, "space: 2nd")
    assert ordered["tables"].split(",")[1].strip() == "orders 2"
    for column in ("space: 2nd", "space: ≥ 3rd"):
        median, worst = (number(part) for part in ordered[column].split("/"))
        assert 0 <= median <= worst < 1e3, ordered


def half_last_digit(text: str) -> float:
    """Half a unit in the last printed digit of ``text`` (``"21.4"`` → 0.05): its rounding."""
    digits = re.search(r"\.(\d+)", text)
    return 0.5 * 10.0 ** -(len(digits.group(1)) if digits else 0)


def fps_matches_ms(ms_text: str, fps_text: str) -> bool:
    """A frame's printed milliseconds are 1000 / its printed frames per second, to the printed
    digits: each is rounded, and a fast frame's milliseconds carry the larger error (1.0 ms
    printed for 961.5 fps), the fps's seen through d(ms)/d(fps) = 1000 / fps²."""
    ms, fps = number(ms_text), number(fps_text)
    allowed = half_last_digit(ms_text) + 1000 * half_last_digit(fps_text) / fps ** 2
    return abs(ms - 1000 / fps) <= allowed * (1 + 1e-9)


def frame_times_consistent(rows, ms_column: str, fps_column: str) -> bool:
    """Every row's milliseconds per frame and frames per second agree (:func:`fps_matches_ms`)."""
    return all(fps_matches_ms(row[ms_column], row[fps_column]) for row in rows)


def test_realtime_speed(run_benchmark):
    """realtime_speed.py (GL): both views in all five modes; the four table modes share one
    timed sky-view pass, the direct march has none; fps is 1000 / ms."""
    require_gl()
    stdout = run_benchmark("realtime_speed.py")
    rows = table(stdout, "sky-view pass ms")
    assert [(row["view"], row["mode"]) for row in rows] == [
        (view, mode) for view in ("space", "ground")
        for mode in ("tables", "tables, tiles", "tables, one draw", "tables, lookup only", "direct 16×8")]
    for view in ("space", "ground"):
        *tables, direct = (row for row in rows if row["view"] == view)
        assert direct["sky-view pass ms"] == "—" and len({row["sky-view pass ms"] for row in tables}) == 1
        assert number(tables[0]["sky-view pass ms"]) > 0
    assert frame_times_consistent(rows, "ms / frame", "fps")


def test_glsl_speed(run_benchmark):
    """glsl_speed.py (GL, Chromium): the space view's hit count is render_speed's (a quarter of
    the pixels), every cell ran on llvmpipe and SwiftShader, and each cell's fps is 1000 / ms."""
    require_gl()
    require_module("playwright.sync_api", "drives Chromium's SwiftShader WebGL2 (dev extra playwright)")
    stdout = run_benchmark("glsl_speed.py")
    n_all, n_hit = (int(g.replace(",", "")) for g in
                    re.search(r"= ([\d,]+) pixels, ([\d,]+) meet the atmosphere", stdout).groups())
    assert n_all == 192 * 108 and 0.2 < n_hit / n_all < 0.3
    rows = table(stdout, "llvmpipe ms (fps)")
    assert {row["mode"] for row in rows} == {"direct", "tables"}
    for backend in ("llvmpipe", "SwiftShader"):
        cells = [re.fullmatch(r"([0-9.]+) \(([0-9.]+)\)", row[f"{backend} ms (fps)"]) for row in rows]
        assert all(cells), [row[f"{backend} ms (fps)"] for row in rows]
        assert all(fps_matches_ms(c.group(1), c.group(2)) for c in cells), [c.group(0) for c in cells]


def test_batch_scaling(run_benchmark):
    """batch_scaling.py --no-ray: the local pool ran every trivial job and converged every fit
    (2 of 2), at one worker (speed-up 1.00× against itself); the grouped section fitted its 4
    fits in 4 groups of 1 and 2 groups of 2 (fit_group_job), all converged. Its Ray rows are
    left out: they drive the engine that tests/test_batch_engines.py and
    tests/test_batch_cluster.py run (RayEngine("local", workers=N) and a cluster), and a third
    Ray instance started here cost 15–25 s of the suite."""
    stdout = run_benchmark("batch_scaling.py", "--no-ray")
    rows = table(stdout, "converged")
    assert [(row["engine"], row["workers"]) for row in rows] == [("pool", "1")]
    for row in rows:
        assert row["converged"] == "2/2" and number(row["trivial jobs/s"]) > 0 and number(row["fits/s"]) > 0
        assert row["speed-up"] == "1.00×"
    assert "needs the Ray rows" in stdout  # the on-paper cluster is Ray's measured costs
    grouped = table(stdout, "group size")
    assert [(row["group size"], row["groups"], row["converged"]) for row in grouped] == [("1", "4", "4/4"), ("2", "2", "4/4")]
    assert grouped[0]["speed-up"] == "1.00×" and all(number(row["fits/s"]) > 0 for row in grouped)


def test_fit_compare(run_benchmark):
    """fit_compare.py: from a start 50% off, every least-squares solver (fitting.fit, the
    traced optimistix LM, scipy's lm and trf) recovers sunset_ground's five parameters to
    1e-9 and reports success, the traced LM in fitting.fit's step count; Adam's 200 smoke
    steps get closer than the start."""
    stdout = run_benchmark("fit_compare.py")
    rows = {}
    for line in stdout.splitlines():
        match = re.match(r"(\S.*?)\s+(—|\d+)\s+(\d+)\s+(\d+)\s+(\d+)\s+(—|[0-9.]+)\s+([0-9.]+)\s+([0-9.e+-]+)\s+(.*)$", line)
        if match:
            rows[match.group(1)] = (float(match.group(8)), match.group(9))
    assert set(rows) == {"fitting.fit reflect_g=True", "fitting.fit reflect_g=False", "optimistix LM (traced)",
                         "scipy lm", "scipy trf", "adam (plain JAX)"}, rows
    adam_error, _ = rows.pop("adam (plain JAX)")
    assert 0 < adam_error < 0.5  # closer than the start
    for name, (error, note) in rows.items():
        assert error < 1e-9 and note.startswith("success=True"), (name, error, note)
    assert rows["optimistix LM (traced)"][1].endswith("same step count as fitting.fit's first solve: yes")


def test_fit_batch(run_benchmark):
    """fit_batch.py: the vmapped LM solve and fitting.fit_batch give each of the two fits the
    results, step counts and values (to 1e-9; 1σ too) of its own sequential solve."""
    stdout = run_benchmark("fit_batch.py")
    for column in ("vmapped img/s", "fit_batch img/s"):
        (row,) = table(stdout, column)
        assert row["N"] == "2" and row["results"] == "same" and row["Δsteps"] == "0"
        assert len(row["steps (each)"].split(",")) == 2
        assert number(row["max Δx/x"]) < 1e-9 and number(row.get("max Δσ/σ", "0")) < 1e-9


def test_fit_reference_images(run_benchmark):
    """fit_reference_images.py (3 LM steps: no convergence expected): from the earth preset,
    with fitting.fit's automatic exposure and white balance, the Preetham frames are left at
    30–55% relative RMS (a start's model mismatch, not a blow-up, nor a perfect fit of a
    model atmos did not write), alone, with priors and jointly with their pair."""
    stdout = run_benchmark("fit_reference_images.py")
    free, priors, joint = tables(stdout, "rel RMS")
    assert [len(free), len(priors), len(joint)] == [1, 1, 2]
    rows = [*free, *priors, *joint]
    assert all(0.30 < number(row["rel RMS"]) / 100 < 0.55 and number(row["exposure"]) > 0 for row in rows), rows
    assert {row["image"] for row in joint} == {"pinhole_T3_sun30_toward", "pinhole_T3_sun30_away"}


def test_fit_speed(run_benchmark):
    """fit_speed.py: fits of exact targets recover the truth to 1e-9 (a, e), every random start
    succeeds (b), every noisy fit reports success (c), and on each target gauss 16×8's
    model-mismatch bias is below midpoint 16×8's (d)."""
    stdout = run_benchmark("fit_speed.py")
    exact = re.findall(r"^(?:True|False|gauss)\s+(?:(?:single|multiple)\s+)?(?:first|second)\s+[0-9.]+\s+[0-9.]+\s+\d+\s+"
                       r"(True|False)\s+([0-9.e+-]+)$", stdout, flags=re.MULTILINE)
    assert len(exact) == 6 and all(success == "True" and float(error) < 1e-9 for success, error in exact), exact
    starts = re.findall(r"^(earth_limb_noon|sunset_ground|terminator_dusk)\s+(\d+)/(\d+)\s", stdout, flags=re.MULTILINE)
    assert len(starts) == 3 and all(ok == total for _, ok, total in starts), starts
    assert re.search(r"(\d+)/\1 fits reported success", stdout)
    bias = {(target, model): float(value) for target, model, value in re.findall(
        r"^(\w+)\s+((?:midpoint|gauss) \d+×\d+)(?:\s+[-+][0-9.e+-]+){5}\s+([0-9.e+-]+)\s+\d+\s+[0-9.]+$",
        stdout, flags=re.MULTILINE)}
    assert len(bias) == 6, bias  # the smoke run's two models (16×8 midpoint, gauss) per target
    for target in ("earth_limb_noon", "sunset_ground", "terminator_dusk"):
        assert bias[target, "gauss 16×8"] < bias[target, "midpoint 16×8"], target


def test_fit_measured(run_benchmark):
    """fit_measured.py --smoke prints the residual floor of every scan (no fits): each midday
    scan's mirror asymmetry is 6–10 % as measured and at least a third lower once its rings
    are aligned (4.1 % from 6.8 % at 13:40, 2.8 % from 8.0 % at 13:20), the morning scan's under 5 %;
    and the Rayleigh optical depths of the presets and of its ``air`` variant."""
    stdout = run_benchmark("fit_measured.py")
    rows = {row["scan"]: row for row in table(stdout, "mirror floor, aligned")}
    assert sorted(rows) == ["0750", "1310", "1320", "1330", "1340"]
    for name, row in rows.items():
        raw, aligned = number(row["mirror floor, as measured"]), number(row["mirror floor, aligned"])
        assert row["directions"] == "79" and aligned < raw, row
        assert raw < 5 if name == "0750" else (6 < raw < 10 and aligned < 2 * raw / 3), row
    # The air variant's Rayleigh optical depth is Hansen & Travis's within 0.5 % at 440–680 nm,
    # where earth_full's λ⁻⁴ law is 9–13 % above it.
    rayleigh = table(stdout, "air variant")
    assert [row["band nm"] for row in rayleigh] == ["440", "550", "680"]
    for row in rayleigh:
        air, ours = number(row["air variant"]), number(row["earth_full"])
        reference = number(row["τ_R Hansen & Travis 1974"])
        assert abs(air / reference - 1) < 0.005 and 1.08 < ours / reference < 1.14, row


def test_fit_overhead(run_benchmark):
    """fit_overhead.py --smoke times fit and fit_batch ×4 on a 16×12 target with the statistics
    eager and compiled: the two give the same LM step counts (the same solves), and each row
    reports its warm seconds and the shares of finish_solve and build_problem (0–100 %). The
    speed-up itself is the benchmark's to report, not a timed test's."""
    rows = table(run_benchmark("fit_overhead.py"), "warm s (median)")
    assert [(r["call"], r["statistics"]) for r in rows] == [
        ("fit", "eager"), ("fit", "compiled"), ("fit_batch ×4", "eager"), ("fit_batch ×4", "compiled")]
    for eager, compiled in (rows[0:2], rows[2:4]):
        assert eager["steps"] == compiled["steps"] and int(eager["steps"]) > 3, (eager, compiled)
    for row in rows:
        assert number(row["warm s (median)"]) > 0 and 0 <= number(row["finish_solve"]) <= 100, row
        assert 0 <= number(row["build_problem"]) <= 100, row
