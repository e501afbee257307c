"""The vehicles' polls answered before FastAPI's routing (issue 28): ``GET``/``HEAD
/v1/vehicles/{id}/coefficients/latest`` by a reader the token snapshot authorises.

A fleet polling every few minutes is the API's main load, and FastAPI's routing and dependency
solving cost more than the answer itself (a signed document held in memory). This ASGI layer
answers exactly the polls that succeed — a well-formed vehicle id, a bearer token that may read
it, no query but ``sensor=``, a published document — with the route's own
:func:`services.api.coefficients.published_answer` and the same authorisation functions
(:mod:`services.auth`), so a poll's answer is the route's to the byte. Everything else (no or
a bad token, another vehicle, a malformed id or query, no published document, a mismatch) is
passed on untouched to the FastAPI route, whose refusals stay the one error model.

May import: services.*, storage.paths, starlette's ASGI types, the standard library.
"""

from __future__ import annotations

import re

from services import auth
from services.api.coefficients import headers_only, published_answer
from services.errors import Problem
from storage.paths import VEHICLE_ID_PATTERN

#: The one path answered here (the route's, under the /v1 prefix).
LATEST_PATH = re.compile(r"/v1/vehicles/([^/]+)/coefficients/latest")
_SENSOR_QUERY = re.compile(rb"sensor=([A-Za-z0-9._-]{1,64})")


class LatestCoefficientsFastPath:
    """ASGI middleware in front of the application: see the module docstring.

    ``state`` is the FastAPI application's state (``documents``, ``tokens``, set at start-up)."""

    def __init__(self, app, *, state):
        self.app = app
        self.state = state

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["method"] in ("GET", "HEAD"):
            response = self._answer(scope)
            if response is not None:
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)

    def _answer(self, scope):
        """The route's answer for a poll that succeeds, or None to pass the request on."""
        match = LATEST_PATH.fullmatch(scope["path"])
        if match is None or not VEHICLE_ID_PATTERN.fullmatch(match.group(1)):
            return None
        vehicle_id = match.group(1)
        query = scope.get("query_string", b"")
        sensor = None
        if query:
            asked = _SENSOR_QUERY.fullmatch(query)
            if asked is None:
                return None
            sensor = asked.group(1).decode("ascii")
        authorization = if_none_match = None
        for name, value in scope["headers"]:  # the first of each, as Starlette's headers.get
            if name == b"authorization" and authorization is None:
                authorization = value.decode("latin-1")
            elif name == b"if-none-match" and if_none_match is None:
                if_none_match = value.decode("latin-1")
        tokens, documents = getattr(self.state, "tokens", None), getattr(self.state, "documents", None)
        if tokens is None or documents is None:  # not started yet: the route says why
            return None
        try:
            principal = auth.authenticate(auth.bearer_secret(authorization), tokens)
            auth.require_vehicle_reader(principal, vehicle_id, sensor)
            response = published_answer(documents, vehicle_id, sensor, if_none_match)
        except Problem:
            return None  # refused: the route refuses it again, in the one error model
        return headers_only(response) if scope["method"] == "HEAD" else response


__all__ = ["LATEST_PATH", "LatestCoefficientsFastPath"]
