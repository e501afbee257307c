"""Issue 25 item 4: a real server closes unfinished request heads and keeps answering vehicles.

A real uvicorn process (``python -m services.server``, as ``magcal serve`` runs it) on 127.0.0.1,
on an empty store. Before the head deadline, a connection that sent half a request head stayed
open for as long as its client wished (40 s+ measured), so 20,100 of them took the server to its
descriptor limit; scripts/slow_heads.py runs that attack at full size.
"""

from __future__ import annotations

import selectors
import socket
import time

import httpx
import pytest

from tests.services.conftest import LiveServer

HALF_HEAD = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: "
HEAD_TIMEOUT_S = 2.0
# Closing is done by the server's event loop; on two shared cores it may run a little late.
SLACK_S = 3.0


def _open_half_heads(port: int, count: int) -> dict[socket.socket, float]:
    sent_at = {}
    for _ in range(count):
        s = socket.create_connection(("127.0.0.1", port), timeout=10)
        s.sendall(HALF_HEAD)
        s.setblocking(False)
        sent_at[s] = time.monotonic()
    return sent_at


def _watch_closes(sent_at: dict[socket.socket, float], within_s: float) -> tuple[dict[socket.socket, float], dict]:
    """Wait (at most ``within_s``) for the server to close each socket: {socket: seconds after its
    head was sent}, and the first bytes the server sent on each."""
    selector = selectors.DefaultSelector()
    for s in sent_at:
        selector.register(s, selectors.EVENT_READ)
    closed, first_bytes = {}, {}
    deadline = time.monotonic() + within_s
    while len(closed) < len(sent_at) and time.monotonic() < deadline:
        for key, _ in selector.select(timeout=0.2):
            s = key.fileobj
            try:
                data = s.recv(4096)
            except OSError:
                data = b""
            if data:
                first_bytes.setdefault(s, data)
                continue
            closed[s] = time.monotonic() - sent_at[s]
            selector.unregister(s)
    return closed, first_bytes


def _read_response(s: socket.socket) -> bytes:
    """One whole response (head and its Content-Length body) from a kept-alive connection."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = s.recv(4096)
        assert chunk, f"closed after {data!r}"
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = next(int(line.split(b":", 1)[1]) for line in head.split(b"\r\n")
                  if line.lower().startswith(b"content-length:"))
    while len(body) < length:
        chunk = s.recv(4096)
        assert chunk, f"closed after {data!r}"
        body += chunk
    return head + b"\r\n\r\n" + body


@pytest.fixture()
def server(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    srv = LiveServer(home, env={"MAGCAL_HEAD_TIMEOUT_S": str(HEAD_TIMEOUT_S),
                                "MAGCAL_MAX_WAITING_CONNECTIONS": "200"})
    try:
        yield srv
    finally:
        srv.stop()


def test_unfinished_heads_are_closed_within_the_deadline_and_a_valid_get_answers(server):
    sent_at = _open_half_heads(server.port, 150)
    try:
        t0 = time.monotonic()
        answer = httpx.get(server.url + "/healthz", timeout=10)
        assert answer.status_code == 200
        assert time.monotonic() - t0 < 2.0

        closed, first_bytes = _watch_closes(sent_at, HEAD_TIMEOUT_S + SLACK_S + 5)
        assert len(closed) == len(sent_at), f"{len(sent_at) - len(closed)} of {len(sent_at)} heads still open"
        assert max(closed.values()) < HEAD_TIMEOUT_S + SLACK_S
        # Not before the deadline: these were the only waiting connections, within the bound.
        assert min(closed.values()) > HEAD_TIMEOUT_S - 0.2
        assert all(first_bytes.get(s, b"").startswith(b"HTTP/1.1 408") for s in sent_at)
    finally:
        for s in sent_at:
            s.close()


def test_past_the_bound_the_longest_waiting_heads_are_closed_at_once(server):
    sent_at = _open_half_heads(server.port, 350)  # 150 past MAGCAL_MAX_WAITING_CONNECTIONS=200
    try:
        t0 = time.monotonic()
        assert httpx.get(server.url + "/healthz", timeout=10).status_code == 200
        assert time.monotonic() - t0 < 2.0
        closed, first_bytes = _watch_closes(sent_at, HEAD_TIMEOUT_S + SLACK_S + 5)
        assert len(closed) == len(sent_at)
        early = [s for s, after in closed.items() if after < HEAD_TIMEOUT_S - 0.2]
        # The 150 opened first plus the one the GET pushed out, closed without an answer.
        assert len(early) >= 150
        assert not any(s in first_bytes for s in early)
        opened_first = list(sent_at)[:150]
        assert set(opened_first) <= set(early)
    finally:
        for s in sent_at:
            s.close()


def test_a_kept_alive_connection_idle_past_the_head_deadline_is_still_served(server):
    """The head deadline runs from a request's first byte on a kept-alive connection; the idle
    time before it is uvicorn's keep-alive timeout (5 s)."""
    s = socket.create_connection(("127.0.0.1", server.port), timeout=10)
    try:
        for _ in range(2):
            s.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            assert _read_response(s).startswith(b"HTTP/1.1 200")
            time.sleep(HEAD_TIMEOUT_S + 0.5)  # idle on purpose: longer than the head deadline, shorter than keep-alive
    finally:
        s.close()
