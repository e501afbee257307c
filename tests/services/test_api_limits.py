"""Issue 13 item 6: what an unauthenticated client can make a real server hold.

A real uvicorn process (``python -m services.server``, httptools as ``magcal serve`` runs it) on
127.0.0.1, its resident memory read from ``/proc/<pid>/status`` before and after: huge request
headers are answered 431 and closed at the cap, unfinished ones hold nothing, and a huge JSON
body without a token is answered 401 before it is read. JSON bodies past ``MAGCAL_MAX_JSON_KB``
are 413 for everyone.
"""

from __future__ import annotations

import json
import select
import socket
import time

import pytest

from tests.services.conftest import LiveServer, copy_seed, make_client

MB = 1 << 20
# Generous against allocator noise; the unguarded server grew by hundreds of MB in each case.
MAX_GROWTH_MB = 40


def rss_mb(pid: int) -> float:
    """Resident set size of a process [MiB], from /proc/<pid>/status."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for pid {pid}")


@pytest.fixture(scope="module")
def server(tmp_path_factory, template):
    seed = copy_seed(template, tmp_path_factory.mktemp("limits") / "home")
    srv = LiveServer(seed.home)
    try:
        # Warm the routes so lazy imports do not count as growth.
        import httpx
        with httpx.Client(base_url=srv.url, timeout=30) as http:
            for _ in range(3):
                http.get("/healthz")
                # Invalid bodies (422): the routes and validation run, the store is not changed.
                http.post("/v1/vehicles/AUV-01/coefficients/rollback", json={"reason": "warm-up"},
                          headers=seed.auth("engineer"))
                http.post("/v1/tokens", json={"role": "nobody"}, headers=seed.auth("admin"))
        yield seed, srv
    finally:
        srv.stop()


def _connect(srv) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", srv.port), timeout=30)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 18)
    return s


def _read_response(s: socket.socket, timeout: float = 30) -> bytes:
    """Everything the server sends until it closes or a full response with a body has arrived."""
    s.settimeout(timeout)
    data = b""
    while True:
        try:
            chunk = s.recv(65536)
        except (ConnectionResetError, socket.timeout):
            break
        if not chunk:
            break
        data += chunk
        head, sep, body = data.partition(b"\r\n\r\n")
        if sep:
            length = [int(line.split(b":", 1)[1]) for line in head.split(b"\r\n")
                      if line.lower().startswith(b"content-length:")]
            if length and len(body) >= length[0]:
                break
    return data


def _send_until_answered(s: socket.socket, head: bytes, total: int, chunk: int = MB) -> bytes | None:
    """Send ``head`` then ``total`` bytes of filler, stopping as soon as the server answers or
    closes; returns what it answered (None if it read everything without a word)."""
    s.sendall(head)
    filler = b"a" * chunk
    sent = 0
    while sent < total:
        readable, _, _ = select.select([s], [], [], 0)
        if readable:
            return _read_response(s)
        try:
            s.sendall(filler[:min(chunk, total - sent)])
        except (BrokenPipeError, ConnectionResetError):
            return _read_response(s, timeout=5)
        sent += chunk
    return None


def _status(response: bytes | None) -> int | None:
    if not response:
        return None
    return int(response.split(b" ", 2)[1])


def _problem(response: bytes) -> dict:
    return json.loads(response.partition(b"\r\n\r\n")[2])


def test_a_huge_header_is_431_and_a_normal_one_is_served(server):
    _, srv = server
    with _connect(srv) as s:
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Pad: " + b"a" * (32 * 1024) + b"\r\n\r\n")
        assert _status(_read_response(s)) == 200
    with _connect(srv) as s:
        answer = _send_until_answered(s, b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: ", 50 * MB)
        assert answer is not None, "the server read a 50 MB header without answering"
    assert _status(answer) == 431, answer[:200]
    head = answer.partition(b"\r\n\r\n")[0].lower()
    assert b"content-type: application/problem+json" in head and b"connection: close" in head
    problem = _problem(answer)
    assert problem["status"] == 431 and "64 KiB" in problem["detail"] and "MAGCAL_MAX_HEADER_KB" in problem["detail"]
    # A header at the cap exactly is still a request: the guard counts the head, not the socket.
    with _connect(srv) as s:
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n" + b"X-P: " + b"a" * (60 * 1024) + b"\r\n\r\n"
                  + b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        both = b""
        s.settimeout(10)
        while chunk := s.recv(65536):
            both += chunk
        assert both.count(b"HTTP/1.1 200") == 2, both[:300]


def test_ten_unfinished_50_mb_headers_hold_no_memory(server):
    _, srv = server
    before = rss_mb(srv.proc.pid)
    sockets, answers = [], []
    try:
        for _ in range(10):
            s = _connect(srv)
            sockets.append(s)
            # Never finished: no blank line ends the head.
            answers.append(_send_until_answered(s, b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: ", 50 * MB))
        after = rss_mb(srv.proc.pid)
    finally:
        for s in sockets:
            s.close()
    assert after - before < MAX_GROWTH_MB, f"RSS grew from {before:.0f} to {after:.0f} MiB"
    assert [_status(a) for a in answers] == [431] * 10
    assert httpx_get(srv, "/healthz") == 200


@pytest.mark.parametrize("path", ["/v1/vehicles/AUV-01/coefficients/rollback", "/v1/tokens",
                                  "/v1/vehicles/AUV-01/calibrations"])
def test_a_200_mb_json_body_without_a_token_is_401_unread(server, path):
    _, srv = server
    before = rss_mb(srv.proc.pid)
    total = 200 * MB
    head = (f"POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            f"Content-Length: {total}\r\n\r\n").encode()
    with _connect(srv) as s:
        answer = _send_until_answered(s, head + b'{"reason": "', total - 12)
        after = rss_mb(srv.proc.pid)
    assert after - before < MAX_GROWTH_MB, f"RSS grew from {before:.0f} to {after:.0f} MiB"
    assert answer is not None, "the server read the whole 200 MB body without answering"
    assert _status(answer) == 401, answer[:300]
    assert b"www-authenticate: bearer" in answer.partition(b"\r\n\r\n")[0].lower()
    assert _problem(answer)["status"] == 401


def test_a_json_body_past_the_cap_is_413_even_with_a_token(server):
    seed, srv = server
    before = rss_mb(srv.proc.pid)
    total = 200 * MB
    token = seed.tokens["engineer"]
    head = (f"POST /v1/vehicles/AUV-01/coefficients/rollback HTTP/1.1\r\nHost: x\r\n"
            f"Authorization: Bearer {token}\r\nContent-Type: application/json\r\n"
            f"Content-Length: {total}\r\n\r\n").encode()
    with _connect(srv) as s:
        answer = _send_until_answered(s, head, total)
    assert _status(answer) == 413, (answer or b"")[:300]
    assert "64 KiB" in _problem(answer)["detail"] and "MAGCAL_MAX_JSON_KB" in _problem(answer)["detail"]
    # Chunked, with no Content-Length to refuse by: refused once the cap is read.
    head = (f"POST /v1/vehicles/AUV-01/coefficients/rollback HTTP/1.1\r\nHost: x\r\n"
            f"Authorization: Bearer {token}\r\nContent-Type: application/json\r\n"
            "Transfer-Encoding: chunked\r\n\r\n").encode()
    with _connect(srv) as s:
        s.sendall(head)
        piece = b"a" * (16 * 1024)
        chunk = b"%x\r\n" % len(piece) + piece + b"\r\n"
        answer = None
        for _ in range(2000):  # up to 32 MB
            if select.select([s], [], [], 0)[0]:
                answer = _read_response(s)
                break
            try:
                s.sendall(chunk)
            except (BrokenPipeError, ConnectionResetError):
                answer = _read_response(s, timeout=5)
                break
    assert _status(answer) == 413
    assert rss_mb(srv.proc.pid) - before < MAX_GROWTH_MB


def test_the_json_cap_is_a_setting_and_small_bodies_pass(fresh):
    with make_client(fresh, max_json_kb=1) as c:
        big = {"reason": "x" * 2000}
        r = c.post("/v1/vehicles/AUV-01/coefficients/rollback", json=big, headers=fresh.auth("engineer"))
        assert r.status_code == 413 and r.headers["content-type"] == "application/problem+json"
        assert "1 KiB" in r.json()["detail"]
        r = c.post("/v1/vehicles/AUV-01/coefficients/rollback",
                   json={"to_version": 1, "reason": "drifted after the refit"}, headers=fresh.auth("engineer"))
        assert r.status_code == 200, r.text
        assert r.json()["version"] == 1
        # Without a token a body is refused before it is read, whatever its size.
        r = c.post("/v1/tokens", json={"role": "engineer"})
        assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")


def httpx_get(srv, path: str) -> int:
    import httpx
    return httpx.get(srv.url + path, timeout=30).status_code
