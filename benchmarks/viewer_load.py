"""How ``atmos view``'s server holds up under many and slow clients.

The server runs as it does for a user: ``python -m atmos view PARAMS --no-browser`` in its own
process (the earth preset as bare parameters). One client thread here drives every socket
through a selector, so the client side needs no threads of its own:

* a **fast** client connects, sends ``GET /viewer.js`` (the page's own script, about 23 kB, after
  ``webgl.js`` and ``render.js``; the shaders are larger, up to about 120 kB) with
  ``Host: 127.0.0.1:<port>`` in one piece, and reads the reply to EOF; it succeeds when the
  status is 200 and the body is the whole ``Content-Length``. Its latency runs from the start
  of its connect to EOF. All fast clients connect at once.
* a **slow** (slow-loris) client connects at the same moment and sends one byte of a request
  head every ``--interval`` seconds, never finishing it; the server should close it with 408
  once its head deadline (5 s from accept) has passed, however steadily it trickles.

Scenarios: fast clients alone; fast and slow clients at once; slow clients alone. Columns:
clients, fast successes, p50 / p99 / max latency of the fast ones, slow clients the server
closed (and when, seconds after they connected: min–max), and the server process's peak
thread count (``Threads:`` of ``/proc/<pid>/status``, sampled every 10 ms: the main thread,
the pool and nothing more, however many connect).

    python benchmarks/viewer_load.py [--fast 300 --slow 100 --loris 200 --interval 0.5] [--smoke]

``--smoke`` runs 20 fast / 10 slow / 20 slow clients to check the script (about 12 s: the
slow clients must outlive the 5 s deadline).

``--fps`` measures the page instead: frames per second of each render mode (real time: the
sky-view pass, the image lookup and the display pass, as the split draws (the default: the cells
pass, the lookup, the flagged pixels' direct integral under the depth test) and as the one draw
(``SKY_VIEW_PASS 0``); reference: the direct march at the
viewer's 16×8 midpoint steps and the display pass), single and multiple scattering, in Debian's
Chromium on SwiftShader (``--use-angle=swiftshader``, headless, through Playwright), at the
tests' default page of 480×270 and at 1280×720, the earth preset's space and ground views. Each
number is ``window.atmos.benchmark(frames)``: every frame ends in a one-pixel read (a GPU sync),
after one untimed frame that links the programs and builds the tables (rebuilt only when a
parameter changes, so not part of a frame).

    python benchmarks/viewer_load.py --fps [--frames 5] [--sizes 480x270,1280x720]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import selectors
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
SLOW_HEAD = b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: "


def run_clients(address: tuple[str, int], fast: int, slow: int, *, path: str = "/viewer.js",
                interval_s: float = 0.5, limit_s: float = 30.0, expect: bytes | None = None,
                threads=None) -> dict:
    """Drive ``fast`` whole-request clients and ``slow`` trickling ones at ``address`` at once.

    Parameters
    ----------
    address : tuple of (str, int)
        The server's host and port.
    fast, slow : int
        How many clients of each kind connect at the start.
    path : str
        What the fast clients ask for.
    interval_s : float
        Seconds between two bytes of a slow client.
    limit_s : float
        The run stops after this many seconds whatever is left (then every socket is closed).
    expect : bytes, optional
        The body a fast client must receive (else only its ``Content-Length`` is checked).
    threads : callable, optional
        Returns the server's live thread count; sampled every 10 ms for ``peak_threads``.

    Returns
    -------
    dict
        ``fast``: one ``(status, body_ok, latency_s)`` per fast client (``status`` None when the
        connection failed; ``latency_s`` None when it did not finish); ``slow_closed_s``: per slow
        client, seconds from its connect to the server's close (None: still open at the end);
        ``peak_threads`` (None without ``threads``); ``elapsed_s``.
    """
    host, port = address
    request = f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode("ascii")
    selector = selectors.DefaultSelector()
    fast_out: list = [None] * fast
    slow_out: list = [None] * slow
    start = time.monotonic()
    clients = {}
    for kind, count in (("fast", fast), ("slow", slow)):
        for i in range(count):
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setblocking(False)
            sock.connect_ex(address)
            clients[sock] = {"kind": kind, "i": i, "t0": time.monotonic(), "reply": bytearray(), "sent": 0,
                             "connected": False}
            selector.register(sock, selectors.EVENT_WRITE)
    remaining_fast, open_slow = fast, slow
    peak = threads() if threads is not None else None
    next_sample = next_tick = time.monotonic()

    def finish(sock, state, failed: bool) -> None:
        nonlocal remaining_fast, open_slow
        selector.unregister(sock)
        sock.close()
        del clients[sock]
        now = time.monotonic()
        if state["kind"] == "slow":
            slow_out[state["i"]] = now - state["t0"]
            open_slow -= 1
            return
        remaining_fast -= 1
        if failed:
            fast_out[state["i"]] = (None, False, None)
            return
        head, _, body = bytes(state["reply"]).partition(b"\r\n\r\n")
        lines = head.split(b"\r\n")
        status = int(lines[0].split()[1]) if len(lines[0].split()) > 1 else None
        length = next((int(v) for k, _, v in (line.partition(b":") for line in lines[1:])
                       if k.strip().lower() == b"content-length"), None)
        body_ok = length == len(body) and (expect is None or body == expect)
        fast_out[state["i"]] = (status, body_ok, now - state["t0"])

    while (remaining_fast or open_slow) and time.monotonic() - start < limit_s:
        now = time.monotonic()
        wait = min(next_tick, start + limit_s) - now
        for key, _ in selector.select(max(0.0, min(wait, 0.01))):
            sock, state = key.fileobj, clients[key.fileobj]
            if not state["connected"]:
                if sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR):
                    finish(sock, state, failed=True)
                    continue
                state["connected"] = True
                if state["kind"] == "fast":
                    try:
                        sock.sendall(request)  # small: fits the empty send buffer at once
                    except OSError:
                        finish(sock, state, failed=True)
                        continue
                selector.modify(sock, selectors.EVENT_READ)
                continue
            try:
                data = sock.recv(65536)
            except BlockingIOError:
                continue
            except OSError:
                data = None
            if data:
                state["reply"] += data
            else:
                finish(sock, state, failed=data is None and state["kind"] == "fast")
        now = time.monotonic()
        if now >= next_tick:
            next_tick = now + interval_s
            for sock, state in list(clients.items()):
                if state["kind"] == "slow" and state["connected"]:
                    byte = SLOW_HEAD[state["sent"]:state["sent"] + 1] or b"a"
                    try:
                        state["sent"] += sock.send(byte)
                    except BlockingIOError:
                        pass
                    except OSError:
                        finish(sock, state, failed=False)
        if threads is not None and now >= next_sample:
            peak = max(peak, threads())
            next_sample = now + 0.01
    for sock, state in list(clients.items()):
        selector.unregister(sock)
        sock.close()
        if state["kind"] == "fast":
            fast_out[state["i"]] = (None, False, None)
    selector.close()
    return {"fast": fast_out, "slow_closed_s": slow_out, "peak_threads": peak, "elapsed_s": time.monotonic() - start}


def percentile(values: list[float], q: float) -> float:
    """The nearest-rank ``q``-th percentile of ``values`` (non-empty)."""
    ordered = sorted(values)
    return ordered[max(0, math.ceil(q / 100 * len(ordered)) - 1)]


def summary(result: dict) -> dict:
    """The table's numbers for one :func:`run_clients` result."""
    fast = result["fast"]
    latencies = [lat for status, ok, lat in fast if status == 200 and ok]
    closed = [t for t in result["slow_closed_s"] if t is not None]
    return {
        "fast": len(fast), "ok": len(latencies),
        "p50_ms": 1e3 * percentile(latencies, 50) if latencies else None,
        "p99_ms": 1e3 * percentile(latencies, 99) if latencies else None,
        "max_ms": 1e3 * max(latencies) if latencies else None,
        "slow": len(result["slow_closed_s"]), "closed": len(closed),
        "closed_s": (min(closed), max(closed)) if closed else None,
        "peak_threads": result["peak_threads"],
    }


