"""Fault injection: every file write of atmos fails loudly and cleanly.

A catalogue of writers (the commands that write a file: ``render`` to EXR and PNG, ``export``,
``demo``'s scene JSON, ``fit``'s result) is crossed with a catalogue of stages where a write
can fail (creating the temporary file, the writes, OpenImageIO's open, write and
close, ``fsync``, the rename). Each case injects the fault and checks the promise of
:func:`atmos._files.atomic_path`: exit code 2, one stderr line naming the field and the reason,
the existing output byte-identical, no temporary file left. Then the same on a real, tiny
file system (tmpfs; skipped where it cannot be mounted), signals sent to ``atmos render`` while
it compiles or writes (exit 128 + signal number, never a crash), and concurrent writers of one
path.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time
import types
from collections.abc import Callable
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from conftest import ATMOS_WITH_DEFAULT_SIGNALS, missing_tool

import atmos
import atmos._files
import atmos._image
import fitting
from atmos._app._cli import main
from atmos._files import write_text_atomic
from atmos._image import read_image, write_image
from atmos._scene import example_scene

ENOSPC = os.strerror(errno.ENOSPC)
OLD = b"old output, must survive byte for byte"


def _listing(folder: Path) -> list[str]:
    """Every file under ``folder``, hidden temporary files included, relative and sorted."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def _one_line(err: str, command: str, output: str, reason: str) -> None:
    """``err`` is exactly the one line of a failed write of ``output``, ``reason`` a regex."""
    expected = rf"atmos {command}: error: --output: cannot write {re.escape(output)}: {reason} \(existing file unchanged\)\n"
    assert re.fullmatch(expected, err), err


# -- the writers ---------------------------------------------------------------------------


def _fit_result() -> fitting.FitResult:
    """A FitResult without fitting (the CLI's ``fitting.fit`` is replaced by it)."""
    free = fitting.FreeParameters(("g",))
    return fitting.FitResult(
        atmosphere=atmos.preset("earth"), exposure=1.0, success=True, result=None, message="", steps=1, loss=0.0,
        free=free, values=np.array([0.76]), uncertainty=np.array([0.01]), correlation=np.eye(1),
        covariance=np.eye(1) * 1e-4, residual_dof=143, history=(), seconds=0.1,
    )


@dataclasses.dataclass(frozen=True)
class Writer:
    argv: list[str]
    output: str  # the file the command writes first (it exists beforehand, holding OLD)
    image: bool  # written by OpenImageIO

    @property
    def command(self) -> str:
        return self.argv[0]


WRITERS = {
    "render-exr": Writer(["render", "scene.json", "-o", "out.exr"], "out.exr", True),
    "render-png": Writer(["render", "scene.json", "-o", "out.png"], "out.png", True),
    "export": Writer(["export", "atm.json", "--target", "glsl", "-o", "out.glsl"], "out.glsl", False),
    "demo-scene-json": Writer(["demo", "-o", "demo", "--width", "8", "--height", "6", "--no-fit"], "demo/space.json", False),
    "fit-result": Writer(["fit", "target.exr", "-o", "fitted.json"], "fitted.json", False),
}


@pytest.fixture
def workspace(tmp_path, monkeypatch):
    """A folder with the inputs of every writer and their outputs already there (OLD)."""
    scene = example_scene("space", width=8, height=6)
    scene.to_json(tmp_path / "scene.json")
    (tmp_path / "atm.json").write_text('{"preset": "earth"}')
    write_image(tmp_path / "target.exr", np.full((6, 8, 3), 0.1, np.float32), scene=scene)
    (tmp_path / "demo").mkdir()
    for writer in WRITERS.values():
        (tmp_path / writer.output).write_bytes(OLD)
    result = _fit_result()
    monkeypatch.setattr(fitting, "fit", lambda *args, **kwargs: result)
    monkeypatch.chdir(tmp_path)
    return tmp_path


# -- the stages ----------------------------------------------------------------------------


def _oserror(code: int) -> OSError:
    return OSError(code, os.strerror(code))


def _raise(code: int) -> Callable:
    def fail(*args, **kwargs):
        raise _oserror(code)

    return fail


