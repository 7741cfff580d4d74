"""The ``atmos`` command line.

Every user mistake ends in one line on stderr naming the field and the rule, exit code 2, and
no output file. A failed write (a full disk, no free inodes) is such a line too, and leaves an
existing output file as it was. SIGINT, SIGTERM and SIGHUP end every command the same clean way:
temporary files removed, nothing half-written, one line on stderr (``atmos render: interrupted``,
``atmos render: terminated (SIGTERM)``) and the shell's exit code for the signal, 128 + its
number: 130 for SIGINT, 143 for SIGTERM, 129 for SIGHUP (see :func:`main`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading

from .._errors import InputError
from ._status_line import close_open_line

EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors are one line and exit 2 like every other bad input."""

    def error(self, message: str):  # noqa: D102 (argparse API)
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def _export_targets() -> tuple[str, ...]:
    """Every ``atmos export --target``: the generated shaders', then the engines'."""
    from .._engines import ENGINES
    from .._glsl import TARGETS

    return (*TARGETS, *ENGINES)


def _atmosphere_of(path):
    """The atmosphere of a parameter file (bare parameters, a scene, a fit result), or of an
    EXR written by atmos (its header's scene, as ``atmos render`` reads it)."""
    from pathlib import Path

    from .._atmosphere import load_atmosphere
    from .._scene import load_scene

    if Path(path).suffix.lower() == ".exr":
        return load_scene(path).atmosphere
    return load_atmosphere(path)


def _cmd_export(args) -> int:
    from .._engines import ENGINES, export_engine
    from .._files import check_output_path, write_text_atomic
    from .._glsl import TARGETS, generate_shader

    if args.target not in TARGETS and args.target not in ENGINES:
        raise InputError("--target", f"unknown target {args.target!r} (known: {', '.join(_export_targets())})")
    output = check_output_path(args.output, "--output")
    atmosphere = _atmosphere_of(args.fitted)
    if args.target in ENGINES:
        write_text_atomic(output, export_engine(atmosphere, args.target), field="--output")
        print(f"wrote {output} ({args.target}: {ENGINES[args.target].DESCRIPTION})")
        return 0
    baked = args.baked or args.target == "shadertoy"
    write_text_atomic(output, generate_shader(args.target, atmosphere, baked=baked), field="--output")
    print(f"wrote {output} ({args.target}, {'baked constants' if baked else 'uniforms'})")
    return 0


def _cmd_import(args) -> int:
    from .._engines import engine, import_engine, read_engine_file
    from .._files import check_output_path

    engine(args.source, field="--from", importing=True)
    output = check_output_path(args.output, "--output")
    atmosphere = import_engine(args.source, read_engine_file(args.file, field=str(args.file)))
    atmosphere.to_json(output, field="--output")
    print(f"wrote {output} (atmosphere parameters from the {args.source} file {args.file})")
    return 0


def _cmd_schema(args) -> int:
    from .._schema import json_schema, markdown_table

    print(markdown_table() if args.markdown else json.dumps(json_schema(), indent=2, ensure_ascii=False))
    return 0


def _cmd_limits(args) -> int:
    from ._limits import fit_limits, limits, limits_markdown

    print(limits_markdown(limits() + fit_limits()))
    return 0


def _cmd_demo(args) -> int:
    from .._files import check_output_folder
    from .._image import write_image
    from .._scene import EXAMPLE_SCENES, example_scene
    from ._render_command import render_scene

    out = check_output_folder(args.output, "--output")
    # Build (and so validate) every scene before anything is created.
    scenes = {name: example_scene(name, width=args.width, height=args.height) for name in EXAMPLE_SCENES}
    out.mkdir(parents=True, exist_ok=True)
    for name, scene in scenes.items():
        scene.to_json(out / f"{name}.json", field="--output")
        radiance, seconds = render_scene(scene, name)
        write_image(out / f"{name}.exr", radiance, scene=scene, field="--output")
        write_image(out / f"{name}.png", radiance, scene=scene, field="--output")
        print(f"{name:>7}: {out / name}.{{json,exr,png}}  ({args.width}×{args.height}, 16×8 steps, {seconds:.2f} s)")
    print(f"re-render any of them, e.g.: atmos render {out / 'sunset.json'} -o sunset_hd.png --width 1920 --height 1080")
    if args.no_fit:
        return 0
    from ._fit_demo import fit_demo

    return fit_demo(out)