def _server_threads(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("Threads:"))


def viewer_fps(sizes: list[tuple[int, int]], frames: int = 5, views=("space", "ground"),
               modes=("tables", "tables one draw", "direct"), scatterings=("single", "multiple")) -> list[dict]:
    """Frames per second of the viewer page in Chromium on SwiftShader, one row per combination.

    Parameters
    ----------
    sizes : list of (int, int)
        Page (and so canvas) sizes in CSS pixels, width × height (device scale 1).
    frames : int
        Timed frames per row, after one untimed frame.
    views, modes, scatterings
        The view ("space": the default 21 896 km orbit; "ground": 0.5 km up, looking at the
        horizon), render mode and scattering of each row.

    Returns
    -------
    list of dict
        ``window.atmos.benchmark``'s result (``fps``, ``width``, ``height``, ``mode``,
        ``scattering``, ``view_steps``, ...) plus ``view``.
    """
    from playwright.sync_api import sync_playwright

    import atmos
    from atmos._app._viewer import ViewerServer

    rows = []
    with ViewerServer({"atmosphere": atmos.preset("earth").to_dict()}).start() as server, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            for width, height in sizes:
                page = browser.new_page(viewport={"width": width, "height": height})
                page.goto(server.url)
                page.evaluate("() => window.atmos.ready")
                for view in views:
                    page.select_option("#mode", view)
                    for scattering in scatterings:
                        page.select_option("#scattering", scattering)
                        for mode in modes:
                            # "tables one draw": real time as SKY_VIEW_PASS 0 (the branch in the one shader).
                            page.evaluate("m => window.atmos.setMode(m)", mode.split()[0])
                            page.evaluate("s => window.atmos.setView({splitDraws: s && window.atmos.splitDraws})",
                                          mode == "tables")
                            result = page.evaluate("n => window.atmos.benchmark(n)", frames)
                            if page.evaluate("() => window.atmos.gl.getError()") != 0:
                                raise RuntimeError(f"GL error in {mode} {scattering} {view} at {width}x{height}")
                            rows.append({**result, "view": view})
                page.close()
        finally:
            browser.close()
    return rows


