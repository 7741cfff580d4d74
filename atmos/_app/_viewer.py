"""``atmos view``: a local WebGL2 viewer for an atmosphere parameter file.

:class:`ViewerServer` serves a fixed set of in-memory documents on 127.0.0.1 only:

``/`` and ``/index.html``, ``/webgl.js``, ``/render.js``, ``/viewer.js``, ``/viewer.css``
    The page (package data in ``atmos/viewer/``; no build step, no CDN): three classic scripts
    loaded in order, ``webgl.js`` (vector math, the camera basis, WebGL2 helpers, the float
    render-target format), ``render.js`` (the passes) and ``viewer.js`` (the controls, the
    parameters, the frame loop, the input and ``window.atmos``).
``/shader.frag``
    ``generate_shader("webgl")``: the ``#version 300 es`` shader with one ``u_<key>`` uniform
    per schema row (the reference, "direct" mode: every pixel marches its ray).
``/realtime.frag``, ``/sky_view.frag``
    ``generate_shader("webgl", mode="tables")`` and ``generate_sky_view_shader("webgl")``: the
    real-time ("tables") mode, where each frame the sky-view pass renders
    :data:`atmos._glsl.SKY_VIEW_SIZE` texels into three textures
    (:data:`atmos._glsl.SKY_VIEW_TEXTURES`) and the image shader looks every pixel up there; its
    table passes are :data:`atmos._glsl.REALTIME_TABLES` (``params.json``: ``realtime_tables``).
``/sky_view_cells.frag``
    ``generate_sky_view_shader("webgl", cells=True)``: the cells pass of the real-time mode's split
    draws (the image shader as ``SKY_VIEW_PASS`` 1, the lookup, then 2, the direct integral of the
    pixels the cells flag, under the depth test), as ``atmos._gl.render_glsl`` draws it.
``/direct_tiles.frag``, ``/direct_tiles.vert``
    ``generate_direct_tiles_shader("webgl", "tiles" | "vertex")``: the split draws' tiles pass
    (which screen tiles hold a pixel the lookup flagged) and the vertex shader of their second draw
    over the flagged tiles only, so that SwiftShader shades no more than those tiles
    (atmos._glsl._direct_tiles).
``/transmittance.frag``, ``/mie_moments.frag``, ``/multiple.frag``, ``/irradiance.frag``
    ``generate_table_shader(name, "webgl")``: the table passes of ``scattering="multiple"``
    (:data:`atmos._glsl.TABLE_PASSES`, listed in ``params.json`` as ``table_passes``), which
    the page re-runs when a parameter changes (and only then).
``/schema.json``
    The controls' specification, one entry per :data:`atmos.PARAMETERS` row.
``/params.json``
    ``{"atmosphere": Atmosphere.to_dict(), ...}`` plus ``camera``, ``sun_direction``,
    ``view_steps``, ``sun_steps``, ``quadrature`` and ``scattering`` when the file is a scene.

Anything else is 404 (there is no file system behind the paths: no listing, no traversal);
only GET and HEAD are answered; nothing is written to disk. The server is
:class:`atmos._app._http.LoopbackServer`: loopback only, every request's ``Host`` checked
against DNS rebinding, bounded against slow or many clients (see there). In the page, a
scalar parameter's number input is named ``<key>``; an RGB parameter has three number inputs
named ``<key>[0]``, ``<key>[1]`` and ``<key>[2]``.
"""

from __future__ import annotations

import json
import os
import threading
from importlib import resources

from .._errors import InputError
from .._integrator import QUADRATURES, SCATTERINGS, glsl_scheme_index
from ._http import HEAD_DEADLINE_S, HOST, WORKERS, LoopbackServer

__all__ = ["HOST", "STATIC_FILES", "ViewerServer", "view_data", "schema_spec", "serve"]

#: The page's own files in atmos/viewer/, with their content types.
STATIC_FILES = {
    "index.html": "text/html; charset=utf-8",
    "webgl.js": "text/javascript; charset=utf-8",
    "render.js": "text/javascript; charset=utf-8",
    "viewer.js": "text/javascript; charset=utf-8",
    "viewer.css": "text/css; charset=utf-8",
}

