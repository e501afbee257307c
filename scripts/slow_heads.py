"""A bounded loopback attack on the API server: thousands of unfinished request heads (issue 25 item 4).

    python scripts/slow_heads.py [--connections 20000] [--processes 2] [--hold-s 30] [--url URL] [--path /healthz]

Each of ``--processes`` attacker processes opens its share of ``--connections`` TCP connections
to the server, sends half a request head on each (a request line and a header without its end,
as a slowloris client does) and then nothing; it watches every socket until the server closes
it or ``--hold-s`` has passed, and reports how many it opened, how many the server closed and
after how long. While the heads are held, the parent sends a valid ``GET --path`` every 0.5 s
and records whether it was answered and how fast. Without ``--url`` a server
(``python -m services.server``, as ``magcal serve`` runs it) is started on an empty temporary
store and stopped at the end. Every loop is bounded in count and in time; the script stops by
itself and prints one JSON document.

Loopback only: the URL must name 127.0.0.1 or localhost.

May import: the standard library.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import resource
import selectors
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HALF_HEAD = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: "
CONNECT_TIMEOUT_S = 5.0


def _raise_fd_limit(wanted: int) -> int:
    """This process' soft descriptor limit raised towards ``wanted`` (never past the hard limit)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    target = min(hard, max(soft, wanted))
    resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
    return target


def _percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def _collect_closes(selector, sent_at: dict, closed_after: list, timeout: float) -> int:
    """Record the sockets the server closed (or answered) within ``timeout`` [s]; return how many answered 408."""
    answered_408 = 0
    for key, _ in selector.select(timeout=timeout):
        s = key.fileobj
        try:
            data = s.recv(4096)
        except OSError:
            data = b""
        if data.startswith(b"HTTP/1.1 408"):
            answered_408 += 1
        if data and not data.startswith(b"HTTP/"):
            continue
        closed_after.append(time.monotonic() - sent_at.pop(s))
        selector.unregister(s)
        s.close()
    return answered_408


def attacker(host: str, port: int, count: int, hold_s: float, ready, results) -> None:
    """Open ``count`` half-sent heads, watch them for at most ``hold_s``; put a summary on ``results``.

    Closes are watched while opening too (every 100 connections), so a close is timed when it
    happens, not when the opening is over."""
    _raise_fd_limit(count + 64)
    selector = selectors.DefaultSelector()
    sent_at: dict[socket.socket, float] = {}
    closed_after: list[float] = []
    failed = opened = answered_408 = 0
    open_deadline = time.monotonic() + hold_s
    for i in range(count):
        if time.monotonic() > open_deadline:
            break
        try:
            s = socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S)
            s.sendall(HALF_HEAD)
        except OSError:
            failed += 1
            continue
        s.setblocking(False)
        selector.register(s, selectors.EVENT_READ)
        sent_at[s] = time.monotonic()
        opened += 1
        if i % 100 == 99:
            answered_408 += _collect_closes(selector, sent_at, closed_after, 0)
    ready.put(opened)
    deadline = time.monotonic() + hold_s
    while sent_at and time.monotonic() < deadline:
        answered_408 += _collect_closes(selector, sent_at, closed_after, 0.5)
    still_open = len(sent_at)
    for s in sent_at:
        s.close()
    results.put({"opened": opened, "connect_failed": failed, "closed_by_server": len(closed_after),
                 "answered_408": answered_408, "still_open_at_end": still_open,
                 "closed_after_s": closed_after})


def valid_get(url: str) -> tuple[int | None, float, str | None]:
    """One valid GET: (status or None, seconds, error or None)."""
    t0 = time.monotonic()
    try:
        with urllib.request.urlopen(url, timeout=10) as response:
            response.read()
            return response.status, time.monotonic() - t0, None
    except urllib.error.HTTPError as e:
        return e.code, time.monotonic() - t0, None
    except OSError as e:
        return None, time.monotonic() - t0, f"{type(e).__name__}: {e}"


