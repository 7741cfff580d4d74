"""``atmos view``: a local WebGL2 viewer for an atmosphere parameter file.

:class:`ViewerServer` serves a fixed set of in-memory documents on 127.0.0.1 only:

``/`` and ``/index.html``, ``/viewer.js``, ``/viewer.css``
    The page (package data in ``atmos/viewer/``; no build step, no CDN).
``/shader.frag``
    ``generate_shader("webgl")``: the ``#version 300 es`` shader with one ``u_<key>`` uniform
    per schema row.
``/schema.json``
    The controls' specification, one entry per :data:`atmos.PARAMETERS` row.
``/params.json``
    ``{"atmosphere": Atmosphere.to_dict(), ...}`` plus ``camera``, ``sun_direction``,
    ``view_steps``, ``sun_steps`` and ``quadrature`` when the file is a scene.

Anything else is 404 (there is no file system behind the paths: no listing, no traversal);
only GET and HEAD are answered, request lines are bounded and connections time out; nothing
is written to disk. In the page, a scalar parameter's number input is named ``<key>``; an RGB
parameter has three number inputs named ``<key>[0]``, ``<key>[1]`` and ``<key>[2]``.
"""

from __future__ import annotations

import json
import os
import sys
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import urlsplit

from ._errors import InputError
from ._integrator import QUADRATURES

__all__ = ["HOST", "STATIC_FILES", "ViewerServer", "view_data", "schema_spec", "serve"]

#: The only interface the viewer ever binds.
HOST = "127.0.0.1"

#: The page's own files in atmos/viewer/, with their content types.
STATIC_FILES = {
    "index.html": "text/html; charset=utf-8",
    "viewer.js": "text/javascript; charset=utf-8",
    "viewer.css": "text/css; charset=utf-8",
}

MAX_REQUEST_LINE = 2048  # bytes; longer request lines are refused with 414
REQUEST_TIMEOUT_S = 10.0

_CSP = "default-src 'self'; img-src 'self' data: blob:; style-src 'self'; script-src 'self'; object-src 'none'"


def schema_spec() -> list[dict]:
    """One entry per schema row: what the page needs to build its controls."""
    from ._schema import PARAMETERS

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
    scene or a fit result), plus the camera, sun and steps of a scene.

    Raises
    ------
    InputError
        For a missing, malformed or invalid file (the message names the field).
    """
    from ._atmosphere import load_atmosphere
    from ._files import read_json
    from ._scene import Scene

    data = read_json(path)
    if isinstance(data, dict) and "camera" in data:
        scene = Scene.from_dict(data)
        out = scene.to_dict()
        return {key: out[key] for key in ("atmosphere", "camera", "sun_direction", "view_steps", "sun_steps",
                                          "quadrature")}
    return {"atmosphere": load_atmosphere(path).to_dict()}


def _documents(params: dict) -> dict[str, tuple[bytes, str]]:
    from ._glsl import generate_shader

    folder = resources.files("atmos").joinpath("viewer")
    docs = {f"/{name}": (folder.joinpath(name).read_bytes(), kind) for name, kind in STATIC_FILES.items()}
    docs["/"] = docs["/index.html"]
    docs["/shader.frag"] = (generate_shader("webgl").encode("utf-8"), "text/plain; charset=utf-8")
    docs["/schema.json"] = (json.dumps(schema_spec(), ensure_ascii=False).encode("utf-8"), "application/json")
    # The quadrature names in the shader's ATMOS_QUADRATURE order (the viewer's select lists them).
    params = {**params, "quadratures": list(QUADRATURES)}
    docs["/params.json"] = (json.dumps(params, ensure_ascii=False).encode("utf-8"), "application/json")
    return docs


class _Handler(BaseHTTPRequestHandler):
    server_version = "atmos-view"
    sys_version = ""
    timeout = REQUEST_TIMEOUT_S
    protocol_version = "HTTP/1.0"

    def parse_request(self) -> bool:
        if len(self.raw_requestline) > MAX_REQUEST_LINE:
            self.requestline, self.request_version, self.command = "", "HTTP/1.0", ""
            self.send_error(HTTPStatus.REQUEST_URI_TOO_LONG)
            return False
        return super().parse_request()

    def _reply(self, head_only: bool) -> None:
        target = self.path
        # Only origin-form targets; the path must be one of the fixed documents, compared
        # verbatim (percent-encodings are never decoded, so "%2e%2e" is just unknown).
        path = urlsplit(target).path if target.startswith("/") and not target.startswith("//") else None
        document = self.server.documents.get(path) if path is not None else None
        if document is None:
            self.send_error(HTTPStatus.NOT_FOUND)
            return
        body, kind = document
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Content-Security-Policy", _CSP)
        self.end_headers()
        if not head_only:
            self.wfile.write(body)

    def do_GET(self):  # noqa: N802 (http.server API)
        self._reply(head_only=False)

    def do_HEAD(self):  # noqa: N802
        self._reply(head_only=True)

    def send_error(self, code, message=None, explain=None):
        self.close_connection = True
        super().send_error(code, message, explain)

    def log_message(self, format, *args):  # noqa: A002 (http.server API)
        pass


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = 16

    def handle_error(self, request, client_address):
        pass  # a client that hangs up or times out is not worth a traceback


class ViewerServer:
    """The viewer's HTTP server on 127.0.0.1 (``port=0``: any free port).

    Use :meth:`start` / :meth:`stop` (a background thread, for tests) or
    :meth:`serve_forever` (blocking, for the command line)."""

    def __init__(self, params: dict, port: int = 0):
        self._httpd = _Server((HOST, port), _Handler, bind_and_activate=True)
        self._httpd.documents = _documents(params)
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
    """Serve the viewer for ``path`` until Ctrl-C; returns the exit code (0)."""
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
    except KeyboardInterrupt:
        print("atmos view: stopped", file=sys.stderr)
    finally:
        server.stop()
    return 0


def add_view_command(commands) -> None:
    """Register ``atmos view`` on the CLI's subparsers."""
    view = commands.add_parser("view", help="open a WebGL2 viewer of an atmosphere file in the browser (127.0.0.1 only)")
    view.add_argument("params", help="atmosphere JSON: bare parameters, a scene, or a fit result")
    view.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: any free port)")
    view.add_argument("--no-browser", action="store_true", help="only print the URL; do not open a browser")
    view.set_defaults(run=lambda args: serve(args.params, args.port, not args.no_browser))
