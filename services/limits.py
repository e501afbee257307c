"""Bounds on what an unauthenticated client can make the server hold (issue 13 item 6).

Two guards, one per layer:

- :class:`BoundedHttpToolsProtocol` — uvicorn's httptools protocol with a cap on the request
  head (request line and headers, ``MAGCAL_MAX_HEADER_KB``). httptools itself has none: it
  gathers a header of any size in memory, so a 50 MB header was answered 200 and ten unfinished
  ones grew the server by 570 MB. Past the cap the connection is answered 431 and closed before
  more is buffered. (uvicorn's h11 protocol has its own cap, ``h11_max_incomplete_event_size``,
  which :func:`services.server.serve` sets to the same value.)
- :class:`RequestBodyGuard` — ASGI middleware that, for a request carrying a body,
  authenticates the bearer token *before* any byte of the body is read (401, connection closed)
  and caps JSON bodies at ``MAGCAL_MAX_JSON_KB`` (413: by ``Content-Length`` at once, or while
  reading a chunked body). Trial uploads keep their own streamed limit (``MAGCAL_MAX_UPLOAD_MB``)
  and are authenticated by their route before the stream is read.

The same protocol bounds how long, and how many, connections may wait for a request head
(issue 25 item 4). uvicorn has no head timeout: ``--timeout-keep-alive`` runs only between
requests, so a connection that sent half a head (or nothing) stayed open forever, and 20,100 of
them took the process to its file-descriptor limit. As nginx's ``client_header_timeout`` does,
a head must be complete within ``MAGCAL_HEAD_TIMEOUT_S`` of the connection opening (on a
kept-alive connection: of the next request's first byte; the idle time before it stays
uvicorn's keep-alive timeout): past it the connection gets a 408 and is closed. And a process
keeps at most ``MAGCAL_MAX_WAITING_CONNECTIONS`` connections waiting for a head (unfinished or
idle): a new one past the bound closes the one that has waited longest, so a flood of
unfinished heads never holds the descriptors a vehicle's request needs — its head arrives in
milliseconds and is served before the flood reaches it.

May import: services.auth, services.errors, config.settings, uvicorn, the standard library.
"""

from __future__ import annotations

import json
import logging
import re

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from config.settings import get_settings
from services.auth import authenticate
from services.errors import PROBLEM_JSON, TYPE_BASE, Problem, ProblemCode, problem_body

log = logging.getLogger("magcal.api")

DEFAULT_MAX_HEADER_KB = 64
DEFAULT_MAX_JSON_KB = 64
# The upload route streams its body to disk under its own limit and authenticates first.
UPLOAD_PATH = re.compile(r"^/v1/vehicles/[^/]+/trials/?$")


DEFAULT_HEAD_TIMEOUT_S = 5.0
DEFAULT_MAX_WAITING_CONNECTIONS = 1000


def _setting_kb(name: str, default: int) -> int:
    try:
        return int(getattr(get_settings(), name))
    except Exception:  # settings unreadable: the guard still holds with its default
        return default


def _setting(name: str, default: float) -> float:
    try:
        return float(getattr(get_settings(), name))
    except Exception:  # settings unreadable: the guard still holds with its default
        return default


class WaitingConnections:
    """The connections of one server process waiting for a request head, oldest first.

    A dict keeps insertion order: the first key is the connection that has waited longest. One
    instance per process (:data:`WAITING`): a uvicorn worker is a process with one event loop,
    and every callback touching it runs on that loop."""

    def __init__(self) -> None:
        self._waiting: dict[object, None] = {}
        self.evicted = 0

    def __len__(self) -> int:
        return len(self._waiting)

    def enter(self, connection, bound: int) -> None:
        """``connection`` waits for a head now; past ``bound`` the longest waiting is closed."""
        self._waiting.pop(connection, None)
        self._waiting[connection] = None
        while len(self._waiting) > bound:
            oldest = next(iter(self._waiting))
            self._waiting.pop(oldest)
            self.evicted += 1
            if self.evicted == 1 or self.evicted % 1000 == 0:  # a flood: a line per thousand, not per connection
                log.warning("%d connections waiting for a request head (MAGCAL_MAX_WAITING_CONNECTIONS): "
                            "closed the one waiting longest (%d so far)", bound, self.evicted)
            oldest.close_waiting()

    def leave(self, connection) -> None:
        self._waiting.pop(connection, None)