#: The page's Content-Security-Policy, on every reply: its own scripts and styles only.
_CSP = "default-src 'self'; img-src 'self' data: blob:; style-src 'self'; script-src 'self'; object-src 'none'"


def schema_spec() -> list[dict]:
    """One entry per schema row: what the page needs to build its controls."""
    from .._schema import PARAMETERS

    def plain(value):
        return list(value) if isinstance(value, tuple) else value

    return [
        {
            "key": p.key,
            "shape": list(p.shape),
            "size": p.size,
            "unit": p.unit,
            "bounds": {"lower": p.lower, "upper": p.upper, "lower_open": p.lower_open, "upper_open": p.upper_open},
            "bounds_text": p.bounds_text(),
            "slider": list(p.slider),
            "description": p.description,
            "default": plain(p.default),
        }
        for p in PARAMETERS
    ]


def view_data(path: str | os.PathLike) -> dict:
    """What ``/params.json`` serves for a parameter file: its atmosphere (bare parameters, a
    scene, a fit result, or an EXR written by atmos), plus the camera, sun and steps of a scene.

    The page's shaders hold three channels: a spectral atmosphere (other than three wavelengths)
    is served as :func:`atmos.rgb_atmosphere` makes it, sampled at 680, 550 and 440 nm (its
    controls, and the parameters it saves, are those three channels).

    Raises
    ------
    InputError
        For a missing, malformed or invalid file (the message names the field).
    """
    from pathlib import Path

    from .._atmosphere import load_atmosphere
    from .._files import read_json
    from .._rgb import rgb_atmosphere
    from .._scene import Scene, load_scene

    if Path(path).suffix.lower() == ".exr":  # an EXR written by atmos: the scene in its header
        data = load_scene(path).to_dict()
    else:
        data = read_json(path)
    if isinstance(data, dict) and "camera" in data:
        scene = Scene.from_dict(data)
        out = scene.to_dict()
        out["atmosphere"] = rgb_atmosphere(scene.atmosphere).to_dict()
        # A scene may give its sun as a time and place: the viewer wants the direction.
        out["sun_direction"] = [float(v) for v in scene.sun_direction]
        return {key: out[key] for key in ("atmosphere", "camera", "sun_direction", "view_steps", "sun_steps",
                                          "quadrature", "scattering") if key in out}
    return {"atmosphere": rgb_atmosphere(load_atmosphere(path)).to_dict()}


def _documents(params: dict) -> dict[str, tuple[bytes, str]]:
    from .._glsl import (
        REALTIME_TABLES,
        SHADER_MODES,
        SKY_VIEW_TEXTURES,
        TABLE_PASSES,
        generate_direct_tiles_shader,
        generate_shader,
        generate_sky_view_shader,
        generate_table_shader,
    )

    folder = resources.files("atmos").joinpath("viewer")
    docs = {f"/{name}": (folder.joinpath(name).read_bytes(), kind) for name, kind in STATIC_FILES.items()}
    docs["/"] = docs["/index.html"]
    docs["/shader.frag"] = (generate_shader("webgl").encode("utf-8"), "text/plain; charset=utf-8")
    docs["/realtime.frag"] = (generate_shader("webgl", mode="tables").encode("utf-8"), "text/plain; charset=utf-8")
    docs["/sky_view.frag"] = (generate_sky_view_shader("webgl").encode("utf-8"), "text/plain; charset=utf-8")
    # The cells pass of the split draws (the image as the lookup, then the flagged pixels' direct integral).
    docs["/sky_view_cells.frag"] = (generate_sky_view_shader("webgl", cells=True).encode("utf-8"),
                                    "text/plain; charset=utf-8")
    for stage, name in (("tiles", "direct_tiles.frag"), ("vertex", "direct_tiles.vert")):
        docs[f"/{name}"] = (generate_direct_tiles_shader("webgl", stage).encode("utf-8"), "text/plain; charset=utf-8")
    for name in TABLE_PASSES:
        docs[f"/{name}.frag"] = (generate_table_shader(name, "webgl").encode("utf-8"), "text/plain; charset=utf-8")
    docs["/schema.json"] = (json.dumps(schema_spec(), ensure_ascii=False).encode("utf-8"), "application/json")
    # The quadrature names in the shader's ATMOS_QUADRATURE order: viewer.js sends a name's index in
    # this list as the macro's value (the registry's glsl_scheme, contiguous from 0: test_quadrature.py).
    params = {**params, "quadratures": sorted(QUADRATURES, key=glsl_scheme_index), "scatterings": list(SCATTERINGS),
              "table_passes": list(TABLE_PASSES), "shader_modes": list(SHADER_MODES),
              "realtime_tables": {name: list(passes) for name, passes in REALTIME_TABLES.items()},
              "sky_view_textures": list(SKY_VIEW_TEXTURES)}
    docs["/params.json"] = (json.dumps(params, ensure_ascii=False).encode("utf-8"), "application/json")
    return docs