def _fake_oiio(monkeypatch, **behaviour) -> None:
    """Replace OpenImageIO's ImageOutput in atmos._image by a wrapper of the real one that
    fails as ``behaviour`` says: open / write / close return False, or record an error,
    or close cuts the file short (what libpng does on a full disk)."""

    class Output:
        def __init__(self, real, name):
            self._real, self._name, self._error = real, name, ""

        def open(self, *args):
            if "open" in behaviour:
                self._error = behaviour["open"]
                return False
            return self._real.open(*args)

        def write_image(self, data):
            if "write" in behaviour:  # a partial write, then failure
                self._real.write_scanline(0, 0, np.ascontiguousarray(data[0]))
                self._error = behaviour["write"]
                return False
            ok = self._real.write_image(data)
            self._error = behaviour.get("write_records", "")
            return ok

        def close(self):
            ok = self._real.close()
            if "close" in behaviour:
                self._error = behaviour["close"]
                return False
            if behaviour.get("cut_short"):
                with open(self._name, "r+b") as f:
                    f.truncate(os.path.getsize(self._name) // 2)
            return ok

        def geterror(self):
            error, self._error = self._error, ""
            return error or self._real.geterror()

    fake = types.SimpleNamespace(**{k: getattr(oiio, k) for k in dir(oiio) if not k.startswith("__")})
    fake.ImageOutput = types.SimpleNamespace(create=lambda name: Output(oiio.ImageOutput.create(name), name))
    monkeypatch.setattr(atmos._image, "oiio", fake)


def _fail_creating(code: int) -> Callable:
    """os.open that fails for new files (O_CREAT) only, as a full inode table or a read-only folder makes it."""
    real_open = os.open

    def open_(path, flags, *args, **kwargs):
        if flags & os.O_CREAT:
            raise _oserror(code)
        return real_open(path, flags, *args, **kwargs)

    return open_


def _half_then_enospc(self, text, encoding=None, **kwargs):
    with open(self, "w", encoding=encoding) as f:
        f.write(text[: len(text) // 2])
    raise _oserror(errno.ENOSPC)


@dataclasses.dataclass(frozen=True)
class Stage:
    inject: Callable  # (monkeypatch) -> None
    reason: str  # regex of the reason in the error line
    applies: Callable[[Writer], bool] = lambda writer: True


STAGES = {
    "create-temp-enospc": Stage(lambda mp: mp.setattr(atmos._files.os, "open", _fail_creating(errno.ENOSPC)), ENOSPC),
    "create-temp-erofs": Stage(lambda mp: mp.setattr(atmos._files.os, "open", _fail_creating(errno.EROFS)), os.strerror(errno.EROFS)),
    "text-write-enospc": Stage(lambda mp: mp.setattr(pathlib.Path, "write_text", _half_then_enospc), ENOSPC,
                               lambda writer: not writer.image),
    "oiio-open-false": Stage(lambda mp: _fake_oiio(mp, open="Could not open file: disk quota exceeded"),
                             "Could not open file: disk quota exceeded", lambda writer: writer.image),
    "oiio-write-false": Stage(lambda mp: _fake_oiio(mp, write="Failed OpenEXR write: File output failed."),
                              re.escape("Failed OpenEXR write: File output failed."), lambda writer: writer.image),
    "oiio-write-true-but-error-recorded": Stage(
        lambda mp: _fake_oiio(mp, write_records="Write error at position 8409, could only write 3879/4162 bytes"),
        re.escape("Write error at position 8409, could only write 3879/4162 bytes"), lambda writer: writer.image),
    "oiio-close-false": Stage(lambda mp: _fake_oiio(mp, close="Output file write error"), "Output file write error",
                              lambda writer: writer.image),
    "oiio-close-true-file-cut-short": Stage(lambda mp: _fake_oiio(mp, cut_short=True),
                                            r"the file written does not read back \(.+\)", lambda writer: writer.image),
    "fsync-enospc": Stage(lambda mp: mp.setattr(atmos._files.os, "fsync", _raise(errno.ENOSPC)), ENOSPC),
    "replace-enospc": Stage(lambda mp: mp.setattr(atmos._files.os, "replace", _raise(errno.ENOSPC)), ENOSPC),
}

FAULTS = [
    pytest.param(writer_id, stage_id, id=f"{writer_id}-{stage_id}")
    for writer_id, writer in WRITERS.items()
    for stage_id, stage in STAGES.items()
    if stage.applies(writer)
]


@pytest.mark.parametrize("writer_id, stage_id", FAULTS)
def test_injected_write_fault_is_one_line_exit_2_and_keeps_the_old_file(workspace, monkeypatch, capsys, writer_id, stage_id):
    """A write failing at this stage exits 2 with one line naming --output and the reason, the old file byte-identical, no temporary file."""
    writer, stage = WRITERS[writer_id], STAGES[stage_id]
    listing = _listing(workspace)
    capsys.readouterr()
    stage.inject(monkeypatch)
    rc = main(writer.argv)
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert rc == 2
    _one_line(err, writer.command, writer.output, stage.reason)
    assert (workspace / writer.output).read_bytes() == OLD
    assert _listing(workspace) == listing


@pytest.mark.parametrize("writer_id", list(WRITERS))
def test_writers_succeed_without_faults(workspace, capsys, writer_id):
    """Without a fault every writer of the catalogue replaces its old output (the faults above are what made them fail)."""
    writer = WRITERS[writer_id]
    assert main(writer.argv) == 0, capsys.readouterr().err
    assert (workspace / writer.output).read_bytes() != OLD
    assert not [name for name in _listing(workspace) if Path(name).name.startswith(".")]


def test_library_json_writers_name_their_field(tmp_path, monkeypatch):
    """Scene, Atmosphere and FitResult.to_json raise InputError with the caller's field on ENOSPC, keeping the old file."""
    path = tmp_path / "x.json"
    path.write_bytes(OLD)
    scene = example_scene("space", width=8, height=6)
    monkeypatch.setattr(atmos._files.os, "fsync", _raise(errno.ENOSPC))
    for write in (scene.to_json, scene.atmosphere.to_json, _fit_result().to_json):
        with pytest.raises(atmos.InputError) as e:
            write(path, field="--where")
        assert e.value.field == "--where" and e.value.rule == f"cannot write {path}: {ENOSPC} (existing file unchanged)"
    with pytest.raises(atmos.InputError, match=f"^output: cannot write {re.escape(str(tmp_path / 'new.json'))}: {ENOSPC}$"):
        write_text_atomic(tmp_path / "new.json", "{}")  # nothing was there: nothing to keep
    assert path.read_bytes() == OLD and _listing(tmp_path) == ["x.json"]


# -- a real, tiny file system --------------------------------------------------------------


@pytest.fixture
def tiny_fs(tmp_path):
    """Mount a tmpfs of a given size and inode count under tmp_path (root only; skips elsewhere, fails under CI=true, which runs as root)."""
    mounted = []

    def mount(size_kib: int, inodes: int) -> Path:
        point = tmp_path / f"fs{len(mounted)}"
        point.mkdir()
        try:
            done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kib}k,nr_inodes={inodes},mode=0777", "tmpfs", str(point)],
                                  capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.TimeoutExpired) as e:
            missing_tool(f"cannot mount a tmpfs: {e}")
        if done.returncode != 0:
            missing_tool(f"cannot mount a tmpfs (needs root outside a restricted container): {done.stderr.strip()}")
        mounted.append(point)
        return point

    yield mount
    for point in mounted:
        subprocess.run(["umount", "-l", str(point)], capture_output=True, timeout=10)


def _fill(folder: Path, leave_kib: int) -> None:
    """Fill the file system of ``folder`` until only ``leave_kib`` KiB are free."""
    stats = os.statvfs(folder)
    free = stats.f_bavail * stats.f_frsize
    with open(folder / "filler", "wb") as f:
        try:
            f.write(b"\0" * max(free - leave_kib * 1024, 0))
            f.flush()
        except OSError:
            pass


def test_no_free_inodes_render_exr(tiny_fs, tmp_path, capsys):
    """On a file system without a free inode, render -o x.exr exits 2 with 'No space left on device', the old EXR intact."""
    fs = tiny_fs(1024, 2)  # the root folder and the old output take both inodes
    (fs / "out.exr").write_bytes(OLD)
    example_scene("space", width=8, height=6).to_json(tmp_path / "scene.json")
    assert main(["render", str(tmp_path / "scene.json"), "-o", str(fs / "out.exr")]) == 2
    _one_line(capsys.readouterr().err, "render", str(fs / "out.exr"), ENOSPC)
    assert (fs / "out.exr").read_bytes() == OLD and _listing(fs) == ["out.exr"]


@pytest.mark.parametrize("writer_id", ["export", "fit-result"])
def test_full_disk_json_writers(tiny_fs, workspace, capsys, writer_id):
    """On a full file system export and fit -o exit 2 naming --output and ENOSPC, the old file intact."""
    writer = WRITERS[writer_id]
    fs = tiny_fs(64, 64)
    (fs / writer.output).write_bytes(OLD)
    _fill(fs, 0)
    listing = _listing(fs)
    argv = [str(fs / writer.output) if arg == writer.output else arg for arg in writer.argv]
    assert main(argv) == 2
    _one_line(capsys.readouterr().err, writer.command, str(fs / writer.output), ENOSPC)
    assert (fs / writer.output).read_bytes() == OLD and _listing(fs) == listing


@pytest.mark.parametrize("suffix", [".png", ".exr", ".tif", ".hdr", ".jpg"])
def test_nearly_full_disk_never_leaves_a_cut_image(tiny_fs, tmp_path, capsys, suffix):
    """With 0 to 48 KiB free, writing a 96×64 image either succeeds with a whole readable file or exits 2 with the old image intact: never 'wrote' over a cut file."""
    fs = tiny_fs(256, 64)
    example_scene("space", width=96, height=64).to_json(tmp_path / "scene.json")
    old = tmp_path / f"old{suffix}"
    write_image(old, np.full((4, 4, 3), 0.25, np.float32))
    out = fs / f"out{suffix}"
    outcomes = set()
    for leave in (0, 4, 8, 12, 16, 24, 32, 48):
        out.write_bytes(old.read_bytes())
        (fs / "filler").unlink(missing_ok=True)
        _fill(fs, leave)
        capsys.readouterr()
        rc = main(["render", str(tmp_path / "scene.json"), "-o", str(out)])
        err = "".join(line for line in capsys.readouterr().err.splitlines(True) if not line.startswith("render: "))  # progress
        assert rc in (0, 2), err
        if rc == 0:
            assert read_image(out)[0].shape == (64, 96, 3)
        else:
            assert err.count("\n") == 1 and f"--output: cannot write {out}: " in err and "(existing file unchanged)" in err, err
            assert out.read_bytes() == old.read_bytes()
        assert sorted(p.name for p in fs.iterdir()) == ["filler", out.name]
        outcomes.add(rc)
    assert 2 in outcomes  # the disk was full at least once


# -- signals -------------------------------------------------------------------------------


SIGNAL_CASES = [
    pytest.param("SIGTERM", "write", id="sigterm-while-writing-the-temporary-exr"),
    pytest.param("SIGINT", "write", id="sigint-while-writing-the-temporary-exr"),
    pytest.param("SIGHUP", "write", id="sighup-while-writing-the-temporary-exr"),
    pytest.param("SIGINT", "compile", id="sigint-while-xla-compiles"),
    pytest.param("SIGTERM", "compile", id="sigterm-while-xla-compiles"),
]


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.parametrize("name, phase", SIGNAL_CASES)
def test_signal_during_render_exits_cleanly(tmp_path, name, phase):
    """A signal while atmos render compiles or writes its temporary EXR exits 128 + signum with one line, no temporary file, the old output intact."""
    signum = getattr(signal, name)
    example_scene("ground", width=8, height=6).to_json(tmp_path / "scene.json")
    old = tmp_path / "out.exr"
    write_image(old, np.full((4, 4, 3), 0.25, np.float32))
    before = old.read_bytes()
    env = dict(os.environ, JAX_LOG_COMPILES="1" if phase == "compile" else "0")
    child = subprocess.Popen([sys.executable, "-c", ATMOS_WITH_DEFAULT_SIGNALS, "render", "scene.json", "-o", "out.exr", "--width", "1536", "--height", "768"],
                             cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        if phase == "compile":  # the log line comes just before XLA compiles the ray kernel (on a jaxlib thread)
            for line in child.stderr:
                if "MLIR module conversion jit(_render_rays_jit)" in line or time.monotonic() > deadline:
                    break
            time.sleep(0.5)  # XLA compiles for seconds: before the fix, exit -11 in 3 of 3 tries
        else:
            while not list(tmp_path.glob(".out.*.exr")) and child.poll() is None and time.monotonic() < deadline:
                time.sleep(0.001)
        assert child.poll() is None, "atmos render finished before the signal could be sent"
        child.send_signal(signum)
        out, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
    word = "interrupted" if signum == signal.SIGINT else f"terminated ({name})"
    assert child.returncode == 128 + signum, err[-2000:]
    assert err.splitlines()[-1] == f"atmos render: {word}" and "Traceback" not in err
    assert out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.exr", "scene.json"]
    assert old.read_bytes() == before


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_signal_in_process_exits_with_its_code_and_restores_handlers(tmp_path, monkeypatch, capsys, signals_not_ignored, name):
    """In-process main() turns the signal into exit 128 + signum with one line, writes nothing, and puts the caller's handlers back."""
    signum = getattr(signal, name)
    example_scene("space", width=8, height=6).to_json(tmp_path / "scene.json")
    monkeypatch.chdir(tmp_path)

    def render(self, **kwargs):
        os.kill(os.getpid(), signum)
        time.sleep(5)  # the handler raises in here
        raise AssertionError("the signal was not delivered")

    monkeypatch.setattr(atmos.Scene, "render", render)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    rc = main(["render", "scene.json", "-o", "out.exr"])
    assert {s: signal.getsignal(s) for s in handlers} == handlers
    word = "interrupted" if signum == signal.SIGINT else f"terminated ({name})"
    assert rc == 128 + signum and capsys.readouterr().err == f"atmos render: {word}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.json"]


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.parametrize("terminal", [True, False], ids=["in-place-line", "signal-before-its-newline"])
def test_interrupt_message_gets_a_line_of_its_own_after_a_progress_line(tmp_path, monkeypatch, capsys, signals_not_ignored, terminal):
    """The closing message after an open progress line (a terminal's in-place line, or, in
    stop 35's CI, a SIGINT landing between a line and its newline) starts a line of its own."""
    example_scene("space", width=8, height=6).to_json(tmp_path / "scene.json")
    monkeypatch.chdir(tmp_path)
    status_line = sys.modules["atmos._app._status_line"]

    def render(self, progress=None, **kwargs):
        if terminal:
            status_line.write_progress("render:  50% (1/2 tiles, 1.0 s)", 1, 2, in_place=True)
        else:  # what print() left: the line written, the signal raised before its newline
            status_line._line_open[0] = True
            sys.stderr.write("render:  50% (1/2 tiles, 1.0 s)")
        raise KeyboardInterrupt

    monkeypatch.setattr(atmos.Scene, "render", render)
    assert main(["render", "scene.json", "-o", "out.exr"]) == 130
    assert capsys.readouterr().err.splitlines()[-1] == "atmos render: interrupted"


def test_lost_interrupt_still_stops_the_rename(tmp_path, monkeypatch, capsys):
    """A signal whose exception Python swallowed (raised in a gc callback) still keeps the old output: the rename checks again, exit 143."""
    example_scene("space", width=8, height=6).to_json(tmp_path / "scene.json")
    (tmp_path / "out.exr").write_bytes(OLD)
    monkeypatch.chdir(tmp_path)

    def render(self, **kwargs):
        atmos._files._received_signals.append(signal.SIGTERM)  # what the handler records before raising
        return np.zeros((6, 8, 3), np.float32)

    monkeypatch.setattr(atmos.Scene, "render", render)
    assert main(["render", "scene.json", "-o", "out.exr"]) == 143
    assert capsys.readouterr().err == "atmos render: terminated (SIGTERM)\n"
    assert (tmp_path / "out.exr").read_bytes() == OLD and _listing(tmp_path) == ["out.exr", "scene.json"]
    assert atmos._files._received_signals == []


# -- concurrent writers --------------------------------------------------------------------


def _hammer(write: Callable[[int], None], writers: int = 4, rounds: int = 5) -> None:
    errors = []

    def run(k):
        try:
            for _ in range(rounds):
                write(k)
        except BaseException as e:  # noqa: BLE001 (reported below)
            errors.append(e)

    threads = [threading.Thread(target=run, args=(k,)) for k in range(writers)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors, errors


@pytest.mark.parametrize("suffix", [".exr", ".png"])
def test_concurrent_image_writers_leave_one_whole_image(tmp_path, suffix):
    """Four threads writing one image path five times each leave exactly one of their images, whole, and no temporary file."""
    path = tmp_path / f"out{suffix}"
    images = [np.full((96, 128, 3), 0.1 * (k + 1), np.float32) for k in range(4)]
    _hammer(lambda k: write_image(path, images[k]))
    pixels, _ = read_image(path)
    expected = [read_image(write_image(tmp_path / f"ref{k}{suffix}", image))[0] for k, image in enumerate(images)]
    assert sum(np.array_equal(pixels, e) for e in expected) == 1
    assert not list(tmp_path.glob(".*"))


def test_concurrent_json_writers_leave_one_whole_document(tmp_path):
    """Four threads writing one JSON path twenty times each leave exactly one of their documents, whole, and no temporary file."""
    path = tmp_path / "out.json"
    documents = [json.dumps({"writer": k, "payload": [k] * 50_000}) for k in range(4)]
    _hammer(lambda k: write_text_atomic(path, documents[k]), rounds=20)
    assert path.read_text() in documents
    assert _listing(tmp_path) == ["out.json"]
