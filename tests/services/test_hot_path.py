"""The vehicles' polls answered before FastAPI's routing (issue 28, services/api/hot_path.py).

The fast path answers exactly the polls that succeed, with the route's own answer, and passes
everything else on to the route: driven here as plain ASGI around the real application's state
(started by its lifespan), with an inner application that records what reached it.
"""

from __future__ import annotations

import asyncio

import pytest

from services.api.hot_path import LatestCoefficientsFastPath

LATEST = "/v1/vehicles/AUV-01/coefficients/latest"


def _call(fast, path, headers, method="GET", query=b""):
    """One request through ``fast``: (status, headers, body, whether the inner app was reached)."""
    reached, sent = [], []

    async def inner(scope, receive, send):
        reached.append(scope["path"])
        await send({"type": "http.response.start", "status": 599, "headers": []})
        await send({"type": "http.response.body", "body": b""})

    fast.app = inner
    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": method, "scheme": "http",
             "path": path, "raw_path": path.encode(), "query_string": query, "root_path": "",
             "headers": [(k.lower().encode(), v.encode()) for k, v in headers.items()],
             "client": ("127.0.0.1", 5000), "server": ("127.0.0.1", 8000)}

    async def receive():
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message):
        sent.append(message)

    asyncio.run(fast(scope, receive, send))
    start = next(m for m in sent if m["type"] == "http.response.start")
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    return start["status"], {k.decode(): v.decode() for k, v in start["headers"]}, body, bool(reached)


@pytest.fixture(scope="module")
def fast(client):
    """The fast path over the started application's state (documents, tokens)."""
    return LatestCoefficientsFastPath(None, state=client.app.state)


def test_a_valid_poll_is_answered_without_routing_with_the_routes_bytes(client, seeded, fast):
    status, headers, body, reached = _call(fast, LATEST, seeded.auth("vehicle1"))
    routed = client.get(LATEST, headers=seeded.auth("vehicle1"))  # through the app (fast path included)
    assert (status, reached) == (200, False)
    assert body == routed.content and headers["etag"] == routed.headers["etag"]
    assert headers["x-coefficient-version"] == "2" and "magcal-freshness" in headers
    # If-None-Match with that tag: 304, no body, still not routed; HEAD: the length, no body.
    status, headers304, body304, reached = _call(fast, LATEST, {**seeded.auth("vehicle1"),
                                                                "If-None-Match": headers["etag"]})
    assert (status, body304, reached) == (304, b"", False) and headers304["etag"] == headers["etag"]
    status, head, body_head, reached = _call(fast, LATEST, seeded.auth("vehicle1"), method="HEAD")
    assert (status, body_head, reached) == (200, b"", False) and head["content-length"] == str(len(body))


@pytest.mark.parametrize("case", ["no token", "unknown token", "another vehicle", "malformed id", "other query",
                                  "no published document"])
def test_every_other_request_is_left_to_the_route(seeded, fast, case):
    path, headers, query = LATEST, seeded.auth("vehicle1"), b""
    if case == "no token":
        headers = {}
    elif case == "unknown token":
        headers = {"Authorization": "Bearer not-a-token"}
    elif case == "another vehicle":
        path = "/v1/vehicles/AUV-02/coefficients/latest"
    elif case == "malformed id":
        path = "/v1/vehicles/..%2F/coefficients/latest"
    elif case == "other query":
        query = b"sensor=default&x=1"
    elif case == "no published document":
        path, headers = "/v1/vehicles/AUV-03/coefficients/latest", seeded.auth("engineer")
    status, _, _, reached = _call(fast, path, headers, query=query)
    assert (status, reached) == (599, True)