class ViewerServer:
    """The viewer's HTTP server on 127.0.0.1 (``port=0``: any free port).

    Use :meth:`start` / :meth:`stop` (a background thread, for tests) or
    :meth:`serve_forever` (blocking, for the command line).

    Parameters
    ----------
    params : dict
        What ``/params.json`` serves (see :func:`view_data`).
    port : int
        The TCP port on 127.0.0.1; 0 picks a free one.
    workers : int
        Handler threads in the pool (:data:`atmos._app._http.WORKERS`).
    head_deadline_s : float
        Seconds from accept to the end of the request head before a connection is closed
        with 408 (:data:`atmos._app._http.HEAD_DEADLINE_S`).
    """

    def __init__(self, params: dict, port: int = 0, *, workers: int = WORKERS,
                 head_deadline_s: float = HEAD_DEADLINE_S):
        self._httpd = LoopbackServer((HOST, port), _documents(params), workers, head_deadline_s,
                                     headers=(("Content-Security-Policy", _CSP),))
        self._thread: threading.Thread | None = None

    @property
    def server_address(self) -> tuple[str, int]:
        host, port = self._httpd.server_address[:2]
        return host, port

    @property
    def url(self) -> str:
        host, port = self.server_address
        return f"http://{host}:{port}/"

    def start(self) -> ViewerServer:
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="atmos-view", daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        self._httpd.serve_forever()

    def stop(self) -> None:
        if self._thread is not None:
            self._httpd.shutdown()
            self._thread.join(timeout=5)
            self._thread = None
        self._httpd.server_close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def serve(path: str | os.PathLike, port: int = 0, open_browser: bool = True) -> int:
    """Serve the viewer for ``path`` until a signal ends it: the server is closed and the
    KeyboardInterrupt (or :class:`atmos._files.Interrupted` for SIGTERM and SIGHUP) goes on to
    :func:`atmos._app._cli.main`, which exits 130, 143 or 129 as every command does."""
    params = view_data(path)
    if not 0 <= port <= 65535:
        raise InputError("--port", f"must be 0 to 65535, got {port}")
    try:
        server = ViewerServer(params, port)
    except OSError as e:
        raise InputError("--port", f"cannot listen on {HOST}:{port} ({e.strerror or e})") from None
    print(f"atmos view: serving {path} at {server.url} (Ctrl-C to stop)", flush=True)
    if open_browser:
        import webbrowser

        webbrowser.open(server.url)
    try:
        server.serve_forever()
    finally:
        server.stop()
    return 0  # shutdown() from another thread


def add_view_command(commands) -> None:
    """Register ``atmos view`` on the CLI's subparsers."""
    view = commands.add_parser("view", help="open a WebGL2 viewer of an atmosphere file in the browser (127.0.0.1 only)")
    view.add_argument("params", help="atmosphere JSON (bare parameters, a scene, or a fit result), or an EXR written by atmos")
    view.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: any free port)")
    view.add_argument("--no-browser", action="store_true", help="only print the URL; do not open a browser")
    view.set_defaults(run=lambda args: serve(args.params, args.port, not args.no_browser))
