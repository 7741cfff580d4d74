"""``atmos view``: a local WebGL2 viewer for an atmosphere parameter file.

:class:`ViewerServer` serves a fixed set of in-memory documents on 127.0.0.1 only:

``/`` and ``/index.html``, ``/viewer.js``, ``/viewer.css``
    The page (package data in ``atmos/viewer/``; no build step, no CDN).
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
only GET and HEAD are answered; nothing is written to disk. Every request needs one ``Host``
header naming loopback (:data:`LOOPBACK_NAMES`, bare or with the server's port; HTTP/1.0 may
omit it), else 421: a web page that rebinds its own DNS name to 127.0.0.1 reads nothing.
Slow or many clients cannot exhaust the server (see :class:`_Server`): request heads are read
by one selector thread under a deadline from accept (:data:`HEAD_DEADLINE_S`), a fixed pool
of :data:`WORKERS` threads answers them, at most :data:`MAX_CONNECTIONS` are open at once,
request lines and heads are bounded (:data:`MAX_REQUEST_LINE`, :data:`MAX_HEAD`). In the page, a scalar parameter's number input is named ``<key>``; an RGB
parameter has three number inputs named ``<key>[0]``, ``<key>[1]`` and ``<key>[2]``.
"""

from __future__ import annotations

import io
import json
import os
import queue
import re
import selectors
import socket
import sys
import threading
import time
from collections import OrderedDict
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler
from importlib import resources
from urllib.parse import urlsplit

from ._errors import InputError
from ._integrator import QUADRATURES, SCATTERINGS

__all__ = ["HOST", "STATIC_FILES", "ViewerServer", "view_data", "schema_spec", "serve"]

#: The only interface the viewer ever binds.
HOST = "127.0.0.1"

#: The page's own files in atmos/viewer/, with their content types.
STATIC_FILES = {
    "index.html": "text/html; charset=utf-8",
    "viewer.js": "text/javascript; charset=utf-8",
    "viewer.css": "text/css; charset=utf-8",
}

#: ``Host`` names answered (alone or with ``:<port>`` of the server); any other Host gets 421.
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")

MAX_REQUEST_LINE = 2048  # bytes; longer request lines are refused with 414
MAX_HEAD = 8192  # bytes of request line and headers; more is refused with 431
WORKERS = 8  # handler threads in the pool, however many clients connect
HEAD_DEADLINE_S = 5.0  # from accept to the blank line ending the request head; then 408 and close
WRITE_TIMEOUT_S = 5.0  # for handing one whole reply to the client
MAX_CONNECTIONS = 1024  # open at once (head arriving, queued, being answered); the next gets 503
LISTEN_BACKLOG = max(128, socket.SOMAXCONN)  # the kernel caps it at net.core.somaxconn

_HEAD_END = re.compile(rb"\n\r?\n")  # the blank line (http.client also takes bare LF)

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
        # A scene may give its sun as a time and place: the viewer wants the direction.
        out["sun_direction"] = [float(v) for v in scene.sun_direction]
        return {key: out[key] for key in ("atmosphere", "camera", "sun_direction", "view_steps", "sun_steps",
                                          "quadrature", "scattering") if key in out}
    return {"atmosphere": load_atmosphere(path).to_dict()}


