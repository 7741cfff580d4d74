"""Batch manifests: one job per row of a CSV or JSON Lines file, or a render sweep.

Every row is parsed and checked before any job runs; a bad one is an :class:`InputError`
``MANIFEST line N: column: rule`` (the exit code 2 of the command line).

Fit manifests (``kind="fit"``): see :mod:`atmos._app._batch._fit_job` (the columns are ``atmos fit``'s
options plus ``target``).

Render manifests (``kind="render"``), a row per image: ``scene`` (a scene JSON or an atmos
EXR), ``output`` (the image's name in the output folder: its suffix picks the format, as for
``atmos render``), the options of ``atmos render`` (``width``, ``height``, ``view_steps``,
``sun_steps``, ``quadrature``, ``scattering``, ``exposure``, ``atmosphere``, ``backend``), and
any schema key (:data:`atmos.PARAMETER_KEYS`) overriding the scene's atmosphere (RGB keys as
``"a,b,c"`` in CSV, a list in JSON Lines).

Render sweeps (a ``.json`` file): one JSON object

``scene``
    the scene every image starts from (relative to the sweep file);
``sweep``
    ``"grid"`` (every combination) or ``"random"`` (independent uniform draws);
``parameters``
    ``{key: RANGE}``, a schema key each: ``[lo, hi]`` (numbers, or lists of 3 for RGB keys),
    ``"slider"`` (the schema's slider range, :attr:`atmos.Parameter.slider`), or
    ``{"values": [...]}`` (the values to take, grid only). Ranges must lie inside the
    schema's valid range (:meth:`atmos.Parameter.check`);
``steps``
    grid: values per range, an integer or ``{key: integer}`` (≥ 2);
``count``, ``seed``
    random: the number of images and the seed of :func:`numpy.random.default_rng` (default 0);
    each image draws its parameters in schema order, every RGB channel independently;
``output``
    the name of image ``i``, a :meth:`str.format` pattern of ``index`` (default
    ``"{index:06d}.exr"``);

and optionally the ``atmos render`` options above, applied to every image.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import itertools
import math
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..._errors import InputError
from ..._files import loads_json, read_json
from ..._options import option_value

__all__ = ["BatchJob", "KEY_COLUMNS", "MANIFEST_SUFFIXES", "MAX_BATCH_JOBS", "MAX_MANIFEST_LINE_BYTES", "read_manifest",
           "render_options"]

#: The table column holding each kind's job key.
KEY_COLUMNS = {"fit": "target", "render": "key"}
#: Manifest file formats by suffix (``.json``: a render sweep).
MANIFEST_SUFFIXES = (".csv", ".jsonl", ".json")
#: Most jobs one manifest or sweep may hold (a sweep's are expanded in memory).
MAX_BATCH_JOBS = 10_000_000
#: Most bytes of a manifest line, its line end included: a longer one is refused as soon as
#: that much of it has been read, before it is all in memory.
MAX_MANIFEST_LINE_BYTES = 1 << 30


@dataclasses.dataclass(frozen=True)
class BatchJob:
    """One job of a batch.

    Attributes
    ----------
    key
        Unique and stable across reruns: the target path as written in the manifest (fits),
        the output name (renders). The results table's rows are keyed by it.
    kind
        ``"fit"`` or ``"render"``.
    spec
        What a worker needs to run it, JSON-serialisable, paths absolute.
    """

    key: str
    kind: str
    spec: dict


def _bounded_lines(f, field: str) -> Iterator[str]:
    """The lines of the text file ``f``, line ends kept; :class:`InputError` ``FIELD line N``
    for a line of more than :data:`MAX_MANIFEST_LINE_BYTES` bytes, read no further than that."""
    limit = MAX_MANIFEST_LINE_BYTES
    number = 0
    while line := f.readline(limit + 1):  # characters: at least one byte each
        number += 1
        # UTF-8 takes up to 4 bytes a character: only a line that long can exceed the limit.
        if len(line) > limit or (4 * len(line) > limit and len(line.encode("utf-8")) > limit):
            raise InputError(f"{field} line {number}", f"is longer than {limit} bytes, the most a manifest line may hold")
        yield line


def _rows(path: Path, field: str) -> Iterator[tuple[int, dict]]:
    """``(line number, {column: cell})`` of a CSV or JSON Lines manifest, empty cells left out."""
    suffix = path.suffix.lower()
    try:
        with open(path, newline="", encoding="utf-8") as f:
            if suffix == ".csv":
                reader = csv.DictReader(_bounded_lines(f, field))
                names = reader.fieldnames
                if not names:
                    raise InputError(field, "is empty, expected a header line of column names")
                blank = [k + 1 for k, name in enumerate(names) if not (name or "").strip()]
                if blank:
                    raise InputError(f"{field} line 1", f"column {blank[0]} has no name")
                repeated = sorted({name for name in names if names.count(name) > 1})
                if repeated:
                    raise InputError(f"{field} line 1", f"names column {repeated[0]} twice")
                for record in reader:
                    if None in record:
                        raise InputError(f"{field} line {reader.line_num}", f"has more cells than the {len(names)} columns")
                    cells = {k.strip(): v.strip() for k, v in record.items() if v is not None and v.strip()}
                    if cells:
                        yield reader.line_num, cells
            else:
                for number, line in enumerate(_bounded_lines(f, field), 1):
                    if not line.strip():
                        continue
                    where = f"{field} line {number}"
                    record = loads_json(line, where)
                    if not isinstance(record, dict):
                        raise InputError(where, f"must be a JSON object of columns, got {type(record).__name__}")
                    yield number, {str(k).strip(): v for k, v in record.items() if v is not None and v != ""}
    except FileNotFoundError:
        raise InputError(field, "file does not exist") from None
    except IsADirectoryError:
        raise InputError(field, "is a directory, expected a manifest file") from None
    except UnicodeDecodeError:
        raise InputError(field, "is not a UTF-8 text file") from None
    except csv.Error as e:
        raise InputError(field, f"is not valid CSV ({e})") from None
    except OSError as e:
        raise InputError(field, f"cannot be read ({e.strerror})") from None


def _check_suffix(path: Path, kind: str, field: str) -> None:
    allowed = MANIFEST_SUFFIXES if kind == "render" else MANIFEST_SUFFIXES[:2]
    if path.suffix.lower() not in allowed:
        raise InputError(field, f"must end in {', '.join(allowed)}, got {path.name!r}")


def read_manifest(path: str | os.PathLike, kind: str, defaults: dict | None = None,
                  output_folder: str | os.PathLike | None = None, *, job_spec=None) -> list[BatchJob]:
    """Read and check every job of a manifest (see the module docstring).

    Parameters
    ----------
    path
        ``.csv`` or ``.jsonl`` (one job per row); for renders also a ``.json`` sweep.
    kind
        ``"fit"`` or ``"render"``.
    defaults
        Fits: the columns' defaults, passed on to ``job_spec``. Renders: ``atmos render``
        option values applied to every row (a row's own cells win).
    output_folder
        Renders: the folder of the images (``output`` names are relative to it; default the
        working directory).
    job_spec
        Fits (required): ``job_spec(cells, folder, defaults, where) -> (key, spec)``, a row
        (column → cell) as its job, ``where`` (``"MANIFEST line N"``) prefixing the fields of
        its errors; :func:`atmos._app._batch._fit_job.fit_job_spec` for ``atmos fit-batch``.
        The manifest reader knows rows and files, the fit job what a row means.

    Returns
    -------
    list of BatchJob
        In manifest order, keys unique.
    """
    path = Path(path)
    field = str(path)
    if kind not in KEY_COLUMNS:
        raise InputError("kind", f"must be one of {', '.join(KEY_COLUMNS)}, got {kind!r}")
    _check_suffix(path, kind, field)
    folder = path.resolve().parent
    images = Path(output_folder if output_folder is not None else ".").resolve()
    if kind == "render" and path.suffix.lower() == ".json":
        jobs = _sweep_jobs(path, folder, field, defaults or {}, images)
    else:
        jobs, lines = [], {}
        if kind == "fit":
            if job_spec is None:
                raise TypeError("read_manifest(kind='fit') needs job_spec, e.g. atmos._app._batch._fit_job.fit_job_spec")
            make = lambda cells, where: job_spec(cells, folder, defaults, where)  # noqa: E731
        else:
            make = lambda cells, where: _render_spec(cells, folder, defaults or {}, where, images)  # noqa: E731
        for number, cells in _rows(path, field):
            where = f"{field} line {number}"
            key, spec = make(cells, where)
            if key in lines:
                column = KEY_COLUMNS[kind] if kind == "fit" else "output"
                raise InputError(f"{where}: {column}", f"repeats line {lines[key]} ({key})")
            lines[key] = number
            jobs.append(BatchJob(key, kind, spec))
            if len(jobs) > MAX_BATCH_JOBS:
                raise InputError(field, f"holds more than {MAX_BATCH_JOBS} jobs: split it")
    if not jobs:
        raise InputError(field, "holds no jobs")
    return jobs


@functools.cache
def render_options() -> dict:
    """``atmos render``'s options by destination name (its argparse actions), less the
    scene and output: the columns of a render manifest besides the schema keys."""
    import argparse

    from .._render_command import add_render_options

    parser = argparse.ArgumentParser(add_help=False)
    add_render_options(parser)
    return {a.dest: a for a in parser._actions}


def _parse_option(action, value, field: str):
    if isinstance(value, (list, dict, bool)):
        raise InputError(field, f"must be a single value, got {value!r}")
    text = str(value).strip()
    if action.choices is not None and text not in action.choices:
        raise InputError(field, f"must be one of {', '.join(action.choices)}, got {text!r}")
    return option_value(action, text, field)


def _check_options(options: dict, folder: Path, field_of) -> dict:
    """Render options checked as ``atmos render`` checks them; paths absolute."""
    from ..._render import check_quadrature, check_scattering

    out = dict(options)
    try:
        for name in ("quadrature", "scattering"):
            if out.get(name) is not None:
                (check_quadrature if name == "quadrature" else check_scattering)(out[name])
    except InputError as e:
        raise InputError(field_of(e.field), e.rule) from None
    for name in ("width", "height", "view_steps", "sun_steps"):
        if out.get(name) is not None and not 1 <= out[name] <= 65536:
            raise InputError(field_of(name), f"must be between 1 and 65536, got {out[name]}")
    if out.get("atmosphere") is not None:
        atmosphere = (folder / out["atmosphere"]).resolve()
        if not atmosphere.is_file():
            raise InputError(field_of("atmosphere"), f"file does not exist: {atmosphere}")
        out["atmosphere"] = str(atmosphere)
    return out


def _parameter_value(key: str, value, field: str):
    """A schema key's override from a cell (``"a,b,c"``, a number or a list) as JSON data."""
    from ..._schema import parameter

    if isinstance(value, str):
        try:
            numbers = [float(v) for v in value.split(",")]
        except ValueError:
            raise InputError(field, f"must be a number or numbers 'a,b,c', got {value!r}") from None
        value = numbers[0] if len(numbers) == 1 else numbers
    try:
        checked = parameter(key).check(value)
    except InputError as e:
        raise InputError(field, e.rule) from None
    return checked.tolist()


def _output_name(value, field: str) -> str:
    from ..._image import check_image_format

    text = os.path.normpath(str(value).strip())
    if os.path.isabs(text) or text.split(os.sep)[0] == "..":
        raise InputError(field, f"must be a name inside the output folder, got {value!r}")
    try:
        check_image_format(Path(text), "output")
    except InputError as e:
        raise InputError(field, e.rule) from None
    return Path(text).as_posix()


def _scene_path(value, folder: Path, field: str) -> str:
    path = (folder / str(value).strip()).resolve()
    if not path.is_file():
        raise InputError(field, f"file does not exist: {path}")
    return str(path)


def _render_spec(cells: dict, folder: Path, defaults: dict, where: str, images: Path) -> tuple[str, dict]:
    """One render manifest row as ``(key, spec)``: the key is the output name."""
    from ..._schema import PARAMETER_KEYS

    options_of = render_options()
    for required in ("scene", "output"):
        if required not in cells:
            raise InputError(f"{where}: {required}", "is required")
    options, parameters = dict(defaults), {}
    for column, value in cells.items():
        field = f"{where}: {column}"
        name = column.replace("-", "_")
        if name in ("scene", "output"):
            continue
        if name in PARAMETER_KEYS:
            parameters[name] = _parameter_value(name, value, field)
        elif name in options_of:
            options[name] = _parse_option(options_of[name], value, field)
        else:
            known = ", ".join(("scene", "output", *options_of, *PARAMETER_KEYS))
            raise InputError(field, f"is not a column of a render manifest (known: {known})")
    options = _check_options(options, folder, lambda name: f"{where}: {name}")
    key = _output_name(cells["output"], f"{where}: output")
    return key, {"key": key, "scene": _scene_path(cells["scene"], folder, f"{where}: scene"), "output": str(images / key),
                 "options": options, "parameters": parameters}


# --- sweeps -------------------------------------------------------------------------------

_SWEEP_KEYS = ("scene", "sweep", "parameters", "steps", "count", "seed", "output")


def _sweep_range(key: str, spec, field: str, grid: bool):
    """``("range", lo, hi)`` (float64 arrays of the parameter's shape) or ``("values", [...])``."""
    from ..._schema import parameter

    p = parameter(key)
    if spec == "slider":
        lo, hi = (np.full(p.shape, v, np.float64) for v in p.slider)
    elif isinstance(spec, dict) and set(spec) == {"values"}:
        if not grid:
            raise InputError(field, "a random sweep takes ranges [lo, hi] or \"slider\", not values")
        values = spec["values"]
        if not isinstance(values, list) or not values:
            raise InputError(f"{field}.values", "must be a non-empty list")
        checked = []
        for k, v in enumerate(values):
            try:
                checked.append(p.check(v).tolist())
            except InputError as e:
                raise InputError(f"{field}.values[{k}]", e.rule) from None
        return ("values", checked)
    elif isinstance(spec, list) and len(spec) == 2:
        # A number for an RGB key is that value in every channel.
        ends = [[v] * p.size if p.shape and isinstance(v, (int, float)) else v for v in spec]
        try:
            lo, hi = (p.check(v).astype(np.float64) for v in ends)
        except InputError as e:
            raise InputError(field, f"range {spec!r} leaves the valid range: {e.rule}") from None
    else:
        raise InputError(field, f"must be [lo, hi], \"slider\" or {{\"values\": [...]}}, got {spec!r}")
    if np.any(lo > hi):
        raise InputError(field, f"must have lo ≤ hi, got {spec!r}")
    return ("range", lo, hi)


def _whole(value, field: str, lowest: int, highest: int = MAX_BATCH_JOBS) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lowest <= value <= highest:
        raise InputError(field, f"must be a whole number from {lowest} to {highest}, got {value!r}")
    return value


def _as_json(value):
    return value.tolist() if isinstance(value, np.ndarray) else value


def _sweep_jobs(path: Path, folder: Path, field: str, defaults: dict, images: Path) -> list[BatchJob]:
    """Expand a sweep definition (see the module docstring) into render jobs."""
    from ..._schema import PARAMETER_KEYS

    data = read_json(path, field)
    if not isinstance(data, dict):
        raise InputError(field, "must be a JSON object (a sweep definition)")
    options_of = render_options()
    unknown = [k for k in data if k not in _SWEEP_KEYS and k not in options_of]
    if unknown:
        raise InputError(f"{field}: {unknown[0]}", f"is not a key of a sweep (known: {', '.join(_SWEEP_KEYS + tuple(options_of))})")
    for required in ("scene", "sweep", "parameters"):
        if required not in data:
            raise InputError(f"{field}: {required}", "is required")
    kind = data["sweep"]
    if kind not in ("grid", "random"):
        raise InputError(f"{field}: sweep", f"must be grid or random, got {kind!r}")
    grid = kind == "grid"
    parameters = data["parameters"]
    if not isinstance(parameters, dict) or not parameters:
        raise InputError(f"{field}: parameters", "must be a non-empty object {key: range}")
    for key in parameters:
        if key not in PARAMETER_KEYS:
            raise InputError(f"{field}: parameters.{key}", f"is not a parameter (known: {', '.join(PARAMETER_KEYS)})")
    keys = [k for k in PARAMETER_KEYS if k in parameters]  # schema order: the draw order of random sweeps
    ranges = {k: _sweep_range(k, parameters[k], f"{field}: parameters.{k}", grid) for k in keys}
    options = {**defaults, **{k: _parse_option(options_of[k], data[k], f"{field}: {k}") for k in data if k in options_of}}
    options = _check_options(options, folder, lambda name: f"{field}: {name}")
    scene = _scene_path(data["scene"], folder, f"{field}: scene")
    pattern = data.get("output", "{index:06d}.exr")
    if not isinstance(pattern, str):
        raise InputError(f"{field}: output", f"must be a name pattern such as \"{{index:06d}}.exr\", got {pattern!r}")
    if grid:
        for name in ("count", "seed"):
            if name in data:
                raise InputError(f"{field}: {name}", "is for random sweeps (a grid takes steps)")
        steps = data.get("steps")
        needs_steps = [k for k in keys if ranges[k][0] == "range"]
        if needs_steps and steps is None:
            raise InputError(f"{field}: steps", "is required: values per range of a grid")
        axes = []
        for k in keys:
            if ranges[k][0] == "values":
                axes.append(ranges[k][1])
                continue
            n = steps.get(k) if isinstance(steps, dict) else steps
            n = _whole(n, f"{field}: steps" + (f".{k}" if isinstance(steps, dict) else ""), 2, 100_000)
            _, lo, hi = ranges[k]
            axes.append([_as_json(lo + (hi - lo) * (i / (n - 1))) for i in range(n)])
        total = math.prod(len(a) for a in axes)
        if total > MAX_BATCH_JOBS:
            raise InputError(f"{field}: steps", f"make {total} images, more than {MAX_BATCH_JOBS}")
        draws = (dict(zip(keys, combination)) for combination in itertools.product(*axes))
    else:
        if "steps" in data:
            raise InputError(f"{field}: steps", "is for grid sweeps (a random sweep takes count)")
        if "count" not in data:
            raise InputError(f"{field}: count", "is required: the number of images of a random sweep")
        total = _whole(data["count"], f"{field}: count", 1)
        seed = _whole(data.get("seed", 0), f"{field}: seed", 0, 2**63 - 1)
        rng = np.random.default_rng(seed)

        def random_draws():
            for _ in range(total):
                yield {k: _as_json(rng.uniform(ranges[k][1], ranges[k][2])) for k in keys}

        draws = random_draws()
    jobs, seen = [], set()
    for index, values in enumerate(draws):
        try:
            name = pattern.format(index=index)
        except (KeyError, IndexError, ValueError) as e:
            raise InputError(f"{field}: output", f"must be a pattern of index only, such as \"{{index:06d}}.exr\" ({e})") from None
        key = _output_name(name, f"{field}: output")
        if key in seen:
            raise InputError(f"{field}: output", f"names two images {key}: put {{index}} in it")
        seen.add(key)
        parameters = {k: (float(v) if not isinstance(v, list) else [float(x) for x in v]) for k, v in values.items()}
        jobs.append(BatchJob(key, "render", {"key": key, "scene": scene, "output": str(images / key), "options": options,
                                             "parameters": parameters}))
    return jobs