def start_server(home: Path, port: int, env: dict) -> subprocess.Popen:
    e = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
             MAGCAL_HOME=str(home), **env)
    proc = subprocess.Popen([sys.executable, "-m", "services.server", "--home", str(home), "--host", "127.0.0.1",
                             "--port", str(port), "--workers", "1", "--no-access-log"],
                            cwd=REPO, env=e, stdout=subprocess.DEVNULL, stderr=open(home / "server.log", "wb"))
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"the server exited: {(home / 'server.log').read_text()[-2000:]}")
        if valid_get(f"http://127.0.0.1:{port}/healthz")[0] == 200:
            return proc
        time.sleep(0.2)
    proc.kill()
    raise SystemExit("the server did not answer /healthz within 60 s")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def attack(url: str, connections: int, processes: int, hold_s: float, path: str) -> dict:
    parsed = urllib.parse.urlsplit(url)
    if parsed.hostname not in ("127.0.0.1", "localhost"):
        raise SystemExit(f"loopback only: {url!r} is not 127.0.0.1 or localhost")
    ctx = multiprocessing.get_context("spawn")
    ready, results = ctx.Queue(), ctx.Queue()
    share = [connections // processes + (1 if i < connections % processes else 0) for i in range(processes)]
    workers = [ctx.Process(target=attacker, args=(parsed.hostname, parsed.port, n, hold_s, ready, results))
               for n in share]
    t0 = time.monotonic()
    for w in workers:
        w.start()
    gets = []
    opened = 0
    waiting_for = len(workers)
    deadline = t0 + 2 * hold_s + 30
    while time.monotonic() < deadline and (waiting_for or len(gets) < 6):
        while waiting_for and not ready.empty():
            opened += ready.get()
            waiting_for -= 1
        status, seconds, error = valid_get(url.rstrip("/") + path)
        gets.append({"at_s": round(time.monotonic() - t0, 2), "status": status, "seconds": round(seconds, 3),
                     "error": error, "heads_opened_so_far": opened, "all_opened": waiting_for == 0})
        time.sleep(0.5)
    summaries = [results.get(timeout=2 * hold_s + 30) for _ in workers]
    for w in workers:
        w.join(timeout=10)
    closed_after = [t for s in summaries for t in s.pop("closed_after_s")]
    total = {k: sum(s[k] for s in summaries) for k in summaries[0]}
    return {"url": url, "connections": connections, "processes": processes, "hold_s": hold_s, **total,
            "closed_after_s_p50": _percentile(closed_after, 0.5), "closed_after_s_p99": _percentile(closed_after, 0.99),
            "closed_after_s_max": max(closed_after) if closed_after else None,
            "valid_gets": len(gets), "valid_gets_answered": sum(1 for g in gets if g["status"] is not None),
            "valid_get_max_s": max((g["seconds"] for g in gets), default=None),
            "valid_gets_after_all_opened": [g for g in gets if g["all_opened"]][:20]}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(prog="python scripts/slow_heads.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--connections", type=int, default=20000)
    p.add_argument("--processes", type=int, default=2)
    p.add_argument("--hold-s", type=float, default=30.0)
    p.add_argument("--url", help="a running server (loopback); default: start one on an empty store")
    p.add_argument("--path", default="/healthz")
    p.add_argument("--head-timeout-s", type=float, help="MAGCAL_HEAD_TIMEOUT_S of the server this script starts")
    a = p.parse_args(argv)
    if not 1 <= a.connections <= 100000 or not 1 <= a.processes <= 16 or not 0 < a.hold_s <= 300:
        raise SystemExit("--connections 1..100000, --processes 1..16, --hold-s 0..300")
    proc = None
    with tempfile.TemporaryDirectory(prefix="slow-heads-") as tmp:
        url = a.url
        if url is None:
            port = _free_port()
            env = {} if a.head_timeout_s is None else {"MAGCAL_HEAD_TIMEOUT_S": str(a.head_timeout_s)}
            proc = start_server(Path(tmp), port, env)
            url = f"http://127.0.0.1:{port}"
        try:
            result = attack(url, a.connections, a.processes, a.hold_s, a.path)
            if proc is not None:
                result["server_alive_at_end"] = proc.poll() is None
                result["server_log_tail"] = (Path(tmp) / "server.log").read_text()[-600:]
        finally:
            if proc is not None:
                proc.terminate()
                proc.wait(15)
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
