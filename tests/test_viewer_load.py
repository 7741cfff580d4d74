"""The viewer's server under many and slow clients (loopback only): slow-loris connections are
closed at the head deadline and never cost threads, fast clients beside them are all served,
and connections past the cap get 503 at once.

The clients are ``run_clients`` of ``benchmarks/viewer_load.py`` (one thread, one selector, every
loop bounded by its ``limit_s``); the figures it measures are printed (``pytest -s``)."""

from __future__ import annotations

import importlib.util
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import atmos
from atmos._app import _http
from atmos._app._http import HEAD_DEADLINE_S, WORKERS
from atmos._app._viewer import ViewerServer

pytestmark = pytest.mark.slow

_spec = importlib.util.spec_from_file_location(
    "viewer_load", Path(__file__).resolve().parents[1] / "benchmarks" / "viewer_load.py")
viewer_load = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(viewer_load)

SLACK_S = 2.0  # after the deadline, for the server's close to reach the client on a busy machine


@pytest.fixture()
def params() -> dict:
    return {"atmosphere": atmos.preset("earth").to_dict()}


def _report(name: str, result: dict, baseline_threads: int) -> None:
    s = viewer_load.summary(result)
    closed = "—" if s["closed_s"] is None else f"{s['closed_s'][0]:.2f}–{s['closed_s'][1]:.2f} s"
    p50, p99 = (f"{s[k]:.0f} ms" if s[k] is not None else "—" for k in ("p50_ms", "p99_ms"))
    print(f"\n{name}: fast {s['ok']}/{s['fast']} served (p50 {p50}, p99 {p99}), slow {s['closed']}/{s['slow']} "
          f"closed after {closed}, peak threads {s['peak_threads']} (idle process {baseline_threads} "
          f"+ server {WORKERS} workers + 1 reader)")


def test_slow_loris_clients_are_closed_at_the_deadline_without_threads(params):
    """200 clients trickling a byte every 0.5 s are all closed between the head deadline and the
    deadline plus slack after connecting, while the process never runs more than the pool and the reader."""
    baseline = threading.active_count()
    with ViewerServer(params).start() as server:
        result = viewer_load.run_clients(server.server_address, fast=0, slow=200, interval_s=0.5,
                                         limit_s=HEAD_DEADLINE_S + SLACK_S, threads=threading.active_count)
    _report("slow loris", result, baseline)
    closed = result["slow_closed_s"]
    assert None not in closed, f"{closed.count(None)} slow clients still open after {HEAD_DEADLINE_S + SLACK_S} s"
    assert min(closed) >= HEAD_DEADLINE_S - 0.01  # the deadline counts from accept, after the client's connect
    assert max(closed) <= HEAD_DEADLINE_S + SLACK_S
    assert result["peak_threads"] <= baseline + WORKERS + 1


def test_fast_clients_beside_slow_ones_all_get_the_whole_document(params):
    """300 simultaneous fast GETs of /viewer.js beside 100 slow clients each get 200 and the exact
    body within 3 s (none refused), with no more threads than the pool and the reader."""
    baseline = threading.active_count()
    with ViewerServer(params).start() as server:
        body = server._httpd.documents["/viewer.js"][0]
        result = viewer_load.run_clients(server.server_address, fast=300, slow=100, interval_s=0.5,
                                         limit_s=HEAD_DEADLINE_S + SLACK_S, expect=body,
                                         threads=threading.active_count)
    _report("300 fast + 100 slow", result, baseline)
    failed = [(i, status, ok) for i, (status, ok, _) in enumerate(result["fast"]) if (status, ok) != (200, True)]
    assert failed == []
    assert max(latency for _, _, latency in result["fast"]) <= 3.0
    assert None not in result["slow_closed_s"]
    assert result["peak_threads"] <= baseline + WORKERS + 1


def _get(address, timeout: float = 5.0) -> bytes:
    """One GET /params.json with a loopback Host; the reply up to EOF."""
    host, port = address
    with socket.create_connection(address, timeout=timeout) as sock:
        sock.sendall(f"GET /params.json HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode("ascii"))
        reply = b""
        while data := sock.recv(65536):
            reply += data
    return reply


def test_connections_past_the_cap_get_503_at_once(params, monkeypatch):
    """With the connection cap at 8, a 9th connection beside 8 idle ones gets 503 at once, and a
    request after those 8 hang up is served again."""
    monkeypatch.setattr(_http, "MAX_CONNECTIONS", 8)
    with ViewerServer(params).start() as server:
        idle = [socket.create_connection(server.server_address, timeout=5) for _ in range(8)]
        try:
            start = time.monotonic()
            reply = _get(server.server_address)
            assert reply.startswith(b"HTTP/1.0 503 ")
            assert time.monotonic() - start < 1.0
        finally:
            for sock in idle:
                sock.close()
        for _ in range(50):  # the server frees a slot when it sees the hang-up: a few ms
            reply = _get(server.server_address)
            if not reply.startswith(b"HTTP/1.0 503 "):
                break
            time.sleep(0.05)
        assert reply.startswith(b"HTTP/1.0 200 ")


# A process-directed signal may run its C handler on any thread; Python then runs the handler
# in the main thread only when that thread next executes bytecode. A selector blocked without
# a timeout would never get there (the flake seen in CI: ``atmos view`` ignoring Ctrl-C).
# The server module is loaded on its own (it needs only the standard library), so that the
# child does not import JAX; a hang dumps every thread's stack and exits (faulthandler). The
# child restores Python's SIGINT handler: a process started in the background by a
# non-interactive shell (as CI runs the suite) has SIGINT ignored, and its children inherit that.
SIGNAL_ON_ANOTHER_THREAD = """
import faulthandler, importlib.util, signal, socket, sys, threading, time
signal.signal(signal.SIGINT, signal.default_int_handler)
faulthandler.dump_traceback_later(30, exit=True)
spec = importlib.util.spec_from_file_location("loopback_http", sys.argv[1])
http = importlib.util.module_from_spec(spec)
spec.loader.exec_module(http)
server = http.LoopbackServer(("127.0.0.1", 0), {})
def interrupt_from_here():
    with socket.create_connection(server.server_address, timeout=10) as probe:  # a reply: it is serving
        probe.sendall(b"GET / HTTP/1.0\\r\\n\\r\\n")
        probe.recv(1)
    time.sleep(0.2)
    signal.pthread_kill(threading.get_ident(), signal.SIGINT)
threading.Thread(target=interrupt_from_here, daemon=True).start()
try:
    server.serve_forever()
except KeyboardInterrupt:
    print("interrupted")
"""


@pytest.mark.skipif(not hasattr(signal, "pthread_kill"), reason="needs pthread_kill")
def test_a_signal_handled_on_another_thread_wakes_the_server():
    """SIGINT delivered to a helper thread (not the main one) still stops serve_forever in the main thread,
    through the signal wakeup fd on the selector."""
    module = Path(atmos.__file__).parent / "_app" / "_http.py"
    done = subprocess.run([sys.executable, "-c", SIGNAL_ON_ANOTHER_THREAD, str(module)], capture_output=True,
                          text=True, timeout=60)
    assert done.stdout.strip() == "interrupted", done.stderr
