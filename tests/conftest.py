"""Shared test helpers: float64 switching, a catalogue of rays, ``tree_allclose``, and the
hypothesis profiles.

Property-based tests run under one of three hypothesis profiles, chosen by
``ATMOS_HYPOTHESIS_PROFILE`` or, when that is unset, by ``CI``:

``ci`` (``CI=true``)
    Derandomized (the examples are a function of the test alone) and without an example
    database, so a clean clone on any fresh machine runs exactly the same cases.
``dev`` (the default elsewhere)
    Random examples, remembered in ``.hypothesis/``: a failure found once is replayed first.
``thorough``
    Random examples, :func:`fuzz_examples` counts ×10: run before resolving an issue
    (``ATMOS_HYPOTHESIS_PROFILE=thorough .venv/bin/python -m pytest tests/test_robustness.py``).

Before JAX or atmos is imported, this module also sets, for the tests and every process they
start (the examples, the command line, batch workers):

``JAX_COMPILATION_CACHE_DIR``
    JAX's persistent compilation cache, ``.cache/jax`` in the repository unless already set,
    with no minimum compile time: a program compiled once (by any test, in any process) is
    loaded from disk the next time instead of compiled again.
``ATMOS_CPU_DEVICES=1``
    One CPU device: a render is one program on one device, not the same program compiled for
    each of two devices (``tests/test_devices.py`` checks that two devices render the same).

``ATMOS_COMPILE_LOG`` (a folder; unset by default)
    Every process that loads this file appends one line per JAX event to
    ``<folder>/<pid>.tsv``: the running test, the event (``trace``, ``lower``, ``compile``,
    ``hit`` of the persistent cache), the program and its seconds.
    ``benchmarks/suite_compiles.py <folder>`` tells from them where a run's compiling went.

Tools that ``.ci/run`` installs (glslangValidator, EGL, g++, node, Chromium, tree-sitter, Ray)
are asked for through :func:`require_tool` and :func:`require_module`: a missing one skips a
test locally and fails it under ``CI=true``.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import re
import shutil
import signal
from pathlib import Path

#: The repository's root (this file is tests/conftest.py).
REPOSITORY = Path(__file__).resolve().parents[1]

# Set before JAX is imported (it reads these at import) and inherited by subprocesses.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(REPOSITORY / ".cache" / "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("ATMOS_CPU_DEVICES", "1")

import jax  # noqa: E402

# Also through jax.config, in case a plugin imported JAX before this file ran (nothing has
# compiled yet: the cache is opened at the first compilation).
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

import atmos  # noqa: E402


class _CompileLog(logging.Handler):
    """Appends JAX's compile events, with the test that caused them, to ``<folder>/<pid>.tsv``
    (``ATMOS_COMPILE_LOG``): JAX logs each program's tracing, lowering and XLA compile with
    its seconds (at DEBUG unless ``jax_log_compiles``) and each persistent-cache hit."""

    _TIMED = re.compile(r"Finished (tracing|jaxpr to MLIR module conversion|XLA compilation of) (\S+?)(?: for jit)? in ([0-9.]+) sec")
    _HIT = re.compile(r"Persistent compilation cache hit for '([^']+)'")
    _EVENTS = {"tracing": "trace", "jaxpr to MLIR module conversion": "lower", "XLA compilation of": "compile"}
    LOGGERS = ("jax._src.dispatch", "jax._src.compiler", "jax._src.interpreters.pxla", "jax._src.pjit")

    def __init__(self, folder: Path):
        super().__init__(logging.DEBUG)
        folder.mkdir(parents=True, exist_ok=True)
        self.file = open(folder / f"{os.getpid()}.tsv", "a", buffering=1)  # noqa: SIM115 (open for the process's life)

    def emit(self, record):
        message = record.getMessage()
        test = os.environ.get("PYTEST_CURRENT_TEST", "-").split(" ")[0]
        if timed := self._TIMED.search(message):
            event, program, seconds = self._EVENTS[timed.group(1)], timed.group(2), timed.group(3)
            program = program.removeprefix("jit(").removesuffix(")")
        elif hit := self._HIT.search(message):
            event, program, seconds = "hit", hit.group(1).removeprefix("jit_"), "0"
        else:
            return
        self.file.write(f"{test}\t{event}\t{program}\t{seconds}\n")


if os.environ.get("ATMOS_COMPILE_LOG"):
    _handler = _CompileLog(Path(os.environ["ATMOS_COMPILE_LOG"]))
    for _name in _CompileLog.LOGGERS:
        _logger = logging.getLogger(_name)
        _logger.setLevel(logging.DEBUG)
        _logger.addHandler(_handler)
        _logger.propagate = False  # JAX's DEBUG lines stay out of pytest's captured logs

#: Whether this is CI's run (``CI=true``; ``.ci/run`` sets it): missing tools fail, examples
#: are derandomized.
IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")

_COMMON = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow], print_blob=True)
settings.register_profile("ci", derandomize=True, database=None, **_COMMON)
settings.register_profile("dev", **_COMMON)
settings.register_profile("thorough", **_COMMON)
HYPOTHESIS_PROFILE = os.environ.get("ATMOS_HYPOTHESIS_PROFILE") or (
    "ci" if IN_CI else "dev")
settings.load_profile(HYPOTHESIS_PROFILE)
_FUZZ_FACTOR = 10 if HYPOTHESIS_PROFILE == "thorough" else 1


def missing_tool(message: str):
    """A test cannot run because ``message`` (what is missing, how to install it): skip it
    locally, fail it under ``CI=true``, where ``.ci/run`` has installed everything."""
    if IN_CI:
        pytest.fail(f"{message} (CI=true: .ci/run installs it, so a missing one is a failure)", pytrace=False)
    pytest.skip(message)


def require_tool(name: str, why: str) -> str:
    """The path of the executable ``name`` (found on ``PATH``), or :func:`missing_tool` with
    ``why`` (what it is for and which package has it)."""
    path = shutil.which(name)
    if path is None:
        missing_tool(f"{name} is not installed: {why}")
    return path


def require_module(name: str, why: str):
    """The imported module ``name``, or :func:`missing_tool` with ``why`` (what it is for and
    how to install it)."""
    try:
        return importlib.import_module(name)
    except ImportError as e:
        missing_tool(f"cannot import {name} ({e}): {why}")


def require_gl():
    """``atmos._gl`` with a headless OpenGL context made (EGL), or :func:`missing_tool`."""
    from atmos import _gl

    try:
        _gl.gl_context()
    except _gl.GLUnavailableError as e:
        missing_tool(f"no headless OpenGL (EGL on Mesa: Debian's libegl1 libegl-mesa0 libgl1-mesa-dri): {e}")
    return _gl


def fuzz_examples(n: int) -> int:
    """The number of examples a property-based test runs: ``n``, or ``10 n`` under the
    ``thorough`` profile."""
    return n * _FUZZ_FACTOR


@contextlib.contextmanager
def realtime_tables():
    """A context in which ``scattering="multiple"`` renders build the real-time shaders' tables
    (``REALTIME_TABLE_SIZES``: degree 2, the second order under Hillaire's series) instead of
    the default ones, and march them along every ray (no view table): what the shaders do,
    and what the GLSL and viewer comparisons hold JAX to. The kept tables are forgotten on
    the way in and out, so that neither kind is taken for the other."""
    import functools
    from unittest import mock

    import atmos._render
    from atmos.internal import REALTIME_TABLE_SIZES, clear_table_cache

    tables = functools.partial(atmos._render.atmosphere_tables, sizes=REALTIME_TABLE_SIZES)
    clear_table_cache()
    try:
        with mock.patch.object(atmos._render, "atmosphere_tables", tables), \
                mock.patch.object(atmos._render, "multiple_for", lambda medium, tables, *args: tables):
            yield
    finally:
        clear_table_cache()


def tree_allclose(a, b, *, rtol=1e-7, atol=0.0) -> bool:
    """Every pair of leaves of two pytrees of the same structure is allclose."""
    leaves_a, tree_a = jax.tree_util.tree_flatten(a)
    leaves_b, tree_b = jax.tree_util.tree_flatten(b)
    if tree_a != tree_b:
        return False
    return all(np.allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol) for x, y in zip(leaves_a, leaves_b))


def tree_isfinite(tree) -> bool:
    """Every leaf of a pytree is finite."""
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree_util.tree_leaves(tree))


#: The signals the command line handles. A background job inherits SIGINT ignored (and nohup
#: SIGHUP), and atmos leaves ignored signals ignored, so tests that send them first restore
#: the defaults.
EXIT_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


#: ``python -c`` code that runs ``python -m atmos`` with SIGINT raising KeyboardInterrupt and
#: SIGTERM/SIGHUP at their defaults, as in a terminal, for child processes that tests send
#: signals to (a ``preexec_fn`` would do it too, but forking a process that runs JAX's threads
#: can deadlock).
ATMOS_WITH_DEFAULT_SIGNALS = (
    "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "signal.signal(signal.SIGTERM, signal.SIG_DFL); signal.signal(signal.SIGHUP, signal.SIG_DFL); "
    "sys.argv[0] = 'atmos'; runpy.run_module('atmos', run_name='__main__', alter_sys=True)"
)


@pytest.fixture
def signals_not_ignored():
    """Run the test body with SIGINT raising KeyboardInterrupt and SIGTERM/SIGHUP at their
    defaults (as in a terminal), whatever this process inherited; restored afterwards."""
    previous = {signum: signal.getsignal(signum) for signum in EXIT_SIGNALS}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for signum in EXIT_SIGNALS[1:]:
        signal.signal(signum, signal.SIG_DFL)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@pytest.fixture
def x64():
    """Run the test body with jax_enable_x64 (float64 everywhere)."""
    with jax.enable_x64(True):
        yield


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def ray_at_impact(atmosphere, impact: float, distance: float = 30000.0):
    """A ray from far away along +x whose closest approach to the centre is ``impact`` km."""
    origin = np.array([-distance, 0.0, impact])
    return origin, np.array([1.0, 0.0, 0.0])


def ray_catalogue(atmosphere=None):
    """Named (origin, direction, sun) triples covering the geometric cases the renderer must
    handle: views from space and from inside the atmosphere, misses, rays tangent to either
    sphere, rays in the planet's shadow and across the terminator."""
    atmosphere = atmosphere if atmosphere is not None else atmos.preset("earth")
    R_p = float(atmosphere.planet_radius)
    R_a = float(atmosphere.atmosphere_radius)
    ground = np.array([0.0, 0.0, R_p + 0.002])
    noon = unit([0.3, 0.2, 1.0])
    cases = {
        "space_limb": (*ray_at_impact(atmosphere, R_p + 0.3 * (R_a - R_p)), unit([0.2, 1.0, 0.4])),
        "space_to_ground": (np.array([0.0, 0.0, 3 * R_p]), unit([0.05, 0.02, -1.0]), noon),
        "space_miss": (*ray_at_impact(atmosphere, 1.2 * R_a), noon),
        "tangent_atmosphere": (*ray_at_impact(atmosphere, R_a), noon),
        "tangent_planet": (*ray_at_impact(atmosphere, R_p), unit([0.0, 1.0, 0.3])),
        "night_side": (np.array([0.0, 0.0, -3 * R_p]), unit([0.0, 0.01, 1.0]), unit([0.0, 0.0, 1.0])),
        "terminator": (*ray_at_impact(atmosphere, R_p + 0.1 * (R_a - R_p)), unit([0.0, 1.0, 0.0])),
        "ground_zenith": (ground, unit([0.0, 0.0, 1.0]), noon),
        "ground_horizon": (ground, unit([0.0, 1.0, 0.0]), unit([0.0, 1.0, 0.02])),
        "ground_twilight": (ground, unit([0.0, 1.0, 0.1]), unit([0.0, 1.0, -0.05])),
        "ground_down": (ground, unit([0.0, 1.0, -0.5]), noon),
        "inside_up_grazing": (np.array([0.0, 0.0, R_p + 0.5 * (R_a - R_p)]), unit([1.0, 0.0, 0.0]), unit([1.0, 0.0, 0.0])),
    }
    return cases


def pytest_collection_modifyitems(config, items):
    """Run the longest work first: files holding a ``slow`` test ahead of the others, and in
    each file its ``slow`` tests ahead of the rest (order otherwise kept). pytest-xdist deals
    tests (``.ci/run``'s physics run) or whole files (its ``--dist loadfile`` run) in this
    order, so a long test started last cannot leave one worker running alone at the end."""
    def is_slow(item) -> bool:
        return item.get_closest_marker("slow") is not None

    def file_of(item) -> str:
        return item.nodeid.split("::", 1)[0]

    slow_files = {file_of(item) for item in items if is_slow(item)}
    first = {}
    for index, item in enumerate(items):
        first.setdefault(file_of(item), index)
    # Each file's tests stay together (a module's fixtures are built once).
    items.sort(key=lambda item: (file_of(item) not in slow_files, first[file_of(item)], not is_slow(item)))


# -- the viewer's server, shared by tests/test_viewer.py and tests/test_viewer_server.py -----------

@pytest.fixture(scope="module")
def fit_file(tmp_path_factory):
    """A fit result file of ``viewer_cases.FIT_ATMOSPHERE`` (one per test module)."""
    from viewer_cases import write_fit_file

    return write_fit_file(tmp_path_factory.mktemp("viewer"))


@pytest.fixture(scope="module")
def server(fit_file):
    """A started viewer server of :func:`fit_file` (one per test module)."""
    from viewer_cases import serving

    with serving(fit_file) as srv:
        yield srv