def _documents(params: dict) -> dict[str, tuple[bytes, str]]:
    from ._glsl import (
        REALTIME_TABLES,
        SHADER_MODES,
        SKY_VIEW_TEXTURES,
        TABLE_PASSES,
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
    for name in TABLE_PASSES:
        docs[f"/{name}.frag"] = (generate_table_shader(name, "webgl").encode("utf-8"), "text/plain; charset=utf-8")
    docs["/schema.json"] = (json.dumps(schema_spec(), ensure_ascii=False).encode("utf-8"), "application/json")
    # The quadrature names in the shader's ATMOS_QUADRATURE order (the viewer's select lists them).
    params = {**params, "quadratures": list(QUADRATURES), "scatterings": list(SCATTERINGS),
              "table_passes": list(TABLE_PASSES), "shader_modes": list(SHADER_MODES),
              "realtime_tables": {name: list(passes) for name, passes in REALTIME_TABLES.items()},
              "sky_view_textures": list(SKY_VIEW_TEXTURES)}
    docs["/params.json"] = (json.dumps(params, ensure_ascii=False).encode("utf-8"), "application/json")
    return docs


def _close(connection: socket.socket) -> None:
    """Send FIN, read what the client has sent so far (never blocking), close.

    Closing on unread data would reset the connection, and the client could lose its reply."""
    try:
        connection.setblocking(False)
        connection.shutdown(socket.SHUT_WR)
        for _ in range(4):
            if not connection.recv(65536):
                break
    except OSError:
        pass
    connection.close()


def _bare_reply(connection: socket.socket, status: HTTPStatus) -> None:
    """Best effort, never blocking: an empty-bodied ``status`` reply, then close."""
    try:
        connection.setblocking(False)
        connection.send(f"HTTP/1.0 {status.value} {status.phrase}\r\nContent-Length: 0\r\n"
                        f"Connection: close\r\n\r\n".encode("ascii"))
    except OSError:
        pass
    _close(connection)


class _Handler(BaseHTTPRequestHandler):
    """Answers one request whose head the reader thread has already collected.

    No I/O but one ``sendall`` of the whole buffered reply, bounded by :data:`WRITE_TIMEOUT_S`."""

    server_version = "atmos-view"
    sys_version = ""
    protocol_version = "HTTP/1.0"

    def __init__(self, connection, client_address, server, head: bytes, refusal: HTTPStatus | None):
        self._head, self._refusal = head, refusal
        super().__init__(connection, client_address, server)

    def setup(self) -> None:
        self.connection = self.request
        self.rfile = io.BytesIO(self._head)
        self.wfile = io.BytesIO()

    def handle(self) -> None:
        if self._refusal is not None:
            self.requestline, self.request_version, self.command = "", "HTTP/1.0", ""
            self.send_error(self._refusal)
        else:
            self.handle_one_request()

    def finish(self) -> None:
        reply = self.wfile.getvalue()
        if reply:
            self.connection.settimeout(WRITE_TIMEOUT_S)  # the whole sendall, not each send
            try:
                self.connection.sendall(reply)
            except OSError:
                pass

    def parse_request(self) -> bool:
        if len(self.raw_requestline) > MAX_REQUEST_LINE:
            self.requestline, self.request_version, self.command = "", "HTTP/1.0", ""
            self.send_error(HTTPStatus.REQUEST_URI_TOO_LONG)
            return False
        if not super().parse_request():
            return False
        if not self._host_allowed():
            self.send_error(HTTPStatus.MISDIRECTED_REQUEST, explain="Host must be 127.0.0.1, localhost or [::1]")
            return False
        return True

    def _host_allowed(self) -> bool:
        """Exactly one loopback ``Host`` (DNS rebinding defence); none only on HTTP/1.0."""
        hosts = self.headers.get_all("Host") or []
        if not hosts:
            return self.request_version == "HTTP/1.0"
        return len(hosts) == 1 and hosts[0].strip().lower() in self.server.allowed_hosts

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
        self.end_headers()
        if not head_only:
            self.wfile.write(body)

    def end_headers(self) -> None:
        # On every reply, errors included.
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Content-Security-Policy", _CSP)
        super().end_headers()

    def do_GET(self):  # noqa: N802 (http.server API)
        self._reply(head_only=False)

    def do_HEAD(self):  # noqa: N802
        self._reply(head_only=True)

    def send_error(self, code, message=None, explain=None):
        self.close_connection = True
        super().send_error(code, message, explain)

    def log_message(self, format, *args):  # noqa: A002 (http.server API)
        pass


class _Pending:
    """A connection whose request head is still arriving."""

    __slots__ = ("address", "deadline", "head")

    def __init__(self, address, deadline: float):
        self.address, self.deadline, self.head = address, deadline, bytearray()


class _Server:
    """A loopback HTTP/1.0 server that cannot be held open by slow clients.

    One thread (:meth:`serve_forever`) accepts connections and reads their request heads with a
    selector, all sockets non-blocking: a connection costs a buffer, not a thread, until its
    head is complete (a blank line), and is closed with 408 when ``head_deadline_s`` after
    accept has passed first, however the bytes trickle in. Complete heads go to a fixed pool of
    ``workers`` threads that answer them (:class:`_Handler`). At most :data:`MAX_CONNECTIONS`
    are open at once; the next one gets 503 at once. The listen backlog is :data:`LISTEN_BACKLOG`.
    """

    def __init__(self, address: tuple[str, int], documents: dict, workers: int = WORKERS,
                 head_deadline_s: float = HEAD_DEADLINE_S):
        if workers < 1 or not head_deadline_s > 0:
            raise ValueError(f"need workers >= 1 and head_deadline_s > 0, got {workers}, {head_deadline_s}")
        self.documents = documents
        self.workers = workers
        self.head_deadline_s = head_deadline_s
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.socket.bind(address)
            self.socket.listen(LISTEN_BACKLOG)
            self.socket.setblocking(False)
        except OSError:
            self.socket.close()
            raise
        self.server_address = self.socket.getsockname()[:2]
        port = self.server_address[1]
        self.allowed_hosts = frozenset(n for name in LOOPBACK_NAMES for n in (name, f"{name}:{port}"))
        self._slots = threading.BoundedSemaphore(MAX_CONNECTIONS)
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._stop = threading.Event()
        self._stopped = threading.Event()
        self._stopped.set()

    # -- the reader thread -------------------------------------------------------------------

    def serve_forever(self) -> None:
        """Serve until :meth:`shutdown` (or an exception such as KeyboardInterrupt)."""
        self._stopped.clear()
        pool = [threading.Thread(target=self._work, name=f"atmos-view-worker-{i}", daemon=True)
                for i in range(self.workers)]
        for thread in pool:
            thread.start()
        pending: OrderedDict[socket.socket, _Pending] = OrderedDict()  # accept order = deadline order
        selector = selectors.DefaultSelector()
        selector.register(self.socket, selectors.EVENT_READ)
        selector.register(self._wake_r, selectors.EVENT_READ)
        paused_until = None  # accept() failed (out of file descriptors): retry then
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                waits = [w for w in (next(iter(pending.values())).deadline if pending else None, paused_until)
                         if w is not None]
                events = selector.select(max(0.0, min(waits) - now) if waits else None)
                for key, _ in events:
                    if key.fileobj is self.socket:
                        if not self._accept(selector, pending):
                            selector.unregister(self.socket)
                            paused_until = time.monotonic() + 0.1
                    elif key.fileobj is self._wake_r:
                        try:
                            self._wake_r.recv(64)
                        except OSError:
                            pass
                    else:
                        self._read(selector, pending, key.fileobj, key.data)
                now = time.monotonic()
                while pending and next(iter(pending.values())).deadline <= now:
                    connection, _ = pending.popitem(last=False)
                    selector.unregister(connection)
                    _bare_reply(connection, HTTPStatus.REQUEST_TIMEOUT)
                    self._slots.release()
                if paused_until is not None and paused_until <= now:
                    selector.register(self.socket, selectors.EVENT_READ)
                    paused_until = None
        finally:
            for connection in pending:
                connection.close()
                self._slots.release()
            selector.close()
            for _ in pool:
                self._requests.put(None)
            for thread in pool:
                thread.join(timeout=WRITE_TIMEOUT_S + 1)
            self._stopped.set()

    def _accept(self, selector, pending) -> bool:
        """Accept what is waiting (a bounded batch); False when accept() fails."""
        for _ in range(64):
            try:
                connection, address = self.socket.accept()
            except BlockingIOError:
                return True
            except OSError:
                return False
            if not self._slots.acquire(blocking=False):
                _bare_reply(connection, HTTPStatus.SERVICE_UNAVAILABLE)
                continue
            connection.setblocking(False)
            state = _Pending(address, time.monotonic() + self.head_deadline_s)
            pending[connection] = state
            selector.register(connection, selectors.EVENT_READ, state)
        return True

    def _read(self, selector, pending, connection: socket.socket, state: _Pending) -> None:
        """Take what arrived; hand a complete (or hopeless) head to the pool."""
        try:
            data = connection.recv(4096)
        except BlockingIOError:
            return
        except OSError:
            data = None
        if not data and not (data == b"" and state.head):
            selector.unregister(connection)
            del pending[connection]
            connection.close()
            self._slots.release()
            return
        start = max(0, len(state.head) - 2)
        state.head += data
        end = _HEAD_END.search(state.head, start)
        refusal = None
        if end is not None:
            if end.end() > MAX_HEAD:
                refusal = HTTPStatus.REQUEST_HEADER_FIELDS_TOO_LARGE
        elif len(state.head) > MAX_REQUEST_LINE and b"\n" not in state.head[:MAX_REQUEST_LINE + 1]:
            refusal = HTTPStatus.REQUEST_URI_TOO_LONG
        elif len(state.head) > MAX_HEAD:
            refusal = HTTPStatus.REQUEST_HEADER_FIELDS_TOO_LARGE
        elif data:
            return  # wait for more; an empty read (the client half-closed) answers what came
        selector.unregister(connection)
        del pending[connection]
        self._requests.put((connection, state.address, bytes(state.head), refusal))

    # -- the pool ----------------------------------------------------------------------------

    def _work(self) -> None:
        while (item := self._requests.get()) is not None:
            connection, address, head, refusal = item
            try:
                _Handler(connection, address, self, head, refusal)
            except Exception:  # noqa: BLE001 (one bad request must not cost a worker)
                pass
            finally:
                _close(connection)
                self._slots.release()

    # -- control -----------------------------------------------------------------------------

    def shutdown(self) -> None:
        """Stop :meth:`serve_forever` (from another thread) and wait until it has returned."""
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        self._stopped.wait()

    def server_close(self) -> None:
        for sock in (self.socket, self._wake_r, self._wake_w):
            sock.close()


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
        Handler threads in the pool (:data:`WORKERS`).
    head_deadline_s : float
        Seconds from accept to the end of the request head before a connection is closed
        with 408 (:data:`HEAD_DEADLINE_S`).
    """

    def __init__(self, params: dict, port: int = 0, *, workers: int = WORKERS,
                 head_deadline_s: float = HEAD_DEADLINE_S):
        self._httpd = _Server((HOST, port), _documents(params), workers, head_deadline_s)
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
