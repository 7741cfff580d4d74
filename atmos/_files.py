"""Strict JSON reading and atomic file writing.

Reading rejects what Python's :mod:`json` would silently accept (``NaN``/``Infinity``
literals, duplicate keys). Writing goes to a temporary file in the destination folder and is
renamed into place, so an interrupted write never leaves a half-written file and an existing
file is only replaced by a complete new one. Every stage of a write is checked (creating the
temporary file, writing, ``fsync``, renaming), and a failure (a full disk, no free inodes, a
read-only folder) is an :class:`InputError` naming the field, never a traceback.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import re
import secrets
import signal
from collections.abc import Iterator
from pathlib import Path

from ._errors import InputError

__all__ = [
    "read_json", "loads_json", "json_depth", "dumps_json", "finite_or_none", "MAX_JSON_DEPTH", "MAX_JSON_BYTES",
    "atomic_path", "write_text_atomic", "check_output_path", "check_output_folder",
]


def _reject_constant(name: str):
    raise ValueError(f"{name} is not valid JSON (numbers must be finite)")


def _parse_int(text: str):
    # An integer beyond float range becomes ±inf, like an overflowing literal such as 1e400
    # does, so that validators reject it as not finite, naming the field.
    value = int(text)
    try:
        float(value)
    except OverflowError:
        return float(text)
    return value


def _no_duplicates(pairs):
    out = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {key!r}")
        out[key] = value
    return out


#: Deepest nesting of arrays and objects a JSON document may have (a scene needs 3); deeper
#: documents are refused before parsing, which would otherwise recurse once per level.
MAX_JSON_DEPTH = 64
#: Largest JSON file read [bytes] (a scene or fit result is a few kB).
MAX_JSON_BYTES = 16 << 20

_JSON_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"?|[\[\]{}]')


def json_depth(text: str) -> int:
    """The deepest nesting of ``[`` and ``{`` in JSON text (brackets inside strings ignored).

    Examples
    --------
    >>> json_depth('{"a": [1, [2]], "b": "[[["}')
    3
    """
    depth = deepest = 0
    for match in _JSON_TOKENS.finditer(text):
        token = match.group()
        if token in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif token in "]}":
            depth -= 1
    return deepest


def loads_json(text: str, field: str):
    """Parse JSON text strictly; :class:`InputError` naming ``field`` on failure (also for
    documents nested deeper than :data:`MAX_JSON_DEPTH`)."""
    if json_depth(text) > MAX_JSON_DEPTH:
        raise InputError(field, f"is nested deeper than {MAX_JSON_DEPTH} levels of arrays and objects")
    try:
        return json.loads(
            text, parse_constant=_reject_constant, parse_int=_parse_int, object_pairs_hook=_no_duplicates
        )
    except json.JSONDecodeError as e:
        raise InputError(field, f"is not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    except ValueError as e:
        raise InputError(field, str(e)) from None


def dumps_json(obj, indent: int = 2) -> str:
    """JSON text with objects indented and lists of numbers kept on one line.

    Floats keep Python's shortest round-trip form; NaN and infinities are refused
    (:class:`ValueError`: strict JSON has none, see :func:`finite_or_none`).

    Examples
    --------
    >>> print(dumps_json({"g": 0.76, "wavelengths": [0.68, 0.55, 0.44]}), end="")
    {
      "g": 0.76,
      "wavelengths": [0.68, 0.55, 0.44]
    }
    """

    def encode(value, depth: int) -> str:
        pad = " " * (indent * (depth + 1))
        if isinstance(value, dict):
            if not value:
                return "{}"
            items = [f"{pad}{json.dumps(k)}: {encode(v, depth + 1)}" for k, v in value.items()]
            return "{\n" + ",\n".join(items) + "\n" + " " * (indent * depth) + "}"
        if isinstance(value, (list, tuple)) and any(isinstance(v, (dict, list, tuple)) for v in value):
            items = [f"{pad}{encode(v, depth + 1)}" for v in value]
            return "[\n" + ",\n".join(items) + "\n" + " " * (indent * depth) + "]"
        return json.dumps(value, allow_nan=False)

    return encode(obj, 0) + "\n"


def read_text(path: str | os.PathLike, field: str, kind: str) -> str:
    """The UTF-8 text of the file at ``path`` (``kind``: what it should be, e.g. "a JSON file"),
    read at most :data:`MAX_JSON_BYTES` + 1 bytes (a FIFO or /dev/zero ends there too);
    :class:`InputError` naming ``field`` if it is missing, a directory, too large, not UTF-8,
    unreadable or blank."""
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_JSON_BYTES + 1)
        if len(data) > MAX_JSON_BYTES:
            raise InputError(field, f"is larger than {MAX_JSON_BYTES >> 20} MiB, too large for {kind}")
        text = data.decode("utf-8")
    except FileNotFoundError:
        raise InputError(field, "file does not exist") from None
    except IsADirectoryError:
        raise InputError(field, f"is a directory, expected {kind}") from None
    except UnicodeDecodeError:
        raise InputError(field, "is not a UTF-8 text file") from None
    except OSError as e:
        raise InputError(field, f"cannot be read ({e.strerror})") from None
    if not text.strip():
        raise InputError(field, f"is empty, expected {kind}")
    return text


def read_json(path: str | os.PathLike, field: str | None = None):
    """Read and strictly parse a JSON file.

    Parameters
    ----------
    path
        The file, at most :data:`MAX_JSON_BYTES` of UTF-8.
    field
        Name used in error messages (default: the path).

    Raises
    ------
    InputError
        Naming ``field``: the file is missing, unreadable, too large or blank, or not strict
        JSON (``NaN``, duplicate keys, nesting deeper than :data:`MAX_JSON_DEPTH`).

    Examples
    --------
    >>> import os, tempfile
    >>> path = os.path.join(tempfile.mkdtemp(), "x.json")
    >>> write_text_atomic(path, '{"g": 0.8, "g": 0.9}')
    >>> read_json(path, "scene")
    Traceback (most recent call last):
    ...
    atmos._errors.InputError: scene: ...duplicate key 'g'...
    """
    field = field or str(path)
    return loads_json(read_text(path, field, "a JSON file"), field)


def check_output_path(path: str | os.PathLike, field: str = "output") -> Path:
    """Check, before any work is done, that ``path`` can be written.

    Returns
    -------
    Path
        ``path`` as a :class:`~pathlib.Path`.

    Raises
    ------
    InputError
        Naming ``field``: ``path`` is a folder, or its folder is missing or not writable.

    Examples
    --------
    >>> import os, tempfile
    >>> check_output_path(os.path.join(tempfile.mkdtemp(), "no_such_folder", "sky.exr"), "output")
    Traceback (most recent call last):
    ...
    atmos._errors.InputError: output: folder ... does not exist
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise InputError(field, f"{path} is a directory, expected a file name")
    if not folder.is_dir():
        raise InputError(field, f"folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise InputError(field, f"folder {folder} is not writable")
    return path


class Interrupted(KeyboardInterrupt):
    """SIGINT, SIGTERM or SIGHUP, raised in the main thread by the handlers of :func:`atmos._app._cli.main`.

    A :class:`KeyboardInterrupt`, so every ``except KeyboardInterrupt`` (and every cleanup)
    treats the three signals alike; ``signum`` says which one arrived.
    """

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


#: Signals received by the command line's handlers while it runs (``atmos._app._cli.main``
#: empties it when it returns). Once one has arrived, :func:`atomic_path` renames nothing
#: into place: the handler's exception can be lost (Python only prints exceptions raised in
#: garbage-collector callbacks and ``__del__``), so the commit point looks again.
_received_signals: list[int] = []


def write_error_rule(path: str | os.PathLike, reason: str) -> str:
    """The rule text of a failed write of ``path``: ``cannot write PATH: REASON``, and
    ``(existing file unchanged)`` when there is one."""
    lines = (reason or "").strip().splitlines()
    reason = lines[0].strip() if lines else "unknown error"
    kept = " (existing file unchanged)" if os.path.lexists(path) else ""
    return f"cannot write {path}: {reason}{kept}"


def disk_full(folder: str | os.PathLike) -> bool:
    """Whether the file system holding ``folder`` has no free blocks or no free inodes
    (for explaining failures of writers, such as OpenImageIO, that do not pass on errno)."""
    try:
        stats = os.statvfs(folder)
    except (OSError, AttributeError):
        return False
    return stats.f_bavail == 0 or (stats.f_files > 0 and stats.f_favail == 0)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, field: str = "output", error: type[InputError] = InputError) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    The temporary name keeps the extension, so format-sniffing writers (OpenImageIO) pick
    the right format, and is unique, so concurrent writers of one path never share a
    temporary file (the last rename wins; each leaves a complete file). Every stage is
    checked: creating the temporary file, the writes in the ``with`` block, flushing it to
    the disk (``fsync``), the rename; the folder is then flushed too (best effort).

    Parameters
    ----------
    path
        Destination file.
    field
        Name used in error messages.
    error
        The :class:`InputError` subclass raised for a failed write.

    Raises
    ------
    InputError
        (``error``) An :class:`OSError` in any stage, the ``with`` block's included, as
        ``FIELD: cannot write PATH: REASON (existing file unchanged)``.
    Interrupted
        A signal arrived (see :data:`_received_signals`) before the rename.

    On any exception the temporary file is removed and ``path`` is untouched.

    Examples
    --------
    >>> import os, tempfile
    >>> path = os.path.join(tempfile.mkdtemp(), "table.csv")
    >>> with atomic_path(path) as tmp:
    ...     _ = tmp.write_text("a,b")
    ...     os.path.exists(path)  # nothing at path until the block has succeeded
    False
    >>> open(path).read()
    'a,b'
    """
    path = Path(path)
    tmp_path = None
    try:
        for _ in range(100):
            # Named before it is created, so that a signal at any point after the creation
            # finds it to remove (tempfile.mkstemp would return the name too late). Mode 0666
            # minus the umask, like any new file.
            tmp_path = (path.parent or Path(".")) / f".{path.stem}.{secrets.token_hex(6)}{path.suffix}"
            try:
                fd = os.open(tmp_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
            except FileExistsError:
                tmp_path = None  # another writer's: never removed here
                continue
            os.close(fd)
            break
        else:
            raise FileExistsError(errno.EEXIST, "no unused temporary file name")
        yield tmp_path
        _fsync(tmp_path)
        if _received_signals:
            raise Interrupted(_received_signals[-1])
        os.replace(tmp_path, path)
    except BaseException as e:
        if tmp_path is not None:
            _discard(tmp_path)
        if isinstance(e, OSError):
            raise error(field, write_error_rule(path, e.strerror or str(e))) from e
        raise
    _fsync(path.parent, folder=True)


def _fsync(path: Path, folder: bool = False) -> None:
    """Flush a file (errors raised) or a folder (best effort: not every system can) to the disk."""
    try:
        fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if folder else 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        if not folder:
            raise


def _discard(path: Path) -> None:
    """Remove a temporary file, also when a second signal interrupts the removal (the first
    one's exception is already on its way)."""
    for _ in range(3):
        try:
            os.unlink(path)
        except OSError:
            return  # gone already, or nothing more to do
        except BaseException:  # noqa: S112 (a second KeyboardInterrupt: try again)
            continue
        return


def write_text_atomic(path: str | os.PathLike, text: str, field: str = "output") -> None:
    """Write ``text`` to ``path`` atomically (UTF-8); :class:`InputError` naming ``field``
    if it cannot be written (see :func:`atomic_path`).

    Examples
    --------
    >>> import os, tempfile
    >>> path = os.path.join(tempfile.mkdtemp(), "note.txt")
    >>> write_text_atomic(path, "complete or absent")
    >>> open(path, encoding="utf-8").read()
    'complete or absent'
    """
    with atomic_path(path, field) as tmp:
        tmp.write_text(text, encoding="utf-8")


def check_output_folder(path: str | os.PathLike, field: str = "output") -> Path:
    """Check, before any work is done, that ``path`` is a folder or can be created as one:
    it is not a file, and its nearest existing ancestor is a writable folder.

    Nothing is created here; the caller creates the folder when it writes.

    Examples
    --------
    >>> import os, tempfile
    >>> folder = os.path.join(tempfile.mkdtemp(), "runs", "today")
    >>> check_output_folder(folder).name, os.path.exists(folder)
    ('today', False)
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(field, f"{path} exists and is not a folder")
    ancestor = path
    while not ancestor.exists():
        if ancestor.parent == ancestor:
            break
        ancestor = ancestor.parent
    if ancestor.exists() and not ancestor.is_dir():
        raise InputError(field, f"cannot create folder {path}: {ancestor} is not a folder")
    if not os.access(ancestor, os.W_OK):
        raise InputError(field, f"cannot create folder {path}: {ancestor} is not writable")
    return path


def finite_or_none(obj):
    """A copy of parsed-JSON-like data with every non-finite float replaced by ``None``
    (JSON has no NaN or infinity).

    Examples
    --------
    >>> finite_or_none({"a": [1.0, float("nan")], "b": float("inf")})
    {'a': [1.0, None], 'b': None}
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    return obj