def print_fps(rows: list[dict], frames: int) -> None:
    """The --fps table."""
    from _machine import cpu_model, git_revision, load_avg

    import atmos

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"# atmos {atmos.__version__} viewer frame rate, Chromium + SwiftShader — {cpu_model()}")
    print(f"# nproc {cores}, git {git_revision()}, load average {load_avg()}; {frames} synchronised frames a row; "
          "direct: 16×8 midpoint steps; real time: the sky-view pass (+ cells pass) + image draws (tables built before)")
    print()
    print("| canvas | view | scattering | mode | fps | ms / frame | sky-view pass ms | image pass ms |")
    print("|:---|:---|:---|:---|---:|---:|---:|---:|")

    def ms(value):
        return "—" if value is None else f"{value:.0f}"

    for r in rows:
        if r["mode"] != "tables":
            mode = "reference (direct)"
        else:  # split_draws: false where the page cannot filter its sky-view textures, or for the one-draw row
            mode = "real time, split draws" if r.get("split_draws") else "real time, one draw"
        print(f"| {r['width']}×{r['height']} | {r['view']} | {r['scattering']} | {mode} | {r['fps']:.1f} | "
              f"{1e3 / r['fps']:.0f} | {ms(r.get('sky_view_ms'))} | {ms(r.get('image_ms'))} |")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast", type=int, default=300, help="fast clients")
    parser.add_argument("--slow", type=int, default=100, help="slow clients beside the fast ones")
    parser.add_argument("--loris", type=int, default=200, help="slow clients alone")
    parser.add_argument("--interval", type=float, default=0.5, help="seconds between a slow client's bytes")
    parser.add_argument("--smoke", action="store_true", help="20 fast, 10 slow, 20 slow alone: checks the script")
    parser.add_argument("--fps", action="store_true", help="measure the page's frame rate per render mode instead")
    parser.add_argument("--frames", type=int, default=5, help="--fps: timed frames per row")
    parser.add_argument("--sizes", default="480x270,1280x720", help="--fps: comma-separated WIDTHxHEIGHT page sizes")
    args = parser.parse_args(argv)
    if args.fps:
        sizes = [tuple(int(v) for v in size.split("x")) for size in args.sizes.split(",")]
        print_fps(viewer_fps(sizes, args.frames), args.frames)
        return
    if args.smoke:
        args.fast, args.slow, args.loris = 20, 10, 20

    from _machine import cpu_model, git_revision, load_avg  # benchmarks/_machine.py (here: tests import run_clients)

    import atmos

    with tempfile.TemporaryDirectory() as tmp:
        params = Path(tmp) / "earth.json"
        params.write_text(json.dumps(atmos.preset("earth").to_dict()), encoding="utf-8")
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
        child = subprocess.Popen([sys.executable, "-m", "atmos", "view", str(params), "--no-browser"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        try:
            line = child.stdout.readline()
            if "http://" not in line:
                raise SystemExit(f"atmos view did not start: {line}{child.stderr.read()}")
            url = line.split("http://", 1)[1].split()[0].rstrip("/")
            host, port = url.split(":")
            address = (host, int(port))
            rows = []
            for name, fast, slow in (("fast only", args.fast, 0), ("fast + slow at once", args.fast, args.slow),
                                     ("slow only (slow loris)", 0, args.loris)):
                result = run_clients(address, fast, slow, interval_s=args.interval, limit_s=30.0,
                                     threads=lambda: _server_threads(child.pid))
                rows.append((name, summary(result)))
            idle_threads = _server_threads(child.pid)
        finally:
            child.terminate()
            child.wait(timeout=10)

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"# atmos {atmos.__version__} `atmos view` server under load — {cpu_model()}")
    print(f"# nproc {cores}, python {platform.python_version()}, git {git_revision()}, load average {load_avg()}")
    print(f"# GET /viewer.js over loopback; slow clients send a byte every {args.interval} s; "
          f"server threads when idle: {idle_threads}")
    print()

    def ms(value):
        return "—" if value is None else f"{value:.0f}"

    header = ["scenario", "fast clients", "200 + full body", "p50 ms", "p99 ms", "max ms", "slow clients",
              "closed by server", "closed after s", "peak server threads"]
    print("| " + " | ".join(header) + " |")
    print("|:---|" + "|".join("---:" for _ in header[1:]) + "|")
    for name, s in rows:
        closed_s = "—" if s["closed_s"] is None else f"{s['closed_s'][0]:.2f}–{s['closed_s'][1]:.2f}"
        print(f"| {name} | {s['fast']} | {s['ok']} | {ms(s['p50_ms'])} | {ms(s['p99_ms'])} | {ms(s['max_ms'])} | "
              f"{s['slow']} | {s['closed']} | {closed_s} | {s['peak_threads']} |")
    print()
    print("# Latency: connect start to EOF of the whole reply, one client thread driving every socket.")


if __name__ == "__main__":
    main()