#: This process' connections waiting for a head.
WAITING = WaitingConnections()


def problem_bytes(status: int, detail: str, instance: str | None = None, *, code: str | None = None, value=None,
                  limit=None, slug: str | None = None, title: str | None = None) -> bytes:
    """An RFC 9457 problem document as bytes (for answers written below the application): the
    members of :func:`services.errors.problem_body`, ``code``, ``value`` and ``limit`` included."""
    body = problem_body(status, detail, instance, code=code, value=value, limit=limit,
                        type_=TYPE_BASE + slug if slug else None, title=title)
    return json.dumps(body, separators=(",", ":")).encode()


class BoundedHttpToolsProtocol(HttpToolsProtocol):
    """httptools with a cap on each request's head [bytes]: past it, 431 and the connection closed.

    The head's bytes are counted as they are fed to the parser, from the start of a request up
    to the end of its headers, so the parser never sees more than the cap of one head."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.max_head_bytes = _setting_kb("max_header_kb", DEFAULT_MAX_HEADER_KB) * 1024
        self.head_timeout_s = _setting("head_timeout_s", DEFAULT_HEAD_TIMEOUT_S)
        self.max_waiting = int(_setting("max_waiting_connections", DEFAULT_MAX_WAITING_CONNECTIONS))
        self._in_head = True
        self._head_bytes = 0
        self._head_deadline = None

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self._arm_head_deadline()
        WAITING.enter(self, self.max_waiting)

    def connection_lost(self, exc) -> None:
        self._disarm_head_deadline()
        WAITING.leave(self)
        super().connection_lost(exc)

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._in_head = True
        self._head_bytes = 0
        if self._head_deadline is None:  # a kept-alive connection's next request: its first byte
            self._arm_head_deadline()

    def on_headers_complete(self) -> None:
        self._in_head = False
        self._disarm_head_deadline()
        WAITING.leave(self)
        super().on_headers_complete()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        idle = self.cycle is None or self.cycle.response_complete  # not serving a pipelined request
        if idle and not self.transport.is_closing():  # idle until the next request: it may be closed for a newer one
            WAITING.enter(self, self.max_waiting)

    def _arm_head_deadline(self) -> None:
        self._head_deadline = self.loop.call_later(self.head_timeout_s, self._head_timed_out)

    def _disarm_head_deadline(self) -> None:
        if self._head_deadline is not None:
            self._head_deadline.cancel()
            self._head_deadline = None

    def _head_timed_out(self) -> None:
        """The head did not arrive in time: 408 and closed (nginx's ``client_header_timeout``)."""
        self._head_deadline = None
        WAITING.leave(self)
        if self.transport.is_closing():
            return
        body = problem_bytes(408, f"the request's line and headers did not arrive within {self.head_timeout_s:g} s "
                                  "(MAGCAL_HEAD_TIMEOUT_S)", code=ProblemCode.REQUEST_TIMEOUT,
                             limit=self.head_timeout_s, slug="request-timeout", title="Request timeout")
        self.transport.write(b"HTTP/1.1 408 Request Timeout\r\n"
                             b"content-type: " + PROBLEM_JSON.encode() + b"\r\n"
                             b"content-length: " + str(len(body)).encode() + b"\r\n"
                             b"connection: close\r\n\r\n" + body)
        self.transport.close()

    def close_waiting(self) -> None:
        """Closed to make room for a newer connection (:class:`WaitingConnections`): no answer."""
        self._disarm_head_deadline()
        if not self.transport.is_closing():
            self.transport.close()

    def on_message_complete(self) -> None:
        super().on_message_complete()
        self._in_head = True
        self._head_bytes = 0

    def data_received(self, data: bytes) -> None:
        while data:
            if self._in_head:
                budget = self.max_head_bytes - self._head_bytes
                if budget <= 0:
                    self._refuse_head()
                    return
                piece, data = data[:budget], data[budget:]
                self._head_bytes += len(piece)
            else:
                piece, data = data, b""
            super().data_received(piece)
            if self.parser is None or self.transport.is_closing():
                return

    def _refuse_head(self) -> None:
        kb = self.max_head_bytes // 1024
        log.warning("refused a request whose headers exceed %d KiB from %s (431)", kb,
                    self.client[0] if self.client else "?")
        body = problem_bytes(431, f"the request's headers exceed the limit of {kb} KiB (MAGCAL_MAX_HEADER_KB)",
                             code=ProblemCode.HEADERS_TOO_LARGE, limit=self.max_head_bytes,
                             slug="header-fields-too-large", title="Request header fields too large")
        head = (b"HTTP/1.1 431 Request Header Fields Too Large\r\n"
                b"content-type: " + PROBLEM_JSON.encode() + b"\r\n"
                b"content-length: " + str(len(body)).encode() + b"\r\n"
                b"connection: close\r\n\r\n")
        self.transport.write(head + body)
        self.transport.close()
        self._in_head = False


class RequestBodyGuard:
    """ASGI middleware: authenticate before any body byte is read; cap JSON bodies (413).

    ``public_paths`` need no token (their bodies are still capped). The token is checked against
    the application's token snapshot (``app.state.tokens``) exactly as the route's dependency
    checks it later; the role is left to the route."""

    def __init__(self, app, *, public_paths=(), max_json_kb: int | None = None):
        self.app = app
        self.public_paths = frozenset(public_paths)
        self.max_json_kb = max_json_kb

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or not _carries_body(scope):
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        if path not in self.public_paths:
            try:
                self._authenticate(scope)
            except Problem as p:
                await _send_problem(send, p, path)
                return
        if scope["method"] == "POST" and UPLOAD_PATH.match(path):
            await self.app(scope, receive, send)
            return
        limit = self._limit_bytes()
        length = _content_length(scope)
        if length is not None and length > limit:
            await self._too_large(send, path, limit, length)
            return
        chunks, total = [], 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            total += len(chunk)
            if total > limit:
                await self._too_large(send, path, limit)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        replayed = False

        async def replay():
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    def _limit_bytes(self) -> int:
        kb = self.max_json_kb if self.max_json_kb is not None else _setting_kb("max_json_kb", DEFAULT_MAX_JSON_KB)
        return int(kb * 1024)

    async def _too_large(self, send, path: str, limit: int, length: int | None = None) -> None:
        """413 ``body_too_large``: ``limit`` [bytes], ``length`` the Content-Length [bytes] (None
        for a chunked body, refused once more than ``limit`` arrived)."""
        await _send_problem(send, Problem(413, f"the request body is larger than the limit of {limit // 1024} KiB "
                                               "(MAGCAL_MAX_JSON_KB); trial logs go to POST /v1/vehicles/{id}/trials",
                                          code=ProblemCode.BODY_TOO_LARGE, value=length, limit=limit), path)

    @staticmethod
    def _authenticate(scope) -> None:
        header = None
        for name, value in scope.get("headers", ()):
            if name == b"authorization":
                header = value.decode("latin-1")
                break
        secret = None
        if header:
            scheme, _, value = header.partition(" ")
            if scheme.lower() == "bearer":
                secret = value.strip()
        authenticate(secret, scope["app"].state.tokens)


def _content_length(scope) -> int | None:
    for name, value in scope.get("headers", ()):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None


def _carries_body(scope) -> bool:
    """Whether the request announces a body (a non-zero Content-Length, or Transfer-Encoding)."""
    for name, value in scope.get("headers", ()):
        if name == b"transfer-encoding":
            return True
        if name == b"content-length":
            return value.strip() not in (b"0", b"")
    return False


async def _send_problem(send, problem: Problem, path: str) -> None:
    """Answer ``problem`` and close the connection: the unread body is not worth reading."""
    body = problem_bytes(problem.status, problem.detail, path, code=problem.code, value=problem.value,
                         limit=problem.limit)
    raw = [(b"content-type", PROBLEM_JSON.encode()), (b"content-length", str(len(body)).encode()),
           (b"connection", b"close")]
    raw += [(k.lower().encode(), v.encode()) for k, v in (problem.headers or {}).items()]
    await send({"type": "http.response.start", "status": problem.status, "headers": raw})
    await send({"type": "http.response.body", "body": body, "more_body": False})


__all__ = ["BoundedHttpToolsProtocol", "RequestBodyGuard", "WaitingConnections", "WAITING", "DEFAULT_MAX_HEADER_KB",
           "DEFAULT_MAX_JSON_KB", "DEFAULT_HEAD_TIMEOUT_S", "DEFAULT_MAX_WAITING_CONNECTIONS", "problem_bytes"]