def build_parser() -> argparse.ArgumentParser:
    from .._version import __version__
    from ._render_command import add_render_command

    parser = _Parser(prog="atmos", description="Differentiable rendering of planetary atmospheres: single and multiple scattering, "
                     "absorption and a lit ground in JAX; render, fit parameters to images, export to shaders and engines.")
    parser.add_argument("--version", action="version", version=f"atmos {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    add_render_command(commands)

    from .._engines import ENGINES, IMPORTABLE
    from .._glsl import TARGETS

    targets = _export_targets()
    export = commands.add_parser(
        "export", help=f"write an atmosphere as a GLSL shader ({', '.join(TARGETS)}) or for an engine ({', '.join(ENGINES)})")
    export.add_argument("fitted", help="atmosphere JSON (bare parameters, a scene, or a fit result), or an EXR written by atmos")
    export.add_argument("--target", required=True,
                        help="; ".join([f"{', '.join(TARGETS)}: a GLSL shader (glsl #version 330 core, webgl #version 300 es)",
                                        *(f"{name}: {module.DESCRIPTION}" for name, module in ENGINES.items())])
                        + f" (one of {', '.join(targets)})")
    export.add_argument("-o", "--output", required=True, help="output file (shader, script or source)")
    export.add_argument("--baked", action="store_true", help="GLSL targets: values as constants instead of uniforms (always for shadertoy)")
    export.set_defaults(run=_cmd_export)

    importer = commands.add_parser("import", help=f"read an engine's sky ({', '.join(IMPORTABLE)}) into an atmosphere parameter file")
    importer.add_argument("--from", dest="source", required=True, help=f"the engine whose file it is: {', '.join(IMPORTABLE)}")
    importer.add_argument("file", help="the engine's file (an atmos export, or one written for that engine)")
    importer.add_argument("-o", "--output", required=True, help="output atmosphere parameter JSON")
    importer.set_defaults(run=_cmd_import)

    schema = commands.add_parser("schema", help="print the JSON Schema of atmosphere parameter files")
    schema.add_argument("--markdown", action="store_true", help="print the parameter table (as in the README) instead")
    schema.set_defaults(run=_cmd_schema)

    limits = commands.add_parser("limits", help="print the limits on images, steps, files and memory that every command enforces")
    limits.set_defaults(run=_cmd_limits)

    demo = commands.add_parser("demo", help="render the example scenes of the earth preset, then fit a synthetic target from it")
    demo.add_argument("-o", "--output", default="atmos-demo", help="output folder (default ./atmos-demo)")
    demo.add_argument("--width", type=int, default=640)
    demo.add_argument("--height", type=int, default=360)
    demo.add_argument("--no-fit", action="store_true", help="only render; skip fitting a synthetic target")
    demo.set_defaults(run=_cmd_demo)

    from ._fit_cli import add_fit_command

    add_fit_command(commands)

    from ._viewer import add_view_command

    add_view_command(commands)

    from ._batch._cli import add_batch_commands

    add_batch_commands(commands)
    return parser


#: Signals that end a command cleanly: their handlers (installed by :func:`main`) raise
#: :class:`atmos._files.Interrupted`, a KeyboardInterrupt, so temporary files are removed
#: and nothing half-written is renamed into place; the exit status is 128 + the signal number.
EXIT_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


def _on_signal(signum, frame):
    from .. import _files

    _files._received_signals.append(signum)
    raise _files.Interrupted(signum)


def _install_signal_handlers() -> dict:
    """Route :data:`EXIT_SIGNALS` to :func:`_on_signal`; returns the previous handlers.

    Signals that are ignored (``nohup``, a background job's SIGINT) stay ignored, and only
    the main thread can install handlers (elsewhere nothing changes).
    """
    if threading.current_thread() is not threading.main_thread():
        return {}
    previous = {}
    for signum in EXIT_SIGNALS:
        handler = signal.getsignal(signum)
        if handler is not signal.SIG_IGN:
            previous[signum] = signal.SIG_DFL if handler is None else handler
            signal.signal(signum, _on_signal)
    return previous


def _restore_signal_handlers(previous: dict, finished: bool = False) -> None:
    """Put back the handlers :func:`_install_signal_handlers` replaced, or, when the command
    ran as the program (``finished``), ignore these signals from now on: the outputs are
    complete, and a signal during the interpreter's shutdown would only kill it (exit -2)."""
    from .. import _files

    for signum, handler in previous.items():
        signal.signal(signum, signal.SIG_IGN if finished else handler)
    _files._received_signals.clear()


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``atmos`` console script; returns the exit code.

    Bad input is one line on stderr and exit code 2. SIGINT, SIGTERM and SIGHUP end a command
    cleanly: ``atmos CMD: interrupted`` (SIGINT) or ``atmos CMD: terminated (SIGTERM)`` on
    stderr, temporary files removed, existing outputs unchanged, exit code 128 + the signal
    number (130, 143, 129). The previous signal handlers are restored on return (run as the
    program, these signals are ignored from then on instead).

    Run as the program (``argv`` is ``None``: the console script, ``python -m atmos``), an
    interrupted command leaves through :func:`os._exit` once its files are cleaned up and
    stdout and stderr flushed: an interrupt can leave an XLA compilation running on one of
    jaxlib's threads, and the interpreter's shutdown would destroy the client it uses under
    it (a segmentation fault, exit code -11).
    """
    previous = _install_signal_handlers()
    command = None
    try:
        args = build_parser().parse_args(argv)
        command = args.command
        return args.run(args)
    except InputError as e:
        close_open_line()
        print(f"atmos {command}: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as e:
        for signum in previous:  # a second signal while reporting this one changes nothing
            signal.signal(signum, signal.SIG_IGN)
        signum = getattr(e, "signum", signal.SIGINT)
        what = "interrupted" if signum == signal.SIGINT else f"terminated ({signal.Signals(signum).name})"
        close_open_line()  # the signal may have come while a progress line was being written
        print(f"atmos{' ' + command if command else ''}: {what}", file=sys.stderr)
        code = 128 + signum
        if argv is None:
            for stream in (sys.stdout, sys.stderr):
                with contextlib.suppress(Exception):
                    stream.flush()
            os._exit(code)
        return code
    finally:
        _restore_signal_handlers(previous, finished=argv is None)


if __name__ == "__main__":
    sys.exit(main())
